//! The robust (worst-case) step of Son et al. (2013) as an exact second-order cone program.
//!
//! The paper's min-max problem (A.1) is
//! `min_du max_{||Delta|| <= 1} ||e - (G + Delta W) du||^2_Qe + ||du||^2_Qd`.
//! By the S-lemma its inner maximum equals `min_{mu > max q} e_hat'(Qe^-1 - mu^-1 I)^-1 e_hat +
//! mu ||W du||^2` with `e_hat = e - G du` (eq. A.11, `mu` is the paper's `lambda`). DESIGN.md
//! section 2 rewrites this, linear in `(du, t, lambda)`, as
//!
//! ```text
//! minimize    t^2 + du' Qd du
//! subject to  ||sqrt(q_c) e_hat_c||^2 <= sigma_c (t - lambda q_c)   for each output channel c
//!             ||W du||^2 <= rho lambda,   t >= sum_c sigma_c + rho
//!             (9d), (9e) on u_j + du
//! ```
//!
//! whose optimum is the global optimum of (A.1); `t` is the square root of the worst-case
//! tracking cost and the paper's multiplier is `lambda_paper = t / lambda`.

use nalgebra::DVector;

use super::layout::{with_limit_rows, LimitRow, StepLayout};
use super::program::{Cone, ConicProgram, Row};
use super::{QpStep, SolverError, TrackingWeights};
use crate::limits::InputLimits;
use crate::model::LiftedSystem;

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
}

/// A solved robust step.
#[derive(Debug, Clone, PartialEq)]
pub struct RobustStep {
    /// Input change and solver figures; `objective` is `t^2 + du'Qd du` from the solver.
    pub step: QpStep,
    /// The paper's multiplier `lambda = t / lambda_conic`; `None` when it is infinite (stall).
    pub lambda: Option<f64>,
    /// `true` when the optimum is `du = 0`: the worst case forbids any change.
    pub stalled: bool,
    /// [`worst_case_cost`] evaluated at the returned `du`, independent of the solver.
    pub worst_case: f64,
}

/// Relative worst-case cost margin within which "no change" counts as optimal (stall).
const STALL_RELATIVE_TOLERANCE: f64 = 1e-9;

/// Solves the robust step; see the module documentation for the program.
///
/// Decoupled first-order channels first try the tridiagonal path of [`super::channels`]; its
/// answer is used when it respects every limit and its multiplier certifies it (the dual cost
/// at `(du, lambda)` equals the exact worst case at `du`). Otherwise Clarabel solves the SOCP.
pub fn solve_robust(
    system: &LiftedSystem,
    limits: &InputLimits,
    base: &DVector<f64>,
    error: &DVector<f64>,
    weights: &TrackingWeights,
    w: &UncertaintyWeight,
) -> Result<RobustStep, SolverError> {
    let unconstrained = super::channels::robust(system, error, weights, w);
    let candidate = match fast_path(system, limits, base, error, weights, w, &unconstrained) {
        Some(c) => c,
        None => {
            let guess = unconstrained.map(|(du, _)| du);
            let layout = StepLayout::new(system, limits);
            let (c, _) = with_limit_rows(limits, base, layout.samples, guess.as_ref(), |rows| {
                let c = conic(&layout, system, limits, base, error, weights, w, rows)?;
                let du = c.du.clone();
                Ok::<_, SolverError>((c, du))
            })?;
            c
        }
    };
    let solved_cost = worst_case_cost(system, error, &candidate.du, weights, w);
    // du = 0 is always feasible (u_j respects the limits). The optimum is flat in some
    // directions (DESIGN.md section 2), so an interior-point answer to a stalled problem holds
    // small, cost-free changes; when no change is as good, return exactly no change.
    let zero = DVector::zeros(system.input_len());
    let zero_cost = worst_case_cost(system, error, &zero, weights, w);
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
        },
        lambda,
        stalled,
        worst_case,
    })
}

