//! Euclidean projection onto the limit set, for the laws that have no optimiser.

use nalgebra::DVector;

use super::layout::{with_limit_rows, StepLayout};
use super::program::ConicProgram;
use super::{Backend, SolverError};
use crate::limits::InputLimits;
use crate::model::LiftedSystem;

/// Returns `argmin ||u - target||^2_(D^-2)` over all `u` satisfying (9d) and (9e): the closest
/// admissible input, distances measured in units of each channel's range `d_c` (so that a
/// metre of y and a degree of alpha are not weighed alike). Solved per channel by the
/// interior-point method of [`super::stage`], with Clarabel as the fallback. Followed by
/// [`InputLimits::clamp_forward`], which only removes solver tolerance residue.
pub fn project_onto_limits(
    system: &LiftedSystem,
    limits: &InputLimits,
    target: &DVector<f64>,
) -> Result<DVector<f64>, SolverError> {
    project(system, limits, target, false, Backend::Auto)
}

/// [`project_onto_limits`] on the given [`Backend`].
pub fn project_onto_limits_with(
    system: &LiftedSystem,
    limits: &InputLimits,
    target: &DVector<f64>,
    backend: Backend,
) -> Result<DVector<f64>, SolverError> {
    project(system, limits, target, false, backend)
}

/// [`project_onto_limits`] onto the inputs that also hold their last sample,
/// `u(N) = u(N-1)` (the last-sample rule of every law's next input, `docs/conventions.md`
/// section 3). The set stays convex and non-empty (hold any admissible input's last sample).
pub fn project_onto_step_inputs(
    system: &LiftedSystem,
    limits: &InputLimits,
    target: &DVector<f64>,
) -> Result<DVector<f64>, SolverError> {
    project(system, limits, target, true, Backend::Auto)
}

/// [`project_onto_step_inputs`] on the given [`Backend`].
pub fn project_onto_step_inputs_with(
    system: &LiftedSystem,
    limits: &InputLimits,
    target: &DVector<f64>,
    backend: Backend,
) -> Result<DVector<f64>, SolverError> {
    project(system, limits, target, true, backend)
}

fn project(
    system: &LiftedSystem,
    limits: &InputLimits,
    target: &DVector<f64>,
    hold_last: bool,
    backend: Backend,
) -> Result<DVector<f64>, SolverError> {
    let n1 = system.samples();
    let l = limits.len();
    let holds = !hold_last || (0..l).all(|c| target[(n1 - 1) * l + c] == target[(n1 - 2) * l + c]);
    if holds && limits.check(target).is_ok() {
        return Ok(target.clone());
    }
    let finish = |mut u: DVector<f64>| {
        limits.clamp_forward(&mut u);
        if hold_last {
            // exact after the clamp, which only removes solver residue (u(N-1) is admissible)
            crate::signal::hold_last_sample(&mut u, l);
        }
        u
    };
    if backend == Backend::Auto {
        if let Ok((u, _)) = super::stage::projection(limits, target, hold_last) {
            if super::stage::admissible(limits, &u) {
                return Ok(finish(u));
            }
        }
    }
    let layout = StepLayout::inputs_only(limits, system.samples());
    let n = layout.l * layout.samples;
    let zero = DVector::zeros(n);
    // variables v = (u - target) / d: minimise ||v||^2 over the rows target + D v must meet
    let (_, du) = with_limit_rows(limits, target, layout.samples, Some(&zero), |rows| {
        let mut prog = ConicProgram::new(n);
        for i in 0..n {
            prog.add_quadratic(i, i, 2.0);
        }
        layout.add_limits(&mut prog, limits, target, rows);
        if hold_last {
            layout.add_last_sample_hold(&mut prog, target);
        }
        let sol = prog.solve()?;
        let du = layout.input_change(&sol.x);
        Ok::<_, SolverError>((sol, du))
    })?;
    Ok(finish(target + du))
}
