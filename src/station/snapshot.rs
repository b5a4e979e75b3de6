//! What a supervisor sees of a station beyond its status: limits in force, the reference, the
//! latest cycles and the per-cycle figures. Built after every change; shared, not copied.

use serde::Serialize;

use super::Station;
use crate::problem::LimitsSpec;
use crate::protocol::{CycleMetrics, CycleMsg};
use crate::signal::deinterleave;

/// Cycles of full data kept in a snapshot (the latest last).
pub const RECENT_CYCLES: usize = 5;
/// Per-cycle figures kept in memory and in a snapshot (the latest last).
pub const METRICS_HISTORY: usize = 200;

/// A station's supervisory picture. Units: alpha deg, y m, M Nm, Theta deg, ts s.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StationSnapshot {
    /// Session id.
    pub session: i64,
    /// Sample time [s].
    pub ts: f64,
    /// Station limits in force.
    pub limits: LimitsSpec,
    /// The device's hard limits.
    pub device: LimitsSpec,
    /// Alarm threshold on |M| [Nm].
    pub moment_alarm: f64,
    /// Reference of M per sample [Nm] (zero).
    pub reference_m: Vec<f64>,
    /// Reference of Theta per sample [deg].
    pub reference_theta: Vec<f64>,
    /// The latest accepted cycles, oldest first.
    pub recent: Vec<CycleMsg>,
    /// Figures of the accepted cycles, oldest first.
    pub metrics: Vec<CycleMetrics>,
}

impl Station {
    /// The supervisory picture now.
    pub fn snapshot(&self) -> StationSnapshot {
        let accepted = self.accepted();
        let mut r = deinterleave(self.reference(), 2).into_iter();
        StationSnapshot {
            session: self.session.id,
            ts: self.config.spec.ts,
            limits: LimitsSpec::from(self.limits()),
            device: LimitsSpec::from(self.device()),
            moment_alarm: self.moment_alarm(),
            reference_m: r.next().unwrap_or_default(),
            reference_theta: r.next().unwrap_or_default(),
            recent: accepted
                .iter()
                .skip(accepted.len().saturating_sub(RECENT_CYCLES))
                .map(|c| c.msg.clone())
                .collect(),
            metrics: self.session.metrics.iter().cloned().collect(),
        }
    }
}
