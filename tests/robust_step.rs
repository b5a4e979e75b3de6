//! The convex robust step: closed form for Qe = qI, global optimality, stall handling.

mod common;

use common::paper_setup;
use nalgebra::DVector;
use proptest::prelude::*;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rehab_ilc::limits::InputLimits;
use rehab_ilc::model::LiftedSystem;
use rehab_ilc::plant::{nominal_first_input, LinearPlant, OperatingPoint};
use rehab_ilc::reference::paper_theta;
use rehab_ilc::solver::{
    solve_robust, NoilcProblem, RobustProblem, TrackingWeights, UncertaintyStructure,
    UncertaintyWeight,
};

fn first_cycle() -> (LiftedSystem, InputLimits, DVector<f64>, DVector<f64>) {
    let (sys, limits, r) = paper_setup();
    let u0 = nominal_first_input(
        &paper_theta(71, 0.1),
        rehab_ilc::model::FirstOrderChannel::PAPER_FLEXION,
        OperatingPoint::PAPER,
        &limits,
    );
    let e = &r - LinearPlant::mismatched(0.1).run(&u0);
    (sys, limits, u0, e)
}

/// The paper's robust step (one uncertainty block) on the given data.
fn single_block<'a>(
    system: &'a LiftedSystem,
    limits: &'a InputLimits,
    base: &'a DVector<f64>,
    error: &'a DVector<f64>,
    weights: &'a TrackingWeights,
    weight: &'a UncertaintyWeight,
) -> RobustProblem<'a> {
    RobustProblem {
        nominal: NoilcProblem {
            system,
            limits,
            base,
            error,
            weights,
        },
        weight,
        structure: UncertaintyStructure::SingleBlock,
    }
}

fn weights(q: f64) -> TrackingWeights {
    TrackingWeights {
        q_e: vec![q, q],
        q_delta: vec![1e-3, 1e-3],
    }
}

/// `t^2 + du' Qd du` with `t = sqrt(q) (||e - G du|| + ||W du||)`, from the dense G
/// (independent of the solver and of the recursion it uses). For q = 1 this is the issue's
/// `t = sqrt(q) ||e_hat|| + ||W du||`; for other q the uncertainty `v = Delta W du` is weighted
/// by Qe like the rest of the predicted error, so both norms carry `sqrt(q)`.
fn closed_form(
    sys: &LiftedSystem,
    e: &DVector<f64>,
    du: &DVector<f64>,
    q: f64,
    w: &UncertaintyWeight,
) -> f64 {
    let g = sys.dense();
    let e_hat = e - &g * du;
    let wdu = match w {
        UncertaintyWeight::ScaleModel(f) => {
            let gd = &g * du;
            DVector::from_fn(gd.len(), |i, _| gd[i] * f[i % 2])
        }
        UncertaintyWeight::ScaleIdentity(f) => DVector::from_fn(du.len(), |i, _| du[i] * f[i % 2]),
    };
    let t = q.sqrt() * (e_hat.norm() + wdu.norm());
    t * t + 1e-3 * du.norm_squared()
}

#[test]
fn robust_optimum_equals_the_closed_form_for_scalar_qe() {
    let (sys, limits, u0, e) = first_cycle();
    for q in [1.0, 0.5, 4.0] {
        for w in [
            UncertaintyWeight::ScaleModel(vec![0.3, 0.3]),
            UncertaintyWeight::ScaleModel(vec![0.2, 0.6]),
            UncertaintyWeight::ScaleIdentity(vec![0.5, 20.0]),
        ] {
            let wts = weights(q);
            let step = solve_robust(&single_block(&sys, &limits, &u0, &e, &wts, &w)).unwrap();
            let exact = closed_form(&sys, &e, &step.step.du, q, &w);
            // the solver's t^2 + du'Qd du is the worst case at its own answer
            let rel = (step.step.objective - exact).abs() / exact;
            assert!(
                rel < 1e-6,
                "q={q} {w:?}: solver {} vs closed form {exact}",
                step.step.objective
            );
            // the S-lemma evaluation agrees with the closed form
            let rel = (step.worst_case - exact).abs() / exact;
            assert!(rel < 1e-9, "worst_case_cost {} vs {exact}", step.worst_case);
            assert!(!step.stalled);
            let lambda = step.lambda.expect("finite lambda");
            assert!(
                lambda > q,
                "paper's lambda must exceed max q_e (9b), got {lambda}"
            );
        }
    }
}

