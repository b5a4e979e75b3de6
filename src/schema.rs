//! JSON Schemas of the interfaces, generated from the Rust types (checked into `proto/`).

use schemars::schema_for;

use crate::problem::{StepProblem, StepReply};
use crate::protocol::{CycleMsg, ErrorMsg, StatusMsg, TrajectoryMsg};
use crate::station::Control;

/// `(file name, schema text)` of every interface schema.
pub fn all() -> Vec<(&'static str, String)> {
    let pretty = |s: &schemars::schema::RootSchema| {
        let mut t = serde_json::to_string_pretty(s).unwrap_or_default();
        t.push('\n');
        t
    };
    vec![
        (
            "step-problem.schema.json",
            pretty(&schema_for!(StepProblem)),
        ),
        ("step-reply.schema.json", pretty(&schema_for!(StepReply))),
        (
            "trajectory.schema.json",
            pretty(&schema_for!(TrajectoryMsg)),
        ),
        ("cycle.schema.json", pretty(&schema_for!(CycleMsg))),
        (
            "live.schema.json",
            pretty(&schema_for!(crate::protocol::LiveMsg)),
        ),
        ("error.schema.json", pretty(&schema_for!(ErrorMsg))),
        ("status.schema.json", pretty(&schema_for!(StatusMsg))),
        (
            "dashboard-control.schema.json",
            pretty(&schema_for!(Control)),
        ),
        (
            "prescription.schema.json",
            pretty(&schema_for!(crate::station::Prescription)),
        ),
    ]
}
