//! Hostile input, proptest-driven (runs in CI for a bounded number of cases; set
//! `PROPTEST_CASES` for a longer campaign): the cycle and step-problem decoders and
//! validators never panic, answer every input with a value or a typed error, and a refused
//! cycle changes nothing. Each test prints how many inputs it tried.

use std::sync::atomic::{AtomicUsize, Ordering};

use proptest::prelude::*;
use proptest::test_runner::TestRunner;
use rehab_ilc::limits::InputLimits;
use rehab_ilc::problem::{parse_problem, solve_json, MAX_PROBLEM_BYTES};
use rehab_ilc::protocol::{CycleMsg, TrajectoryMsg};
use rehab_ilc::station::{Station, StationConfig, StationId, StationSpec};
use rehab_ilc::storage::SqliteStore;

const EXAMPLE: &str = include_str!("../proto/examples/step-aoilc.json");

/// A valid cycle for the first trajectory of a default station, as JSON.
fn valid_cycle(t: &TrajectoryMsg) -> String {
    let n = t.alpha.len();
    serde_json::to_string(&CycleMsg {
        cycle: t.cycle,
        alpha: t.alpha.clone(),
        y: t.y.clone(),
        m: (0..n).map(|k| 8.0 + 0.01 * k as f64).collect(),
        theta: (0..n).map(|k| -70.0 + 0.5 * k as f64).collect(),
    })
    .unwrap()
}

/// Mutations of a valid document: byte flips, insertions, deletions, truncation, and
/// replacement of numbers by extreme values.
fn mutated(base: String) -> impl Strategy<Value = Vec<u8>> {
    let len = base.len();
    let edits = proptest::collection::vec((0..len, 0u8..=255, 0usize..5), 0..8);
    let extremes = prop_oneof![
        Just("1e308"),
        Just("-1e308"),
        Just("null"),
        Just("NaN"),
        Just("\"x\""),
        Just("[]"),
        Just("{}"),
        Just("-0"),
        Just("99999999999999999999"),
        Just("4294967297"),
    ];
    (edits, proptest::option::of((0..len, extremes))).prop_map(move |(edits, extreme)| {
        let mut b = base.clone().into_bytes();
        if let Some((at, v)) = extreme {
            // replace the number starting at or after `at`
            if let Some(start) = b[at..]
                .iter()
                .position(|c| c.is_ascii_digit() || *c == b'-')
            {
                let start = at + start;
                let end = b[start..]
                    .iter()
                    .position(|c| !(c.is_ascii_digit() || b".-+eE".contains(c)))
                    .map_or(b.len(), |e| start + e);
                b.splice(start..end, v.bytes());
            }
        }
        for (at, byte, kind) in edits {
            let at = at.min(b.len().saturating_sub(1));
            match kind {
                0 if !b.is_empty() => b[at] = byte,
                1 => b.insert(at, byte),
                2 if !b.is_empty() => {
                    b.remove(at);
                }
                3 => b.truncate(at),
                _ => {}
            }
        }
        b
    })
}

fn station() -> (Station, SqliteStore, tempfile::TempDir) {
    let dir = tempfile::tempdir().unwrap();
    let device = InputLimits::paper();
    let cfg = StationConfig::new(
        StationSpec::new(StationId::parse("fuzz").unwrap(), "P-001"),
        &device,
    )
    .unwrap();
    let mut store = SqliteStore::open(&dir.path().join("fuzz.sqlite")).unwrap();
    let st = Station::open(cfg, &device, &mut store).unwrap();
    (st, store, dir)
}

/// Runs `cases` inputs from `strategy` through `check` (default 1000, or `PROPTEST_CASES`)
/// and prints how many were tried.
fn campaign<S: Strategy>(name: &str, strategy: S, check: impl Fn(S::Value) -> (bool, bool))
where
    S::Value: std::fmt::Debug,
{
    let cases = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1000);
    let mut runner = TestRunner::new(ProptestConfig::with_cases(cases));
    let (tried, accepted) = (AtomicUsize::new(0), AtomicUsize::new(0));
    let result = runner.run(&strategy, |v| {
        let (decoded, ok) = check(v);
        tried.fetch_add(1, Ordering::Relaxed);
        if decoded && ok {
            accepted.fetch_add(1, Ordering::Relaxed);
        }
        Ok(())
    });
    println!(
        "fuzz {name}: {} inputs tried, {} accepted, no panic",
        tried.load(Ordering::Relaxed),
        accepted.load(Ordering::Relaxed)
    );
    result.unwrap();
}

/// Decodes and submits; `(decoded, accepted)`. A refusal must change nothing.
fn decode_and_submit(bytes: &[u8]) -> (bool, bool) {
    let (mut st, mut store, _dir) = station();
    let Ok(msg) = serde_json::from_slice::<CycleMsg>(bytes) else {
        return (false, false); // a typed `malformed` at the adapter
    };
    let before = (st.trajectory(), st.accepted().len());
    match st.submit(&msg, &mut store) {
        Ok(t) => {
            assert!(t.alpha.iter().chain(&t.y).all(|v| v.is_finite()));
            (true, true)
        }
        Err(refusal) => {
            assert!(!refusal.message.is_empty());
            assert_eq!(
                (st.trajectory(), st.accepted().len()),
                before,
                "{refusal:?}"
            );
            (true, false)
        }
    }
}

fn step(text: &str) -> (bool, bool) {
    match parse_problem(text) {
        Err(_) => (false, false),
        Ok(p) => (
            true,
            p.prepare()
                .map(|prepared| prepared.run().is_ok())
                .unwrap_or(false),
        ),
    }
}

#[test]
fn arbitrary_bytes_as_a_cycle_never_panic() {
    campaign(
        "cycle (arbitrary bytes)",
        proptest::collection::vec(any::<u8>(), 0..4096),
        |b| decode_and_submit(&b),
    );
}

#[test]
fn mutated_cycles_are_accepted_or_refused_with_nothing_changed() {
    campaign(
        "cycle (mutated valid cycle)",
        mutated(valid_cycle(&station().0.trajectory())),
        |b| decode_and_submit(&b),
    );
}

#[test]
fn mutated_step_problems_never_panic() {
    campaign(
        "step problem (mutated example)",
        mutated(EXAMPLE.to_string()),
        |b| step(&String::from_utf8_lossy(&b)),
    );
}

#[test]
fn arbitrary_text_as_a_step_problem_never_panics() {
    campaign(
        "step problem (arbitrary text)",
        "\\PC{0,2000}",
        |t: String| step(&t),
    );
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