#[test]
fn robust_optimum_beats_random_feasible_perturbations() {
    let (sys, limits, u0, e) = first_cycle();
    let wts = TrackingWeights {
        q_e: vec![1.0, 3.0],
        q_delta: vec![1e-3, 1e-2],
    };
    let w = UncertaintyWeight::ScaleModel(vec![0.4, 0.3]);
    let problem = single_block(&sys, &limits, &u0, &e, &wts, &w);
    let step = solve_robust(&problem).unwrap();
    let best = step.worst_case;
    let mut rng = StdRng::seed_from_u64(7);
    for i in 0..4000 {
        let scale = [1e-4, 1e-3, 1e-2, 1e-1][i % 4];
        let delta = DVector::from_fn(u0.len(), |k, _| {
            let range = if k % 2 == 0 { 5.0 } else { 0.145 };
            scale * range * rng.random_range(-1.0..1.0)
        });
        // clamping keeps the perturbed input feasible (and is itself a perturbation)
        let mut u = &u0 + &step.step.du + delta;
        limits.clamp_forward(&mut u);
        limits.check(&u).unwrap();
        let du = u - &u0;
        let cost = problem.worst_case_cost(&du);
        assert!(
            cost >= best * (1.0 - 1e-9),
            "perturbation {i} improved {best} to {cost}"
        );
    }
}

#[test]
fn worst_case_cost_matches_sampled_worst_directions() {
    // max over ||v|| <= ||W du|| of ||e_hat - v||^2_Qe, with unequal weights: no sampled v
    // exceeds it, and the best sampled v comes close.
    let (sys, limits, u0, e) = first_cycle();
    let wts = TrackingWeights {
        q_e: vec![1.0, 5.0],
        q_delta: vec![0.0, 0.0],
    };
    let du = DVector::from_fn(142, |i, _| if i % 2 == 0 { 0.5 } else { -0.01 });
    let w = UncertaintyWeight::ScaleModel(vec![0.3, 0.3]);
    let value = single_block(&sys, &limits, &u0, &e, &wts, &w).worst_case_cost(&du);
    let e_hat = &e - sys.apply(&du);
    let rho = w.apply(&sys, &du).norm();
    let q = |i: usize| if i % 2 == 0 { 1.0 } else { 5.0 };
    let cost =
        |v: &DVector<f64>| -> f64 { (0..v.len()).map(|i| q(i) * (e_hat[i] - v[i]).powi(2)).sum() };
    let mut rng = StdRng::seed_from_u64(7);
    let mut best = 0.0_f64;
    for _ in 0..2000 {
        // candidate: v = -rho * unit(Q-weighted e_hat + noise)
        let dir = DVector::from_fn(142, |i, _| -q(i) * e_hat[i] + rng.random_range(-1.0..1.0));
        let v = dir.normalize() * rho;
        let c = cost(&v);
        assert!(
            c <= value * (1.0 + 1e-9),
            "sampled {c} exceeds the maximum {value}"
        );
        best = best.max(c);
    }
    assert!(best > value * 0.98, "sampled best {best} far below {value}");
}

#[test]
fn a_bound_larger_than_the_model_stalls_cleanly() {
    let (sys, limits, u0, e) = first_cycle();
    let (wts, w) = (weights(1.0), UncertaintyWeight::ScaleModel(vec![1.5, 1.5]));
    let step = solve_robust(&single_block(&sys, &limits, &u0, &e, &wts, &w)).unwrap();
    assert!(step.stalled);
    assert_eq!(step.lambda, None);
    assert!(step.step.du.iter().all(|&v| v == 0.0));
    assert!((step.worst_case - e.norm_squared()).abs() < 1e-9 * e.norm_squared());
}

