//! A prescription's sets end (issue #26): after the last repetition of a set the station holds
//! the robot for the prescribed rest and goes on by itself (or at once on a therapist's
//! `go_on`); after the last set it holds with "prescription complete" until a therapist ends
//! the session or adds a set (`add_set`, audited, kept across a restart). Over Zenoh the
//! robot sees the hold trajectory and the reason in the status: a virtual robot waits out the
//! rest and stops when the prescription is complete.

mod common;

use std::time::Duration;

use common::dashboard::{log_in, send};
use common::service::{add_account, config, robot, Running};
use rehab_ilc::accounts::Role;
use rehab_ilc::limits::InputLimits;
use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::protocol::{ErrorCode, SessionHold};
use rehab_ilc::robot::{run_cycle, run_robot};
use rehab_ilc::station::{
    Control, Prescription, SessionStart, Station, StationConfig, StationId, StationSpec,
};
use rehab_ilc::storage::{AuditAction, SqliteStore, Store};
use reqwest::{Method, StatusCode};

const PASSWORD: &str = "correct horse battery";

fn open(store: &mut SqliteStore) -> Station {
    let mut spec = StationSpec::new(StationId::parse("s1").unwrap(), "P-0");
    spec.patient = None;
    spec.safety.law_deadline_ms = 20_000;
    let device = InputLimits::paper();
    Station::open(StationConfig::new(spec, &device).unwrap(), &device, store).unwrap()
}

fn prescription(sets: u32, repetitions: u32, rest_s: f64) -> Prescription {
    Prescription {
        sets,
        repetitions,
        rest_s,
        ..Prescription::default()
    }
}

fn start(st: &mut Station, store: &mut SqliteStore, rx: Prescription) {
    let mut start = SessionStart::new("P-1", rx, None);
    start.calibrate = false;
    st.start_session(&start, "anna", store).unwrap();
}

/// Runs one cycle of what the station sends; the answer.
fn cycle(
    st: &mut Station,
    store: &mut SqliteStore,
    p: &mut LegPressPatient,
) -> rehab_ilc::protocol::TrajectoryMsg {
    let t = st.trajectory();
    assert!(!t.halt, "the station holds: {:?}", st.status().hold);
    st.submit(&run_cycle(p, &t), store).unwrap()
}

#[test]
fn a_set_ends_in_a_rest_and_the_last_set_in_a_hold_until_a_therapist_acts() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("db");
    let mut store = SqliteStore::open(&db).unwrap();
    let mut st = open(&mut store);
    start(&mut st, &mut store, prescription(2, 3, 600.0));
    let mut p = LegPressPatient::new(KneeType::Normal, 0.1, SimulationOptions::default());
    for _ in 0..2 {
        cycle(&mut st, &mut store, &mut p);
        assert_eq!(st.status().hold, None);
    }
    // the third repetition ends the set: its answer is already the hold
    let answer = cycle(&mut st, &mut store, &mut p);
    assert!(answer.halt);
    let Some(SessionHold::Rest { until }) = st.status().hold else {
        panic!("{:?}", st.status().hold)
    };
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64();
    assert!((until - now - 600.0).abs() < 5.0, "{until} vs {now}");
    assert!(st.trajectory().halt);
    let early = run_cycle(&mut p, &answer);
    assert_eq!(
        st.submit(&early, &mut store).unwrap_err().code,
        ErrorCode::Halted,
        "no repetition during the rest"
    );
    // a therapist ends the rest: the next set runs
    assert!(st.control(&Control::GoOn, "anna", &mut store).unwrap());
    assert_eq!(st.status().hold, None);
    assert_eq!(st.status().progress.unwrap().set, 2);
    for _ in 0..3 {
        cycle(&mut st, &mut store, &mut p);
    }
    assert_eq!(st.status().hold, Some(SessionHold::Complete));
    assert!(st.trajectory().halt);
    assert!(st.status().progress.unwrap().done);
    // a restart keeps it complete; a set added goes on, and survives a restart
    drop(st);
    let mut st = open(&mut store);
    assert_eq!(st.status().hold, Some(SessionHold::Complete));
    assert!(st.control(&Control::AddSet, "anna", &mut store).unwrap());
    // the added set follows the rest between sets (a restart starts it again)
    assert!(matches!(st.status().hold, Some(SessionHold::Rest { .. })));
    drop(st);
    let mut st = open(&mut store);
    assert!(matches!(st.status().hold, Some(SessionHold::Rest { .. })));
    assert!(st.control(&Control::GoOn, "anna", &mut store).unwrap());
    let progress = st.status().progress.unwrap();
    assert_eq!((progress.set, progress.sets), (3, 3));
    for _ in 0..3 {
        cycle(&mut st, &mut store, &mut p);
    }
    assert_eq!(st.status().hold, Some(SessionHold::Complete));
    let actions: Vec<AuditAction> = store
        .audit_trail(Some("s1"))
        .unwrap()
        .iter()
        .map(|e| e.action)
        .collect();
    assert!(actions.contains(&AuditAction::GoOn) && actions.contains(&AuditAction::AddSet));
    // a new session starts with the prescription's own sets again
    st.end_session("anna", &mut store).unwrap();
    start(&mut st, &mut store, prescription(2, 3, 600.0));
    assert_eq!(st.status().progress.unwrap().sets, 2);
}

