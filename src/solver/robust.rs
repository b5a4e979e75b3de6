//! The robust (worst-case) step of Son et al. (2013) as an exact second-order cone program.
//!
//! The paper's min-max problem (A.1) is
//! `min_du max_{||Delta|| <= 1} ||e - (G + Delta W) du||^2_Qe + ||du||^2_Qd`.
//! By the S-lemma its inner maximum equals `min_{mu > max q} e_hat'(Qe^-1 - mu^-1 I)^-1 e_hat +
//! mu ||W du||^2` with `e_hat = e - G du` (eq. A.11, `mu` is the paper's `lambda`). Written
//! linear in `(du, t, lambda)`, with one rotated cone per output channel, this is
//!
//! ```text
//! minimize    t^2 + du' Qd du
//! subject to  ||sqrt(q_c) e_hat_c||^2 <= sigma_c (t - lambda q_c)   for each output channel c
//!             ||W du||^2 <= rho lambda,   t >= sum_c sigma_c + rho
//!             (9d), (9e) on u_j + du,  u_{j+1}(N) = u_{j+1}(N-1) (last-sample rule)
//! ```
//!
//! whose optimum is the global optimum of (A.1); `t` is the square root of the worst-case
//! tracking cost and the paper's multiplier is `lambda_paper = t / lambda`.
//!
//! Under the per-channel structure ([`UncertaintyStructure::PerChannel`], beyond the paper)
//! the problem splits into one such program per output channel; every channel is solved by the
//! same single-block code and the answers are joined.

use nalgebra::DVector;

use super::layout::{with_limit_rows, LimitRow, StepLayout};
use super::noilc::weighted;
use super::program::{Cone, ConicProgram, Row};
use super::{Backend, NoilcProblem, QpStep, SolvedBy, SolverError, TrackingWeights};
use crate::limits::InputLimits;
use crate::model::{LiftedSystem, StateSpace};
use crate::signal::{deinterleave, hold_last_sample, interleave};

/// The additive uncertainty weight W of (A.2), `W in R^{m(N+1) x l(N+1)}`.
#[derive(Debug, Clone, PartialEq)]
pub enum UncertaintyWeight {
    /// `W = diag(w_c) G`: a multiple of the model per output channel (a relative bound on
    /// the model error, e.g. `w = 0.3` for a gain known to 30 %).
    ScaleModel(Vec<f64>),
    /// `W = diag(w_c) I`: input channel c scaled by `w_c` into output channel c
    /// (requires as many inputs as outputs).
    ScaleIdentity(Vec<f64>),
}

impl UncertaintyWeight {
    /// `W du`.
    pub fn apply(&self, system: &LiftedSystem, du: &DVector<f64>) -> DVector<f64> {
        match self {
            Self::ScaleModel(w) => {
                let m = system.outputs();
                let mut g = system.apply(du);
                for (i, v) in g.iter_mut().enumerate() {
                    *v *= w[i % m];
                }
                g
            }
            Self::ScaleIdentity(w) => {
                let l = system.inputs();
                DVector::from_fn(du.len(), |i, _| du[i] * w[i % l])
            }
        }
    }

    /// Per-channel factors.
    pub fn factors(&self) -> &[f64] {
        match self {
            Self::ScaleModel(w) | Self::ScaleIdentity(w) => w,
        }
    }

    /// The same kind of weight restricted to channel `c` (a one-channel weight).
    fn channel(&self, c: usize) -> Self {
        match self {
            Self::ScaleModel(w) => Self::ScaleModel(vec![w[c]]),
            Self::ScaleIdentity(w) => Self::ScaleIdentity(vec![w[c]]),
        }
    }
}

