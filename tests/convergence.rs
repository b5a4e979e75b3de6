//! Closed-loop learning on a deliberately mismatched linear plant: gains 0.7x (moment) and
//! 1.3x (flexion) the model, and a constant 8 Nm moment offset the model does not know.

mod common;

use common::closed_loop;
use rehab_ilc::law::{LawConfig, LawName, StepStatus};
use rehab_ilc::signal::channel_max_abs;
use rehab_ilc::solver::{TrackingWeights, UncertaintyWeight};

const CYCLES: usize = 20;

fn max_abs_m(c: &common::Cycle) -> f64 {
    channel_max_abs(&c.error, 2, 0)
}

/// First cycle (1-based) whose max |M| is below 1 Nm.
fn cycles_to_moment_criterion(run: &[common::Cycle]) -> Option<usize> {
    run.iter().position(|c| max_abs_m(c) < 1.0).map(|i| i + 1)
}

fn assert_monotone(run: &[common::Cycle], law: &str) {
    for w in run.windows(2) {
        let (a, b) = (w[0].error.norm(), w[1].error.norm());
        assert!(
            b <= a * (1.0 + 1e-9) + 1e-9,
            "{law}: tracking-error norm rose from {a} to {b}"
        );
    }
}

#[test]
fn first_cycle_matches_the_set_up() {
    let run = closed_loop(&LawConfig::paper(LawName::Noilc), 1);
    // the 8 Nm offset is the whole first-cycle moment (alpha = 0)
    assert!((max_abs_m(&run[0]) - 8.0).abs() < 1e-9);
}

#[test]
fn noilc_error_never_grows_and_meets_the_moment_criterion_by_cycle_15() {
    let run = closed_loop(&LawConfig::paper(LawName::Noilc), CYCLES);
    assert_monotone(&run, "noilc");
    let n = cycles_to_moment_criterion(&run).expect("noilc never met max|M| < 1 Nm");
    assert!(n <= 15, "noilc needed {n} cycles");
    // eta = 0.7 with q_delta = 1000 learns slowly: not before cycle 10
    assert!(n >= 10, "noilc met the criterion suspiciously early ({n})");
}

#[test]
fn aoilc_error_never_grows_and_meets_the_moment_criterion_by_cycle_3() {
    let run = closed_loop(&LawConfig::paper(LawName::Aoilc), CYCLES);
    assert_monotone(&run, "aoilc");
    let n = cycles_to_moment_criterion(&run).expect("aoilc never met max|M| < 1 Nm");
    assert!(n <= 3, "aoilc needed {n} cycles");
    // the identified W bounds the true 30 % gain error with the 1.2 safety factor
    let w = run[5].outcome.diagnostics.uncertainty.clone().unwrap();
    for wc in w {
        assert!(
            (wc - 0.36).abs() < 0.01,
            "identified w = {wc}, expected 1.2 * 0.3"
        );
    }
}

#[test]
fn roilc_with_a_valid_bound_converges_like_aoilc() {
    let run = closed_loop(&LawConfig::paper(LawName::Roilc), CYCLES);
    assert_monotone(&run, "roilc");
    let n = cycles_to_moment_criterion(&run).expect("roilc (W = 0.5 G) never met the criterion");
    assert!(n <= 3, "roilc needed {n} cycles");
}

fn roilc(w: f64) -> LawConfig {
    LawConfig::Roilc {
        weights: TrackingWeights {
            q_e: vec![1.0, 1.0],
            q_delta: vec![1e-3, 1e-3],
        },
        uncertainty: UncertaintyWeight::ScaleModel(vec![w, w]),
    }
}

#[test]
fn roilc_with_a_conservative_bound_keeps_a_steady_state_error() {
    // W = 0.95 G: the model may be off by 95 %. Learning is slower than with the identified
    // bound and ends with a steady-state moment error more than five times AOILC's.
    let run = closed_loop(&roilc(0.95), CYCLES);
    assert_monotone(&run, "roilc 0.95");
    assert_eq!(cycles_to_moment_criterion(&run), Some(3));
    let last = max_abs_m(run.last().unwrap());
    assert!((0.03..0.05).contains(&last), "steady-state max|M| = {last}");
    let adaptive = closed_loop(&LawConfig::paper(LawName::Aoilc), CYCLES);
    let adaptive = max_abs_m(adaptive.last().unwrap());
    assert!(
        adaptive < last / 5.0,
        "aoilc {adaptive} vs roilc 0.95 {last}"
    );
}

#[test]
fn roilc_with_a_bound_above_the_model_stalls_at_the_first_cycle() {
    // W = 1.05 G claims the model may be off by more than 100 %: no change is ever safe,
    // lambda is infinite and the input never moves.
    let run = closed_loop(&roilc(1.05), 6);
    for c in &run {
        assert_eq!(c.outcome.diagnostics.status, StepStatus::Stalled);
        assert_eq!(c.outcome.diagnostics.lambda, None);
        assert_eq!(c.outcome.input, c.record.input);
        assert!(
            (max_abs_m(c) - 8.0).abs() < 1e-9,
            "stalled at the first cycle's 8 Nm"
        );
    }
}

#[test]
fn ptype_and_hoilc_contract_with_theta_error_in_radians() {
    for kind in [LawName::Ptype, LawName::Hoilc] {
        let run = closed_loop(&LawConfig::paper(kind), CYCLES);
        assert_monotone(&run, kind.as_str());
        let n = cycles_to_moment_criterion(&run).expect("never met the moment criterion");
        assert!(n <= 4, "{} needed {n} cycles", kind.as_str());
        // per-cycle contraction of M: 1 - eta * 0.7 * |K| = 1 - 0.08 * 0.7 * 11.45 = 0.36
        let ratio = max_abs_m(&run[2]) / max_abs_m(&run[1]);
        assert!(ratio < 0.45, "{}: contraction {ratio}", kind.as_str());
    }
}
