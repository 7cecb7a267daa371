use std::collections::HashMap;
use std::sync::Arc;

use arrow_array::builder::{Float64Builder, ListBuilder};
use arrow_array::{
    Array, ArrayRef, BooleanArray, FixedSizeListArray, Float64Array, ListArray, RecordBatch, StringArray,
    UInt32Array, UInt64Array,
};
use arrow_schema::{DataType, Field, Schema};
use serde::{Deserialize, Serialize};

use crate::{ContactMode, PriorMethod, Real, SCHEMA_VERSION};

/// Why a grasp failed the MuJoCo lift test (docs/design.md §7).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FailureReason {
    /// Hand–object or hand–hand penetration at the start: over 1 cm at the pregrasp or the grasp,
    /// or a hand over 2 mm into the object at the grasp keyframe.
    InitialPenetration,
    /// The hand collided with itself at some time.
    SelfCollision,
    /// The object did not rise with the hand.
    Dropped,
    /// The object rose but moved more than 5 cm relative to the hand.
    Slipped,
    /// The object rose but turned more than 15° relative to the hand.
    Rotated,
    /// The simulation diverged (non-finite or exploding state, MuJoCo warnings).
    Unstable,
    /// The grasp row itself was unusable (non-finite values, wrong joint count).
    InvalidInput,
    /// At the grasp keyframe fewer than two of a hand's active fingertips touch the object.
    NoContact,
}

impl FailureReason {
    /// The kebab-case name stored in Parquet.
    pub fn name(self) -> &'static str {
        match self {
            FailureReason::InitialPenetration => "initial-penetration",
            FailureReason::SelfCollision => "self-collision",
            FailureReason::Dropped => "dropped",
            FailureReason::Slipped => "slipped",
            FailureReason::Rotated => "rotated",
            FailureReason::Unstable => "unstable",
            FailureReason::InvalidInput => "invalid-input",
            FailureReason::NoContact => "no-contact",
        }
    }

    /// Every reason.
    pub const ALL: [FailureReason; 8] = [
        FailureReason::InitialPenetration,
        FailureReason::SelfCollision,
        FailureReason::Dropped,
        FailureReason::Slipped,
        FailureReason::Rotated,
        FailureReason::Unstable,
        FailureReason::InvalidInput,
        FailureReason::NoContact,
    ];

    /// Parses [`FailureReason::name`].
    pub fn from_name(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|r| r.name() == s)
    }
}

/// Error reading grasp rows from a record batch.
#[derive(Debug, thiserror::Error)]
pub enum GraspSchemaError {
    /// A column is missing or has another type than [`grasp_schema`] says.
    #[error(
        "grasp column `{0}` is missing or has the wrong type (expected the layout of hugs-schemas v{SCHEMA_VERSION})"
    )]
    Column(String),
    /// A value that may not be null is null, or a value is not one the schema allows.
    #[error("grasp column `{column}`, row {row}: {message}")]
    Value {
        /// Column name.
        column: String,
        /// Row index in the batch.
        row: usize,
        /// What was wrong.
        message: String,
    },
}

/// The three poses of one hand in one grasp. Wrist poses are `[x, y, z, qw, qx, qy, qz]` in the table
/// frame of the hand description file's own world frame: the whole file placed at that pose, its
/// root body inside it at the offset the file gives it (not the root body's pose). Joint vectors are
/// MuJoCo qpos of the hand's own description file, free joint excluded, in that file's joint order
/// (names in the Parquet metadata, `joint_names_<side>`; the locked joints, which the lift test
/// removes, in `hugs.locked_joints`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HandPose {
    /// Wrist pose before closing (about 1 cm further out).
    pub pregrasp_wrist: [Real; 7],
    /// Wrist pose in contact.
    pub grasp_wrist: [Real; 7],
    /// Wrist pose while squeezing (the grasp wrist).
    pub squeeze_wrist: [Real; 7],
    /// Joints before closing.
    pub pregrasp_qpos: Vec<Real>,
    /// Joints in contact.
    pub grasp_qpos: Vec<Real>,
    /// Joints while squeezing: q_grasp + Σ Jᵀ(F n)/kp, the targets at which the finger actuators
    /// press each active fingertip into the object with force F (the optimizer's `squeeze_force`).
    pub squeeze_qpos: Vec<Real>,
}

