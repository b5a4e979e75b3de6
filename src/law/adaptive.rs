//! Data-driven identification of the uncertainty weight W for AOILC.

use nalgebra::DVector;

use super::CycleRecord;
use crate::model::LiftedSystem;
use crate::solver::UncertaintyWeight;

/// How AOILC re-identifies `W = diag(w_c) G` after every cycle.
///
/// From the last two cycles, the part of the output change the model does not explain is
/// `r = (y_j - y_{j-1}) - G (u_j - u_{j-1})` (repetitive disturbances such as a constant moment
/// offset cancel in the difference). Per output channel,
/// `w_c = safety * ||r_c|| / ||(G (u_j - u_{j-1}))_c||`, clamped to `[floor, cap]`.
///
/// Why it bounds the mismatch: then `||W du||^2 = sum_c w_c^2 ||(G du)_c||^2 >= ||r||^2` for
/// `du = u_j - u_{j-1}`, so `Delta = r (W du)' / ||W du||^2` satisfies `||Delta|| <= 1` and
/// `y_j - y_{j-1} = (G + Delta W) du` exactly: the observed plant lies in the uncertainty set.
/// A channel whose input barely changed (`||(G du)_c||` below `min_excitation` of its output
/// unit) carries no information and keeps the prior's factor. Until two cycles exist the prior
/// is used as is.
#[derive(Debug, Clone, PartialEq)]
pub struct AdaptiveWeight {
    /// W used until the first identification.
    pub prior: UncertaintyWeight,
    /// Factor >= 1 on the identified bound (margin for noise and the next cycle's change).
    pub safety: f64,
    /// Smallest factor (the model is never assumed exact).
    pub floor: f64,
    /// Largest factor.
    pub cap: f64,
    /// Excitation below which a channel keeps its prior factor (norm of `G du`, output unit).
    pub min_excitation: f64,
    /// Measurement noise standard deviation per output channel, if known (the variant beyond
    /// the paper, "AOILC-N"): the residual of two noisy cycles holds `2 sigma^2 (N+1)` of noise
    /// energy that is no model mismatch; it is subtracted before the bound is formed,
    /// `w_c = safety sqrt(max(0, ||r_c||^2 - 2 sigma_c^2 (N+1))) / ||(G du)_c||`. Once the
    /// mismatch has been learned the residual is noise and W falls to its floor instead of
    /// stalling the learning.
    pub noise: Option<Vec<f64>>,
    /// AOILC-N only: factor on the robust step once the mismatch has been learned (the
    /// residual of the last two cycles is no larger than twice its expected noise energy in
    /// every channel). A full worst-case step passes the last cycle's noise on to the next
    /// input; a factor below one averages it out, as a decreasing learning gain does in
    /// stochastic ILC. 1 keeps the paper's behaviour.
    pub settled_gain: f64,
}

impl AdaptiveWeight {
    /// Defaults: safety 1.2, floor 0.02, cap 10, min excitation 1e-6.
    pub fn new(prior: UncertaintyWeight) -> Self {
        Self {
            prior,
            safety: 1.2,
            floor: 0.02,
            cap: 10.0,
            min_excitation: 1e-6,
            noise: None,
            settled_gain: 1.0,
        }
    }

    /// W for the step after the last cycle of `history`.
    pub fn weight_for(&self, system: &LiftedSystem, history: &[CycleRecord]) -> UncertaintyWeight {
        let n = history.len();
        if n < 2 {
            return self.prior.clone();
        }
        let prior: Vec<f64> = match &self.prior {
            UncertaintyWeight::ScaleModel(w) => w.clone(),
            // an identity prior has no model-relative meaning; start from the cap
            UncertaintyWeight::ScaleIdentity(w) => vec![self.cap; w.len()],
        };
        let w = identify_scale_model(system, &history[n - 2], &history[n - 1], self, &prior);
        UncertaintyWeight::ScaleModel(w)
    }
}

impl AdaptiveWeight {
    /// Whether the last two cycles show no mismatch beyond noise (needs `noise`).
    pub fn settled(&self, system: &LiftedSystem, history: &[CycleRecord]) -> bool {
        let (Some(noise), n) = (&self.noise, history.len()) else {
            return false;
        };
        if n < 2 {
            return false;
        }
        let (prev, last) = (&history[n - 2], &history[n - 1]);
        let m = system.outputs();
        let residual = (&last.output - &prev.output) - system.apply(&(&last.input - &prev.input));
        (0..m).all(|c| {
            let energy: f64 = residual.iter().skip(c).step_by(m).map(|x| x * x).sum();
            let sd = noise.get(c).copied().unwrap_or(0.0);
            energy <= 4.0 * sd * sd * system.samples() as f64
        })
    }
}

/// Per-channel factors `w_c` of `W = diag(w_c) G` from two consecutive cycles (see
/// [`AdaptiveWeight`]); `fallback` supplies the factor of an unexcited channel.
pub fn identify_scale_model(
    system: &LiftedSystem,
    previous: &CycleRecord,
    last: &CycleRecord,
    cfg: &AdaptiveWeight,
    fallback: &[f64],
) -> Vec<f64> {
    let m = system.outputs();
    let du = &last.input - &previous.input;
    let predicted = system.apply(&du);
    let residual: DVector<f64> = (&last.output - &previous.output) - &predicted;
    (0..m)
        .map(|c| {
            let norm = |v: &DVector<f64>| -> f64 {
                v.iter()
                    .skip(c)
                    .step_by(m)
                    .map(|x| x * x)
                    .sum::<f64>()
                    .sqrt()
            };
            let excitation = norm(&predicted);
            if excitation < cfg.min_excitation {
                return fallback[c];
            }
            let mut energy = norm(&residual).powi(2);
            if let Some(sd) = cfg.noise.as_ref().and_then(|n| n.get(c)) {
                energy = (energy - 2.0 * sd * sd * system.samples() as f64).max(0.0);
            }
            (cfg.safety * energy.sqrt() / excitation).clamp(cfg.floor, cfg.cap)
        })
        .collect()
}
