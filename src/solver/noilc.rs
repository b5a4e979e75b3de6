//! The norm-optimal step (Ketelhut et al. 2019) as a constrained QP.

use nalgebra::DVector;

use super::layout::{with_limit_rows, StepLayout};
use super::program::ConicProgram;
use super::{Backend, QpStep, SolvedBy, SolverError};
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

/// One norm-optimal step (Ketelhut et al. 2019): the data of
/// `min_du ||e - G du||^2_Qe + ||du||^2_Qd` subject to (9d) and (9e) on `base + du` and the
/// last-sample rule `(base + du)(N) = (base + du)(N-1)` (`docs/conventions.md` section 3),
/// with the weights of eq. (15). `G` starts at rest at u(0) (see [`LiftedSystem`]).
///
/// Also the nominal part of a [`super::RobustProblem`], which replaces `G` by `G + Delta W`.
#[derive(Debug, Clone, Copy)]
pub struct NoilcProblem<'a> {
    /// Nominal lifted model `G` (eq. 14).
    pub system: &'a LiftedSystem,
    /// Limits (9d), (9e) that `base + du` must satisfy.
    pub limits: &'a InputLimits,
    /// The input the step builds on, `u_j` (the last applied input, within the limits).
    pub base: &'a DVector<f64>,
    /// The last tracking error `e = r - y_j` (eq. 5).
    pub error: &'a DVector<f64>,
    /// `Qe` and `Qd`.
    pub weights: &'a TrackingWeights,
}

impl NoilcProblem<'_> {
    /// The predicted error `e_hat = e - G du` after a change `du`.
    pub(super) fn predicted_error(&self, du: &DVector<f64>) -> DVector<f64> {
        self.error - self.system.apply(du)
    }
}

/// Solves the [`NoilcProblem`] with [`Backend::Auto`].
///
/// The returned `du` is the full minimiser; the NOILC law applies `eta * du`. Decoupled
/// first-order channels first try the unconstrained tridiagonal solution of
/// [`super::channels`], which is the constrained optimum whenever it respects every limit, then
/// the interior-point method of [`super::stage`] (one QP per channel); any other model, or an
/// interior-point answer that fails its checks, goes to Clarabel.
pub fn solve_norm_optimal(problem: &NoilcProblem<'_>) -> Result<QpStep, SolverError> {
    solve_norm_optimal_with(problem, Backend::Auto)
}

/// [`solve_norm_optimal`] on the given [`Backend`].
pub fn solve_norm_optimal_with(
    problem: &NoilcProblem<'_>,
    backend: Backend,
) -> Result<QpStep, SolverError> {
    let NoilcProblem {
        system,
        limits,
        base,
        error,
        weights,
    } = *problem;
    let cost = |du: &DVector<f64>| {
        weighted(&problem.predicted_error(du), &weights.q_e) + weighted(du, &weights.q_delta)
    };
    // Unconstrained optimum of decoupled first-order channels: the answer itself when it
    // respects every limit, and the first guess of the active limit rows otherwise.
    let guess = super::channels::norm_optimal(problem);
    if backend == Backend::Auto {
        if let Some(du) = &guess {
            if limits.check_with(&(base + du), 0.0).is_ok() {
                return Ok(QpStep {
                    du: du.clone(),
                    objective: cost(du),
                    exact: true,
                    iterations: 0,
                    solved_by: SolvedBy::Direct,
                });
            }
        }
        if let Some(Ok(answer)) = super::stage::norm_optimal(problem, guess.as_ref()) {
            if super::stage::admissible(limits, &(base + &answer.du)) {
                return Ok(QpStep {
                    objective: cost(&answer.du),
                    du: answer.du,
                    exact: true,
                    iterations: answer.iterations,
                    solved_by: SolvedBy::Interior,
                });
            }
        }
    }
    let layout = StepLayout::new(system, limits);
    let (sol, du) = with_limit_rows(limits, base, layout.samples, guess.as_ref(), |rows| {
        let mut prog = ConicProgram::new(layout.extras());
        let constant = add_tracking_cost(&mut prog, &layout, system, error, &weights.q_e);
        layout.add_input_penalty(&mut prog, &weights.q_delta);
        layout.add_dynamics(&mut prog, system);
        layout.add_limits(&mut prog, limits, base, rows);
        layout.add_last_sample_hold(&mut prog, base);
        let mut sol = prog.solve()?;
        sol.objective += constant;
        let du = layout.input_change(&sol.x);
        Ok::<_, SolverError>((sol, du))
    })?;
    Ok(QpStep {
        du,
        objective: sol.objective,
        exact: sol.exact,
        iterations: sol.iterations,
        solved_by: SolvedBy::Clarabel,
    })
}

/// `sum_i w_(i mod channels) v_i^2`: `||v||^2_W` for the diagonal weight `W` that repeats the
/// per-channel factors `w` at every sample.
pub(super) fn weighted(v: &DVector<f64>, w: &[f64]) -> f64 {
    v.iter()
        .enumerate()
        .map(|(i, x)| w[i % w.len()] * x * x)
        .sum()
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
            for &(i, ci) in &out {
                prog.add_linear(i, -2.0 * q * e * ci);
            }
            prog.add_square(&out, q);
        }
    }
    constant
}

#[cfg(test)]
mod tests {
    use super::weighted;
    use nalgebra::DVector;

    #[test]
    fn weights_repeat_per_channel() {
        let v = DVector::from_vec(vec![1.0, 2.0, 3.0, 4.0]);
        assert_eq!(weighted(&v, &[1.0, 10.0]), 1.0 + 40.0 + 9.0 + 160.0);
    }
}
