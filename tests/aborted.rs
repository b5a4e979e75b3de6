//! Aborted cycles (issue #11): a patient breaks a cycle off, the robot submits the samples it
//! ran with `"aborted": true`. Validated like any cycle, stored, counted, acknowledged with the
//! next trajectory; learned from by the zero-error rule of `law::CycleRecord::aborted`; several
//! in a row raise `repeated_aborts`. The property test runs every law through a station (real
//! SQLite store, real solver) with cycles cut short at random points.

mod common;

use proptest::prelude::*;
use rehab_ilc::law::LawName;
use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::problem::LawSpec;
use rehab_ilc::protocol::{AlarmCode, AlarmPriority, CycleMsg, ErrorCode, LearningState};
use rehab_ilc::signal::interleave;
use rehab_ilc::station::{Station, StationSpec};
use rehab_ilc::storage::Store;

const N1: usize = 71;

fn spec(law: LawName) -> StationSpec {
    let mut s = common::station::spec("s", "P-001");
    s.law = LawSpec::paper(law);
    s.safety.law_deadline_ms = 20_000;
    s
}

fn patient() -> LegPressPatient {
    LegPressPatient::new(KneeType::Normal, 0.1, SimulationOptions::default())
}

/// Runs the pending trajectory on `p`; broken off after `abort` samples when given.
fn run(st: &Station, p: &mut LegPressPatient, abort: Option<usize>) -> CycleMsg {
    let c = rehab_ilc::robot::run_cycle(p, &st.trajectory());
    match abort {
        Some(n) => c.broken_off(n),
        None => c,
    }
}

fn max_abs_m_error(st: &Station, c: &CycleMsg) -> f64 {
    let r = st.reference();
    c.m.iter()
        .enumerate()
        .fold(0.0_f64, |a, (k, m)| a.max((m - r[2 * k]).abs()))
}

#[test]
fn an_aborted_cycle_is_validated_stored_counted_and_answered() {
    let dir = tempfile::tempdir().unwrap();
    let (mut st, mut store) = common::station::open(spec(LawName::Aoilc), &dir.path().join("db"));
    let mut p = patient();
    let full = run(&st, &mut p, None);
    // protocol mistakes: refused with bad_length, nothing changes
    let mut ragged = full.clone().broken_off(30);
    ragged.m.pop();
    let whole = CycleMsg {
        aborted: true,
        ..full.clone()
    };
    let empty = full.clone().broken_off(0);
    for bad in [&ragged, &whole, &empty] {
        let e = st.submit(bad, &mut store).unwrap_err();
        assert_eq!(e.code, ErrorCode::BadLength, "{}", e.message);
    }
    assert!(st.accepted().is_empty());
    assert_eq!(st.trajectory().cycle, 1);

    let cut = full.clone().broken_off(30);
    let next = st.submit(&cut, &mut store).unwrap();
    assert_eq!((next.cycle, next.halt), (2, false));
    let accepted = st.accepted().last().unwrap();
    assert!(accepted.learned, "an aborted cycle is learned from");
    assert_eq!(accepted.msg.m.len(), 30, "stored as submitted");
    assert_eq!(accepted.metrics.samples_run, Some(30));
    assert_eq!(st.status().aborted_cycles, 1);
    assert_ne!(next.alpha, full.alpha, "learned from the samples that ran");
    // the same submission again: the same answer, nothing learned twice
    assert_eq!(st.submit(&cut, &mut store).unwrap(), next);
    // the full cycle with the same number is another cycle: a duplicate
    let e = st.submit(&full, &mut store).unwrap_err();
    assert_eq!(e.code, ErrorCode::Duplicate);

    // a value that is not finite in the part that ran is a hazard as in any cycle
    let mut hazard = run(&st, &mut p, Some(20));
    hazard.m[7] = f64::NAN;
    let held = st.submit(&hazard, &mut store).unwrap();
    assert!(held.halt);
    assert_eq!(st.status().state, LearningState::Halted);
    assert!(st
        .status()
        .alarms
        .iter()
        .any(|a| a.code == AlarmCode::ImplausibleMeasurement));
}

/// After a restart the learner completes the stored aborted cycle with the trajectory issued
/// for it: the next step is the one the station would have taken without the restart.
#[test]
fn a_restart_learns_from_the_stored_aborted_cycles_as_before() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (mut kept, mut kept_store) =
        common::station::open(spec(LawName::Aoilc), &a.path().join("db"));
    let (mut restarted, mut restarted_store) =
        common::station::open(spec(LawName::Aoilc), &b.path().join("db"));
    let (mut pa, mut pb) = (patient(), patient());
    for abort in [None, Some(40), Some(25)] {
        let ca = run(&kept, &mut pa, abort);
        let cb = run(&restarted, &mut pb, abort);
        assert_eq!(ca, cb);
        kept.submit(&ca, &mut kept_store).unwrap();
        restarted.submit(&cb, &mut restarted_store).unwrap();
    }
    drop(restarted);
    drop(restarted_store);
    let (mut restarted, mut restarted_store) =
        common::station::open(spec(LawName::Aoilc), &b.path().join("db"));
    assert_eq!(restarted.status().aborted_cycles, 2);
    assert_eq!(restarted.trajectory(), kept.trajectory());
    let ca = run(&kept, &mut pa, None);
    let cb = run(&restarted, &mut pb, None);
    let (na, nb) = (
        kept.submit(&ca, &mut kept_store).unwrap(),
        restarted.submit(&cb, &mut restarted_store).unwrap(),
    );
    assert_eq!(
        na, nb,
        "the restored history holds the completed aborted cycles"
    );
}

