//! The alarm lifecycle (IEC 60601-1-8 style) of a station, on the real store: a condition
//! that ends vs one still present, acknowledgement (attributable, audited) distinct from
//! resume and reset, latched high alarms shown until acknowledged, and every step stored so
//! that a restart shows the same alarms.

mod common;

use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::protocol::{AlarmCode, AlarmMsg, AlarmPriority, CycleMsg, TrajectoryMsg};
use rehab_ilc::station::{Control, ControlError, Station};
use rehab_ilc::storage::{AlarmChange, Store};

fn open(db: &std::path::Path) -> (Station, impl Store) {
    common::station::open(common::station::spec("s", "P-001"), db)
}

fn patient(ts: f64) -> LegPressPatient {
    LegPressPatient::new(KneeType::Normal, ts, SimulationOptions::default())
}

fn run(p: &mut LegPressPatient, t: &TrajectoryMsg) -> CycleMsg {
    rehab_ilc::robot::run_cycle(p, t)
}

fn shown(st: &Station, code: AlarmCode) -> Option<AlarmMsg> {
    st.status().alarms.into_iter().find(|a| a.code == code)
}

fn acknowledge(
    st: &mut Station,
    id: u64,
    user: &str,
    store: &mut dyn Store,
) -> Result<bool, ControlError> {
    st.control(&Control::Acknowledge { alarm: id }, user, store)
}

/// A halting alarm: cycle 1 reads 45 Nm (above the 40 Nm threshold).
fn halt_on_moment(st: &mut Station, p: &mut LegPressPatient, store: &mut dyn Store) -> AlarmMsg {
    let mut c = run(p, &st.trajectory());
    c.m[30] = 45.0;
    assert!(st.submit(&c, store).unwrap().halt);
    shown(st, AlarmCode::MomentAboveThreshold).expect("raised")
}

#[test]
fn a_latched_high_alarm_stays_through_resume_and_restart_until_acknowledged() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("db.sqlite");
    let (mut st, mut store) = open(&db);
    let mut p = patient(st.trajectory().ts);
    let a = halt_on_moment(&mut st, &mut p, &mut store);
    assert!(
        a.active && a.latched && a.acknowledged_by.is_none(),
        "{a:?}"
    );
    assert_eq!(a.priority, AlarmPriority::High);
    assert_eq!(st.status().alarm_signal, Some(AlarmPriority::High));

    // resume and a good cycle end the condition; the alarm stays shown, latched
    st.control(&Control::Resume, "tom", &mut store).unwrap();
    st.submit(&run(&mut p, &st.trajectory()), &mut store)
        .unwrap();
    let ended = shown(&st, AlarmCode::MomentAboveThreshold).expect("latched");
    assert!(!ended.active, "{ended:?}");
    assert_eq!(ended.id, a.id);
    assert_eq!(st.status().alarm_signal, Some(AlarmPriority::High));

    // a restart shows the same alarms
    let before = st.status().alarms;
    drop(st);
    let (mut st, mut store) = open(&db);
    assert_eq!(st.status().alarms, before);

    // a reset (new session) does not remove it either
    st.control(&Control::Reset, "tom", &mut store).unwrap();
    assert_eq!(shown(&st, AlarmCode::MomentAboveThreshold), Some(ended));

    // acknowledged by a person: gone, attributable, audited, and gone after a restart
    assert!(acknowledge(&mut st, a.id, "alice", &mut store).unwrap());
    assert_eq!(shown(&st, AlarmCode::MomentAboveThreshold), None);
    assert_eq!(st.status().alarm_signal, None);
    let audit = store.audit_trail(Some("s")).unwrap();
    let entry = audit.last().unwrap();
    assert_eq!(
        (entry.user.as_str(), entry.action.as_str().as_str()),
        ("alice", "acknowledge")
    );
    assert!(
        entry.old.contains("moment_above_threshold") && entry.old.contains("ended"),
        "{}",
        entry.old
    );
    drop(st);
    let (st, mut store) = open(&db);
    assert_eq!(shown(&st, AlarmCode::MomentAboveThreshold), None);
    // the log holds its whole life, in order
    let life: Vec<&str> = store
        .alarm_log("s")
        .unwrap()
        .iter()
        .filter(|e| e.alarm == a.id)
        .map(|e| match e.change {
            AlarmChange::Raised { .. } => "raised",
            AlarmChange::Ended { .. } => "ended",
            AlarmChange::Acknowledged { .. } => "acknowledged",
        })
        .collect();
    assert_eq!(life, ["raised", "ended", "acknowledged"]);
}

