//! The initial state and the last input sample of every law (issue #12, items 2 and 3).
//!
//! - Initial state: the plant starts each cycle at rest at u(0), and so does the lifted model
//!   (`docs/conventions.md` section 3); a learned u(0) then does not overshoot at samples 0-1.
//! - Last sample: every law's next input holds its last sample, `u(N) = u(N-1)`, so there is no
//!   step at the end of a cycle, and the transfer to the next cycle's start stays within what
//!   the robot may move between cycles (`start_transfer_samples` at the rate bound,
//!   `proto/README.md`).

mod common;

use nalgebra::DVector;
use proptest::prelude::*;
use rehab_ilc::law::{CycleRecord, LawConfig, LawName, StepContext};
use rehab_ilc::limits::InputLimits;
use rehab_ilc::plant::{KneeType, SimulationOptions};
use rehab_ilc::signal::deinterleave;
use rehab_ilc::station::SafetySpec;
use rehab_ilc::study::{simulate, StudyResult};

/// Samples in the last second of a cycle (Ts = 0.1 s).
const LAST_SECOND: usize = 10;

/// Per channel: `|u(N) - u(N-1)|` and the largest `|u(k) - u(k-1)|` over the last second
/// before it, `k = N-10 .. N-1`.
fn end_steps(input: &DVector<f64>) -> Vec<(f64, f64)> {
    deinterleave(input, 2)
        .iter()
        .map(|u| {
            let n = u.len() - 1;
            let inside = (n - LAST_SECOND..n)
                .map(|k| (u[k] - u[k - 1]).abs())
                .fold(0.0, f64::max);
            ((u[n] - u[n - 1]).abs(), inside)
        })
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(6))]
    /// Over converged cycles (the paper's criterion: alpha changes by less than 0.01 deg RMS to
    /// the next cycle) of every law on any knee and seed: no step at the end of a cycle larger
    /// than one inside its last second, and a move from a cycle's end to the next cycle's start
    /// within the station's transfer (`start_transfer_samples` samples at the rate bound (9e)).
    #[test]
    fn converged_cycles_end_as_smoothly_as_their_last_second(
        seed in 0u64..1000, knee in 0usize..3,
    ) {
        let knee = [KneeType::Varus, KneeType::Normal, KneeType::Valgus][knee];
        let opts = SimulationOptions { seed, ..SimulationOptions::default() };
        for name in LawName::ALL {
            let run = simulate(&LawConfig::paper(name), knee, 25, opts).unwrap();
            let converged: Vec<_> = run.windows(2).filter(|w| w[0].rms_alpha_change < 0.01).collect();
            prop_assert!(!converged.is_empty(), "{name} {knee:?}: {} converged cycles", converged.len());
            for w in converged {
                let (this, next) = (&w[0].input, &w[1].input);
                let ends = end_steps(this);
                for (c, &(last, inside)) in ends.iter().enumerate() {
                    prop_assert!(last <= inside, "{name} {knee:?} cycle {}: channel {c} ends with a step {last} > {inside}", w[0].cycle);
                    let n = this.len() / 2 - 1;
                    let transfer = (next[c] - this[2 * n + c]).abs();
                    let reach = InputLimits::paper().channels()[c].rate * SafetySpec::default().start_transfer_samples as f64;
                    prop_assert!(transfer <= reach, "{name} {knee:?} cycle {}: channel {c} jumps {transfer} to the next start", w[0].cycle);
                }
            }
        }
    }

    /// Whatever the base and the error, every law's next input holds its last sample exactly
    /// and respects the limits.
    #[test]
    fn every_law_holds_the_last_sample(
        amp in prop::collection::vec(-6.0f64..6.0, 12),
        end in (-0.3f64..0.3, -0.02f64..0.02),
        two in any::<bool>(),
    ) {
        let (system, limits, reference) = common::paper_setup();
        let mut base = rehab_ilc::study::first_input(71, 0.1, &limits);
        // a base that does not hold its last sample (e.g. a robot's recorded input)
        base[140] = (base[138] + end.0).clamp(-2.5, 2.5);
        base[141] = (base[139] + end.1).clamp(0.655, 0.8);
        limits.check(&base).unwrap();
        let output = DVector::from_fn(142, |i, _| reference[i] + amp[i % amp.len()] * (i as f64 * 0.07).sin());
        let mut history = vec![CycleRecord { input: base.clone(), output: output.clone(), samples_run: None, force: None }];
        if two {
            history.insert(0, CycleRecord { input: base.clone() * 0.999 + DVector::from_element(142, 0.0007), output: &output * 1.01, samples_run: None, force: None });
            if limits.check(&history[0].input).is_err() { history.remove(0); }
        }
        for name in LawName::ALL {
            let mut law = LawConfig::paper(name).build();
            let ctx = StepContext { system: &system, limits: &limits, reference: &reference, history: &history };
            let u = law.next_input(&ctx).unwrap().input;
            limits.check(&u).unwrap();
            prop_assert_eq!(u[140], u[138], "{} alpha", name);
            prop_assert_eq!(u[141], u[139], "{} y", name);
        }
    }
}

#[test]
fn the_first_learned_cycle_does_not_overshoot_at_its_first_samples() {
    // before the initial state was modelled, every optimising law's second cycle peaked at
    // samples 0-1 (AOILC: 3.1 Nm there against 1.05 Nm in the rest of the cycle)
    for name in LawName::ALL {
        let run = simulate(
            &LawConfig::paper(name),
            KneeType::Normal,
            2,
            SimulationOptions::exact(),
        )
        .unwrap();
        let m = &deinterleave(&run[1].output, 2)[0];
        let start = m[0].abs().max(m[1].abs());
        let rest = m[2..].iter().fold(0.0_f64, |a, v| a.max(v.abs()));
        assert!(
            start <= rest,
            "{name}: |M| {start} at samples 0-1, {rest} after"
        );
    }
}

#[test]
fn aoilc_meets_the_moment_criterion_after_two_iterations_on_the_normal_knee() {
    // measured: cycle 3 for seeds 0-4 and without noise, as the paper reports (after 2
    // iterations). Before the initial state was modelled, AOILC needed 4 cycles on the
    // paper-calibrated knee of the time, and 2 after it (`docs/reproduction.md`); the OpenSim
    // knee's moment gain is 0.72x the model's.
    for opts in [SimulationOptions::exact()]
        .into_iter()
        .chain((0..5).map(|seed| SimulationOptions {
            seed,
            ..SimulationOptions::default()
        }))
    {
        let run = simulate(&LawConfig::paper(LawName::Aoilc), KneeType::Normal, 6, opts).unwrap();
        assert_eq!(
            StudyResult::cycles_to_moment(&run),
            Some(3),
            "seed {}",
            opts.seed
        );
    }
}