/// How the uncertainty `Delta` of (A.2) is partitioned into blocks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UncertaintyStructure {
    /// One full block, `||Delta|| <= 1`, as in the paper (A.1), (A.2) (ROILC and AOILC).
    SingleBlock,
    /// `Delta = diag(Delta_1, ..., Delta_m)`, one block per output channel, each
    /// `||Delta_c|| <= 1`; block c maps channel c of `W du` into output channel c (AOILC-N,
    /// beyond the paper).
    ///
    /// For decoupled first-order channels (with `W = diag(w_c) G` or `diag(w_c) I` and the
    /// per-channel limits (9d), (9e)) the worst case
    /// `sum_c max_{||v_c|| <= ||(W du)_c||} q_c ||e_hat_c - v_c||^2` separates: each channel is
    /// its own robust step with its own multiplier. With the paper's single block the largest
    /// channel error (Theta's, in degrees over 71 samples) dominates `||e_hat||` and the worst
    /// case then forbids the small moment corrections that are left late in a session; per
    /// channel they stay allowed.
    ///
    /// Only decoupled first-order channels are split; any other model is solved and evaluated
    /// as [`UncertaintyStructure::SingleBlock`].
    PerChannel,
}

/// One robust step: the data of the min-max problem (A.1),
/// `min_du max_Delta ||e - (G + Delta W) du||^2_Qe + ||du||^2_Qd` subject to (9d), (9e) and the
/// last-sample rule (`docs/conventions.md` section 3) on `base + du`, `Delta` ranging over the blocks of `structure`, each of norm at most 1.
#[derive(Debug, Clone, Copy)]
pub struct RobustProblem<'a> {
    /// `G`, the limits, `u_j`, `e` and `Qe`, `Qd`: the norm-optimal problem made robust.
    pub nominal: NoilcProblem<'a>,
    /// The uncertainty weight `W` of (A.2).
    pub weight: &'a UncertaintyWeight,
    /// The block structure of `Delta`.
    pub structure: UncertaintyStructure,
}

impl RobustProblem<'_> {
    /// The per-channel recursions `(a_c, b_c)` when the problem splits into one problem per
    /// output channel (per-channel structure and decoupled first-order channels), else `None`.
    fn channel_split(&self) -> Option<Vec<(f64, f64)>> {
        match self.structure {
            UncertaintyStructure::SingleBlock => None,
            UncertaintyStructure::PerChannel => self.nominal.system.decoupled_channels(),
        }
    }

    /// The exact worst-case cost at a given `du` over the uncertainty set of this problem:
    /// `max_Delta ||e - (G + Delta W) du||^2_Qe + ||du||^2_Qd`, `e_hat = e - G du`.
    ///
    /// - single block (`||Delta|| <= 1`): `max_{||v|| <= ||W du||} ||e_hat - v||^2_Qe +
    ///   ||du||^2_Qd`, the worst case of (A.1);
    /// - per channel (decoupled channels only, see [`UncertaintyStructure::PerChannel`]):
    ///   `sum_c max_{||v_c|| <= ||(W du)_c||} q_c ||e_hat_c - v_c||^2 + ||du||^2_Qd
    ///   = sum_c q_c (||e_hat_c|| + ||(W du)_c||)^2 + ||du||^2_Qd`, exact for the
    ///   block-diagonal set (the blocks vary independently).
    ///
    /// Evaluated without the conic solver: by the S-lemma the maximum over one block is
    /// `min_{mu > max q} phi(mu)`, `phi(mu) = sum_c mu q_c E_c / (mu - q_c) + mu rho^2` with
    /// `E_c = ||e_hat_c||^2` over the block's channels, `rho` the norm of the block's part of
    /// `W du`; `phi` is convex and its derivative `rho^2 - sum_c q_c^2 E_c / (mu - q_c)^2`
    /// increases, so bisection finds the minimiser. For `Qe = q I` the single block gives
    /// `q (||e_hat|| + ||W du||)^2` (for q = 1: `(||e_hat|| + ||W du||)^2`).
    pub fn worst_case_cost(&self, du: &DVector<f64>) -> f64 {
        let (system, weights) = (self.nominal.system, self.nominal.weights);
        let m = system.outputs();
        let e_hat = self.nominal.predicted_error(du);
        let w_du = self.weight.apply(system, du);
        let energy: Vec<f64> = (0..m)
            .map(|c| e_hat.iter().skip(c).step_by(m).map(|v| v * v).sum())
            .collect();
        let penalty = weighted(du, &weights.q_delta);
        let tracking = match self.channel_split() {
            None => block_worst_case(&weights.q_e, &energy, w_du.norm_squared()),
            Some(_) => deinterleave(&w_du, m)
                .into_iter()
                .enumerate()
                .map(|(c, v)| {
                    let rho2 = DVector::from_vec(v).norm_squared();
                    block_worst_case(&weights.q_e[c..=c], &energy[c..=c], rho2)
                })
                .sum(),
        };
        tracking + penalty
    }
}

