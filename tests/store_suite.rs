//! One store test suite, run against both backends: SQLite (embedded) and PostgreSQL (a
//! throw-away server, `common::postgres`). Each check gets a fresh, empty database and an
//! opener that reconnects to it (a restart of the service); the station runs are the same on
//! both backends, and the test also checks that both backends give the same trajectories,
//! bit for bit.

mod common;

use rehab_ilc::limits::InputLimits;
use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::protocol::{LearningState, TrajectoryMsg};
use rehab_ilc::station::{
    Control, Prescription, SessionStart, Station, StationConfig, StationId, StationSpec,
    KEEP_HISTORY,
};
use rehab_ilc::storage::{
    AcceptedCycle, AccountStore, AlarmChange, AlarmEvent, AuditAction, AuditEntry, CycleCommit,
    Effect, LoginRecord, PatientRecord, PatientStore, PgStore, Role, SharedStore, SqliteStore,
    Store, UserRecord,
};

use common::postgres::PgCluster;

/// Opens the check's database (again).
type Opener<'a> = &'a dyn Fn() -> SharedStore;

/// What a check reports for the comparison of the backends.
type Outcome = Vec<TrajectoryMsg>;

fn open_station(spec: StationSpec, store: &mut SharedStore) -> Station {
    let device = InputLimits::paper();
    Station::open(StationConfig::new(spec, &device).unwrap(), &device, store).unwrap()
}

fn spec(id: &str, patient: Option<&str>) -> StationSpec {
    let mut s = StationSpec::new(StationId::parse(id).unwrap(), "P-001");
    s.patient = patient.map(Into::into);
    s.safety.law_deadline_ms = 20_000;
    s
}

fn patient(seed: u64) -> LegPressPatient {
    let options = SimulationOptions {
        seed,
        ..SimulationOptions::default()
    };
    LegPressPatient::new(KneeType::Varus, 0.1, options)
}

/// A station's session: cycles, a pause and a resume, a limits-free law switch, a restart of
/// the service in the middle (the station reopens from the store alone) and a halt; the
/// reopened station continues exactly where the first left off.
fn a_session_survives_a_restart(open: Opener) -> Outcome {
    let mut store = open();
    let mut st = open_station(spec("s1", Some("P-001")), &mut store);
    let mut p = patient(7);
    let mut issued = vec![st.trajectory()];
    for cycle in 1..=8 {
        let c = rehab_ilc::robot::run_cycle(&mut p, &st.trajectory());
        issued.push(st.submit(&c, &mut store).unwrap());
        if cycle == 3 {
            assert!(st.control(&Control::Pause, "anna", &mut store).unwrap());
        }
        if cycle == 4 {
            assert!(st.control(&Control::Resume, "anna", &mut store).unwrap());
        }
        if cycle == 5 {
            let status = st.status();
            drop(st);
            drop(store);
            store = open();
            st = open_station(spec("s1", Some("P-001")), &mut store);
            assert_eq!(st.trajectory(), *issued.last().unwrap(), "reopened");
            assert_eq!(st.status(), status, "reopened status");
        }
    }
    assert!(st.control(&Control::Halt, "anna", &mut store).unwrap());
    assert_eq!(store.state("s1").unwrap(), Some(LearningState::Halted));
    let session = store.active_session("s1").unwrap().unwrap();
    assert_eq!(session.cycles.len(), 8);
    assert_eq!(session.patient, "P-001");
    let actions: Vec<_> = store
        .audit_trail(Some("s1"))
        .unwrap()
        .into_iter()
        .map(|a| a.action)
        .collect();
    assert_eq!(
        actions,
        [AuditAction::Pause, AuditAction::Resume, AuditAction::Halt]
    );
    assert!(store.audit_trail(Some("s2")).unwrap().is_empty());
    assert!(store.has_sessions("s1").unwrap());
    assert!(!store.has_sessions("s2").unwrap());
    issued
}

/// A commit that cannot be made (the cycle is already stored) changes nothing, and the
/// store stays usable.
fn a_failed_commit_changes_nothing(open: Opener) -> Outcome {
    let mut store = open();
    let mut st = open_station(spec("s1", Some("P-001")), &mut store);
    let mut p = patient(3);
    let c = rehab_ilc::robot::run_cycle(&mut p, &st.trajectory());
    let next = st.submit(&c, &mut store).unwrap();
    let before = store.active_session("s1").unwrap().unwrap();
    let session = before.id;
    let again = AcceptedCycle {
        msg: c.clone(),
        learned: true,
        flag: None,
        metrics: before.cycles[0].metrics.clone(),
    };
    let mut other = next.clone();
    other.cycle += 1;
    let alarm = AlarmEvent {
        station: "s1".into(),
        alarm: 99,
        at: 1.0,
        change: AlarmChange::Ended { cycle: 2 },
    };
    assert!(store
        .commit_cycle(session, &again, &other, &[alarm], None)
        .is_err());
    assert_eq!(store.active_session("s1").unwrap().unwrap(), before);
    assert!(store.alarm_log("s1").unwrap().iter().all(|e| e.alarm != 99));
    let c2 = rehab_ilc::robot::run_cycle(&mut p, &next);
    vec![next, st.submit(&c2, &mut store).unwrap()]
}

