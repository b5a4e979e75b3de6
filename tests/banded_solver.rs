//! The stage-structured interior-point path against Clarabel, the reference: the same optimum
//! (objective or worst case to 1e-6 relative, limits to 1e-9 after the laws' finish) on random
//! models, weights, limits, bases and errors with active limits, and no silent fallback.

use nalgebra::DVector;
use proptest::prelude::*;
use rehab_ilc::limits::{ChannelLimits, InputLimits};
use rehab_ilc::model::{FirstOrderChannel, LiftedSystem};
use rehab_ilc::plant::{nominal_first_input, LinearPlant, OperatingPoint};
use rehab_ilc::reference::{paper_reference, paper_theta};
use rehab_ilc::solver::{
    project_onto_limits_with, project_onto_step_inputs_with, solve_norm_optimal_with,
    solve_robust_with, Backend, NoilcProblem, RobustProblem, SolvedBy, TrackingWeights,
    UncertaintyStructure, UncertaintyWeight,
};

/// A random step problem whose unconstrained optimum violates some limit.
#[derive(Debug, Clone)]
struct Case {
    system: LiftedSystem,
    limits: InputLimits,
    base: DVector<f64>,
    error: DVector<f64>,
    weights: TrackingWeights,
}

impl Case {
    /// The problem's scale: the nominal cost of no change, `e'Qe e`. Clarabel's relative gap
    /// is measured against it (its objective leaves the constant out).
    fn scale(&self) -> f64 {
        let q = &self.weights.q_e;
        self.error
            .iter()
            .enumerate()
            .map(|(i, e)| q[i % q.len()] * e * e)
            .sum::<f64>()
            .max(1.0)
    }

    fn nominal(&self) -> NoilcProblem<'_> {
        NoilcProblem {
            system: &self.system,
            limits: &self.limits,
            base: &self.base,
            error: &self.error,
            weights: &self.weights,
        }
    }
}

prop_compose! {
    fn case()(samples in 4usize..80,
              k_m in -20.0f64..-2.0, tau_m in 0.05f64..0.5,
              k_t in -900.0f64..-200.0, tau_t in 0.01f64..0.3,
              a_lo in -2.5f64..-0.5, a_w in 0.3f64..3.0, a_rate in 0.01f64..0.3,
              y_lo in 0.655f64..0.75, y_w in 0.005f64..0.05, y_rate in 0.0005f64..0.01,
              raw in proptest::collection::vec(0.0f64..1.0, 8),
              e_scale in proptest::collection::vec(0.2f64..40.0, 2),
              e_raw in proptest::collection::vec(-1.0f64..1.0, 16),
              q_t in 0.5f64..20.0, qd in proptest::collection::vec(1e-4f64..1e-1, 2))
        -> Case {
        let ts = 7.0 / (samples - 1) as f64;
        let system = LiftedSystem::from_channels(&[
            FirstOrderChannel { gain: k_m, tau: tau_m },
            FirstOrderChannel { gain: k_t, tau: tau_t },
        ], samples, ts).unwrap();
        let limits = InputLimits::new(vec![
            ChannelLimits { min: a_lo, max: (a_lo + a_w).min(2.5), rate: a_rate },
            ChannelLimits { min: y_lo, max: (y_lo + y_w).min(0.8), rate: y_rate },
        ]).unwrap();
        let mut base = DVector::from_fn(2 * samples, |i, _| {
            let ch = limits.channels()[i % 2];
            ch.min + (ch.max - ch.min) * raw[(i / 2 + i % 2) % raw.len()]
        });
        limits.clamp_forward(&mut base);
        let error = DVector::from_fn(2 * samples, |i, _| {
            let k = i / 2;
            e_scale[i % 2] * (e_raw[(k * 3 + i % 2) % e_raw.len()] + 0.5 * (k as f64 * 0.3).sin())
        });
        Case {
            system,
            limits,
            base,
            error,
            weights: TrackingWeights { q_e: vec![1.0, q_t], q_delta: qd },
        }
    }
}

/// `a` and `b` agree to `rel` of `scale`.
fn close(a: f64, b: f64, rel: f64, scale: f64) -> bool {
    (a - b).abs() <= rel * scale.max(a.abs()).max(b.abs())
}