/// One optimization attempt and, once filtered, its lift-test outcome. Single-hand grasps fill
/// `right` (or `left` for a left hand); bimanual grasps fill both.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GraspRow {
    /// Run that produced the row.
    pub run_id: String,
    /// Job of the run.
    pub job_id: String,
    /// Worker that ran the attempt.
    pub worker_id: String,
    /// Scene id of the catalog.
    pub scene_id: String,
    /// Attempt index within the scene's budget.
    pub attempt_index: u32,
    /// Seed the attempt was derived from (run seed, scene id, attempt index).
    pub seed: u64,
    /// The row's hand by name with its side (`shadow-right`, `leap-left`), a bimanual row's two
    /// joined by `+`, right first (`shadow-right+shadow-left`); files before schema v8 hold the
    /// family (`shadow`).
    pub hand: String,
    /// Contact mode.
    pub mode: ContactMode,
    /// Prior that initialized the attempt.
    pub prior_method: PriorMethod,
    /// Right hand, if used.
    pub right: Option<HandPose>,
    /// Left hand, if used.
    pub left: Option<HandPose>,
    /// Total energy at the end.
    pub energy_total: Real,
    /// Force-closure energy Φ.
    pub energy_force_closure: Real,
    /// Active-fingertip distance and pad-alignment energy.
    pub energy_contact_distance: Real,
    /// Hand–object penetration energy.
    pub energy_penetration: Real,
    /// Self and hand–hand penetration energy.
    pub energy_self_penetration: Real,
    /// Table penetration energy.
    pub energy_table: Real,
    /// Joint-limit energy.
    pub energy_joint_limits: Real,
    /// Final force-closure residual.
    pub fc_residual: Real,
    /// Largest penetration depth of any hand part into the object, metres.
    pub max_penetration_m: Real,
    /// Largest distance of an active fingertip from the surface, metres.
    pub max_contact_distance_m: Real,
    /// Outer iterations run.
    pub iterations: u32,
    /// Optimization wall time, seconds.
    pub optimize_time_s: Real,
    /// CPU seconds of the prior stage for this attempt: its scene's budget allocation and
    /// initialization, shared evenly by the scene's attempts (0 where no prior stage ran).
    pub prior_cpu_s: Real,
    /// CPU seconds of the optimization (the thread's own, whatever else the machine ran).
    pub optimize_cpu_s: Real,
    /// CPU seconds of the lift test (0 where it did not run).
    pub filter_cpu_s: Real,
    /// Whether the lift test ran.
    pub simulated: bool,
    /// Lift-test outcome (None until simulated).
    pub success: Option<bool>,
    /// Failure reason of a failed lift test.
    pub failure_reason: Option<FailureReason>,
    /// Height the object rose, metres.
    pub lift_height_m: Option<Real>,
    /// Position deviation of the object relative to the hand, metres.
    pub position_deviation_m: Option<Real>,
    /// Rotation deviation of the object relative to the hand, degrees.
    pub rotation_deviation_deg: Option<Real>,
    /// Largest initial hand–object penetration found by MuJoCo, metres.
    pub initial_penetration_m: Option<Real>,
    /// Simulated time, seconds.
    pub sim_time_s: Option<Real>,
}

const PHASES: [&str; 3] = ["pregrasp", "grasp", "squeeze"];

/// The CPU-seconds columns (schema v7; read as 0 from files written before).
pub const CPU_COLUMNS: [&str; 3] = ["prior_cpu_s", "optimize_cpu_s", "filter_cpu_s"];

/// The non-null float columns of the optimizer's energies and quality, in schema order.
const ENERGY_COLUMNS: [&str; 10] = [
    "energy_total",
    "energy_force_closure",
    "energy_contact_distance",
    "energy_penetration",
    "energy_self_penetration",
    "energy_table",
    "energy_joint_limits",
    "fc_residual",
    "max_penetration_m",
    "max_contact_distance_m",
];
const SIDES: [&str; 2] = ["right", "left"];

fn item() -> Arc<Field> {
    Arc::new(Field::new("item", DataType::Float64, false))
}

