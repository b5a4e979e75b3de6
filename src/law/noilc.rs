//! Norm-optimal ILC (Ketelhut et al. 2019).

use std::time::Instant;

use super::{Diagnostics, LawError, LawName, LearningLaw, StepContext, StepOutcome, StepStatus};
use crate::solver::{solve_norm_optimal, NoilcProblem, TrackingWeights};

/// `u_{j+1} = u_j + eta du*`, `du* = argmin ||e_j - G du||^2_Qe + ||du||^2_Qd` subject to
/// (9d), (9e) on `u_j + du` (paper: eta = 0.7, q_e = 10, q_delta = 1000).
///
/// `u_j + eta du*` is feasible for `0 <= eta <= 1` because it is a convex combination of the
/// feasible points `u_j` and `u_j + du*`.
#[derive(Debug, Clone)]
pub struct NormOptimalIlc {
    learning_factor: f64,
    weights: TrackingWeights,
}

impl NormOptimalIlc {
    /// NOILC with learning factor eta and weights.
    pub fn new(learning_factor: f64, weights: TrackingWeights) -> Self {
        Self {
            learning_factor,
            weights,
        }
    }
}

impl LearningLaw for NormOptimalIlc {
    fn kind(&self) -> LawName {
        LawName::Noilc
    }

    fn next_input(&mut self, ctx: &StepContext<'_>) -> Result<StepOutcome, LawError> {
        ctx.validate()?;
        let start = Instant::now();
        let last = ctx.last()?;
        let e = ctx.error(0).ok_or(LawError::EmptyHistory)?;
        let step = solve_norm_optimal(&NoilcProblem {
            system: ctx.system,
            limits: ctx.limits,
            base: &last.input,
            error: &e,
            weights: &self.weights,
        })?;
        let input = super::finish_input(ctx.limits, &last.input + step.du * self.learning_factor);
        Ok(StepOutcome {
            input,
            diagnostics: Diagnostics {
                status: if step.exact {
                    StepStatus::Solved
                } else {
                    StepStatus::AlmostSolved
                },
                lambda: None,
                objective: Some(step.objective),
                worst_case_objective: None,
                uncertainty: None,
                iterations: step.iterations,
                solve_seconds: start.elapsed().as_secs_f64(),
            },
        })
    }
}