/// Eight stations submit at once through clones of one store (the service's stations share
/// it, and their cycles commit in groups): every acknowledged cycle is stored, each in its
/// station's session and order, and a bad commit among them (a cycle stored twice) fails on
/// its own.
fn concurrent_cycles_commit_together(open: Opener) -> Outcome {
    let store = open();
    let runs: Vec<_> = (1..=8)
        .map(|i| {
            let mut store = store.clone();
            std::thread::spawn(move || {
                let id = format!("s{i}");
                let mut st = open_station(spec(&id, Some("P-001")), &mut store);
                let mut p = patient(i);
                let mut issued = vec![st.trajectory()];
                for cycle in 1..=5 {
                    let c = rehab_ilc::robot::run_cycle(&mut p, issued.last().unwrap());
                    issued.push(st.submit(&c, &mut store).unwrap());
                    if i == 1 && cycle == 2 {
                        // the same cycle again, straight to the store: refused alone
                        let session = store.active_session(&id).unwrap().unwrap();
                        let again = session.cycles[0].clone();
                        let mut next = st.trajectory();
                        next.cycle += 10;
                        assert!(store
                            .commit_cycle(session.id, &again, &next, &[], None)
                            .is_err());
                    }
                }
                issued
            })
        })
        .collect();
    let issued: Vec<Vec<TrajectoryMsg>> = runs.into_iter().map(|r| r.join().unwrap()).collect();
    drop(store);
    let mut reopened = open();
    for (i, trajectories) in issued.iter().enumerate() {
        let session = reopened
            .active_session(&format!("s{}", i + 1))
            .unwrap()
            .unwrap();
        let cycles: Vec<u64> = session.cycles.iter().map(|c| c.msg.cycle).collect();
        assert_eq!(cycles, vec![1, 2, 3, 4, 5], "station s{}", i + 1);
        assert_eq!(&session.trajectory, trajectories.last().unwrap());
    }
    issued.into_iter().flatten().collect()
}

/// A group commit: three cycles of two stations in one batch, the middle one stored before;
/// it alone fails, the others are stored (and survive a reopen).
fn a_batch_fails_only_its_bad_cycle(open: Opener) -> Outcome {
    let mut store = open();
    let mut first = Vec::new();
    for id in ["s1", "s2"] {
        let mut st = open_station(spec(id, Some("P-001")), &mut store);
        let c = rehab_ilc::robot::run_cycle(&mut patient(5), &st.trajectory());
        first.push(st.submit(&c, &mut store).unwrap());
    }
    // cycle `cycle` of station `id`, with the trajectory for cycle `next`
    let commit = |store: &mut SharedStore, id: &str, cycle: u64, next_cycle: u64| {
        let session = store.active_session(id).unwrap().unwrap();
        let mut stored = session.cycles[0].clone();
        stored.msg.cycle = cycle;
        let mut next = session.trajectory.clone();
        next.cycle = next_cycle;
        CycleCommit::new(session.id, stored, next, Vec::new()).unwrap()
    };
    let batch = [
        commit(&mut store, "s1", 2, 3),
        commit(&mut store, "s1", 1, 2),
        commit(&mut store, "s2", 2, 3),
    ];
    let results = store.commit_cycles(&batch.iter().collect::<Vec<_>>());
    assert!(
        results[0].is_ok() && results[1].is_err() && results[2].is_ok(),
        "{results:?}"
    );
    // alone in its batch: s2's cycle 3 whose next trajectory (for cycle 3) is already stored
    // fails after its cycle row was written, and leaves nothing behind
    let lone = commit(&mut store, "s2", 3, 3);
    let results = store.commit_cycles(&[&lone]);
    assert!(results.len() == 1 && results[0].is_err(), "{results:?}");
    drop(store);
    let mut reopened = open();
    for id in ["s1", "s2"] {
        let session = reopened.active_session(id).unwrap().unwrap();
        let cycles: Vec<u64> = session.cycles.iter().map(|c| c.msg.cycle).collect();
        assert_eq!(cycles, vec![1, 2], "{id}");
        assert_eq!(session.trajectory.cycle, 3, "{id}");
    }
    first
}

