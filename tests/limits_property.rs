//! Every law's output respects the input bounds (9d) and per-sample rate bounds (9e) to 1e-9,
//! for random errors, histories and limits.

use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;
use rehab_ilc::law::{CycleRecord, LawConfig, LawName, StepContext};
use rehab_ilc::limits::{ChannelLimits, InputLimits};
use rehab_ilc::model::{LiftedSystem, StateSpace};
use rehab_ilc::reference::paper_reference;

const KINDS: [LawName; 6] = LawName::ALL;

prop_compose! {
    /// Limits inside the device's hard limits, as a therapist might set them.
    fn limits()(a_lo in -2.5f64..0.0, a_w in 0.05f64..2.5, a_rate in 0.005f64..0.3,
                y_lo in 0.655f64..0.75, y_w in 0.005f64..0.05, y_rate in 0.0005f64..0.02)
        -> InputLimits {
        InputLimits::new(vec![
            ChannelLimits { min: a_lo, max: (a_lo + a_w).min(2.5), rate: a_rate },
            ChannelLimits { min: y_lo, max: (y_lo + y_w).min(0.8), rate: y_rate },
        ]).unwrap()
    }
}

/// A random input walk clamped into the limits (a feasible applied input).
fn feasible(limits: &InputLimits, raw: &[f64], samples: usize) -> DVector<f64> {
    let mut u = DVector::from_fn(2 * samples, |i, _| {
        let ch = limits.channels()[i % 2];
        ch.min + (ch.max - ch.min) * raw[i % raw.len()]
    });
    limits.clamp_forward(&mut u);
    u
}

fn check_all_laws(
    system: &LiftedSystem,
    limits: &InputLimits,
    history: &[CycleRecord],
) -> Result<(), TestCaseError> {
    let r = paper_reference(system.samples(), system.ts());
    for kind in KINDS {
        let ctx = StepContext {
            system,
            limits,
            reference: &r,
            history,
        };
        let out = LawConfig::paper(kind).build().next_input(&ctx);
        let out = out.map_err(|e| TestCaseError::fail(format!("{kind:?}: {e}")))?;
        prop_assert_eq!(out.input.len(), 2 * system.samples());
        if let Err(e) = limits.check_with(&out.input, 1e-9) {
            return Err(TestCaseError::fail(format!("{kind:?}: {e}")));
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn every_law_respects_the_limits(
        samples in 3usize..60,
        lim in limits(),
        cycles in 1usize..4,
        raw_u in prop::collection::vec(0.0f64..1.0, 37),
        raw_y in prop::collection::vec(-30.0f64..30.0, 41),
        bias in -80.0f64..10.0,
    ) {
        let system = LiftedSystem::paper(samples, 7.0 / (samples - 1) as f64).unwrap();
        let history: Vec<CycleRecord> = (0..cycles).map(|j| CycleRecord {
            input: feasible(&lim, &raw_u[j..], samples),
            output: DVector::from_fn(2 * samples, |i, _| {
                raw_y[(i + 3 * j) % raw_y.len()] + if i % 2 == 1 { bias } else { 0.0 }
            }),
            samples_run: None,
            force: None,
        }).collect();
        check_all_laws(&system, &lim, &history)?;
    }

    #[test]
    fn every_law_respects_the_limits_on_a_coupled_mimo_model(
        samples in 3usize..30,
        lim in limits(),
        raw_u in prop::collection::vec(0.0f64..1.0, 23),
        raw_y in prop::collection::vec(-10.0f64..10.0, 29),
    ) {
        // three states, both inputs reach both outputs
        let a = DMatrix::from_row_slice(3, 3, &[0.5, 0.1, 0.0, 0.0, 0.3, 0.0, 0.05, 0.0, 0.2]);
        let b = DMatrix::from_row_slice(3, 2, &[-4.0, 0.0, 0.0, -200.0, 1.0, -50.0]);
        let c = DMatrix::from_row_slice(2, 3, &[1.0, 0.0, 0.5, 0.2, 1.0, 0.0]);
        let system = LiftedSystem::new(StateSpace::new(a, b, c).unwrap(), samples, 0.1).unwrap();
        let history: Vec<CycleRecord> = (0..2).map(|j| CycleRecord {
            input: feasible(&lim, &raw_u[j..], samples),
            output: DVector::from_fn(2 * samples, |i, _| raw_y[(i + j) % raw_y.len()]),
            samples_run: None,
            force: None,
        }).collect();
        check_all_laws(&system, &lim, &history)?;
    }
}

#[test]
fn an_applied_input_outside_the_limits_is_refused() {
    let system = LiftedSystem::paper(10, 0.1).unwrap();
    let limits = InputLimits::paper();
    let r = paper_reference(10, 0.1);
    let mut input = DVector::from_fn(20, |i, _| if i % 2 == 0 { 0.0 } else { 0.7 });
    input[6] = 3.0; // alpha(3) above 2.5 deg
    let history = [CycleRecord {
        input,
        output: DVector::zeros(20),
        samples_run: None,
        force: None,
    }];
    for kind in KINDS {
        let ctx = StepContext {
            system: &system,
            limits: &limits,
            reference: &r,
            history: &history,
        };
        let err = LawConfig::paper(kind).build().next_input(&ctx).unwrap_err();
        assert!(err.to_string().contains("alpha[3]"), "{kind:?}: {err}");
    }
}
