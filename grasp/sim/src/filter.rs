//! The lift test as a service: grasp rows in, outcomes out, for the factory's filter stage and
//! `hugs filter` alike. It keeps the last scenes it assembled, so rows of one scene share one
//! compiled model.

use std::collections::VecDeque;
use std::sync::Arc;

use hugs_hand::{HandSet, Hands};
use hugs_schemas::{FailureReason, GraspRow, SceneRow};

use crate::object::{ConvexPieces, scene_pieces};
use crate::scene::{LiftScene, SimData, SimOutcome};
use crate::{SimConfig, SimError};

/// Meshes whose convex pieces are kept.
const PIECES_KEPT: usize = 8;
/// Assembled scenes kept (each a compiled MuJoCo model and its data).
const SCENES_KEPT: usize = 4;

/// Lift tests of grasp rows with one hand set and one [`SimConfig`].
///
/// A row with a left and a right hand pose runs with both hands of the set, any other row with
/// its single hand. A scene that cannot be assembled (its mesh does not load, MuJoCo refuses it)
/// is an error for every row of it, remembered like a scene that was assembled.
pub struct Filter<'a> {
    hands: &'a HandSet,
    config: SimConfig,
    pieces: Lru<String, Result<Arc<ConvexPieces>, String>>,
    scenes: Lru<(String, bool), Result<(LiftScene, SimData), String>>,
}

impl<'a> Filter<'a> {
    /// A filter of `hands`' grasps with lift-test settings `config`, keeping the pieces of the
    /// last 8 meshes and the last 4 assembled scenes.
    pub fn new(hands: &'a HandSet, config: SimConfig) -> Self {
        Self::keeping(hands, config, PIECES_KEPT, SCENES_KEPT)
    }

    /// [`Filter::new`], keeping the pieces of the last `meshes` meshes and the last `scenes`
    /// assembled scenes (at least one of each).
    pub fn keeping(hands: &'a HandSet, config: SimConfig, meshes: usize, scenes: usize) -> Self {
        Self { hands, config, pieces: Lru::new(meshes.max(1)), scenes: Lru::new(scenes.max(1)) }
    }

    /// The convex pieces of `scene`'s object (cached by mesh): loads and checks its mesh.
    pub fn pieces(&mut self, scene: &SceneRow) -> Result<Arc<ConvexPieces>, SimError> {
        self.pieces
            .get_or_insert_with(scene.mesh_path.clone(), || {
                scene_pieces(scene).map(Arc::new).map_err(|e| e.to_string())
            })
            .clone()
            .map_err(|message| SimError::Object { object: scene.object_id.clone(), message })
    }

    /// The settings.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// The assembled lift test of `scene` with one hand or both (a cached one when it is among
    /// the last few asked for), and data to run it with.
    pub fn scene(&mut self, scene: &SceneRow, bimanual: bool) -> Result<&mut (LiftScene, SimData), SimError> {
        let pieces = self.pieces(scene)?;
        let hands = self
            .hands
            .hands(bimanual)
            .ok_or_else(|| SimError::NoLeftHand { scene: scene.scene_id.clone() })?;
        let config = &self.config;
        let built = self.scenes.get_or_insert_with((scene.scene_id.clone(), bimanual), || {
            LiftScene::build(hands, scene, &pieces, config)
                .map(|lift| {
                    let data = lift.new_data();
                    (lift, data)
                })
                .map_err(|e| e.to_string())
        });
        built
            .as_mut()
            .map_err(|message| SimError::Setup { scene: scene.scene_id.clone(), message: message.clone() })
    }

    /// The lift test of `row` on `scene`.
    pub fn test(&mut self, scene: &SceneRow, row: &GraspRow) -> Result<SimOutcome, SimError> {
        let bimanual = row_hands(self.hands, row)?.is_bimanual();
        let (lift, data) = self.scene(scene, bimanual)?;
        Ok(lift.run(data, row))
    }

    /// Fills `row`'s simulation columns: its lift test's outcome or, when the test cannot be set
    /// up, a failed test with reason `invalid-input` (so that the dataset still holds one row per
    /// attempt), and the test's CPU seconds (`filter_cpu_s`). Returns why it could not be set up,
    /// for the log.
    pub fn apply(&mut self, scene: &SceneRow, row: &mut GraspRow) -> Option<SimError> {
        let cpu = hugs_schemas::thread_cpu_seconds();
        let error = match self.test(scene, row) {
            Ok(outcome) => {
                outcome.apply(row);
                None
            }
            Err(e) => {
                row.simulated = true;
                row.success = Some(false);
                row.failure_reason = Some(FailureReason::InvalidInput);
                Some(e)
            }
        };
        row.filter_cpu_s = hugs_schemas::thread_cpu_seconds() - cpu;
        error
    }
}

/// The hands of `hands` that a grasp row needs: both for a row with a left and a right hand
/// pose, else the set's single hand.
pub fn row_hands<'h>(hands: &'h HandSet, row: &GraspRow) -> Result<Hands<'h>, SimError> {
    if row.left.is_none() && row.right.is_none() {
        return Err(SimError::Row {
            scene: row.scene_id.clone(),
            attempt: row.attempt_index,
            message: "the row has no hand pose".into(),
        });
    }
    let bimanual = row.left.is_some() && row.right.is_some();
    hands.hands(bimanual).ok_or_else(|| SimError::NoLeftHand { scene: row.scene_id.clone() })
}

/// The last few values made, most recent first.
struct Lru<K, V> {
    cap: usize,
    items: VecDeque<(K, V)>,
}

impl<K: PartialEq, V> Lru<K, V> {
    fn new(cap: usize) -> Self {
        Lru { cap, items: VecDeque::new() }
    }

    fn get_or_insert_with(&mut self, key: K, make: impl FnOnce() -> V) -> &mut V {
        if let Some(i) = self.items.iter().position(|(k, _)| *k == key) {
            let item = self.items.remove(i).expect("index is in range");
            self.items.push_front(item);
        } else {
            self.items.push_front((key, make()));
            self.items.truncate(self.cap);
        }
        &mut self.items.front_mut().expect("just inserted").1
    }
}
