//! The check every trajectory passes before it leaves the service, written independently of
//! the learner and of `limits::InputLimits::check` (no shared code path).

use crate::limits::InputLimits;
use crate::protocol::TrajectoryMsg;

/// The station's admissible trajectories: `samples` values per channel, finite, within
/// `[min, max]`, consecutive samples within the per-sample rate bound.
#[derive(Debug, Clone, PartialEq)]
pub struct SafetyEnvelope {
    samples: usize,
    bounds: [(f64, f64, f64); 2],
    transfer: usize,
}

/// Slack allowed for floating-point rounding in the checks.
const ROUNDING: f64 = 1e-9;

impl SafetyEnvelope {
    /// Envelope of a station's limits; the robot has `transfer` samples between cycles to
    /// reach a trajectory's start (see [`SafetyEnvelope::check_start`]).
    pub fn new(limits: &InputLimits, samples: usize, transfer: usize) -> Self {
        let c = limits.channels();
        Self {
            samples,
            bounds: [
                (c[0].min, c[0].max, c[0].rate),
                (c[1].min, c[1].max, c[1].rate),
            ],
            transfer,
        }
    }

    /// Continuity with the hold pose: the robot rests at `(alpha, y)` (where the last cycle
    /// ended) and may move at most `transfer` samples at the rate limit before the next
    /// cycle starts, so `|start - pose| <= transfer * rate` per channel.
    pub fn check_start(&self, t: &TrajectoryMsg, pose: (f64, f64)) -> Result<(), String> {
        for (name, values, at, (_, _, rate)) in [
            ("alpha", &t.alpha, pose.0, self.bounds[0]),
            ("y", &t.y, pose.1, self.bounds[1]),
        ] {
            let Some(&start) = values.first() else {
                return Err(format!("{name} is empty"));
            };
            let reach = rate * self.transfer as f64;
            if !at.is_finite() || !start.is_finite() || (start - at).abs() > reach + ROUNDING {
                return Err(format!(
                    "{name} starts at {start}, {} from the hold pose {at}; reachable between cycles: {reach}",
                    (start - at).abs()
                ));
            }
        }
        Ok(())
    }

    /// `Ok` when the trajectory may be sent, otherwise why not.
    pub fn check(&self, t: &TrajectoryMsg) -> Result<(), String> {
        for (name, values, (lo, hi, rate)) in [
            ("alpha", &t.alpha, self.bounds[0]),
            ("y", &t.y, self.bounds[1]),
        ] {
            if values.len() != self.samples {
                return Err(format!(
                    "{name} has {} samples, expected {}",
                    values.len(),
                    self.samples
                ));
            }
            let mut prev: Option<f64> = None;
            for (k, &v) in values.iter().enumerate() {
                if !v.is_finite() {
                    return Err(format!("{name}[{k}] is not finite"));
                }
                if v < lo - ROUNDING || v > hi + ROUNDING {
                    return Err(format!("{name}[{k}] = {v} outside [{lo}, {hi}]"));
                }
                if let Some(p) = prev {
                    if (v - p).abs() > rate + ROUNDING {
                        return Err(format!(
                            "{name}[{k}] moves {} from the sample before, limit {rate}",
                            v - p
                        ));
                    }
                }
                prev = Some(v);
            }
        }
        Ok(())
    }
}