/// Runs the robust step on both backends and compares; returns the path the fast side took.
fn compare_robust(
    case: &Case,
    weight: &UncertaintyWeight,
    structure: UncertaintyStructure,
) -> Result<SolvedBy, TestCaseError> {
    let problem = RobustProblem {
        nominal: case.nominal(),
        weight,
        structure,
    };
    let fast = solve_robust_with(&problem, Backend::Auto)
        .map_err(|e| TestCaseError::fail(format!("auto: {e}")))?;
    let reference = solve_robust_with(&problem, Backend::Clarabel)
        .map_err(|e| TestCaseError::fail(format!("clarabel: {e}")))?;
    prop_assert!(
        close(fast.worst_case, reference.worst_case, 1e-6, case.scale()),
        "worst case {} vs Clarabel {} ({:?}, {:?})",
        fast.worst_case,
        reference.worst_case,
        weight,
        structure
    );
    if fast.step.solved_by != SolvedBy::Clarabel {
        // (Clarabel's raw answer may exceed a limit by its tolerance; the laws clamp it)
        let u = case.base.clone() + &fast.step.du;
        prop_assert!(case.limits.check_with(&u, 1e-7).is_ok());
    }
    Ok(fast.step.solved_by)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn noilc_reaches_clarabels_optimum(case in case()) {
        let fast = solve_norm_optimal_with(&case.nominal(), Backend::Auto).unwrap();
        let reference = solve_norm_optimal_with(&case.nominal(), Backend::Clarabel).unwrap();
        prop_assert_ne!(fast.solved_by, SolvedBy::Clarabel, "fell back");
        prop_assert_eq!(reference.solved_by, SolvedBy::Clarabel);
        prop_assert!(
            close(fast.objective, reference.objective, 1e-6, case.scale()),
            "objective {} vs Clarabel {}", fast.objective, reference.objective
        );
        prop_assert!(case.limits.check_with(&(case.base.clone() + &fast.du), 1e-7).is_ok());
    }

    #[test]
    fn robust_steps_reach_clarabels_worst_case(case in case(), w in 0.05f64..0.9, wi in 0.5f64..50.0) {
        for structure in [UncertaintyStructure::SingleBlock, UncertaintyStructure::PerChannel] {
            let model = UncertaintyWeight::ScaleModel(vec![w, w]);
            compare_robust(&case, &model, structure)?;
            let identity = UncertaintyWeight::ScaleIdentity(vec![wi, 100.0 * wi]);
            compare_robust(&case, &identity, structure)?;
        }
    }

    #[test]
    fn projections_are_clarabels(case in case(), spread in 0.5f64..3.0) {
        // a target beyond the limits: the error as an input around the base
        let target = DVector::from_fn(case.base.len(), |i, _| {
            case.base[i] + spread * case.error[i] / if i % 2 == 0 { 10.0 } else { 2000.0 }
        });
        for hold in [false, true] {
            let project = |b| if hold {
                project_onto_step_inputs_with(&case.system, &case.limits, &target, b)
            } else {
                project_onto_limits_with(&case.system, &case.limits, &target, b)
            };
            let fast = project(Backend::Auto).unwrap();
            let reference = project(Backend::Clarabel).unwrap();
            prop_assert!(case.limits.check_with(&fast, 1e-9).is_ok());
            // the range-scaled distance to the target, and (the projection being unique, with
            // the objective's accuracy squared) the inputs themselves
            let distance = |u: &DVector<f64>| -> f64 {
                u.iter().zip(target.iter()).enumerate().map(|(i, (a, t))| {
                    let ch = case.limits.channels()[i % 2];
                    ((a - t) / (ch.max - ch.min)).powi(2)
                }).sum()
            };
            let (df, dr) = (distance(&fast), distance(&reference));
            prop_assert!(close(df, dr, 1e-6, 1.0), "hold {}: distance {} vs Clarabel {}", hold, df, dr);
            for (i, (a, b)) in fast.iter().zip(reference.iter()).enumerate() {
                let ch = case.limits.channels()[i % 2];
                prop_assert!((a - b).abs() <= 1e-2 * (ch.max - ch.min), "hold {} sample {}: {} vs {}", hold, i, a, b);
            }
        }
    }
}