/// A solved robust step.
///
/// Per channel ([`UncertaintyStructure::PerChannel`] on decoupled channels) every figure joins
/// the channels' own steps: `du` interleaves them, `objective`, `worst_case` and `iterations`
/// are sums, `exact` holds if it holds for every channel, `stalled` if every channel stalled,
/// and `lambda` is the largest finite multiplier of the channels that did not stall.
#[derive(Debug, Clone, PartialEq)]
pub struct RobustStep {
    /// Input change and solver figures; `objective` is `t^2 + du'Qd du` from the solver (the
    /// dual cost `J_dual` when the tridiagonal path answered).
    pub step: QpStep,
    /// The paper's multiplier `lambda = t / lambda_conic`; `None` when it is infinite (stall).
    pub lambda: Option<f64>,
    /// `true` when the optimum is `du = 0`: the worst case forbids any change.
    pub stalled: bool,
    /// The exact worst-case cost at the returned `du` over the problem's uncertainty set
    /// ([`RobustProblem::worst_case_cost`], to rounding), independent of the solver.
    pub worst_case: f64,
}

/// Relative worst-case cost margin within which "no change" counts as optimal (stall).
const STALL_RELATIVE_TOLERANCE: f64 = 1e-9;

/// Solves the [`RobustProblem`]: the global optimum of (A.1) over its uncertainty set.
///
/// A problem with a single block (or a model that does not split) is solved as one program
/// (see the module documentation); a per-channel problem on decoupled channels is split into one
/// single-block problem per output channel (model, limits, base, error, weights and `W`
/// restricted to the channel), each solved the same way, and the answers are joined.
pub fn solve_robust(problem: &RobustProblem<'_>) -> Result<RobustStep, SolverError> {
    solve_robust_with(problem, Backend::Auto)
}

/// [`solve_robust`] on the given [`Backend`].
pub fn solve_robust_with(
    problem: &RobustProblem<'_>,
    backend: Backend,
) -> Result<RobustStep, SolverError> {
    let Some(ab) = problem.channel_split() else {
        return solve_block(problem, backend);
    };
    let steps = split_channels(problem, &ab)?
        .iter()
        .map(|c| solve_block(&c.problem(UncertaintyStructure::SingleBlock), backend))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(join_channels(steps))
}

