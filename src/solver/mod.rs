//! Convex programs of one learning step, solved with Clarabel.
//!
//! The model enters as its recursion (sparse equality rows, banded KKT system) rather than as
//! the dense lifted matrix, so the cost grows linearly with the number of samples.

mod channels;
mod layout;
mod noilc;
mod program;
mod projection;
mod robust;

pub use noilc::{solve_norm_optimal, NoilcProblem, TrackingWeights};
pub use projection::{project_onto_limits, project_onto_step_inputs};
pub use robust::{
    solve_robust, RobustProblem, RobustStep, UncertaintyStructure, UncertaintyWeight,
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
}
