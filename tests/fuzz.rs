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

/// One field of a valid document made wrong, or not.
#[derive(Debug, Clone)]
enum Edit {
    /// The valid document as it is.
    Keep,
    /// A number nudged by a relative amount (an integer by a whole step): mostly still valid.
    Nudge(f64),
    /// The field replaced by a hostile value.
    Set(Value),
    /// The field removed (an array loses that element).
    Remove,
    /// An unknown field added beside it.
    Unknown,
}

fn hostile() -> impl Strategy<Value = Value> {
    prop_oneof![
        Just(Value::Null),
        Just(json!("x")),
        Just(json!([])),
        Just(json!({})),
        Just(json!(true)),
        Just(json!(1e308)),
        Just(json!(-1e308)),
        Just(json!(0)),
        Just(json!(-1)),
        Just(json!(1e-300)),
        Just(json!(4294967297u64)),
        Just(json!(u64::MAX)),
        Just(json!(-0.0)),
        Just(json!(900.0)),
    ]
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        2 => Just(Edit::Keep),
        3 => (-0.02..0.02f64).prop_map(Edit::Nudge),
        4 => hostile().prop_map(Edit::Set),
        1 => Just(Edit::Remove),
        1 => Just(Edit::Unknown),
    ]
}

/// `path` with every `*` replaced by an index into the array found there (from `pick`).
fn resolve(doc: &Value, path: &str, mut pick: usize) -> String {
    let mut at = doc;
    let mut out = String::new();
    for seg in path.split('/').skip(1) {
        let seg = match (seg, at) {
            ("*", Value::Array(a)) if !a.is_empty() => {
                let i = pick % a.len();
                pick /= a.len().max(2);
                i.to_string()
            }
            _ => seg.to_string(),
        };
        at = match at {
            Value::Array(a) => seg.parse::<usize>().ok().and_then(|i| a.get(i)),
            Value::Object(o) => o.get(&seg),
            _ => None,
        }
        .unwrap_or(&Value::Null);
        out.push('/');
        out.push_str(&seg);
    }
    out
}

/// Applies `edit` at `path` of `doc`.
fn apply(doc: &mut Value, path: &str, edit: &Edit) {
    let (parent, last) = path.rsplit_once('/').unwrap_or(("", path));
    match edit {
        Edit::Keep => {}
        Edit::Nudge(by) => {
            if let Some(v) = doc.pointer_mut(path) {
                if let Some(n) = v.as_u64() {
                    *v = json!(n + 1);
                } else if let Some(x) = v.as_f64() {
                    *v = json!(x * (1.0 + by) + by * 1e-3);
                }
            }
        }
        Edit::Set(value) => {
            if let Some(v) = doc.pointer_mut(path) {
                *v = value.clone();
            }
        }
        Edit::Remove => match doc.pointer_mut(parent) {
            Some(Value::Object(o)) => {
                o.remove(last);
            }
            Some(Value::Array(a)) => {
                if let Ok(i) = last.parse::<usize>() {
                    if i < a.len() {
                        a.remove(i);
                    }
                }
            }
            _ => {}
        },
        Edit::Unknown => {
            if let Some(Value::Object(o)) = doc.pointer_mut(parent) {
                o.insert("surplus".into(), json!(1));
            } else if let Value::Object(o) = doc {
                o.insert("surplus".into(), json!(1));
            }
        }
    }
}

/// Structure-aware inputs: `base` with one edit at one of `sites` (JSON pointers, `*` for
/// any element of an array), as JSON; and whether the edit left the document as it was.
fn structured(
    base: Value,
    sites: &'static [&'static str],
) -> impl Strategy<Value = (bool, String)> {
    (0..sites.len(), any::<usize>(), edit()).prop_map(move |(site, pick, edit)| {
        let mut doc = base.clone();
        let path = resolve(&doc, sites[site], pick);
        apply(&mut doc, &path, &edit);
        (matches!(edit, Edit::Keep), doc.to_string())
    })
}

/// Mutations of a valid document: byte flips, insertions, deletions, truncation, and
/// replacement of numbers by extreme values; a quarter of the documents are left unedited.
fn mutated(base: String) -> impl Strategy<Value = Vec<u8>> {
    let len = base.len();
    let edits = prop_oneof![
        1 => Just(Vec::new()),
        3 => proptest::collection::vec((0..len, 0u8..=255, 0usize..5), 1..8),
    ];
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

/// Mostly arbitrary bytes; one input in four is `valid` framed by JSON white space (which
/// must be accepted).
fn arbitrary_or_framed(valid: String) -> impl Strategy<Value = Vec<u8>> {
    let ws = || proptest::collection::vec(prop_oneof![Just(b' '), Just(b'\n'), Just(b'\t')], 0..8);
    prop_oneof![
        3 => proptest::collection::vec(any::<u8>(), 0..4096),
        1 => (ws(), ws()).prop_map(move |(before, after)| {
            [before, valid.clone().into_bytes(), after].concat()
        }),
    ]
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

const STEP_SITES: &[&str] = &[
    "/samples",
    "/ts",
    "/law/kind",
    "/law/q_delta/*",
    "/law/q_e/*",
    "/law/uncertainty/scale_model",
    "/limits/alpha/*",
    "/limits/alpha_rate",
    "/limits/y/*",
    "/limits/y_rate",
    "/model/alpha_to_m/gain",
    "/model/alpha_to_m/tau",
    "/model/y_to_theta/gain",
    "/model/y_to_theta/tau",
    "/history/*/alpha/*",
    "/history/*/y/*",
    "/history/*/m/*",
    "/history/*/theta/*",
    "/history/*",
    "/history",
    "/law",
    "/model",
    "/limits",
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