/// Configuration, overrides, bindings and alarm events: the latest wins, the log keeps all.
fn station_records_keep_their_order(open: Opener) -> Outcome {
    let mut store = open();
    assert_eq!(store.config("s9").unwrap(), None);
    store
        .record_config("s9", "{\"a\":1}", "config-file")
        .unwrap();
    store
        .record_config("s9", "{\"a\":2}", "config-file")
        .unwrap();
    assert_eq!(store.config("s9").unwrap().as_deref(), Some("{\"a\":2}"));
    assert_eq!(store.overrides("s9").unwrap(), None);
    let audit = AuditEntry::new("anna", "s9", AuditAction::Limits, "{}".into(), "{}".into());
    store
        .record_action(&audit, &[Effect::Overrides("{\"x\":1}")])
        .unwrap();
    assert_eq!(store.overrides("s9").unwrap().as_deref(), Some("{\"x\":1}"));
    store
        .record_system("s9", &[Effect::Binding(Some("robot-a"))])
        .unwrap();
    assert_eq!(
        store.robot_binding("s9").unwrap().as_deref(),
        Some("robot-a")
    );
    store.record_system("s9", &[Effect::Binding(None)]).unwrap();
    assert_eq!(store.robot_binding("s9").unwrap(), None);
    let events: Vec<AlarmEvent> = (1..=3)
        .map(|i| AlarmEvent {
            station: "s9".into(),
            alarm: i,
            at: i as f64,
            change: AlarmChange::Acknowledged { by: "anna".into() },
        })
        .collect();
    let effects: Vec<_> = events.iter().map(Effect::Alarm).collect();
    store.record_system("s9", &effects).unwrap();
    assert_eq!(store.alarm_log("s9").unwrap(), events);
    assert!(store.alarm_log("s8").unwrap().is_empty());
    let trail = store.audit_trail(None).unwrap();
    assert_eq!(trail.len(), 1);
    assert!(trail[0].at > 0.0, "the store stamps the time");
    Vec::new()
}

/// Accounts, logins and the login-failure window.
fn accounts_round_trip(open: Opener) -> Outcome {
    let mut store = open();
    let user = UserRecord {
        name: "anna".into(),
        role: Role::Therapist,
        password_hash: "hash-1".into(),
    };
    let audit = || {
        AuditEntry::new(
            "admin",
            "",
            AuditAction::UserAdd,
            String::new(),
            "anna".into(),
        )
    };
    store.put_user(&user, &audit()).unwrap();
    let mut changed = user.clone();
    changed.role = Role::Admin;
    store.put_user(&changed, &audit()).unwrap();
    assert_eq!(store.user("anna").unwrap(), Some(changed.clone()));
    assert_eq!(store.users().unwrap(), vec![changed]);
    let login = LoginRecord {
        token_hash: "t1".into(),
        user: "anna".into(),
        csrf: "c1".into(),
        expires: 4.0e9,
    };
    store.put_login(&login).unwrap();
    assert_eq!(store.login("t1").unwrap(), Some(login));
    store.delete_login("t1").unwrap();
    assert_eq!(store.login("t1").unwrap(), None);
    store.put_login_failure(&["k1", "k2"], 100.0, 0.0).unwrap();
    store.put_login_failure(&["k1"], 200.0, 150.0).unwrap();
    assert_eq!(
        store.login_failures(0.0).unwrap(),
        vec![("k1".into(), 200.0)]
    );
    let del = AuditEntry::new(
        "admin",
        "",
        AuditAction::UserDelete,
        "anna".into(),
        String::new(),
    );
    assert!(store.delete_user("anna", &del).unwrap());
    assert!(!store.delete_user("anna", &del).unwrap());
    assert_eq!(store.user("anna").unwrap(), None);
    let actions: Vec<_> = store
        .audit_trail(None)
        .unwrap()
        .into_iter()
        .map(|a| a.action)
        .collect();
    assert_eq!(
        actions,
        [
            AuditAction::UserAdd,
            AuditAction::UserAdd,
            AuditAction::UserDelete
        ]
    );
    Vec::new()
}

