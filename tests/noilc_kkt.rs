//! NOILC's QP answer checked against its optimality (KKT) conditions, computed here from the
//! dense lifted matrix, independent of the solver and its sparse formulation.

use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;
use rehab_ilc::limits::{ChannelLimits, InputLimits};
use rehab_ilc::model::LiftedSystem;
use rehab_ilc::solver::{solve_norm_optimal, NoilcProblem, QpStep, TrackingWeights};

/// The solver's NOILC step, which must exist for these problems.
fn solve(
    system: &LiftedSystem,
    limits: &InputLimits,
    base: &DVector<f64>,
    error: &DVector<f64>,
    weights: &TrackingWeights,
) -> QpStep {
    solve_norm_optimal(&NoilcProblem {
        system,
        limits,
        base,
        error,
        weights,
    })
    .unwrap()
}

/// Rows `a'du <= b` of (9d), (9e) on `base + du`, in raw units, and the last-sample rule
/// `(base + du)(N) = (base + du)(N-1)` as a pair of opposite rows.
fn constraints(limits: &InputLimits, base: &DVector<f64>) -> (DMatrix<f64>, DVector<f64>) {
    let n = base.len();
    let l = limits.len();
    let mut rows: Vec<(Vec<(usize, f64)>, f64)> = Vec::new();
    for i in 0..n {
        let ch = limits.channels()[i % l];
        rows.push((vec![(i, 1.0)], ch.max - base[i]));
        rows.push((vec![(i, -1.0)], base[i] - ch.min));
        if i >= l {
            let d = base[i] - base[i - l];
            rows.push((vec![(i, 1.0), (i - l, -1.0)], ch.rate - d));
            rows.push((vec![(i, -1.0), (i - l, 1.0)], ch.rate + d));
        }
    }
    for c in 0..l {
        let (last, before) = (n - l + c, n - 2 * l + c);
        let hold = base[before] - base[last];
        rows.push((vec![(last, 1.0), (before, -1.0)], hold));
        rows.push((vec![(last, -1.0), (before, 1.0)], -hold));
    }
    let mut a = DMatrix::zeros(rows.len(), n);
    let mut b = DVector::zeros(rows.len());
    for (r, (coeffs, rhs)) in rows.into_iter().enumerate() {
        for (j, v) in coeffs {
            a[(r, j)] = v;
        }
        b[r] = rhs;
    }
    (a, b)
}

/// Relative KKT residual of `min 1/2 du'H du - f'du  s.t. A du <= b` at `du`, with multipliers
/// of the active rows fitted by non-negative least squares; also returns the primal violation.
fn kkt(
    h: &DMatrix<f64>,
    f: &DVector<f64>,
    a: &DMatrix<f64>,
    b: &DVector<f64>,
    du: &DVector<f64>,
) -> (f64, f64) {
    let grad = h * du - f;
    let slack = b - a * du;
    let primal = slack.iter().fold(0.0_f64, |m, s| m.max(-s));
    let active: Vec<usize> = (0..slack.len()).filter(|&r| slack[r] < 1e-5).collect();
    let scale = f.norm().max(1.0);
    if active.is_empty() {
        return (grad.norm() / scale, primal);
    }
    let at = DMatrix::from_fn(du.len(), active.len(), |i, j| a[(active[j], i)]);
    // grad + A_act' mu = 0 with mu >= 0 (degenerate active sets make mu non-unique, so the
    // multipliers are fitted by non-negative least squares)
    let mu = nnls(&at, &(-&grad));
    let residual = (&grad + &at * &mu).norm() / scale;
    (residual, primal)
}