/// Solves a problem with one uncertainty block; see the module documentation for the program.
///
/// Decoupled first-order channels first try the tridiagonal path of [`super::channels`]; its
/// answer is used when it respects every limit and its multiplier certifies it (the dual cost
/// at `(du, lambda)` equals the exact worst case at `du`). Next the interior-point method of
/// [`super::stage`], whose answer is used when it respects the limits and its `J_dual` equals
/// the exact worst case. Otherwise Clarabel solves the SOCP.
fn solve_block(problem: &RobustProblem<'_>, backend: Backend) -> Result<RobustStep, SolverError> {
    let NoilcProblem {
        system,
        limits,
        base,
        ..
    } = problem.nominal;
    let unconstrained = super::channels::robust(problem);
    let fast = match backend {
        Backend::Auto => fast_path(problem, &unconstrained)
            .or_else(|| exact_tracking(problem, &unconstrained))
            .or_else(|| interior(problem, &unconstrained)),
        Backend::Clarabel => None,
    };
    let candidate = match fast {
        Some(c) => c,
        None => {
            let guess = unconstrained.map(|(du, _)| du);
            let layout = StepLayout::new(system, limits);
            let (c, _) = with_limit_rows(limits, base, layout.samples, guess.as_ref(), |rows| {
                let c = conic(problem, &layout, rows)?;
                let du = c.du.clone();
                Ok::<_, SolverError>((c, du))
            })?;
            c
        }
    };
    let solved_cost = candidate
        .worst_case
        .unwrap_or_else(|| problem.worst_case_cost(&candidate.du));
    // "No change" is always feasible (u_j respects the limits): du = 0 but for the last
    // sample, which the last-sample rule holds at u_j(N-1) (zero as well once u_j holds it).
    // The optimum is flat in some directions (the worst case depends on du only through e_hat
    // and ||W du||), so an interior-point answer to a stalled problem holds small, cost-free
    // changes; when no change is as good, return exactly no change.
    let mut held = base.clone();
    hold_last_sample(&mut held, system.inputs());
    let zero = held - base;
    let zero_cost = problem.worst_case_cost(&zero);
    let stalled = zero_cost <= solved_cost * (1.0 + STALL_RELATIVE_TOLERANCE);
    let (du, worst_case, lambda) = if stalled {
        (zero, zero_cost, None)
    } else {
        (candidate.du, solved_cost, candidate.lambda)
    };
    Ok(RobustStep {
        step: QpStep {
            du,
            objective: candidate.objective,
            exact: candidate.exact,
            iterations: candidate.iterations,
            solved_by: candidate.solved_by,
        },
        lambda,
        stalled,
        worst_case,
    })
}

/// The data of a [`RobustProblem`], owned: one output channel of a per-channel problem.
struct OwnedProblem {
    system: LiftedSystem,
    limits: InputLimits,
    base: DVector<f64>,
    error: DVector<f64>,
    weights: TrackingWeights,
    weight: UncertaintyWeight,
}

impl OwnedProblem {
    fn problem(&self, structure: UncertaintyStructure) -> RobustProblem<'_> {
        RobustProblem {
            nominal: NoilcProblem {
                system: &self.system,
                limits: &self.limits,
                base: &self.base,
                error: &self.error,
                weights: &self.weights,
            },
            weight: &self.weight,
            structure,
        }
    }
}

/// Restricts `problem` to each of its decoupled channels `z(k+1) = a_c z(k) + b_c du(k)`.
fn split_channels(
    problem: &RobustProblem<'_>,
    ab: &[(f64, f64)],
) -> Result<Vec<OwnedProblem>, SolverError> {
    let p = &problem.nominal;
    let setup = |e: &dyn std::fmt::Display| SolverError::Setup(e.to_string());
    let one = |x: f64| nalgebra::DMatrix::from_element(1, 1, x);
    let (bases, errors) = (
        deinterleave(p.base, ab.len()),
        deinterleave(p.error, ab.len()),
    );
    ab.iter()
        .zip(bases.into_iter().zip(errors))
        .enumerate()
        .map(|(c, (&(a, b), (base, error)))| {
            let model = StateSpace::new(one(a), one(b), one(1.0)).map_err(|e| setup(&e))?;
            Ok(OwnedProblem {
                system: LiftedSystem::with_initial_state(
                    model,
                    p.system.samples(),
                    p.system.ts(),
                    p.system.initial_state(),
                )
                .map_err(|e| setup(&e))?,
                limits: InputLimits::new(vec![p.limits.channels()[c]]).map_err(|e| setup(&e))?,
                base: DVector::from_vec(base),
                error: DVector::from_vec(error),
                weights: TrackingWeights {
                    q_e: vec![p.weights.q_e[c]],
                    q_delta: vec![p.weights.q_delta[c]],
                },
                weight: problem.weight.channel(c),
            })
        })
        .collect()
}

