//! The norm-optimal step (Ketelhut et al. 2019) as a constrained QP.

use nalgebra::DVector;

use super::layout::StepLayout;
use super::program::ConicProgram;
use super::{QpStep, SolverError};
use crate::limits::InputLimits;
use crate::model::LiftedSystem;

/// Diagonal weights of eq. (15): `q_e` per output channel (M, Theta), `q_delta` per input
/// channel (alpha, y), applied to every sample.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackingWeights {
    /// Error weight per output channel.
    pub q_e: Vec<f64>,
    /// Input-change weight per input channel.
    pub q_delta: Vec<f64>,
}

/// Solves `min ||e - G du||^2_Qe + ||du||^2_Qd` subject to (9d) and (9e) on `base + du`.
///
/// `e = r - y_j` is the last tracking error, `base = u_j` the last input. The returned `du` is
/// the full minimiser; the NOILC law applies `eta * du`.
pub fn solve_norm_optimal(
    system: &LiftedSystem,
    limits: &InputLimits,
    base: &DVector<f64>,
    error: &DVector<f64>,
    weights: &TrackingWeights,
) -> Result<QpStep, SolverError> {
    let layout = StepLayout::new(system, limits);
    let mut prog = ConicProgram::new(layout.extras());
    let constant = add_tracking_cost(&mut prog, &layout, system, error, &weights.q_e);
    layout.add_input_penalty(&mut prog, &weights.q_delta);
    layout.add_dynamics(&mut prog, system);
    layout.add_limits(&mut prog, limits, base);
    let sol = prog.solve()?;
    Ok(QpStep {
        du: layout.input_change(&sol.x),
        objective: sol.objective + constant,
        exact: sol.exact,
        iterations: sol.iterations,
        seconds: sol.seconds,
    })
}

/// Adds `sum_k (e(k) - C x(k))' Qe (e(k) - C x(k))` and returns its constant part `e'Qe e`.
fn add_tracking_cost(
    prog: &mut ConicProgram,
    layout: &StepLayout,
    system: &LiftedSystem,
    error: &DVector<f64>,
    q_e: &[f64],
) -> f64 {
    let mut constant = 0.0;
    for k in 0..layout.samples {
        for (c, &q) in q_e.iter().enumerate() {
            let e = error[k * layout.m + c];
            constant += q * e * e;
            let out = layout.output(system, k, c);
            for (a, &(i, ci)) in out.iter().enumerate() {
                prog.add_linear(i, -2.0 * q * e * ci);
                for &(j, cj) in &out[a..] {
                    prog.add_quadratic(i, j, 2.0 * q * ci * cj);
                }
            }
        }
    }
    constant
}
