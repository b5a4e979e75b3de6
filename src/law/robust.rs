//! ROILC (Son et al. 2013) and AOILC (this paper): the same robust step, with W constant or
//! re-identified from the last two cycles.

use std::time::Instant;

use super::{
    AdaptiveWeight, Diagnostics, LawError, LawName, LearningLaw, StepContext, StepOutcome,
    StepStatus,
};
use crate::solver::{
    solve_robust, NoilcProblem, RobustProblem, TrackingWeights, UncertaintyStructure,
    UncertaintyWeight,
};

/// Where the uncertainty weight of a step comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum UncertaintySource {
    /// ROILC: W identified once, beforehand.
    Constant(UncertaintyWeight),
    /// AOILC: W re-identified after every cycle.
    Adaptive(AdaptiveWeight),
}

/// `u_{j+1} = u_j + du*`, `du*` the global optimum of the worst-case problem (A.1)
/// (see [`crate::solver::solve_robust`]), eqs. (9)-(13).
#[derive(Debug, Clone)]
pub struct RobustIlc {
    name: LawName,
    weights: TrackingWeights,
    source: UncertaintySource,
}

impl RobustIlc {
    /// Robust law with weights Qe, Qd and a source of W: ROILC (constant) or AOILC (adaptive).
    pub fn new(weights: TrackingWeights, source: UncertaintySource) -> Self {
        let name = match source {
            UncertaintySource::Constant(_) => LawName::Roilc,
            UncertaintySource::Adaptive(_) => LawName::Aoilc,
        };
        Self {
            name,
            weights,
            source,
        }
    }

    /// AOILC-N: the adaptive law with a noise-aware W ([`AdaptiveWeight::noise_aware`]).
    pub fn noise_aware(weights: TrackingWeights, adaptive: AdaptiveWeight) -> Self {
        Self {
            name: LawName::AoilcN,
            weights,
            source: UncertaintySource::Adaptive(adaptive),
        }
    }
}

impl LearningLaw for RobustIlc {
    fn kind(&self) -> LawName {
        self.name
    }

    fn next_input(&mut self, ctx: &StepContext<'_>) -> Result<StepOutcome, LawError> {
        ctx.validate()?;
        let start = Instant::now();
        let w = match &self.source {
            UncertaintySource::Constant(w) => w.clone(),
            UncertaintySource::Adaptive(a) => a.weight_for(ctx.system, ctx.history),
        };
        let last = ctx.last()?;
        let e = ctx.error(0).ok_or(LawError::EmptyHistory)?;
        let structure = match &self.source {
            UncertaintySource::Adaptive(a) if a.structured => UncertaintyStructure::PerChannel,
            _ => UncertaintyStructure::SingleBlock,
        };
        let step = solve_robust(&RobustProblem {
            nominal: NoilcProblem {
                system: ctx.system,
                limits: ctx.limits,
                base: &last.input,
                error: &e,
                weights: &self.weights,
            },
            weight: &w,
            structure,
        })?;
        let gain = match &self.source {
            UncertaintySource::Adaptive(a) if a.settled(ctx) => a.settled_gain,
            _ => 1.0,
        };
        // 0 <= gain <= 1 keeps u_j + gain du feasible (convex combination of feasible inputs)
        let input = super::finish_input(
            ctx.limits,
            &last.input + &step.step.du * gain.clamp(0.0, 1.0),
        );
        let status = if step.stalled {
            StepStatus::Stalled
        } else if step.step.exact {
            StepStatus::Solved
        } else {
            StepStatus::AlmostSolved
        };
        Ok(StepOutcome {
            input,
            diagnostics: Diagnostics {
                status,
                lambda: step.lambda,
                objective: Some(step.step.objective),
                // over the set solved for (single block, or per channel for AOILC-N), at the
                // full step du*, not at u_j + gain du* (see Diagnostics::worst_case_objective)
                worst_case_objective: Some(step.worst_case),
                uncertainty: Some(w.factors().to_vec()),
                iterations: step.step.iterations,
                solve_seconds: start.elapsed().as_secs_f64(),
            },
        })
    }
}