/// Joins the channels' steps into the step of the whole problem (see [`RobustStep`]).
fn join_channels(steps: Vec<RobustStep>) -> RobustStep {
    let stalled = steps.iter().all(|s| s.stalled);
    let lambda = steps.iter().filter_map(|s| s.lambda).reduce(f64::max);
    let dus: Vec<Vec<f64>> = steps
        .iter()
        .map(|s| s.step.du.as_slice().to_vec())
        .collect();
    RobustStep {
        step: QpStep {
            du: interleave(&dus),
            objective: steps.iter().map(|s| s.step.objective).sum(),
            exact: steps.iter().all(|s| s.step.exact),
            iterations: steps.iter().map(|s| s.step.iterations).sum(),
            // the slowest path any channel needed
            solved_by: steps
                .iter()
                .map(|s| s.step.solved_by)
                .max()
                .unwrap_or(SolvedBy::Direct),
        },
        lambda: if stalled { None } else { lambda },
        stalled,
        worst_case: steps.iter().map(|s| s.worst_case).sum(),
    }
}

/// A robust step before the stall decision.
struct Candidate {
    du: DVector<f64>,
    /// The exact worst case at `du` ([`RobustProblem::worst_case_cost`]), when the path
    /// computed it already.
    worst_case: Option<f64>,
    lambda: Option<f64>,
    objective: f64,
    exact: bool,
    iterations: u32,
    solved_by: SolvedBy,
}

/// Relative agreement of dual and exact worst-case cost that certifies a fast-path answer.
const CERTIFICATE_TOLERANCE: f64 = 1e-9;

/// The tridiagonal path's answer, if it respects every limit and its multiplier certifies it.
fn fast_path(
    problem: &RobustProblem<'_>,
    unconstrained: &Option<(DVector<f64>, Option<f64>)>,
) -> Option<Candidate> {
    let (du, mu) = unconstrained.clone()?;
    let NoilcProblem { limits, base, .. } = problem.nominal;
    limits.check_with(&(base + &du), 0.0).ok()?;
    let exact = problem.worst_case_cost(&du);
    let objective = match mu {
        None => exact, // du = 0: no change, the worst case is the nominal cost
        Some(mu) => {
            let dual = dual_cost(problem, &du, mu);
            if (dual - exact).abs() > CERTIFICATE_TOLERANCE * exact.max(1e-300) {
                return None;
            }
            dual
        }
    };
    Some(Candidate {
        du,
        worst_case: Some(exact),
        lambda: mu,
        objective,
        exact: true,
        iterations: 0,
        solved_by: SolvedBy::Direct,
    })
}

/// The exact-tracking step of a one-channel problem whose unconstrained optimum is the kink at
/// `e_hat = 0` ([`super::channels::exact_tracking`]), if it respects every limit: then it is
/// the constrained optimum too. Tried only when the tridiagonal path found the multiplier
/// pressed against `mu = q`.
fn exact_tracking(
    problem: &RobustProblem<'_>,
    unconstrained: &Option<(DVector<f64>, Option<f64>)>,
) -> Option<Candidate> {
    if unconstrained.is_some() {
        return None;
    }
    let du = super::channels::exact_tracking(problem)?;
    let NoilcProblem {
        limits,
        base,
        weights,
        ..
    } = problem.nominal;
    limits.check_with(&(base + &du), 0.0).ok()?;
    let worst_case = problem.worst_case_cost(&du);
    Some(Candidate {
        objective: worst_case,
        worst_case: Some(worst_case),
        du,
        lambda: Some(weights.q_e[0]),
        exact: true,
        iterations: 0,
        solved_by: SolvedBy::Direct,
    })
}

/// Relative agreement of the interior-point `J_dual` and the exact worst case that accepts an
/// interior-point answer (the method stops at a relative complementarity of 1e-10).
const INTERIOR_TOLERANCE: f64 = 1e-7;