#[test]
fn an_acknowledged_alarm_whose_condition_is_present_stays_shown_until_it_ends() {
    let dir = tempfile::tempdir().unwrap();
    let (mut st, mut store) = open(&dir.path().join("db.sqlite"));
    let mut p = patient(st.trajectory().ts);
    let a = halt_on_moment(&mut st, &mut p, &mut store);
    assert!(acknowledge(&mut st, a.id, "alice", &mut store).unwrap());
    let acked = shown(&st, AlarmCode::MomentAboveThreshold).expect("still present");
    assert!(acked.active);
    assert_eq!(acked.acknowledged_by.as_deref(), Some("alice"));
    assert_eq!(st.status().alarm_signal, None, "signal silenced");
    // acknowledging twice, or an alarm that is not shown, is refused, changes no alarm, and is in the trail as refused
    let trail = store.audit_trail(Some("s")).unwrap().len();
    let log = store.alarm_log("s").unwrap().len();
    for id in [a.id, a.id + 100] {
        match acknowledge(&mut st, id, "bob", &mut store) {
            Err(ControlError::Refused { field, .. }) => assert_eq!(field, "alarm"),
            other => panic!("{id}: {other:?}"),
        }
    }
    let after = store.audit_trail(Some("s")).unwrap();
    assert_eq!(after.len(), trail + 2);
    assert!(after[trail..]
        .iter()
        .all(|e| e.user == "bob" && e.action.as_str() == "refused" && e.new.contains("alarm")));
    assert_eq!(store.alarm_log("s").unwrap().len(), log);
    // the condition ends with the next good cycle: acknowledged and ended, it is gone
    st.control(&Control::Resume, "tom", &mut store).unwrap();
    st.submit(&run(&mut p, &st.trajectory()), &mut store)
        .unwrap();
    assert_eq!(shown(&st, AlarmCode::MomentAboveThreshold), None);
    // a new occurrence is a new alarm with a new number
    let again = halt_on_moment(&mut st, &mut p, &mut store);
    assert!(again.id > a.id);
}

#[test]
fn a_medium_alarm_ends_with_its_condition_and_needs_no_acknowledgement() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("db.sqlite");
    let (mut st, mut store) = open(&db);
    let mut p = patient(st.trajectory().ts);
    // the robot ran something else than it was sent: input deviation (medium, not latched)
    let mut t = st.trajectory();
    t.alpha[20] += 0.5;
    let c = run(&mut p, &t);
    st.submit(&c, &mut store).unwrap();
    let a = shown(&st, AlarmCode::InputDeviation).expect("raised");
    assert_eq!(a.priority, AlarmPriority::Medium);
    assert!(a.active && !a.latched);
    assert_eq!(st.status().alarm_signal, Some(AlarmPriority::Medium));
    // the same condition in the next cycle: one alarm shown, the newer one
    let mut t = st.trajectory();
    t.alpha[20] += 0.5;
    st.submit(&run(&mut p, &t), &mut store).unwrap();
    let deviations: Vec<_> = st
        .status()
        .alarms
        .into_iter()
        .filter(|x| x.code == AlarmCode::InputDeviation)
        .collect();
    assert_eq!(deviations.len(), 1);
    assert!(deviations[0].id > a.id);
    // a clean cycle ends it: gone without anybody acknowledging, also after a restart
    st.submit(&run(&mut p, &st.trajectory()), &mut store)
        .unwrap();
    assert_eq!(shown(&st, AlarmCode::InputDeviation), None);
    assert_eq!(st.status().alarm_signal, None);
    drop(st);
    let (st, _store) = open(&db);
    assert_eq!(st.status().alarms, vec![]);
}

#[test]
fn the_robots_absence_is_stored_and_ends_when_it_is_back() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("db.sqlite");
    let (mut st, mut store) = open(&db);
    let mut p = patient(st.trajectory().ts);
    st.robot_presence("r1", true, &mut store).unwrap();
    st.submit(&run(&mut p, &st.trajectory()), &mut store)
        .unwrap();
    st.robot_presence("r1", false, &mut store).unwrap();
    // a second notice of the same absence raises nothing new
    st.robot_presence("r1", false, &mut store).unwrap();
    let a = shown(&st, AlarmCode::RobotOffline).expect("raised");
    assert_eq!(
        st.status()
            .alarms
            .iter()
            .filter(|x| x.code == AlarmCode::RobotOffline)
            .count(),
        1
    );
    drop(st);
    let (mut st, mut store) = open(&db);
    assert_eq!(shown(&st, AlarmCode::RobotOffline), Some(a));
    st.robot_presence("r1", true, &mut store).unwrap();
    assert_eq!(shown(&st, AlarmCode::RobotOffline), None);
    drop(st);
    let (st, _store) = open(&db);
    assert_eq!(shown(&st, AlarmCode::RobotOffline), None);
}