#[test]
fn several_aborts_in_a_row_raise_an_alarm_that_the_next_full_cycle_ends() {
    for after in [3, 2] {
        let dir = tempfile::tempdir().unwrap();
        let mut sp = spec(LawName::Noilc);
        sp.safety.abort_alarm_after = after;
        let (mut st, mut store) = common::station::open(sp, &dir.path().join("db"));
        let mut p = patient();
        let shown = |st: &Station| {
            st.status()
                .alarms
                .into_iter()
                .find(|a| a.code == AlarmCode::RepeatedAborts && a.active)
        };
        for k in 1..=after + 1 {
            st.submit(&run(&st, &mut p, Some(10 + 5 * k as usize)), &mut store)
                .unwrap();
            match shown(&st) {
                Some(a) => {
                    assert!(k >= after, "raised after {k} of {after}");
                    assert_eq!(a.priority, AlarmPriority::Medium);
                }
                None => assert!(k < after, "not raised after {k} of {after}"),
            }
            assert_ne!(st.status().state, LearningState::Halted, "no halt");
        }
        // one alarm, not one per abort
        let raised = store
            .alarm_log("s")
            .unwrap()
            .iter()
            .filter(|e| {
                matches!(&e.change, rehab_ilc::storage::AlarmChange::Raised { code, .. }
                    if *code == AlarmCode::RepeatedAborts)
            })
            .count();
        assert_eq!(raised, 1);
        st.submit(&run(&st, &mut p, None), &mut store).unwrap();
        assert!(shown(&st).is_none(), "a full cycle ends it");
        assert_eq!(st.status().aborted_cycles, u64::from(after) + 1);
    }
}

/// Cases per law of the property test below.
const CASES_PER_LAW: u32 = 12;

/// Any law, cycles cut short at random points (each of 8 cycles broken off with probability
/// 0.6 after 1 to N samples): every trajectory the station issues lies within the station's
/// limits, the station never halts on a healthy knee, and the learning does not diverge: a full
/// cycle on the last trajectory has a moment error no larger than the first cycle's (plus the
/// noise). Prints how many sessions, cycles and aborted cycles it ran.
#[test]
fn no_law_diverges_or_leaves_the_limits_when_cycles_are_cut_short() {
    use std::cell::Cell;
    let (sessions, cycles, aborted) = (Cell::new(0), Cell::new(0), Cell::new(0));
    let strategy = proptest::collection::vec(proptest::option::weighted(0.6, 1..N1), 8);
    for law in LawName::ALL {
        let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig {
            cases: CASES_PER_LAW,
            failure_persistence: None,
            ..ProptestConfig::default()
        });
        let result = runner.run(&strategy, |aborts| {
            let dir = tempfile::tempdir().unwrap();
            let (mut st, mut store) = common::station::open(spec(law), &dir.path().join("db"));
            let mut p = patient();
            let limits = st.limits().clone();
            let first = max_abs_m_error(
                &st,
                &rehab_ilc::robot::run_cycle(&mut patient(), &st.trajectory()),
            );
            for abort in &aborts {
                let c = run(&st, &mut p, *abort);
                let next = st.submit(&c, &mut store).unwrap();
                prop_assert!(!next.halt, "{law}: halted {:?}", st.status().alarms);
                let u = interleave(&[next.alpha.clone(), next.y.clone()]);
                prop_assert!(limits.check(&u).is_ok(), "{law}: {:?}", limits.check(&u));
                cycles.set(cycles.get() + 1);
                aborted.set(aborted.get() + usize::from(abort.is_some()));
            }
            let last = max_abs_m_error(&st, &run(&st, &mut p, None));
            prop_assert!(
                last <= first + 0.5,
                "{law}: max |e_M| {first:.2} -> {last:.2} Nm ({aborts:?})"
            );
            sessions.set(sessions.get() + 1);
            Ok(())
        });
        if let Err(e) = result {
            panic!("{law}: {e}");
        }
    }
    eprintln!(
        "aborted-cycle property: {} laws x {CASES_PER_LAW} sessions = {} sessions, {} cycles, \
         {} of them aborted",
        LawName::ALL.len(),
        sessions.get(),
        cycles.get(),
        aborted.get()
    );
}
