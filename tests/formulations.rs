//! The two parameterisations of a step program (model recursion for general MIMO models,
//! output changes for decoupled first-order channels) and the unconstrained fast path reach the
//! same optimum.

mod common;

use nalgebra::{DMatrix, DVector};
use rehab_ilc::limits::{ChannelLimits, InputLimits};
use rehab_ilc::model::{LiftedSystem, StateSpace};
use rehab_ilc::plant::{nominal_first_input, LinearPlant, OperatingPoint};
use rehab_ilc::reference::paper_theta;
use rehab_ilc::solver::{
    solve_norm_optimal, solve_robust, NoilcProblem, RobustProblem, TrackingWeights,
    UncertaintyStructure, UncertaintyWeight,
};

/// The paper's model written with `C = 2 I` and `B / 2`: the same G, but not in the
/// decoupled form, so the solver takes the recursion path.
fn paper_in_disguise() -> LiftedSystem {
    let paper = LiftedSystem::paper(71, 0.1).unwrap();
    let m = paper.model();
    let ss = StateSpace::new(m.a.clone(), &m.b * 0.5, DMatrix::identity(2, 2) * 2.0).unwrap();
    let sys = LiftedSystem::new(ss, 71, 0.1).unwrap();
    assert!(sys.decoupled_channels().is_none());
    assert!((sys.dense() - paper.dense()).amax() < 1e-12);
    sys
}

fn problems() -> Vec<(InputLimits, DVector<f64>, DVector<f64>)> {
    let r = rehab_ilc::reference::paper_reference(71, 0.1);
    let plant = LinearPlant::mismatched(0.1);
    let mut out = Vec::new();
    for alpha_max in [2.5, 0.6] {
        let limits = InputLimits::new(vec![
            ChannelLimits {
                min: -alpha_max,
                max: alpha_max,
                rate: 0.3,
            },
            ChannelLimits {
                min: 0.655,
                max: 0.8,
                rate: 0.02,
            },
        ])
        .unwrap();
        let u0 = nominal_first_input(
            &paper_theta(71, 0.1),
            rehab_ilc::model::FirstOrderChannel::PAPER_FLEXION,
            OperatingPoint::PAPER,
            &limits,
        );
        let e = &r - plant.run(&u0);
        out.push((limits.clone(), u0.clone(), e.clone()));
        // a small error that the unconstrained optimum can follow without touching a limit
        let mut base = u0.clone();
        for k in 0..71 {
            base[2 * k + 1] = 0.74;
        }
        out.push((limits, base, e * 0.01));
    }
    out
}

#[test]
fn noilc_optimum_is_the_same_in_both_parameterisations() {
    let fast = LiftedSystem::paper(71, 0.1).unwrap();
    let general = paper_in_disguise();
    let w = TrackingWeights {
        q_e: vec![10.0, 10.0],
        q_delta: vec![1000.0, 1000.0],
    };
    for (limits, base, e) in problems() {
        let problem = |system| NoilcProblem {
            system,
            limits: &limits,
            base: &base,
            error: &e,
            weights: &w,
        };
        let a = solve_norm_optimal(&problem(&fast)).unwrap();
        let b = solve_norm_optimal(&problem(&general)).unwrap();
        let rel = (a.objective - b.objective).abs() / b.objective;
        assert!(rel < 1e-7, "objectives {} vs {}", a.objective, b.objective);
    }
}

#[test]
fn robust_optimum_is_the_same_in_both_parameterisations() {
    let fast = LiftedSystem::paper(71, 0.1).unwrap();
    let general = paper_in_disguise();
    let mut fast_paths = 0;
    for (q_theta, (limits, base, e)) in [1.0, 2.0]
        .into_iter()
        .flat_map(|q| problems().into_iter().map(move |p| (q, p)))
    {
        let w = TrackingWeights {
            q_e: vec![1.0, q_theta],
            q_delta: vec![1e-3, 1e-3],
        };
        for unc in [
            UncertaintyWeight::ScaleModel(vec![0.3, 0.4]),
            UncertaintyWeight::ScaleIdentity(vec![2.0, 50.0]),
        ] {
            let problem = |system| RobustProblem {
                nominal: NoilcProblem {
                    system,
                    limits: &limits,
                    base: &base,
                    error: &e,
                    weights: &w,
                },
                weight: &unc,
                structure: UncertaintyStructure::SingleBlock,
            };
            let a = solve_robust(&problem(&fast)).unwrap();
            let b = solve_robust(&problem(&general)).unwrap();
            let rel = (a.worst_case - b.worst_case).abs() / b.worst_case;
            assert!(
                rel < 1e-7,
                "{unc:?}: worst cases {} vs {}",
                a.worst_case,
                b.worst_case
            );
            if a.step.iterations == 0 {
                fast_paths += 1;
            }
        }
    }
    // with equal error weights the small-error problems are answered by the tridiagonal path
    // (with unequal weights their optimum lies at lambda -> max q_e, left to Clarabel)
    assert!(fast_paths >= 2, "fast path used {fast_paths} times");
}