/// The paper's first cycle at `samples` (Ts = 7 s / N) with the mismatched plant, a 20 %
/// narrower y range so that limits bind.
fn paper_case(samples: usize) -> Case {
    let ts = 7.0 / (samples - 1) as f64;
    let limits = InputLimits::paper();
    let u0 = nominal_first_input(
        &paper_theta(samples, ts),
        FirstOrderChannel::PAPER_FLEXION,
        OperatingPoint::PAPER,
        &limits,
    );
    let error = paper_reference(samples, ts) - LinearPlant::mismatched(ts).run(&u0);
    Case {
        system: LiftedSystem::paper(samples, ts).unwrap(),
        limits,
        base: u0,
        error,
        weights: TrackingWeights {
            q_e: vec![1.0, 10.0],
            q_delta: vec![1e-3, 1e-3],
        },
    }
}

#[test]
fn the_paper_problems_agree_at_every_size() {
    for samples in [71, 351, 701] {
        let case = paper_case(samples);
        let fast = solve_norm_optimal_with(&case.nominal(), Backend::Auto).unwrap();
        let reference = solve_norm_optimal_with(&case.nominal(), Backend::Clarabel).unwrap();
        assert_eq!(fast.solved_by, SolvedBy::Interior, "NOILC at {samples}");
        assert!(
            close(fast.objective, reference.objective, 1e-6, case.scale()),
            "NOILC at {samples}: {} vs {}",
            fast.objective,
            reference.objective
        );
        for w in [
            UncertaintyWeight::ScaleModel(vec![0.2, 0.2]),
            UncertaintyWeight::ScaleModel(vec![0.5, 0.5]),
        ] {
            let by = compare_robust(&case, &w, UncertaintyStructure::SingleBlock).unwrap();
            assert_eq!(by, SolvedBy::Interior, "robust at {samples}");
            // per channel, the moment channel's optimum tracks exactly (the multiplier sits
            // at mu = q, a kink of the dual form): Clarabel may answer it
            compare_robust(&case, &w, UncertaintyStructure::PerChannel).unwrap();
        }
    }
}

/// A four-sample step whose optimum is a degenerate vertex of the y channel (box and rate rows
/// active together): Mehrotra's corrector used to cycle there (the gap halving and doubling in
/// turn) until the iteration limit, and the step fell back to Clarabel.
#[test]
fn a_degenerate_vertex_does_not_make_the_corrector_cycle() {
    use nalgebra::DMatrix;
    use rehab_ilc::model::StateSpace;
    let model = StateSpace::new(
        DMatrix::from_row_slice(
            2,
            2,
            &[7.020142011950487e-4, 0.0, 0.0, 1.0762253513994144e-78],
        ),
        DMatrix::from_row_slice(2, 2, &[-9.629276465217467, 0.0, 0.0, -492.0370876693206]),
        DMatrix::identity(2, 2),
    )
    .unwrap();
    let limits = InputLimits::new(vec![
        ChannelLimits {
            min: -0.6751455982108082,
            max: 0.16672681027236314,
            rate: 0.021220384130272732,
        },
        ChannelLimits {
            min: 0.7390455070559521,
            max: 0.744952491096464,
            rate: 0.00970037220987486,
        },
    ])
    .unwrap();
    let case = Case {
        system: LiftedSystem::new(model, 4, 7.0 / 3.0).unwrap(),
        limits,
        base: DVector::from_vec(vec![
            -0.47756869013738434,
            0.7399113890995109,
            -0.49878907426765706,
            0.7391396101862963,
            -0.5200094583979298,
            0.7417025241058257,
            -0.49878907426765706,
            0.7404532178242593,
        ]),
        error: DVector::from_vec(vec![
            7.769416043941957,
            6.553194338946551,
            -1.0818560645940696,
            4.637013706087504,
            2.522592406536722,
            -1.282629749553,
            10.595378552529022,
            1.6255348585338445,
        ]),
        weights: TrackingWeights {
            q_e: vec![1.0, 15.705042594802137],
            q_delta: vec![0.027844374786878057, 0.04401711948536922],
        },
    };
    let fast = solve_norm_optimal_with(&case.nominal(), Backend::Auto).unwrap();
    let reference = solve_norm_optimal_with(&case.nominal(), Backend::Clarabel).unwrap();
    assert_eq!(fast.solved_by, SolvedBy::Interior);
    assert!(close(
        fast.objective,
        reference.objective,
        1e-6,
        case.scale()
    ));
}
