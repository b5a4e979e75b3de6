//! Convex programs of one learning step.
//!
//! Three paths, tried in order, each checked before its answer is used:
//!
//! 1. [`SolvedBy::Direct`]: decoupled first-order channels with no active limit; the step is a
//!    tridiagonal linear system per channel ([`channels`]).
//! 2. [`SolvedBy::Interior`]: decoupled first-order channels with active limits; a primal-dual
//!    interior-point method on the stage form of the program, O(N) per iteration
//!    ([`stage`], [`interior`], [`banded`]).
//! 3. [`SolvedBy::Clarabel`]: anything else, or when the interior-point method reports trouble
//!    or its answer fails the checks; the model enters as its recursion (sparse equality rows,
//!    banded KKT system), so the cost still grows linearly with the number of samples. It is
//!    also the reference the other paths are tested against.

mod banded;
mod channels;
mod interior;
mod layout;
mod noilc;
mod program;
mod projection;
mod robust;
mod stage;

pub use noilc::{solve_norm_optimal, solve_norm_optimal_with, NoilcProblem, TrackingWeights};
pub use projection::{
    project_onto_limits, project_onto_limits_with, project_onto_step_inputs,
    project_onto_step_inputs_with,
};
pub use robust::{
    solve_robust, solve_robust_with, RobustProblem, RobustStep, UncertaintyStructure,
    UncertaintyWeight,
};

use thiserror::Error;

/// A solver run that produced no usable answer.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SolverError {
    /// The problem data or settings were rejected before solving.
    #[error("solver set-up failed: {0}")]
    Setup(String),
    /// Clarabel ended without a solution (infeasible, iteration limit, numerical failure).
    #[error("solver ended with status {0}")]
    Failed(String),
}

/// A solved step: the unscaled input change and solver figures.
#[derive(Debug, Clone, PartialEq)]
pub struct QpStep {
    /// Input change `du` (interleaved, deg and m).
    pub du: nalgebra::DVector<f64>,
    /// Optimal objective in the paper's units (including constant terms).
    pub objective: f64,
    /// `true` when Clarabel reported `Solved`, `false` for `AlmostSolved`.
    pub exact: bool,
    /// Interior-point iterations.
    pub iterations: u32,
    /// Which path produced the step.
    pub solved_by: SolvedBy,
}

/// The path that produced a step (see the module documentation), ordered from the cheapest.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum SolvedBy {
    /// The closed-form tridiagonal solution (no limit active).
    Direct,
    /// The stage-structured interior-point method.
    Interior,
    /// Clarabel.
    Clarabel,
}

/// Which solvers a step may use: every path ([`Backend::Auto`], what the laws use) or Clarabel
/// alone ([`Backend::Clarabel`], the reference).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Backend {
    /// The direct and interior-point paths first, Clarabel as the fallback.
    #[default]
    Auto,
    /// Clarabel only.
    Clarabel,
}
