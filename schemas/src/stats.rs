use std::collections::HashMap;
use std::sync::Arc;

use arrow_array::{ArrayRef, Float64Array, RecordBatch, StringArray, UInt64Array};
use arrow_schema::{DataType, Field, Schema};
use serde::{Deserialize, Serialize};

use crate::{ContactMode, Real, SCHEMA_VERSION};

/// Statistics of one (hand, mode, scale bin) cell, per job (`job_id` set) or aggregated over a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatsRow {
    /// Run id.
    pub run_id: String,
    /// Job id, or None for the run aggregate.
    pub job_id: Option<String>,
    /// The hand(s) of the cell's rows, as the grasp rows' `hand` names them.
    pub hand: String,
    /// Contact mode.
    pub mode: ContactMode,
    /// Target half-diagonal of the scale bin, metres.
    pub scale_bin_m: Real,
    /// Attempts the prior allotted.
    pub budget: u64,
    /// Attempts optimized.
    pub attempts: u64,
    /// Attempts whose optimizer met the residual, penetration and distance thresholds.
    pub converged: u64,
    /// Attempts that passed the lift test.
    pub validated: u64,
    /// validated / attempts.
    pub success_rate: Real,
    /// Mean over scenes of the explained-variance ratio of the first principal component of the
    /// validated grasps' poses (None when no scene had two validated grasps).
    pub pose_diversity: Option<Real>,
    /// Scenes that `pose_diversity` averages over (those with two or more validated grasps), so
    /// that cells can be merged.
    pub pose_diversity_scenes: u64,
    /// CPU seconds of the cell's attempts in the prior stage (summed over them; 0 in statistics
    /// recorded before schema v7, as are the three below).
    #[serde(default)]
    pub prior_cpu_s: Real,
    /// ... in the optimizer.
    #[serde(default)]
    pub optimize_cpu_s: Real,
    /// ... in the lift test.
    #[serde(default)]
    pub filter_cpu_s: Real,
    /// ... in the sink (each shard's cost shared by its rows).
    #[serde(default)]
    pub sink_cpu_s: Real,
}

impl StatsRow {
    /// The cell's CPU seconds over all four stages.
    pub fn cpu_s(&self) -> Real {
        self.prior_cpu_s + self.optimize_cpu_s + self.filter_cpu_s + self.sink_cpu_s
    }
}

/// Arrow schema of `stats/*.parquet`.
pub fn stats_schema() -> Schema {
    Schema::new(vec![
        Field::new("run_id", DataType::Utf8, false),
        Field::new("job_id", DataType::Utf8, true),
        Field::new("hand", DataType::Utf8, false),
        Field::new("mode", DataType::Utf8, false),
        Field::new("scale_bin_m", DataType::Float64, false),
        Field::new("budget", DataType::UInt64, false),
        Field::new("attempts", DataType::UInt64, false),
        Field::new("converged", DataType::UInt64, false),
        Field::new("validated", DataType::UInt64, false),
        Field::new("success_rate", DataType::Float64, false),
        Field::new("pose_diversity", DataType::Float64, true),
        Field::new("pose_diversity_scenes", DataType::UInt64, false),
        Field::new("prior_cpu_s", DataType::Float64, false),
        Field::new("optimize_cpu_s", DataType::Float64, false),
        Field::new("filter_cpu_s", DataType::Float64, false),
        Field::new("sink_cpu_s", DataType::Float64, false),
    ])
    .with_metadata(HashMap::from([
        ("hugs.schema_version".to_string(), SCHEMA_VERSION.to_string()),
        ("hugs.table".to_string(), "stats".to_string()),
    ]))
}

/// Statistics rows as one record batch of [`stats_schema`].
pub fn stats_to_batch(rows: &[StatsRow]) -> Result<RecordBatch, arrow_schema::ArrowError> {
    let u = |f: fn(&StatsRow) -> u64| Arc::new(UInt64Array::from_iter_values(rows.iter().map(f))) as ArrayRef;
    let columns: Vec<ArrayRef> = vec![
        Arc::new(StringArray::from_iter_values(rows.iter().map(|r| r.run_id.as_str()))),
        Arc::new(rows.iter().map(|r| r.job_id.as_deref()).collect::<StringArray>()),
        Arc::new(StringArray::from_iter_values(rows.iter().map(|r| r.hand.as_str()))),
        Arc::new(StringArray::from_iter_values(rows.iter().map(|r| r.mode.name()))),
        Arc::new(Float64Array::from_iter_values(rows.iter().map(|r| r.scale_bin_m))),
        u(|r| r.budget),
        u(|r| r.attempts),
        u(|r| r.converged),
        u(|r| r.validated),
        Arc::new(Float64Array::from_iter_values(rows.iter().map(|r| r.success_rate))),
        Arc::new(rows.iter().map(|r| r.pose_diversity).collect::<Float64Array>()),
        u(|r| r.pose_diversity_scenes),
    ];
    let x =
        |f: fn(&StatsRow) -> Real| Arc::new(Float64Array::from_iter_values(rows.iter().map(f))) as ArrayRef;
    let mut columns = columns;
    columns.extend([
        x(|r| r.prior_cpu_s),
        x(|r| r.optimize_cpu_s),
        x(|r| r.filter_cpu_s),
        x(|r| r.sink_cpu_s),
    ]);
    RecordBatch::try_new(Arc::new(stats_schema()), columns)
}