/// Arrow schema of `grasps/part-*.parquet`. `joint_names_right` / `joint_names_left` metadata keys
/// (JSON arrays) are added by the writer for the hand in use.
pub fn grasp_schema() -> Schema {
    let mut fields = vec![
        Field::new("run_id", DataType::Utf8, false),
        Field::new("job_id", DataType::Utf8, false),
        Field::new("worker_id", DataType::Utf8, false),
        Field::new("scene_id", DataType::Utf8, false),
        Field::new("attempt_index", DataType::UInt32, false),
        Field::new("seed", DataType::UInt64, false),
        Field::new("hand", DataType::Utf8, false),
        Field::new("mode", DataType::Utf8, false),
        Field::new("prior_method", DataType::Utf8, false),
    ];
    for side in SIDES {
        for phase in PHASES {
            fields.push(Field::new(
                format!("{side}_{phase}_wrist"),
                DataType::FixedSizeList(item(), 7),
                true,
            ));
        }
        for phase in PHASES {
            fields.push(Field::new(format!("{side}_{phase}_qpos"), DataType::List(item()), true));
        }
    }
    for name in ENERGY_COLUMNS {
        fields.push(Field::new(name, DataType::Float64, false));
    }
    fields.push(Field::new("iterations", DataType::UInt32, false));
    fields.push(Field::new("optimize_time_s", DataType::Float64, false));
    for name in CPU_COLUMNS {
        fields.push(Field::new(name, DataType::Float64, false));
    }
    fields.push(Field::new("simulated", DataType::Boolean, false));
    fields.push(Field::new("success", DataType::Boolean, true));
    fields.push(Field::new("failure_reason", DataType::Utf8, true));
    for name in [
        "lift_height_m",
        "position_deviation_m",
        "rotation_deviation_deg",
        "initial_penetration_m",
        "sim_time_s",
    ] {
        fields.push(Field::new(name, DataType::Float64, true));
    }
    Schema::new(fields).with_metadata(HashMap::from([
        ("hugs.schema_version".to_string(), SCHEMA_VERSION.to_string()),
        ("hugs.table".to_string(), "grasps".to_string()),
        ("hugs.wrist_layout".to_string(), "x,y,z,qw,qx,qy,qz".to_string()),
    ]))
}

/// A row's `hand` in a run whose right and left hands are named `hands` (`""` for one it does not
/// have): both, joined by `+`, for a bimanual mode; else the one hand, the right where there are two.
pub fn hand_column(hands: [&str; 2], mode: ContactMode) -> String {
    let [right, left] = hands;
    match (mode.is_bimanual(), right.is_empty()) {
        (true, _) => format!("{right}+{left}"),
        (false, false) => right.to_string(),
        (false, true) => left.to_string(),
    }
}

impl GraspRow {
    /// The row with its optimizer columns unknown (NaN): a grasp no optimization of this
    /// project made (imported, or sampled by a generator).
    pub fn without_energies(self) -> GraspRow {
        let nan = Real::NAN;
        GraspRow {
            energy_total: nan,
            energy_force_closure: nan,
            energy_contact_distance: nan,
            energy_penetration: nan,
            energy_self_penetration: nan,
            energy_table: nan,
            energy_joint_limits: nan,
            fc_residual: nan,
            max_penetration_m: nan,
            max_contact_distance_m: nan,
            ..self
        }
    }

