//! Data-driven identification of the uncertainty weight W for AOILC.

use nalgebra::DVector;

use super::{CycleRecord, StepContext};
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
/// is used as is. When a cycle was broken off, the norms run over the samples both cycles ran
/// ([`CycleRecord::common_samples`]), and the noise energy over as many.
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
    /// AOILC-N only: factor on the robust step once the learning has reached its goal (see
    /// [`AdaptiveWeight::settled`]). A full worst-case step passes the last cycle's noise on
    /// to the next input; a factor below one averages it out, as a decreasing learning gain
    /// does in stochastic ILC. 1 keeps the paper's behaviour.
    pub settled_gain: f64,
    /// AOILC-N only: one uncertainty block per output channel
    /// ([`crate::solver::UncertaintyStructure::PerChannel`]) instead of the paper's single block.
    pub structured: bool,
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
            structured: false,
        }
    }

    /// The variant AOILC-N: measurement noise `sd` per output channel is subtracted from the
    /// residual, one uncertainty block per channel, and half steps once the moment criterion
    /// is met (see `docs/reproduction.md`).
    pub fn noise_aware(mut self, sd: Vec<f64>) -> Self {
        self.noise = Some(sd);
        self.structured = true;
        self.settled_gain = 0.5;
        self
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

/// The paper's moment criterion: max |M - r_M| below 1 Nm.
pub const MOMENT_CRITERION: f64 = 1.0;

impl AdaptiveWeight {
    /// Whether the learning has reached its goal (AOILC-N only, i.e. `noise` given): the last
    /// cycle met the moment criterion, so what is left of the error is mostly noise and
    /// trial-to-trial variation.
    pub fn settled(&self, ctx: &StepContext<'_>) -> bool {
        if self.noise.is_none() {
            return false;
        }
        let m = ctx.system.outputs();
        ctx.error(0).is_some_and(|e| {
            e.iter().step_by(m).fold(0.0_f64, |a, v| a.max(v.abs())) < MOMENT_CRITERION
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
    // only the samples both cycles ran (an aborted cycle's completed tail is no measurement);
    // the model is causal, so the prediction there needs no later input
    let run = CycleRecord::common_samples(previous, last, system.samples());
    let du = &last.input - &previous.input;
    let predicted = system.apply(&du).rows(0, run * m).into_owned();
    let residual: DVector<f64> = (&last.output - &previous.output).rows(0, run * m) - &predicted;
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
                energy = (energy - 2.0 * sd * sd * run as f64).max(0.0);
            }
            (cfg.safety * energy.sqrt() / excitation).clamp(cfg.floor, cfg.cap)
        })
        .collect()
}