/// The robust step under *structured* uncertainty `Delta = diag(Delta_1, ..., Delta_m)`, one
/// block per output channel, each `||Delta_c|| <= 1` (beyond the paper; AOILC-N).
///
/// For decoupled first-order channels, with `W = diag(w_c) G` or `diag(w_c) I` and per-channel
/// limits, the worst case `sum_c max_{||v_c|| <= ||W_c du_c||} q_c ||e_hat_c - v_c||^2` separates:
/// each channel is its own robust step with its own multiplier. With the paper's single block,
/// the largest channel error (Theta's, in degrees over 71 samples) dominates `||e_hat||` and the
/// worst case then forbids the small moment corrections that are left late in a session; per
/// channel they stay allowed. Other models fall back to [`solve_robust`].
pub fn solve_robust_structured(
    system: &LiftedSystem,
    limits: &InputLimits,
    base: &DVector<f64>,
    error: &DVector<f64>,
    weights: &TrackingWeights,
    w: &UncertaintyWeight,
) -> Result<RobustStep, SolverError> {
    let Some(ab) = system.decoupled_channels() else {
        return solve_robust(system, limits, base, error, weights, w);
    };
    let (l, n1) = (system.inputs(), system.samples());
    let setup = |e: String| SolverError::Setup(e);
    let slice = |v: &DVector<f64>, c: usize| {
        DVector::from_iterator(n1, v.iter().skip(c).step_by(l).copied())
    };
    let mut du = DVector::zeros(l * n1);
    let (mut objective, mut worst_case, mut iterations) = (0.0, 0.0, 0);
    let (mut lambda, mut stalled, mut exact) = (None::<f64>, true, true);
    for (c, &(a, b)) in ab.iter().enumerate() {
        let one = |x: f64| nalgebra::DMatrix::from_element(1, 1, x);
        let model = crate::model::StateSpace::new(one(a), one(b), one(1.0))
            .map_err(|e| setup(e.to_string()))?;
        let sys_c = LiftedSystem::new(model, n1, system.ts()).map_err(|e| setup(e.to_string()))?;
        let lim_c =
            InputLimits::new(vec![limits.channels()[c]]).map_err(|e| setup(e.to_string()))?;
        let w_c = match w {
            UncertaintyWeight::ScaleModel(f) => UncertaintyWeight::ScaleModel(vec![f[c]]),
            UncertaintyWeight::ScaleIdentity(f) => UncertaintyWeight::ScaleIdentity(vec![f[c]]),
        };
        let wts_c = TrackingWeights {
            q_e: vec![weights.q_e[c]],
            q_delta: vec![weights.q_delta[c]],
        };
        let step = solve_robust(
            &sys_c,
            &lim_c,
            &slice(base, c),
            &slice(error, c),
            &wts_c,
            &w_c,
        )?;
        for k in 0..n1 {
            du[k * l + c] = step.step.du[k];
        }
        objective += step.step.objective;
        worst_case += step.worst_case;
        iterations += step.step.iterations;
        exact &= step.step.exact;
        stalled &= step.stalled;
        if let Some(lc) = step.lambda {
            lambda = Some(lambda.map_or(lc, |x: f64| x.max(lc)));
        }
    }
    Ok(RobustStep {
        step: QpStep {
            du,
            objective,
            exact,
            iterations,
        },
        lambda: if stalled { None } else { lambda },
        stalled,
        worst_case,
    })
}

/// A robust step before the stall decision.
struct Candidate {
    du: DVector<f64>,
    lambda: Option<f64>,
    objective: f64,
    exact: bool,
    iterations: u32,
}

/// Relative agreement of dual and exact worst-case cost that certifies a fast-path answer.
const CERTIFICATE_TOLERANCE: f64 = 1e-9;

fn fast_path(
    system: &LiftedSystem,
    limits: &InputLimits,
    base: &DVector<f64>,
    error: &DVector<f64>,
    weights: &TrackingWeights,
    w: &UncertaintyWeight,
    unconstrained: &Option<(DVector<f64>, Option<f64>)>,
) -> Option<Candidate> {
    let (du, mu) = unconstrained.clone()?;
    limits.check_with(&(base + &du), 0.0).ok()?;
    let exact = worst_case_cost(system, error, &du, weights, w);
    let objective = match mu {
        None => exact, // du = 0: no change, the worst case is the nominal cost
        Some(mu) => {
            let dual = dual_cost(system, error, &du, weights, w, mu);
            if (dual - exact).abs() > CERTIFICATE_TOLERANCE * exact.max(1e-300) {
                return None;
            }
            dual
        }
    };
    Some(Candidate {
        du,
        lambda: mu,
        objective,
        exact: true,
        iterations: 0,
    })
}

/// `J_dual(du, mu)` of eq. (10)-(12): `e_hat' (Qe^-1 - mu^-1 I)^-1 e_hat + mu ||W du||^2 +
/// ||du||^2_Qd`, for `mu > max q_e`.
fn dual_cost(
    system: &LiftedSystem,
    error: &DVector<f64>,
    du: &DVector<f64>,
    weights: &TrackingWeights,
    w: &UncertaintyWeight,
    mu: f64,
) -> f64 {
    let (m, l) = (system.outputs(), system.inputs());
    let e_hat = error - system.apply(du);
    let tracking: f64 = e_hat
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let q = weights.q_e[i % m];
            mu * q / (mu - q) * v * v
        })
        .sum();
    let penalty: f64 = du
        .iter()
        .enumerate()
        .map(|(i, v)| weights.q_delta[i % l] * v * v)
        .sum();
    tracking + mu * w.apply(system, du).norm_squared() + penalty
}