    /// A row of one attempt with no hand poses yet, every energy 0 and the simulation columns
    /// empty: the start of every row, filled in with struct-update syntax.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        run_id: &str,
        job_id: &str,
        worker_id: &str,
        scene_id: &str,
        attempt_index: u32,
        seed: u64,
        hand: &str,
        mode: ContactMode,
        prior_method: PriorMethod,
    ) -> GraspRow {
        GraspRow {
            run_id: run_id.into(),
            job_id: job_id.into(),
            worker_id: worker_id.into(),
            scene_id: scene_id.into(),
            attempt_index,
            seed,
            hand: hand.into(),
            mode,
            prior_method,
            right: None,
            left: None,
            energy_total: 0.0,
            energy_force_closure: 0.0,
            energy_contact_distance: 0.0,
            energy_penetration: 0.0,
            energy_self_penetration: 0.0,
            energy_table: 0.0,
            energy_joint_limits: 0.0,
            fc_residual: 0.0,
            max_penetration_m: 0.0,
            max_contact_distance_m: 0.0,
            iterations: 0,
            optimize_time_s: 0.0,
            prior_cpu_s: 0.0,
            optimize_cpu_s: 0.0,
            filter_cpu_s: 0.0,
            simulated: false,
            success: None,
            failure_reason: None,
            lift_height_m: None,
            position_deviation_m: None,
            rotation_deviation_deg: None,
            initial_penetration_m: None,
            sim_time_s: None,
        }
    }

    /// Converts rows to one record batch of [`grasp_schema`].
    pub fn to_batch(rows: &[GraspRow]) -> RecordBatch {
        let s = |f: &dyn Fn(&GraspRow) -> &str| -> ArrayRef {
            Arc::new(StringArray::from_iter_values(rows.iter().map(f)))
        };
        let x = |f: &dyn Fn(&GraspRow) -> Real| -> ArrayRef {
            Arc::new(Float64Array::from_iter_values(rows.iter().map(f)))
        };
        let ox = |f: &dyn Fn(&GraspRow) -> Option<Real>| -> ArrayRef {
            Arc::new(rows.iter().map(f).collect::<Float64Array>())
        };
        let mut cols: Vec<ArrayRef> = vec![
            s(&|r| &r.run_id),
            s(&|r| &r.job_id),
            s(&|r| &r.worker_id),
            s(&|r| &r.scene_id),
            Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.attempt_index))),
            Arc::new(UInt64Array::from_iter_values(rows.iter().map(|r| r.seed))),
            s(&|r| &r.hand),
            s(&|r| r.mode.name()),
            s(&|r| r.prior_method.name()),
        ];
        for side in 0..2 {
            let hand = |r: &GraspRow| if side == 0 { r.right.clone() } else { r.left.clone() };
            for phase in 0..3 {
                let mut b = arrow_array::builder::FixedSizeListBuilder::new(Float64Builder::new(), 7)
                    .with_field(item());
                for r in rows {
                    match hand(r) {
                        Some(h) => {
                            let w = [h.pregrasp_wrist, h.grasp_wrist, h.squeeze_wrist][phase];
                            b.values().append_slice(&w);
                            b.append(true);
                        }
                        None => {
                            b.values().append_slice(&[0.0; 7]);
                            b.append(false);
                        }
                    }
                }
                cols.push(Arc::new(b.finish()));
            }
            for phase in 0..3 {
                let mut b = ListBuilder::new(Float64Builder::new()).with_field(item());
                for r in rows {
                    match hand(r) {
                        Some(h) => {
                            let q = [&h.pregrasp_qpos, &h.grasp_qpos, &h.squeeze_qpos][phase];
                            b.values().append_slice(q);
                            b.append(true);
                        }
                        None => b.append(false),
                    }
                }
                cols.push(Arc::new(b.finish()));
            }
        }
        cols.extend([
            x(&|r| r.energy_total),
            x(&|r| r.energy_force_closure),
            x(&|r| r.energy_contact_distance),
            x(&|r| r.energy_penetration),
            x(&|r| r.energy_self_penetration),
            x(&|r| r.energy_table),
            x(&|r| r.energy_joint_limits),
            x(&|r| r.fc_residual),
            x(&|r| r.max_penetration_m),
            x(&|r| r.max_contact_distance_m),
        ]);
        cols.push(Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.iterations))));
        cols.push(x(&|r| r.optimize_time_s));
        cols.extend([x(&|r| r.prior_cpu_s), x(&|r| r.optimize_cpu_s), x(&|r| r.filter_cpu_s)]);
        cols.push(Arc::new(BooleanArray::from_iter(rows.iter().map(|r| Some(r.simulated)))));
        cols.push(Arc::new(BooleanArray::from_iter(rows.iter().map(|r| r.success))));
        cols.push(Arc::new(
            rows.iter().map(|r| r.failure_reason.map(FailureReason::name)).collect::<StringArray>(),
        ));
        cols.extend([
            ox(&|r| r.lift_height_m),
            ox(&|r| r.position_deviation_m),
            ox(&|r| r.rotation_deviation_deg),
            ox(&|r| r.initial_penetration_m),
            ox(&|r| r.sim_time_s),
        ]);
        RecordBatch::try_new(Arc::new(grasp_schema()), cols).expect("columns are built to match grasp_schema")
    }
}