/// The interior-point answer, if it respects the limits and its `J_dual` equals the exact
/// worst case at its `du` (`J_dual >= worst case` for every multiplier; equality certifies the
/// multiplier as the S-lemma minimiser).
fn interior(
    problem: &RobustProblem<'_>,
    unconstrained: &Option<(DVector<f64>, Option<f64>)>,
) -> Option<Candidate> {
    let start = unconstrained.as_ref().map(|(du, _)| du);
    let answer = super::stage::robust(problem, start)?.ok()?;
    let NoilcProblem { limits, base, .. } = problem.nominal;
    if !super::stage::admissible(limits, &(base + &answer.du)) {
        return None;
    }
    let exact = problem.worst_case_cost(&answer.du);
    let objective = answer.objective?;
    if (objective - exact).abs() > INTERIOR_TOLERANCE * exact.max(1e-300) {
        return None;
    }
    Some(Candidate {
        du: answer.du,
        worst_case: Some(exact),
        lambda: answer.mu,
        objective,
        exact: true,
        iterations: answer.iterations,
        solved_by: SolvedBy::Interior,
    })
}

/// `J_dual(du, mu)` of eq. (10)-(12): `e_hat' (Qe^-1 - mu^-1 I)^-1 e_hat + mu ||W du||^2 +
/// ||du||^2_Qd`, for `mu > max q_e` (single block).
fn dual_cost(problem: &RobustProblem<'_>, du: &DVector<f64>, mu: f64) -> f64 {
    let (system, weights) = (problem.nominal.system, problem.nominal.weights);
    let m = system.outputs();
    let e_hat = problem.nominal.predicted_error(du);
    let tracking: f64 = e_hat
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let q = weights.q_e[i % m];
            mu * q / (mu - q) * v * v
        })
        .sum();
    let penalty = weighted(du, &weights.q_delta);
    tracking + mu * problem.weight.apply(system, du).norm_squared() + penalty
}

/// Builds and solves the single-block SOCP of the module documentation with the limit rows
/// `limit_rows`.
fn conic(
    problem: &RobustProblem<'_>,
    layout: &StepLayout,
    limit_rows: &[LimitRow],
) -> Result<Candidate, SolverError> {
    let p = &problem.nominal;
    let m = layout.m;
    let ex = layout.extras();
    let (t, lam, rho) = (ex, ex + 1, ex + 2 + m);
    let sigma = |c: usize| ex + 2 + c;
    let mut prog = ConicProgram::new(ex + 3 + m);

    prog.add_quadratic(t, t, 2.0);
    layout.add_input_penalty(&mut prog, &p.weights.q_delta);
    layout.add_dynamics(&mut prog, p.system);
    layout.add_limits(&mut prog, p.limits, p.base, limit_rows);
    layout.add_last_sample_hold(&mut prog, p.base);

    // t >= sum_c sigma_c + rho
    let mut budget: Vec<(usize, f64)> = (0..m).map(|c| (sigma(c), 1.0)).collect();
    budget.push((rho, 1.0));
    budget.push((t, -1.0));
    prog.push_block(Cone::Inequality, vec![Row::new(budget, 0.0)]);

    // ||sqrt(q_c) e_hat_c||^2 <= sigma_c (t - lambda q_c), as the SOC
    // (sigma + tau, sigma - tau, 2 sqrt(q) e_hat) with tau = t - lambda q.
    for (c, &q) in p.weights.q_e.iter().enumerate() {
        let sq = 2.0 * q.sqrt();
        let mut rows = vec![
            Row::new(vec![(sigma(c), -1.0), (t, -1.0), (lam, q)], 0.0),
            Row::new(vec![(sigma(c), -1.0), (t, 1.0), (lam, -q)], 0.0),
        ];
        for k in 0..layout.samples {
            let coeffs = layout
                .output(p.system, k, c)
                .into_iter()
                .map(|(i, v)| (i, sq * v))
                .collect();
            rows.push(Row::new(coeffs, sq * p.error[k * m + c]));
        }
        prog.push_block(Cone::SecondOrder, rows);
    }

    // ||W du||^2 <= rho lambda, as the SOC (rho + lambda, rho - lambda, 2 W du).
    let mut rows = vec![
        Row::new(vec![(rho, -1.0), (lam, -1.0)], 0.0),
        Row::new(vec![(rho, -1.0), (lam, 1.0)], 0.0),
    ];
    match problem.weight {
        UncertaintyWeight::ScaleModel(f) => {
            for k in 0..layout.samples {
                for (c, &wc) in f.iter().enumerate() {
                    let coeffs = layout
                        .output(p.system, k, c)
                        .into_iter()
                        .map(|(i, v)| (i, -2.0 * wc * v))
                        .collect();
                    rows.push(Row::new(coeffs, 0.0));
                }
            }
        }
        UncertaintyWeight::ScaleIdentity(f) => {
            for k in 0..layout.samples {
                for (c, &wc) in f.iter().enumerate() {
                    let coeffs = layout
                        .du(k, c)
                        .into_iter()
                        .map(|(i, v)| (i, -2.0 * wc * v))
                        .collect();
                    rows.push(Row::new(coeffs, 0.0));
                }
            }
        }
    }
    prog.push_block(Cone::SecondOrder, rows);

    let sol = prog.solve()?;
    let (t_val, lam_val) = (sol.x[t], sol.x[lam]);
    Ok(Candidate {
        du: layout.input_change(&sol.x),
        worst_case: None,
        lambda: (lam_val > 0.0).then(|| t_val / lam_val),
        objective: sol.objective,
        exact: sol.exact,
        iterations: sol.iterations,
        solved_by: SolvedBy::Clarabel,
    })
}

