//! Hostile input, proptest-driven (runs in CI for a bounded number of cases; set
//! `PROPTEST_CASES` for a longer campaign, at least 100 for the share bounds to mean
//! anything, and `PROPTEST_RNG_SEED` to repeat one): the cycle and step-problem decoders and
//! validators never panic, answer every input with a value or a typed error, and a refused
//! cycle changes nothing.
//!
//! The generators are mostly structure-aware: a valid document with one field made wrong at a
//! time (or left alone, or nudged), so that a real share of the inputs gets past the decoder
//! into the validators and the law. Each campaign counts what was accepted and what refused,
//! prints both, and fails when either share falls below its bound: a decoder that refused
//! everything, or accepted everything, fails here.

mod common;

use common::fuzz::{arbitrary_or_framed, mutated, structured, STEP_SITES};

use std::sync::Mutex;

use proptest::prelude::*;
use proptest::strategy::ValueTree;
use proptest::test_runner::TestRunner;
use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::problem::{parse_problem, solve_json, MAX_PROBLEM_BYTES};
use rehab_ilc::protocol::{decode_strict, CycleMsg, ErrorCode};
use rehab_ilc::robot::run_cycle;
use rehab_ilc::station::Station;
use rehab_ilc::storage::Store;
use serde_json::{json, Value};

const EXAMPLE: &str = include_str!("../proto/examples/step-aoilc.json");

/// What became of one input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Fate {
    /// Refused by the decoder (a typed `malformed` at the adapter).
    Undecodable,
    /// Decoded, then refused by the validators or the law with a typed error.
    Refused,
    /// Accepted: a next trajectory or a step.
    Accepted,
}

/// The shares a campaign must reach, as fractions of the inputs tried.
struct Bounds {
    accepted: f64,
    refused: f64,
}

/// A fresh station (its own database) and its store.
fn station() -> (Station, impl Store, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let (st, store) = common::station::open(
        common::station::spec("fuzz", "P-001"),
        &dir.path().join("fuzz.sqlite"),
    );
    (st, store, dir)
}

/// The cycle a normal knee gives on the first trajectory of a fresh station: valid.
fn valid_cycle() -> Value {
    let t = station().0.trajectory();
    let mut p = LegPressPatient::new(KneeType::Normal, t.ts, SimulationOptions::default());
    serde_json::to_value(run_cycle(&mut p, &t)).unwrap()
}

/// Runs `cases` inputs from `strategy` through `check` (default 1000, or `PROPTEST_CASES`),
/// prints how many were accepted and refused, and asserts both shares reach `bounds`.
fn campaign<S: Strategy>(name: &str, strategy: S, bounds: Bounds, check: impl Fn(S::Value) -> Fate)
where
    S::Value: std::fmt::Debug,
{
    let cases = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1000);
    let mut runner = TestRunner::new(ProptestConfig::with_cases(cases));
    let fates = Mutex::new(Vec::new());
    let result = runner.run(&strategy, |v| {
        let fate = check(v);
        fates.lock().unwrap().push(fate);
        Ok(())
    });
    result.unwrap();
    let fates = fates.into_inner().unwrap();
    let count = |f: Fate| fates.iter().filter(|&&x| x == f).count();
    let tried = fates.len();
    let (accepted, undecodable) = (count(Fate::Accepted), count(Fate::Undecodable));
    let refused = tried - accepted;
    println!(
        "fuzz {name}: {tried} inputs tried, {accepted} accepted, {refused} refused \
         ({undecodable} by the decoder, {} by the validators), no panic",
        refused - undecodable
    );
    assert_eq!(tried, cases as usize, "{name}: every case ran once");
    if let Err(e) = judge(tried, accepted, &bounds) {
        panic!("{name}: {e}");
    }
}

/// Whether `accepted` of `tried` inputs (the rest refused) reach both shares of `bounds`.
fn judge(tried: usize, accepted: usize, bounds: &Bounds) -> Result<(), String> {
    if tried == 0 {
        return Err("no input tried".into());
    }
    let share = |n: usize| n as f64 / tried as f64;
    let refused = tried - accepted;
    if share(accepted) < bounds.accepted {
        return Err(format!(
            "only {accepted} of {tried} accepted (bound {:.0} %)",
            100.0 * bounds.accepted
        ));
    }
    if share(refused) < bounds.refused {
        return Err(format!(
            "only {refused} of {tried} refused (bound {:.0} %)",
            100.0 * bounds.refused
        ));
    }
    Ok(())
}