/// A patient's two sessions on two stations: the second starts from what the first learned.
fn a_patient_carries_learning_over(open: Opener) -> Outcome {
    let mut store = open();
    let rx = Prescription::default();
    let record = PatientRecord {
        pseudonym: "P-042".into(),
        created_at: 0.0,
        prescription: serde_json::to_string(&rx).unwrap(),
    };
    let audit = AuditEntry::new(
        "anna",
        "",
        AuditAction::Prescription,
        String::new(),
        "P-042".into(),
    );
    store.put_patient(&record, &audit).unwrap();
    assert_eq!(store.patients().unwrap().len(), 1);
    assert_eq!(store.carryover("P-042", KEEP_HISTORY).unwrap(), None);
    let mut p = patient(11);
    let mut issued = Vec::new();
    for (id, cycles) in [("s1", 4), ("s2", 2)] {
        let mut st = open_station(spec(id, None), &mut store);
        let start = SessionStart {
            patient: "P-042".into(),
            prescription: rx.clone(),
            carryover: store.carryover("P-042", KEEP_HISTORY).unwrap(),
            calibrate: false,
        };
        st.start_session(&start, "anna", &mut store).unwrap();
        issued.push(st.trajectory());
        for _ in 0..cycles {
            let c = rehab_ilc::robot::run_cycle(&mut p, &st.trajectory());
            issued.push(st.submit(&c, &mut store).unwrap());
        }
        assert!(st.end_session("anna", &mut store).unwrap());
        assert!(store.active_session(id).unwrap().is_none());
    }
    let sessions = store.patient_sessions("P-042").unwrap();
    assert_eq!(sessions.len(), 2);
    assert_eq!(sessions[0].metrics.len(), 4);
    assert_eq!(sessions[1].carried_from, Some(sessions[0].id));
    assert!(sessions.iter().all(|s| !s.active && s.ended_at.is_some()));
    let carried = store.carryover("P-042", 1).unwrap().unwrap();
    assert_eq!(carried.session, sessions[1].id);
    assert_eq!(carried.learned.len(), 1);
    assert_eq!(store.cycles_of(sessions[0].id).unwrap().len(), 4);
    issued
}

/// The tamper-evident record on this backend: a station's cycles and controls, and accounts
/// added from two connections at once (two instances' dashboards), are links of intact
/// chains (`storage::chain`), each entry once.
fn the_record_is_an_intact_chain(open: Opener) -> Outcome {
    let mut store = open();
    let mut st = open_station(spec("s1", Some("P-001")), &mut store);
    let mut p = patient(3);
    let mut issued = vec![st.trajectory()];
    for cycle in 1..=4 {
        if cycle == 2 {
            st.control(&Control::Pause, "anna", &mut store).unwrap();
            st.control(&Control::Resume, "anna", &mut store).unwrap();
        }
        let c = rehab_ilc::robot::run_cycle(&mut p, &st.trajectory());
        issued.push(st.submit(&c, &mut store).unwrap());
    }
    std::thread::scope(|scope| {
        for (who, mut store) in [("a", open()), ("b", open())] {
            scope.spawn(move || {
                for i in 0..10 {
                    let name = format!("{who}{i}");
                    rehab_ilc::accounts::add_user(
                        &mut store,
                        &name,
                        Role::Viewer,
                        "correct horse battery",
                        "ada",
                    )
                    .unwrap();
                }
            });
        }
    });
    let (rows, heads) = store.chain_rows(None).unwrap();
    let reports = rehab_ilc::storage::chain::verify(rows, &heads);
    assert!(reports.iter().all(|r| r.broken.is_none()), "{reports:?}");
    let entries = |chain: &str| reports.iter().find(|r| r.chain == chain).unwrap().entries;
    assert_eq!(entries(""), 20, "{reports:?}");
    assert!(entries("s1") >= 4 + 2, "{reports:?}");
    issued
}

type Check = fn(Opener) -> Outcome;

const SUITE: &[(&str, Check)] = &[
    (
        "the_record_is_an_intact_chain",
        the_record_is_an_intact_chain,
    ),
    ("a_session_survives_a_restart", a_session_survives_a_restart),
    (
        "a_failed_commit_changes_nothing",
        a_failed_commit_changes_nothing,
    ),
    (
        "station_records_keep_their_order",
        station_records_keep_their_order,
    ),
    ("accounts_round_trip", accounts_round_trip),
    (
        "concurrent_cycles_commit_together",
        concurrent_cycles_commit_together,
    ),
    (
        "a_batch_fails_only_its_bad_cycle",
        a_batch_fails_only_its_bad_cycle,
    ),
    (
        "a_patient_carries_learning_over",
        a_patient_carries_learning_over,
    ),
];

fn run_sqlite() -> Vec<Outcome> {
    SUITE
        .iter()
        .map(|(name, check)| {
            let dir = tempfile::tempdir().unwrap();
            let db = dir.path().join("db.sqlite");
            eprintln!("sqlite: {name}");
            check(&|| SharedStore::new(SqliteStore::open(&db).unwrap()))
        })
        .collect()
}

fn run_postgres(cluster: &PgCluster) -> Vec<Outcome> {
    SUITE
        .iter()
        .map(|(name, check)| {
            let settings = cluster.create_db(name);
            eprintln!("postgres: {name}");
            check(&|| SharedStore::new(PgStore::open(&settings, None).unwrap()))
        })
        .collect()
}

#[test]
fn both_backends_pass_the_store_suite_with_the_same_outcomes() {
    let sqlite = run_sqlite();
    let cluster = PgCluster::start();
    let postgres = run_postgres(&cluster);
    for ((name, _), (a, b)) in SUITE.iter().zip(sqlite.iter().zip(&postgres)) {
        assert_eq!(a, b, "{name}: the backends disagree");
    }
}