#[test]
fn a_converged_error_stalls_without_solver_failure() {
    let (sys, limits, u0, _) = first_cycle();
    let e = DVector::zeros(142);
    let (wts, w) = (weights(1.0), UncertaintyWeight::ScaleModel(vec![0.2, 0.2]));
    let step = solve_robust(&single_block(&sys, &limits, &u0, &e, &wts, &w)).unwrap();
    assert!(step.stalled);
    assert_eq!(step.worst_case, 0.0);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    #[test]
    fn solver_objective_is_the_worst_case_at_its_answer(
        seed in 0u64..1000, w in 0.05f64..0.9, q in 0.5f64..5.0
    ) {
        let (sys, limits, u0, e0) = first_cycle();
        let mut rng = StdRng::seed_from_u64(seed);
        let e = DVector::from_fn(142, |i, _| e0[i] * rng.random_range(0.2..1.5) + rng.random_range(-1.0..1.0));
        let wt = UncertaintyWeight::ScaleModel(vec![w, w]);
        let wts = weights(q);
        let step = solve_robust(&single_block(&sys, &limits, &u0, &e, &wts, &wt)).unwrap();
        let exact = closed_form(&sys, &e, &step.step.du, q, &wt);
        prop_assert!((step.worst_case - exact).abs() <= 1e-9 * exact.max(1.0));
        if !step.stalled {
            prop_assert!((step.step.objective - exact).abs() <= 1e-5 * exact.max(1.0));
        }
    }
}

/// Structured worst case: `sum_c q_c (||e_hat_c|| + ||(W du)_c||)^2 + du'Qd du` from the dense G.
fn structured_closed_form(
    sys: &LiftedSystem,
    e: &DVector<f64>,
    du: &DVector<f64>,
    q: [f64; 2],
    w: [f64; 2],
) -> f64 {
    let g = sys.dense();
    let gd = &g * du;
    let mut total = 1e-3 * du.norm_squared();
    for c in 0..2 {
        let e_hat: f64 = (0..71)
            .map(|k| (e[2 * k + c] - gd[2 * k + c]).powi(2))
            .sum::<f64>()
            .sqrt();
        let wdu: f64 = (0..71)
            .map(|k| (w[c] * gd[2 * k + c]).powi(2))
            .sum::<f64>()
            .sqrt();
        total += q[c] * (e_hat + wdu).powi(2);
    }
    total
}

#[test]
fn structured_robust_step_is_the_per_channel_optimum() {
    let (sys, limits, u0, e) = first_cycle();
    let (q, wf) = ([1.0, 2.0], [0.3, 0.5]);
    let wts = TrackingWeights {
        q_e: q.to_vec(),
        q_delta: vec![1e-3, 1e-3],
    };
    let w = UncertaintyWeight::ScaleModel(wf.to_vec());
    let single = single_block(&sys, &limits, &u0, &e, &wts, &w);
    let step = solve_robust(&RobustProblem {
        structure: UncertaintyStructure::PerChannel,
        ..single
    })
    .unwrap();
    let best = structured_closed_form(&sys, &e, &step.step.du, q, wf);
    assert!(
        (step.worst_case - best).abs() < 1e-9 * best,
        "{} vs {best}",
        step.worst_case
    );
    // never worse than the single-block optimum measured by the structured cost
    let single = solve_robust(&single).unwrap();
    assert!(best <= structured_closed_form(&sys, &e, &single.step.du, q, wf) * (1.0 + 1e-9));
    let mut rng = StdRng::seed_from_u64(11);
    for i in 0..1000 {
        let scale = [1e-4, 1e-3, 1e-2][i % 3];
        let delta = DVector::from_fn(142, |k, _| {
            scale * if k % 2 == 0 { 5.0 } else { 0.145 } * rng.random_range(-1.0..1.0)
        });
        let mut u = &u0 + &step.step.du + delta;
        limits.clamp_forward(&mut u);
        let cost = structured_closed_form(&sys, &e, &(u - &u0), q, wf);
        assert!(
            cost >= best * (1.0 - 1e-9),
            "perturbation {i}: {cost} < {best}"
        );
    }
}