/// Decodes (as the Zenoh adapter does) and submits to a fresh station. A refusal must change nothing; an acceptance
/// gives a finite trajectory.
fn decode_and_submit(bytes: &[u8]) -> Fate {
    let (mut st, mut store, _dir) = station();
    let Ok(msg) = decode_strict::<CycleMsg>(bytes) else {
        return Fate::Undecodable;
    };
    let before = (st.trajectory(), st.accepted().len());
    match st.submit(&msg, &mut store) {
        Ok(t) => {
            assert!(t.alpha.iter().chain(&t.y).all(|v| v.is_finite()));
            assert_eq!(st.accepted().len(), 1, "the cycle is recorded");
            let reported = msg
                .alpha
                .iter()
                .chain(&msg.y)
                .chain(&msg.m)
                .chain(&msg.theta)
                .chain(msg.force.iter().flatten());
            if reported.clone().any(|v| !v.is_finite()) {
                assert!(t.halt, "a non-finite value must halt the station");
            }
            if msg.force.iter().flatten().any(|f| *f < 0.0) {
                assert!(t.halt, "a negative plate force must halt the station");
            }
            Fate::Accepted
        }
        Err(refusal) => {
            assert!(!refusal.message.is_empty());
            assert!(
                !matches!(refusal.code, ErrorCode::NotFinite | ErrorCode::OutOfRange),
                "a hazard must halt the station, not be refused: {refusal:?}"
            );
            assert_eq!(
                (st.trajectory(), st.accepted().len()),
                before,
                "{refusal:?}"
            );
            Fate::Refused
        }
    }
}

/// Parses, prepares and runs a step problem; an accepted step gives a finite input.
fn step(text: &str) -> Fate {
    let Ok(problem) = parse_problem(text) else {
        return Fate::Undecodable;
    };
    match problem.prepare().map(|prepared| prepared.run()) {
        Ok(Ok(outcome)) => {
            assert!(outcome.input.iter().all(|v| v.is_finite()));
            Fate::Accepted
        }
        Ok(Err(_)) | Err(_) => Fate::Refused,
    }
}

const CYCLE_SITES: &[&str] = &[
    "/cycle", "/alpha/*", "/y/*", "/m/*", "/theta/*", "/force/*", "/alpha", "/y", "/m", "/theta",
    "/force",
];

#[test]
fn cycles_with_one_field_wrong_are_accepted_or_refused_with_nothing_changed() {
    campaign(
        "cycle (one field wrong)",
        structured(valid_cycle(), CYCLE_SITES),
        Bounds {
            accepted: 0.2,
            refused: 0.2,
        },
        |(untouched, text)| {
            let fate = decode_and_submit(text.as_bytes());
            if untouched {
                assert_eq!(fate, Fate::Accepted, "a valid cycle is accepted: {text}");
            }
            fate
        },
    );
}

#[test]
fn mutated_cycles_are_accepted_or_refused_with_nothing_changed() {
    campaign(
        "cycle (mutated bytes of a valid cycle)",
        mutated(valid_cycle().to_string()),
        Bounds {
            accepted: 0.05,
            refused: 0.3,
        },
        |b| decode_and_submit(&b),
    );
}

#[test]
fn arbitrary_bytes_as_a_cycle_never_panic() {
    campaign(
        "cycle (arbitrary bytes, or a valid cycle in white space)",
        arbitrary_or_framed(valid_cycle().to_string()),
        Bounds {
            accepted: 0.1,
            refused: 0.5,
        },
        |b| decode_and_submit(&b),
    );
}

#[test]
fn step_problems_with_one_field_wrong_are_solved_or_refused() {
    campaign(
        "step problem (one field wrong)",
        structured(serde_json::from_str(EXAMPLE).unwrap(), STEP_SITES),
        Bounds {
            accepted: 0.2,
            refused: 0.2,
        },
        |(untouched, text)| {
            let fate = step(&text);
            if untouched {
                assert_eq!(fate, Fate::Accepted, "the example is solved");
            }
            fate
        },
    );
}

#[test]
fn mutated_step_problems_never_panic() {
    campaign(
        "step problem (mutated bytes of the example)",
        mutated(EXAMPLE.to_string()),
        Bounds {
            accepted: 0.05,
            refused: 0.3,
        },
        |b| step(&String::from_utf8_lossy(&b)),
    );
}