#[test]
fn the_rest_ends_by_itself() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = SqliteStore::open(&dir.path().join("db")).unwrap();
    let mut st = open(&mut store);
    start(&mut st, &mut store, prescription(2, 1, 0.5));
    let mut p = LegPressPatient::new(KneeType::Normal, 0.1, SimulationOptions::default());
    assert!(cycle(&mut st, &mut store, &mut p).halt);
    assert!(matches!(st.status().hold, Some(SessionHold::Rest { .. })));
    std::thread::sleep(Duration::from_millis(700));
    assert_eq!(st.status().hold, None);
    assert!(!st.trajectory().halt);
    // `go_on` with no rest due changes nothing
    assert!(!st.control(&Control::GoOn, "anna", &mut store).unwrap());
}

/// Over Zenoh: a robot waits out the rest and stops when the prescription is complete.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_waits_out_the_rest_and_stops_at_the_end_of_the_prescription() {
    let dir = tempfile::tempdir().unwrap();
    add_account(dir.path(), "anna", Role::Therapist, PASSWORD);
    let run = Running::start(|port| {
        let mut c = config(dir.path(), port, &["s1"]);
        c.stations[0].patient = None;
        c
    })
    .await;
    let anna = log_in(&run.base, "anna", PASSWORD).await.unwrap();
    let (s, v) = send(
        Method::POST,
        &run.base,
        Some(&anna),
        "/api/patients",
        r#"{"pseudonym": "P-601", "prescription": {"sets": 2, "repetitions": 2, "rest_s": 1}}"#,
    )
    .await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    let (s, v) = send(
        Method::POST,
        &run.base,
        Some(&anna),
        "/api/stations/s1/session",
        r#"{"patient": "P-601", "calibrate": false}"#,
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{v}");
    let started = std::time::Instant::now();
    let report = run_robot(&robot("s1", KneeType::Normal, 100, 3, run.zenoh_port))
        .await
        .unwrap();
    assert!(report.prescription_complete);
    assert_eq!(report.accepted, 4);
    assert!(
        started.elapsed() >= Duration::from_millis(900),
        "the rest was held"
    );
    let st = run.service.station("s1").unwrap().view().status;
    assert_eq!(st.hold, Some(SessionHold::Complete));
    run.stop().await;
}

/// A reset after a set was added keeps the sets in force, also after a restart (the added
/// set is not counted twice).
#[test]
fn a_reset_keeps_the_added_set_once() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = SqliteStore::open(&dir.path().join("db")).unwrap();
    let mut st = open(&mut store);
    start(&mut st, &mut store, prescription(1, 1, 0.0));
    let mut p = LegPressPatient::new(KneeType::Normal, 0.1, SimulationOptions::default());
    cycle(&mut st, &mut store, &mut p);
    assert_eq!(st.status().hold, Some(SessionHold::Complete));
    assert!(st.control(&Control::AddSet, "anna", &mut store).unwrap());
    assert!(st.control(&Control::Reset, "anna", &mut store).unwrap());
    assert_eq!(st.status().progress.unwrap().sets, 2);
    drop(st);
    let st = open(&mut store);
    assert_eq!(st.status().progress.unwrap().sets, 2);
}