/// `max_{||v|| <= rho} sum_c q_c ||e_hat_c - v_c||^2` over one uncertainty block whose output
/// channels have weights `q` and predicted-error energies `energy` (`E_c = ||e_hat_c||^2`), with
/// `rho2 = rho^2` the squared norm of the block's part of `W du`: the S-lemma minimum
/// `min_{mu > max q} phi(mu)` of [`RobustProblem::worst_case_cost`], found by bisection.
fn block_worst_case(q: &[f64], energy: &[f64], rho2: f64) -> f64 {
    let nominal: f64 = q.iter().zip(energy).map(|(q, e)| q * e).sum();
    if rho2 == 0.0 {
        return nominal;
    }
    let q_max = q.iter().copied().fold(f64::MIN, f64::max);
    let channels = || q.iter().zip(energy).filter(|(_, &e)| e > 0.0);
    let phi = |mu: f64| -> f64 {
        mu * rho2
            + channels()
                .map(|(&q, &e)| mu * q * e / (mu - q))
                .sum::<f64>()
    };
    let dphi = |mu: f64| -> f64 {
        rho2 - channels()
            .map(|(&q, &e)| q * q * e / ((mu - q) * (mu - q)))
            .sum::<f64>()
    };
    let spread: f64 = q
        .iter()
        .zip(energy)
        .map(|(q, e)| q.powi(2) * e)
        .sum::<f64>()
        .sqrt();
    let (mut lo, mut hi) = (q_max, q_max + spread / rho2.sqrt() + f64::EPSILON);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if dphi(mid) < 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    phi(hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The paper's model and limits over 8 samples with a made-up error.
    fn paper(weight: UncertaintyWeight) -> OwnedProblem {
        OwnedProblem {
            system: LiftedSystem::paper(8, 0.1).expect("paper model"),
            limits: InputLimits::paper(),
            base: DVector::from_fn(16, |i, _| if i % 2 == 0 { 0.0 } else { 0.75 }),
            error: DVector::from_fn(16, |i, _| if i % 2 == 0 { 3.0 - i as f64 } else { 0.5 }),
            weights: TrackingWeights {
                q_e: vec![1.0, 2.0],
                q_delta: vec![1e-3, 1e-2],
            },
            weight,
        }
    }

    #[test]
    fn one_channel_block_is_the_closed_form() {
        let (q, e, rho2) = (2.0_f64, 9.0_f64, 4.0_f64);
        let exact = q * (e.sqrt() + rho2.sqrt()).powi(2);
        let value = block_worst_case(&[q], &[e], rho2);
        assert!((value - exact).abs() < 1e-12 * exact, "{value} vs {exact}");
        assert_eq!(block_worst_case(&[1.0, 3.0], &[2.0, 5.0], 0.0), 17.0);
    }

    #[test]
    fn per_channel_worst_case_is_the_sum_of_channel_closed_forms() {
        let f = paper(UncertaintyWeight::ScaleModel(vec![0.3, 0.5]));
        let (system, error, weights, w) = (&f.system, &f.error, &f.weights, &f.weight);
        let single = f.problem(UncertaintyStructure::SingleBlock);
        let per_channel = f.problem(UncertaintyStructure::PerChannel);
        let du = DVector::from_fn(16, |i, _| if i % 2 == 0 { 0.1 } else { -0.002 });
        let (e_hat, w_du) = (error - system.apply(&du), w.apply(system, &du));
        let norm = |v: &DVector<f64>, c: usize| {
            v.iter()
                .skip(c)
                .step_by(2)
                .map(|x| x * x)
                .sum::<f64>()
                .sqrt()
        };
        let exact: f64 = (0..2)
            .map(|c| weights.q_e[c] * (norm(&e_hat, c) + norm(&w_du, c)).powi(2))
            .sum::<f64>()
            + weighted(&du, &weights.q_delta);
        let value = per_channel.worst_case_cost(&du);
        assert!((value - exact).abs() < 1e-10 * exact, "{value} vs {exact}");
        // the block-diagonal set lies inside the single ball
        assert!(value <= single.worst_case_cost(&du));
    }

    #[test]
    fn channel_split_restricts_every_datum_to_its_channel() {
        let f = paper(UncertaintyWeight::ScaleIdentity(vec![0.3, 0.5]));
        let problem = f.problem(UncertaintyStructure::PerChannel);
        let ab = problem.channel_split().expect("decoupled paper model");
        let parts = split_channels(&problem, &ab).expect("valid channels");
        assert_eq!(parts.len(), 2);
        for (c, part) in parts.iter().enumerate() {
            assert_eq!(part.system.decoupled_channels(), Some(vec![ab[c]]));
            assert_eq!(part.limits.channels(), &f.limits.channels()[c..=c]);
            assert_eq!(part.base.len(), 8);
            assert!((0..8).all(|k| part.base[k] == f.base[2 * k + c]));
            assert!((0..8).all(|k| part.error[k] == f.error[2 * k + c]));
            assert_eq!(part.weights.q_e, vec![f.weights.q_e[c]]);
            assert_eq!(part.weights.q_delta, vec![f.weights.q_delta[c]]);
            assert_eq!(
                part.weight,
                UncertaintyWeight::ScaleIdentity(vec![f.weight.factors()[c]])
            );
        }
        let single = f.problem(UncertaintyStructure::SingleBlock);
        assert_eq!(single.channel_split(), None);
    }

    #[test]
    fn joined_steps_interleave_and_keep_the_largest_finite_lambda() {
        let step = |du: Vec<f64>, lambda: Option<f64>, iterations: u32| RobustStep {
            step: QpStep {
                du: DVector::from_vec(du),
                objective: 1.0,
                exact: iterations == 0,
                iterations,
                solved_by: SolvedBy::Clarabel,
            },
            lambda,
            stalled: lambda.is_none(),
            worst_case: 2.0,
        };
        let joined = join_channels(vec![
            step(vec![1.0, 2.0], Some(3.0), 0),
            step(vec![0.0, 0.0], None, 4),
        ]);
        assert_eq!(joined.step.du.as_slice(), &[1.0, 0.0, 2.0, 0.0]);
        assert_eq!(joined.lambda, Some(3.0));
        assert!(!joined.stalled && !joined.step.exact);
        assert_eq!(
            (
                joined.step.objective,
                joined.worst_case,
                joined.step.iterations
            ),
            (2.0, 4.0, 4)
        );
        let both = join_channels(vec![
            step(vec![1.0], Some(5.0), 0),
            step(vec![1.0], Some(3.0), 0),
        ]);
        assert_eq!(both.lambda, Some(5.0));
        let stalled = join_channels(vec![step(vec![0.0], None, 0), step(vec![0.0], None, 0)]);
        assert!(stalled.stalled && stalled.lambda.is_none());
    }
}