#[test]
fn arbitrary_text_as_a_step_problem_never_panics() {
    let text = prop_oneof![
        3 => "\\PC{0,2000}",
        1 => "[ \n\t]{0,8}".prop_map(|ws| format!("{ws}{EXAMPLE}{ws}")),
    ];
    campaign(
        "step problem (arbitrary text, or the example in white space)",
        text,
        Bounds {
            accepted: 0.1,
            refused: 0.5,
        },
        |t: String| step(&t),
    );
}

#[test]
fn the_campaign_bounds_can_fail() {
    let bounds = Bounds {
        accepted: 0.1,
        refused: 0.2,
    };
    // a decoder that accepted everything, or refused everything, fails a campaign
    assert!(judge(1000, 1000, &bounds).is_err(), "all accepted passed");
    assert!(judge(1000, 0, &bounds).is_err(), "all refused passed");
    assert!(judge(1000, 99, &bounds).is_err(), "too few accepted passed");
    assert!(judge(1000, 801, &bounds).is_err(), "too few refused passed");
    assert!(judge(0, 0, &bounds).is_err(), "nothing tried passed");
    assert_eq!(judge(1000, 100, &bounds), Ok(()));
    assert_eq!(judge(1000, 800, &bounds), Ok(()));
}

#[test]
fn huge_inputs_are_refused_before_they_are_used() {
    // a sample count that would allocate gigabytes
    let huge = EXAMPLE.replacen("\"samples\": 71", "\"samples\": 1000000000", 1);
    assert_ne!(huge, EXAMPLE, "the example names its samples");
    let e = solve_json(&huge).unwrap_err().to_string();
    assert!(e.contains("samples"), "{e}");
    // an oversized document
    let big = format!("{{\"pad\": \"{}\"}}", "x".repeat(MAX_PROBLEM_BYTES));
    let e = parse_problem(&big).unwrap_err();
    assert!(e.message.contains("exceed"), "{e}");
}

/// Counts of one long campaign: inputs, fates by name, panics.
#[derive(Default)]
struct Tally {
    inputs: usize,
    fates: std::collections::BTreeMap<String, usize>,
    panics: usize,
}

impl Tally {
    fn count(&mut self, fate: Result<String, ()>) {
        self.inputs += 1;
        match fate {
            Ok(name) => *self.fates.entry(name).or_default() += 1,
            Err(()) => self.panics += 1,
        }
    }
}

/// Runs `cases` inputs of `strategy` through `judge` (its fate's name), catching panics.
fn long_campaign<S: Strategy>(
    cases: usize,
    strategy: S,
    judge: impl Fn(S::Value) -> String,
) -> Tally
where
    S::Value: std::panic::UnwindSafe,
{
    let mut runner = TestRunner::new(ProptestConfig::with_cases(cases as u32));
    let mut tally = Tally::default();
    for _ in 0..cases {
        let v = strategy.new_tree(&mut runner).unwrap().current();
        let run = std::panic::AssertUnwindSafe(|| judge(v));
        tally.count(std::panic::catch_unwind(run).map_err(|_| ()));
    }
    tally
}

/// The fate of bytes offered as a cycle: the decoder's refusal, the station's admission
/// checks (lengths: a refusal; a non-finite or implausible value: a hazard that halts), or
/// accepted for learning.
fn cycle_fate(bytes: &[u8]) -> String {
    let device = rehab_ilc::limits::InputLimits::paper();
    match decode_strict::<CycleMsg>(bytes) {
        Err(_) => "refused: malformed".into(),
        Ok(msg) => match rehab_ilc::station::check_lengths(&msg, 71, &device) {
            Err(r) => format!("refused: {}", rehab_ilc::protocol::wire_name(&r.code)),
            Ok(()) => match rehab_ilc::station::implausible(&msg, &device) {
                Some(_) => "hazard: implausible_measurement (halts)".into(),
                None => "accepted".into(),
            },
        },
    }
}

