//! P-type (eq. 4) and higher-order ILC (eq. 8): one mechanism, P-type is HOILC with one gain.

use std::f64::consts::PI;
use std::time::Instant;

use nalgebra::DVector;

use super::{Diagnostics, LawError, LawName, LearningLaw, StepContext, StepOutcome, StepStatus};
use crate::solver::project_onto_step_inputs;

/// Unit in which each output channel's error enters the update: M in Nm (factor 1), Theta in
/// **radians** (factor pi/180). With the paper's gains this gives the per-cycle contraction
/// `1 - eta |K|` = `1 - 0.08 * 11.45 = 0.084` for M and `1 - 0.08 * 600 * pi/180 = 0.162` for
/// Theta; with Theta in degrees `eta |K| = 48` and the update diverges (`docs/conventions.md`
/// section 1).
pub const LEARNING_ERROR_UNITS: [f64; 2] = [1.0, PI / 180.0];

/// `du_{j+1}(k) = sum_p eta_p s_c e_{j-p}(k+1)` per channel, then projection onto the limits.
///
/// - relative-degree shift: input sample k learns from error sample k + 1 (u(k) first acts on
///   y(k + 1); u(0) also acts on y(0) through the initial state, but y(1) sees it with the same
///   gain); the last sample follows the last-sample rule `u(N) = u(N-1)`
///   (`docs/conventions.md` section 3);
/// - sign: `s_c = sign((C B)_cc) * unit_c` makes each channel's update reduce its error
///   (`K < 0` for both of the paper's channels) with the unit convention of
///   [`LEARNING_ERROR_UNITS`];
/// - with fewer finished cycles than gains only the available cycles are used;
/// - the result `u_j + du` is projected onto (9d), (9e) and the last-sample rule by
///   [`project_onto_step_inputs`] (closest admissible input, range-scaled Euclidean distance).
#[derive(Debug, Clone)]
pub struct HigherOrderIlc {
    kind: LawName,
    gains: Vec<f64>,
}

impl HigherOrderIlc {
    /// `gains[p]` weighs the error of the cycle `p` cycles before the last (eta_1, eta_2, ...).
    pub fn new(kind: LawName, gains: Vec<f64>) -> Self {
        Self { kind, gains }
    }
}

impl LearningLaw for HigherOrderIlc {
    fn kind(&self) -> LawName {
        self.kind
    }

    fn next_input(&mut self, ctx: &StepContext<'_>) -> Result<StepOutcome, LawError> {
        ctx.validate()?;
        let start = Instant::now();
        let sys = ctx.system;
        let (l, n1) = (sys.inputs(), sys.samples());
        if sys.outputs() != l {
            return Err(LawError::Dimensions(
                "P-type/HOILC pair output c with input c: need as many outputs as inputs".into(),
            ));
        }
        let factor: Vec<f64> = (0..l)
            .map(|c| sys.channel_sign(c) * LEARNING_ERROR_UNITS.get(c).copied().unwrap_or(1.0))
            .collect();
        let mut du = DVector::zeros(l * n1);
        for (p, &eta) in self.gains.iter().enumerate() {
            let Some(e) = ctx.error(p) else { break };
            for k in 0..n1 - 1 {
                for c in 0..l {
                    du[k * l + c] += eta * factor[c] * e[(k + 1) * l + c];
                }
            }
        }
        let mut target = &ctx.last()?.input + du;
        crate::signal::hold_last_sample(&mut target, l);
        let input = project_onto_step_inputs(sys, ctx.limits, &target)?;
        let status = if input == target {
            StepStatus::Direct
        } else {
            StepStatus::Projected
        };
        Ok(StepOutcome {
            input,
            diagnostics: Diagnostics {
                status,
                lambda: None,
                objective: None,
                worst_case_objective: None,
                uncertainty: None,
                iterations: 0,
                solve_seconds: start.elapsed().as_secs_f64(),
            },
        })
    }
}