#[allow(clippy::too_many_arguments)]
fn conic(
    layout: &StepLayout,
    system: &LiftedSystem,
    limits: &InputLimits,
    base: &DVector<f64>,
    error: &DVector<f64>,
    weights: &TrackingWeights,
    w: &UncertaintyWeight,
    limit_rows: &[LimitRow],
) -> Result<Candidate, SolverError> {
    let m = layout.m;
    let ex = layout.extras();
    let (t, lam, rho) = (ex, ex + 1, ex + 2 + m);
    let sigma = |c: usize| ex + 2 + c;
    let mut prog = ConicProgram::new(ex + 3 + m);

    prog.add_quadratic(t, t, 2.0);
    layout.add_input_penalty(&mut prog, &weights.q_delta);
    layout.add_dynamics(&mut prog, system);
    layout.add_limits(&mut prog, limits, base, limit_rows);

    // t >= sum_c sigma_c + rho
    let mut budget: Vec<(usize, f64)> = (0..m).map(|c| (sigma(c), 1.0)).collect();
    budget.push((rho, 1.0));
    budget.push((t, -1.0));
    prog.push_block(Cone::Inequality, vec![Row::new(budget, 0.0)]);

    // ||sqrt(q_c) e_hat_c||^2 <= sigma_c (t - lambda q_c), as the SOC
    // (sigma + tau, sigma - tau, 2 sqrt(q) e_hat) with tau = t - lambda q.
    for (c, &q) in weights.q_e.iter().enumerate() {
        let sq = 2.0 * q.sqrt();
        let mut rows = vec![
            Row::new(vec![(sigma(c), -1.0), (t, -1.0), (lam, q)], 0.0),
            Row::new(vec![(sigma(c), -1.0), (t, 1.0), (lam, -q)], 0.0),
        ];
        for k in 0..layout.samples {
            let coeffs = layout
                .output(system, k, c)
                .into_iter()
                .map(|(i, v)| (i, sq * v))
                .collect();
            rows.push(Row::new(coeffs, sq * error[k * m + c]));
        }
        prog.push_block(Cone::SecondOrder, rows);
    }

    // ||W du||^2 <= rho lambda, as the SOC (rho + lambda, rho - lambda, 2 W du).
    let mut rows = vec![
        Row::new(vec![(rho, -1.0), (lam, -1.0)], 0.0),
        Row::new(vec![(rho, -1.0), (lam, 1.0)], 0.0),
    ];
    match w {
        UncertaintyWeight::ScaleModel(f) => {
            for k in 1..layout.samples {
                for (c, &wc) in f.iter().enumerate() {
                    let coeffs = layout
                        .output(system, k, c)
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
        lambda: (lam_val > 0.0).then(|| t_val / lam_val),
        objective: sol.objective,
        exact: sol.exact,
        iterations: sol.iterations,
    })
}

/// The exact worst-case cost of (A.1) at a given `du`:
/// `max_{||v|| <= ||W du||} ||e_hat - v||^2_Qe + ||du||^2_Qd`, `e_hat = e - G du`.
///
/// Evaluated without the conic solver: by the S-lemma the maximum is
/// `min_{mu > max q} phi(mu)`, `phi(mu) = sum_c mu q_c E_c / (mu - q_c) + mu rho^2` with
/// `E_c = ||e_hat_c||^2`, `rho = ||W du||`; `phi` is convex and its derivative
/// `rho^2 - sum_c q_c^2 E_c / (mu - q_c)^2` increases, so bisection finds the minimiser.
/// For `Qe = q I` this is `q (||e_hat|| + ||W du||)^2` (for q = 1: `(||e_hat|| + ||W du||)^2`).
pub fn worst_case_cost(
    system: &LiftedSystem,
    error: &DVector<f64>,
    du: &DVector<f64>,
    weights: &TrackingWeights,
    w: &UncertaintyWeight,
) -> f64 {
    let (m, l) = (system.outputs(), system.inputs());
    let e_hat = error - system.apply(du);
    let rho2 = w.apply(system, du).norm_squared();
    let energy: Vec<f64> = (0..m)
        .map(|c| e_hat.iter().skip(c).step_by(m).map(|v| v * v).sum())
        .collect();
    let penalty: f64 = du
        .iter()
        .enumerate()
        .map(|(i, v)| weights.q_delta[i % l] * v * v)
        .sum();
    let nominal: f64 = (0..m).map(|c| weights.q_e[c] * energy[c]).sum();
    if rho2 == 0.0 {
        return nominal + penalty;
    }
    let q_max = weights.q_e.iter().copied().fold(f64::MIN, f64::max);
    let channels = || weights.q_e.iter().zip(&energy).filter(|(_, &e)| e > 0.0);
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
    let spread: f64 = (0..m)
        .map(|c| weights.q_e[c].powi(2) * energy[c])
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
    phi(hi) + penalty
}
