use std::collections::HashMap;

use arrow::datatypes::{DataType, Field, Schema};
use serde::{Deserialize, Serialize};

use crate::{ContactMode, Real, SCHEMA_VERSION};

/// Statistics of one (hand, mode, scale bin) cell, per job (`job_id` set) or aggregated over a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatsRow {
    /// Run id.
    pub run_id: String,
    /// Job id, or None for the run aggregate.
    pub job_id: Option<String>,
    /// Hand family.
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
    ])
    .with_metadata(HashMap::from([
        ("hugs.schema_version".to_string(), SCHEMA_VERSION.to_string()),
        ("hugs.table".to_string(), "stats".to_string()),
    ]))
}
