//! Input bounds (9d) and per-sample rate bounds (9e) of one input channel set.

use nalgebra::DVector;
use thiserror::Error;

/// Bounds of one input channel, in the channel's unit (deg for alpha, m for y).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChannelLimits {
    /// Lowest allowed value, eq. (16).
    pub min: f64,
    /// Highest allowed value, eq. (17).
    pub max: f64,
    /// Largest allowed `|u(k) - u(k-1)|` for `k >= 1`, eqs. (18)-(20): a per-sample difference,
    /// not a per-second rate (`docs/conventions.md` section 1).
    pub rate: f64,
}

/// Limits of all input channels (interleaved order: alpha, y).
#[derive(Debug, Clone, PartialEq)]
pub struct InputLimits {
    channels: Vec<ChannelLimits>,
}

/// Tolerance used when checking a trajectory against its limits.
pub const LIMIT_TOLERANCE: f64 = 1e-9;

/// Why a set of limits or a trajectory is not acceptable.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum LimitError {
    /// The limits themselves are unusable (min >= max, non-positive rate, NaN).
    #[error("limits.{field}: {reason}")]
    Infeasible {
        /// `alpha`, `y`, `alpha_rate` or `y_rate`.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// A trajectory violates a bound.
    #[error("{channel}[{sample}] = {value} violates {bound}")]
    Violated {
        /// Channel name.
        channel: String,
        /// Sample index k.
        sample: usize,
        /// Offending value (the sample, or the difference to the previous sample).
        value: f64,
        /// Which bound, e.g. `limits.alpha [-2.5, 2.5]`.
        bound: String,
    },
}

/// Channel names in interleaved order, used in messages.
pub const INPUT_NAMES: [&str; 2] = ["alpha", "y"];

fn channel_name(c: usize) -> String {
    INPUT_NAMES
        .get(c)
        .map_or_else(|| format!("input{c}"), |s| (*s).to_string())
}

impl InputLimits {
    /// The device's hard limits from Tab. B.1: alpha in [-2.5, 2.5] deg with |d alpha| <= 0.3 deg
    /// per sample, y in [0.655, 0.8] m with |d y| <= 0.02 m per sample.
    pub fn paper() -> Self {
        Self {
            channels: vec![
                ChannelLimits {
                    min: -2.5,
                    max: 2.5,
                    rate: 0.3,
                },
                ChannelLimits {
                    min: 0.655,
                    max: 0.8,
                    rate: 0.02,
                },
            ],
        }
    }

    /// Validates and wraps per-channel limits.
    pub fn new(channels: Vec<ChannelLimits>) -> Result<Self, LimitError> {
        for (c, ch) in channels.iter().enumerate() {
            let name = channel_name(c);
            if !(ch.min.is_finite() && ch.max.is_finite()) || ch.min >= ch.max {
                return Err(LimitError::Infeasible {
                    field: name,
                    reason: format!("need finite min < max, got [{}, {}]", ch.min, ch.max),
                });
            }
            if !(ch.rate.is_finite() && ch.rate > 0.0) {
                return Err(LimitError::Infeasible {
                    field: format!("{name}_rate"),
                    reason: format!("need a positive finite per-sample bound, got {}", ch.rate),
                });
            }
        }
        Ok(Self { channels })
    }

    /// Per-channel limits.
    pub fn channels(&self) -> &[ChannelLimits] {
        &self.channels
    }

    /// Number of input channels.
    pub fn len(&self) -> usize {
        self.channels.len()
    }

    /// True when there are no channels.
    pub fn is_empty(&self) -> bool {
        self.channels.is_empty()
    }

    /// Checks bounds and rates of a lifted input to [`LIMIT_TOLERANCE`].
    pub fn check(&self, u: &DVector<f64>) -> Result<(), LimitError> {
        self.check_with(u, LIMIT_TOLERANCE)
    }

    /// Checks bounds and rates of a lifted input to `tol`.
    pub fn check_with(&self, u: &DVector<f64>, tol: f64) -> Result<(), LimitError> {
        let l = self.channels.len();
        for (i, &v) in u.iter().enumerate() {
            let (k, c) = (i / l, i % l);
            let ch = self.channels[c];
            if !v.is_finite() || v < ch.min - tol || v > ch.max + tol {
                return Err(LimitError::Violated {
                    channel: channel_name(c),
                    sample: k,
                    value: v,
                    bound: format!("limits.{} [{}, {}]", channel_name(c), ch.min, ch.max),
                });
            }
            if k > 0 {
                let d = v - u[i - l];
                if d.abs() > ch.rate + tol {
                    return Err(LimitError::Violated {
                        channel: channel_name(c),
                        sample: k,
                        value: d,
                        bound: format!("limits.{}_rate {}", channel_name(c), ch.rate),
                    });
                }
            }
        }
        Ok(())
    }

    /// Forward clamp: `u(0)` into `[min, max]`, then each `u(k)` into
    /// `[max(min, u(k-1) - rate), min(max, u(k-1) + rate)]`. The interval is never empty because
    /// `u(k-1)` lies in `[min, max]`, so the result always satisfies every bound exactly. It
    /// leaves a feasible input unchanged and is used after each solve to remove solver
    /// tolerance residue (a few 1e-9 at most).
    pub fn clamp_forward(&self, u: &mut DVector<f64>) {
        let l = self.channels.len();
        for i in 0..u.len() {
            let ch = self.channels[i % l];
            let (mut lo, mut hi) = (ch.min, ch.max);
            if i >= l {
                let prev = u[i - l];
                lo = lo.max(prev - ch.rate);
                hi = hi.min(prev + ch.rate);
            }
            u[i] = if u[i].is_nan() {
                lo
            } else {
                u[i].clamp(lo, hi)
            };
        }
    }
}
