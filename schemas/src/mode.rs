use serde::{Deserialize, Serialize};

/// Contact mode of a grasp (docs/design.md §4): which fingertips of which hands must touch the object.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ContactMode {
    /// Thumb and index of one hand (id 1).
    SingleTwo,
    /// Thumb, index and middle of one hand (id 2).
    SingleThree,
    /// All fingertips of one hand (id 3).
    SingleFull,
    /// Thumb, index and middle of both hands (id 4, rare).
    BothThree,
    /// All fingertips of both hands (id 5).
    BothFull,
}

impl ContactMode {
    /// All modes in id order.
    pub const ALL: [ContactMode; 5] = [
        ContactMode::SingleTwo,
        ContactMode::SingleThree,
        ContactMode::SingleFull,
        ContactMode::BothThree,
        ContactMode::BothFull,
    ];

    /// The paper's numeric id (1..=5).
    pub fn id(self) -> u8 {
        self as u8 + 1
    }

    /// The kebab-case name used in files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            ContactMode::SingleTwo => "single-two",
            ContactMode::SingleThree => "single-three",
            ContactMode::SingleFull => "single-full",
            ContactMode::BothThree => "both-three",
            ContactMode::BothFull => "both-full",
        }
    }

    /// Parses a kebab-case name.
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.name() == s)
    }

    /// The mode of a paper id ([`ContactMode::id`]).
    pub fn from_id(id: u8) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.id() == id)
    }

    /// Whether the mode uses two hands.
    pub fn is_bimanual(self) -> bool {
        matches!(self, ContactMode::BothThree | ContactMode::BothFull)
    }
}

impl std::fmt::Display for ContactMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// How the initial wrist poses and the per-mode budget of a scene were chosen (docs/design.md §5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PriorMethod {
    /// Single-Full for every scene.
    HeurFix,
    /// One mode per scale bin.
    HeurSingle,
    /// Every mode above a threshold per scale bin, equal budget.
    HeurMulti,
    /// Learned mode prior, single best mode.
    HugsSingle,
    /// Learned mode and wrist prior (the full method).
    Hugs,
    /// Learned mode prior's budget (as `Hugs`), the optimizer's own convex-hull wrist
    /// initialization instead of the learned wrists: the ablation that separates the two heads.
    HugsModes,
    /// No prior of this project's: the grasp was made elsewhere and imported (`hugs import`).
    External,
    /// No optimization: the grasp was sampled by a distilled generator (`hugs distill`).
    Distilled,
}

impl PriorMethod {
    /// The kebab-case name used in files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            PriorMethod::HeurFix => "heur-fix",
            PriorMethod::HeurSingle => "heur-single",
            PriorMethod::HeurMulti => "heur-multi",
            PriorMethod::HugsSingle => "hugs-single",
            PriorMethod::Hugs => "hugs",
            PriorMethod::HugsModes => "hugs-modes",
            PriorMethod::External => "external",
            PriorMethod::Distilled => "distilled",
        }
    }

    /// Whether this is the learned prior (`hugs`, `hugs-single`, `hugs-modes`), which needs a
    /// trained model.
    pub fn is_learned(self) -> bool {
        matches!(self, PriorMethod::Hugs | PriorMethod::HugsSingle | PriorMethod::HugsModes)
    }

    /// Whether the learned prior also gives the attempts' initial wrists (`hugs`, `hugs-single`).
    pub fn learned_wrists(self) -> bool {
        matches!(self, PriorMethod::Hugs | PriorMethod::HugsSingle)
    }

    /// Whether a run can plan its attempts with this method (every method but `external` and
    /// `distilled`, which mark grasps that no optimization attempt of a run made).
    pub fn plans_runs(self) -> bool {
        !matches!(self, PriorMethod::External | PriorMethod::Distilled)
    }

    /// Every method.
    pub const ALL: [PriorMethod; 8] = [
        PriorMethod::HeurFix,
        PriorMethod::HeurSingle,
        PriorMethod::HeurMulti,
        PriorMethod::HugsSingle,
        PriorMethod::Hugs,
        PriorMethod::HugsModes,
        PriorMethod::External,
        PriorMethod::Distilled,
    ];

    /// Parses [`PriorMethod::name`].
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.name() == s)
    }

    /// A small stable number for shared-memory payloads (1..=8, in [`PriorMethod::ALL`] order).
    pub fn id(self) -> u8 {
        self as u8 + 1
    }

    /// The method of [`PriorMethod::id`].
    pub fn from_id(id: u8) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.id() == id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mode_names_round_trip_and_ids_follow_the_paper() {
        for m in ContactMode::ALL {
            assert_eq!(ContactMode::from_name(m.name()), Some(m));
            let json = serde_json::to_string(&m).expect("serialize");
            assert_eq!(json, format!("\"{}\"", m.name()));
        }
        assert_eq!(ContactMode::SingleTwo.id(), 1);
        assert_eq!(ContactMode::BothFull.id(), 5);
        assert!(ContactMode::BothThree.is_bimanual());
        assert!(!ContactMode::SingleFull.is_bimanual());
    }
}