fn column<'a, T: 'static>(batch: &'a RecordBatch, name: &str) -> Result<&'a T, GraspSchemaError> {
    batch
        .column_by_name(name)
        .and_then(|c| c.as_any().downcast_ref::<T>())
        .ok_or_else(|| GraspSchemaError::Column(name.to_string()))
}

fn required<A: Array>(a: &A, name: &str) -> Result<(), GraspSchemaError> {
    match (0..a.len()).find(|&i| a.is_null(i)) {
        Some(row) => Err(GraspSchemaError::Value { column: name.into(), row, message: "null".into() }),
        None => Ok(()),
    }
}

fn opt_f64(a: &Float64Array, i: usize) -> Option<Real> {
    (!a.is_null(i)).then(|| a.value(i))
}

impl GraspRow {
    /// Reads rows back from a record batch of [`grasp_schema`] (the inverse of
    /// [`GraspRow::to_batch`]). A column of the wrong type, a null where the schema forbids one,
    /// an unknown mode, prior or failure reason, or a hand with only some of its columns is an
    /// error that names the column and row.
    pub fn from_batch(batch: &RecordBatch) -> Result<Vec<GraspRow>, GraspSchemaError> {
        let string = |name: &'static str| -> Result<&StringArray, GraspSchemaError> {
            let a: &StringArray = column(batch, name)?;
            required(a, name)?;
            Ok(a)
        };
        let float = |name: &'static str| -> Result<&Float64Array, GraspSchemaError> { column(batch, name) };
        let run_id = string("run_id")?;
        let job_id = string("job_id")?;
        let worker_id = string("worker_id")?;
        let scene_id = string("scene_id")?;
        let hand = string("hand")?;
        let mode = string("mode")?;
        let prior = string("prior_method")?;
        let attempt: &UInt32Array = column(batch, "attempt_index")?;
        required(attempt, "attempt_index")?;
        let seed: &UInt64Array = column(batch, "seed")?;
        required(seed, "seed")?;
        let iterations: &UInt32Array = column(batch, "iterations")?;
        required(iterations, "iterations")?;
        let simulated: &BooleanArray = column(batch, "simulated")?;
        required(simulated, "simulated")?;
        let success: &BooleanArray = column(batch, "success")?;
        let reason: &StringArray = column(batch, "failure_reason")?;
        let mut e = Vec::new();
        for name in ENERGY_COLUMNS.into_iter().chain(["optimize_time_s"]) {
            let a = float(name)?;
            required(a, name)?;
            e.push(a);
        }
        // Absent from files written before schema v7.
        let mut cpu = Vec::new();
        for name in CPU_COLUMNS {
            let a = match batch.column_by_name(name) {
                None => None,
                Some(_) => {
                    let a = float(name)?;
                    required(a, name)?;
                    Some(a)
                }
            };
            cpu.push(a);
        }
        let cpu_at = |k: usize, i: usize| cpu[k].map_or(0.0, |a| a.value(i));
        let sims = [
            "lift_height_m",
            "position_deviation_m",
            "rotation_deviation_deg",
            "initial_penetration_m",
            "sim_time_s",
        ];
        let mut sim = Vec::new();
        for name in sims {
            sim.push(float(name)?);
        }
        let mut wrists: Vec<[(&FixedSizeListArray, &Float64Array); 3]> = Vec::new();
        let mut qpos: Vec<[(&ListArray, String); 3]> = Vec::new();
        for side in SIDES {
            let mut w = Vec::new();
            let mut q = Vec::new();
            for phase in PHASES {
                let name = format!("{side}_{phase}_wrist");
                let list: &FixedSizeListArray = column(batch, &name)?;
                let values = list.values().as_any().downcast_ref::<Float64Array>();
                match values {
                    Some(v) if list.value_length() == 7 => w.push((list, v)),
                    _ => return Err(GraspSchemaError::Column(name)),
                }
                let name = format!("{side}_{phase}_qpos");
                let list: &ListArray = column(batch, &name)?;
                if list.values().as_any().downcast_ref::<Float64Array>().is_none() {
                    return Err(GraspSchemaError::Column(name));
                }
                q.push((list, name));
            }
            wrists.push([w[0], w[1], w[2]]);
            let [a, b, c]: [(&ListArray, String); 3] =
                q.try_into().map_err(|_| GraspSchemaError::Column(side.into()))?;
            qpos.push([a, b, c]);
        }
        let mut rows = Vec::with_capacity(batch.num_rows());
        for i in 0..batch.num_rows() {
            let bad = |column: &str, message: String| GraspSchemaError::Value {
                column: column.into(),
                row: i,
                message,
            };
            let mut hands = [None, None];
            for (s, side) in SIDES.iter().enumerate() {
                let present: Vec<bool> = wrists[s]
                    .iter()
                    .map(|(l, _)| !l.is_null(i))
                    .chain(qpos[s].iter().map(|(l, _)| !l.is_null(i)))
                    .collect();
                if present.iter().all(|p| !p) {
                    continue;
                }
                if !present.iter().all(|p| *p) {
                    return Err(bad(
                        &format!("{side}_*"),
                        "the hand has some of its wrist and joint columns but not all".into(),
                    ));
                }
                let w = |k: usize| -> [Real; 7] {
                    let (_, v) = wrists[s][k];
                    let mut out = [0.0; 7];
                    for (j, o) in out.iter_mut().enumerate() {
                        *o = v.value(i * 7 + j);
                    }
                    out
                };
                let q = |k: usize| -> Vec<Real> {
                    let (l, _) = &qpos[s][k];
                    let v = l.value(i);
                    let v = v.as_any().downcast_ref::<Float64Array>().expect("checked above");
                    v.values().to_vec()
                };
                hands[s] = Some(HandPose {
                    pregrasp_wrist: w(0),
                    grasp_wrist: w(1),
                    squeeze_wrist: w(2),
                    pregrasp_qpos: q(0),
                    grasp_qpos: q(1),
                    squeeze_qpos: q(2),
                });
            }
            let [right, left] = hands;
            let failure_reason = if reason.is_null(i) {
                None
            } else {
                let name = reason.value(i);
                Some(
                    FailureReason::from_name(name)
                        .ok_or_else(|| bad("failure_reason", format!("unknown failure reason `{name}`")))?,
                )
            };
            rows.push(GraspRow {
                run_id: run_id.value(i).into(),
                job_id: job_id.value(i).into(),
                worker_id: worker_id.value(i).into(),
                scene_id: scene_id.value(i).into(),
                attempt_index: attempt.value(i),
                seed: seed.value(i),
                hand: hand.value(i).into(),
                mode: ContactMode::from_name(mode.value(i))
                    .ok_or_else(|| bad("mode", format!("unknown contact mode `{}`", mode.value(i))))?,
                prior_method: PriorMethod::from_name(prior.value(i)).ok_or_else(|| {
                    bad("prior_method", format!("unknown prior method `{}`", prior.value(i)))
                })?,
                right,
                left,
                energy_total: e[0].value(i),
                energy_force_closure: e[1].value(i),
                energy_contact_distance: e[2].value(i),
                energy_penetration: e[3].value(i),
                energy_self_penetration: e[4].value(i),
                energy_table: e[5].value(i),
                energy_joint_limits: e[6].value(i),
                fc_residual: e[7].value(i),
                max_penetration_m: e[8].value(i),
                max_contact_distance_m: e[9].value(i),
                iterations: iterations.value(i),
                optimize_time_s: e[10].value(i),
                prior_cpu_s: cpu_at(0, i),
                optimize_cpu_s: cpu_at(1, i),
                filter_cpu_s: cpu_at(2, i),
                simulated: simulated.value(i),
                success: (!success.is_null(i)).then(|| success.value(i)),
                failure_reason,
                lift_height_m: opt_f64(sim[0], i),
                position_deviation_m: opt_f64(sim[1], i),
                rotation_deviation_deg: opt_f64(sim[2], i),
                initial_penetration_m: opt_f64(sim[3], i),
                sim_time_s: opt_f64(sim[4], i),
            });
        }
        Ok(rows)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow_array::{Array, ListArray};

    fn pose(n: usize, v: Real) -> HandPose {
        HandPose {
            pregrasp_wrist: [0.0, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0],
            grasp_wrist: [0.0, 0.0, 0.09, 1.0, 0.0, 0.0, 0.0],
            squeeze_wrist: [0.0, 0.0, 0.09, 1.0, 0.0, 0.0, 0.0],
            pregrasp_qpos: vec![v; n],
            grasp_qpos: vec![2.0 * v; n],
            squeeze_qpos: vec![3.0 * v; n],
        }
    }

    #[test]
    fn single_hand_and_bimanual_rows_of_different_hands_share_one_batch() {
        let base = GraspRow {
            run_id: "r".into(),
            job_id: "j0".into(),
            worker_id: "w".into(),
            scene_id: "box/pose000/scale060".into(),
            attempt_index: 0,
            seed: 7,
            hand: "shadow".into(),
            mode: ContactMode::SingleFull,
            prior_method: PriorMethod::HeurMulti,
            right: Some(pose(22, 0.1)),
            left: None,
            energy_total: 1.0,
            energy_force_closure: 0.5,
            energy_contact_distance: 0.1,
            energy_penetration: 0.0,
            energy_self_penetration: 0.0,
            energy_table: 0.0,
            energy_joint_limits: 0.0,
            fc_residual: 0.01,
            max_penetration_m: 0.0005,
            max_contact_distance_m: 0.001,
            iterations: 300,
            optimize_time_s: 0.1,
            prior_cpu_s: 0.001,
            optimize_cpu_s: 0.09,
            filter_cpu_s: 0.0,
            simulated: false,
            success: None,
            failure_reason: None,
            lift_height_m: None,
            position_deviation_m: None,
            rotation_deviation_deg: None,
            initial_penetration_m: None,
            sim_time_s: None,
        };
        let bimanual = GraspRow {
            attempt_index: 1,
            hand: "leap".into(),
            mode: ContactMode::BothFull,
            right: Some(pose(16, 0.2)),
            left: Some(pose(16, -0.2)),
            simulated: true,
            success: Some(false),
            failure_reason: Some(FailureReason::Slipped),
            lift_height_m: Some(0.02),
            ..base.clone()
        };
        let batch = GraspRow::to_batch(&[base.clone(), bimanual.clone()]);
        assert_eq!(batch.num_rows(), 2);
        let left = batch
            .column_by_name("left_grasp_qpos")
            .and_then(|c| c.as_any().downcast_ref::<ListArray>())
            .expect("left_grasp_qpos is a list");
        assert!(left.is_null(0));
        assert_eq!(left.value(1).len(), 16);
        let right = batch
            .column_by_name("right_squeeze_qpos")
            .and_then(|c| c.as_any().downcast_ref::<ListArray>())
            .expect("right_squeeze_qpos is a list");
        assert_eq!(right.value(0).len(), 22);
        let reason = batch
            .column_by_name("failure_reason")
            .and_then(|c| c.as_any().downcast_ref::<StringArray>())
            .expect("failure_reason");
        assert!(reason.is_null(0));
        assert_eq!(reason.value(1), "slipped");
        let back = GraspRow::from_batch(&batch).expect("rows read back");
        assert_eq!(back, vec![base.clone(), bimanual]);
        // A file written before schema v7 has no CPU columns: they read as 0.
        let mut schema = (*batch.schema()).clone();
        let keep: Vec<usize> = (0..schema.fields().len())
            .filter(|&i| !CPU_COLUMNS.contains(&schema.field(i).name().as_str()))
            .collect();
        schema = schema.project(&keep).expect("projection");
        let older =
            RecordBatch::try_new(Arc::new(schema), keep.iter().map(|&i| batch.column(i).clone()).collect())
                .expect("batch");
        let back = GraspRow::from_batch(&older).expect("rows of an older file read back");
        assert_eq!(back[0], GraspRow { prior_cpu_s: 0.0, optimize_cpu_s: 0.0, filter_cpu_s: 0.0, ..base });
    }
}