/// The fate of text offered to `rehab-ilc step`: the decoder's refusal, the problem's
/// validation (by field), or a prepared step (not solved: the solver is the engine tests').
fn step_fate(text: &str) -> String {
    match parse_problem(text) {
        Err(_) => "refused: malformed".into(),
        Ok(p) => match p.prepare() {
            Err(e) => {
                // by field, element indices folded: `history[].alpha[]`
                let mut field = String::new();
                let mut in_index = false;
                for ch in e.field.chars() {
                    match ch {
                        '[' => {
                            in_index = true;
                            field.push_str("[]");
                        }
                        ']' => in_index = false,
                        c if !in_index => field.push(c),
                        _ => {}
                    }
                }
                format!("refused: {field}")
            }
            Ok(_) => "accepted".into(),
        },
    }
}

/// The fate of a body offered to the dashboard's control endpoint (its decoder).
fn control_fate(bytes: &[u8]) -> String {
    match decode_strict::<rehab_ilc::station::Control>(bytes) {
        Err(_) => "refused: malformed".into(),
        Ok(c) => format!("accepted: {}", c.action().as_str()),
    }
}

const CONTROL_SITES: &[&str] = &[
    "/action",
    "/alpha/*",
    "/alpha",
    "/y/*",
    "/alpha_rate",
    "/y_rate",
    "/moment_alarm",
    "/law",
    "/alarm",
];

/// On demand (`cargo test --release --test fuzz -- --ignored --nocapture`; `FUZZ_INPUTS`
/// inputs in all, default 10^6, a third per decoder, each a mix of one-field-wrong documents,
/// mutated bytes and arbitrary bytes): prints inputs, fates by code and wall time per
/// decoder; fails on any panic or on a decoder that accepts or refuses everything.
#[test]
#[ignore = "long: about a million inputs"]
fn a_million_inputs_across_the_cycle_step_and_control_decoders() {
    let total: usize = std::env::var("FUZZ_INPUTS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1_000_000);
    let per = total.div_ceil(3);
    let cycle = valid_cycle();
    let controls = [
        json!({"action": "pause"}),
        json!({"action": "limits", "alpha": [-2.0, 2.0], "y": [0.66, 0.8], "alpha_rate": 0.2,
               "y_rate": 0.01, "moment_alarm": 30.0}),
        json!({"action": "law", "law": "noilc"}),
        json!({"action": "acknowledge", "alarm": 3}),
        json!({"action": "release"}),
    ];
    let step_doc: Value = serde_json::from_str(EXAMPLE).unwrap();
    let start = std::time::Instant::now();
    let report = |name: &str, t: &Tally, since: std::time::Instant| {
        println!(
            "fuzz-long {name}: {} inputs in {:.1} s, {} panics",
            t.inputs,
            since.elapsed().as_secs_f64(),
            t.panics
        );
        for (fate, n) in &t.fates {
            println!("  {n:>8}  {fate}");
        }
    };
    let mixed_bytes = |valid: Value, sites: &'static [&'static str]| {
        let text = valid.to_string();
        prop_oneof![
            2 => structured(valid, sites).prop_map(|(_, t)| t.into_bytes()),
            1 => mutated(text.clone()),
            1 => arbitrary_or_framed(text),
        ]
    };
    let t0 = std::time::Instant::now();
    let cycles = long_campaign(per, mixed_bytes(cycle, CYCLE_SITES), |b| cycle_fate(&b));
    report("cycle decoder", &cycles, t0);
    let t0 = std::time::Instant::now();
    let steps = long_campaign(per, mixed_bytes(step_doc, STEP_SITES), |b| {
        step_fate(&String::from_utf8_lossy(&b))
    });
    report("step decoder", &steps, t0);
    let t0 = std::time::Instant::now();
    let control_docs = proptest::sample::select(controls.to_vec());
    let bodies = control_docs.prop_flat_map(|doc| mixed_bytes(doc, CONTROL_SITES));
    let control = long_campaign(per, bodies, |b| control_fate(&b));
    report("control decoder", &control, t0);
    println!(
        "fuzz-long total: {} inputs in {:.1} s",
        cycles.inputs + steps.inputs + control.inputs,
        start.elapsed().as_secs_f64()
    );
    for (name, t) in [("cycle", &cycles), ("step", &steps), ("control", &control)] {
        assert_eq!(t.panics, 0, "{name}: panics");
        let accepted: usize = t
            .fates
            .iter()
            .filter(|(f, _)| f.starts_with("accepted"))
            .map(|(_, n)| n)
            .sum();
        if let Err(e) = judge(
            t.inputs,
            accepted,
            &Bounds {
                accepted: 0.05,
                refused: 0.2,
            },
        ) {
            panic!("{name}: {e}");
        }
    }
}
