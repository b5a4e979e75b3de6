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
}

/// Slack allowed for floating-point rounding in the checks.
const ROUNDING: f64 = 1e-9;

impl SafetyEnvelope {
    /// Envelope of a station's limits.
    pub fn new(limits: &InputLimits, samples: usize) -> Self {
        let c = limits.channels();
        Self {
            samples,
            bounds: [
                (c[0].min, c[0].max, c[0].rate),
                (c[1].min, c[1].max, c[1].rate),
            ],
        }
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