/// Lawson-Hanson non-negative least squares: `argmin ||M x - y||, x >= 0`.
fn nnls(m: &DMatrix<f64>, y: &DVector<f64>) -> DVector<f64> {
    let n = m.ncols();
    let mut x = DVector::zeros(n);
    let mut passive = vec![false; n];
    for _ in 0..3 * n + 10 {
        let w = m.transpose() * (y - m * &x);
        let candidate = (0..n)
            .filter(|&j| !passive[j] && w[j] > 1e-12)
            .max_by(|&a, &b| w[a].total_cmp(&w[b]));
        let Some(j) = candidate else { break };
        passive[j] = true;
        loop {
            let idx: Vec<usize> = (0..n).filter(|&j| passive[j]).collect();
            let mp = DMatrix::from_fn(m.nrows(), idx.len(), |r, c| m[(r, idx[c])]);
            let z = mp.clone().svd(true, true).solve(y, 1e-12).unwrap();
            if z.iter().all(|&v| v > 0.0) {
                for (c, &j) in idx.iter().enumerate() {
                    x[j] = z[c];
                }
                break;
            }
            let mut step = 1.0_f64;
            for (c, &j) in idx.iter().enumerate() {
                if z[c] <= 0.0 {
                    step = step.min(x[j] / (x[j] - z[c]));
                }
            }
            for (c, &j) in idx.iter().enumerate() {
                x[j] += step * (z[c] - x[j]);
                if x[j] <= 1e-15 {
                    x[j] = 0.0;
                    passive[j] = false;
                }
            }
        }
    }
    x
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn noilc_answer_satisfies_kkt(
        samples in 4usize..12,
        amp in prop::collection::vec(-20.0f64..20.0, 24),
        alpha_max in 0.2f64..2.5,
        rate in 0.05f64..0.3,
        q_e in 0.5f64..20.0,
        q_d in 0.1f64..1000.0,
    ) {
        let sys = LiftedSystem::paper(samples, 0.1).unwrap();
        let limits = InputLimits::new(vec![
            ChannelLimits { min: -alpha_max, max: alpha_max, rate },
            ChannelLimits { min: 0.655, max: 0.8, rate: 0.004 },
        ]).unwrap();
        let mut base = DVector::from_fn(2 * samples, |i, _| if i % 2 == 0 { 0.0 } else { 0.75 });
        limits.clamp_forward(&mut base);
        let e = DVector::from_fn(2 * samples, |i, _| amp[i % amp.len()]);
        let w = TrackingWeights { q_e: vec![q_e, q_e], q_delta: vec![q_d, q_d] };
        let step = solve(&sys, &limits, &base, &e, &w);

        let g = sys.dense();
        let qd = DMatrix::from_diagonal_element(2 * samples, 2 * samples, q_d);
        let h = (g.transpose() * &g * q_e + qd) * 2.0;
        let f = g.transpose() * &e * (2.0 * q_e);
        let (a, b) = constraints(&limits, &base);
        let (residual, primal) = kkt(&h, &f, &a, &b, &step.du);
        prop_assert!(primal < 1e-7, "primal violation {}", primal);
        prop_assert!(residual < 1e-5, "stationarity residual {}", residual);
        // objective reported in the paper's units
        let e_hat = &e - &g * &step.du;
        let obj = q_e * e_hat.norm_squared() + q_d * step.du.norm_squared();
        prop_assert!((obj - step.objective).abs() <= 1e-6 * obj.max(1.0));
    }
}

#[test]
fn kkt_check_rejects_a_suboptimal_answer() {
    // the check itself must be able to fail: a scaled-down optimum is not stationary
    let sys = LiftedSystem::paper(8, 0.1).unwrap();
    let limits = InputLimits::paper();
    let base = DVector::from_fn(16, |i, _| if i % 2 == 0 { 0.0 } else { 0.75 });
    let e = DVector::from_fn(16, |i, _| if i % 2 == 0 { 4.0 } else { 1.0 });
    let w = TrackingWeights {
        q_e: vec![10.0, 10.0],
        q_delta: vec![1000.0, 1000.0],
    };
    let step = solve(&sys, &limits, &base, &e, &w);
    let g = sys.dense();
    let h = (g.transpose() * &g * 10.0 + DMatrix::from_diagonal_element(16, 16, 1000.0)) * 2.0;
    let f = g.transpose() * &e * 20.0;
    let (a, b) = constraints(&limits, &base);
    let (good, _) = kkt(&h, &f, &a, &b, &step.du);
    let (bad, _) = kkt(&h, &f, &a, &b, &(&step.du * 0.7));
    assert!(good < 1e-6 && bad > 1e-3, "good {good}, bad {bad}");
}
