//! The clinic's workflow at the station (issue #11): idle stations, sessions of registered
//! patients with their prescription, learning carried over to the next session on another
//! station (warm start, measured here), carried over by path phase when the prescription
//! changes, and a database written by the previous version opening with all its history.

mod common;

use rehab_ilc::law::LawName;
use rehab_ilc::limits::InputLimits;
use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::protocol::{ErrorCode, LearningState, TrajectoryMsg};
use rehab_ilc::signal::interleave;
use rehab_ilc::station::{
    carry_over, Prescription, SessionStart, Station, StationConfig, StationId, StationSpec,
    WarmStart, KEEP_HISTORY,
};
use rehab_ilc::storage::{PatientRecord, PatientStore, SqliteStore, Store};

/// A station of the clinic: no patient in the configuration.
fn idle_spec(id: &str) -> StationSpec {
    let mut s = StationSpec::new(StationId::parse(id).unwrap(), "P-0");
    s.patient = None;
    s.safety.law_deadline_ms = 20_000;
    s
}

fn open(spec: StationSpec, store: &mut SqliteStore) -> Station {
    let device = InputLimits::paper();
    Station::open(StationConfig::new(spec, &device).unwrap(), &device, store).unwrap()
}

fn max_abs_m(m: &[f64]) -> f64 {
    m.iter().fold(0.0_f64, |a, v| a.max(v.abs()))
}

/// Runs `cycles` cycles on `st`; the max |M| of each.
fn train(
    st: &mut Station,
    store: &mut SqliteStore,
    p: &mut LegPressPatient,
    cycles: usize,
) -> Vec<f64> {
    (0..cycles)
        .map(|_| {
            let c = rehab_ilc::robot::run_cycle(p, &st.trajectory());
            let peak = max_abs_m(&c.m);
            st.submit(&c, store).unwrap();
            peak
        })
        .collect()
}

fn register(store: &mut SqliteStore, pseudonym: &str, rx: &Prescription) {
    let audit = rehab_ilc::storage::AuditEntry::new(
        "anna",
        "",
        rehab_ilc::storage::AuditAction::Prescription,
        String::new(),
        pseudonym.into(),
    );
    let record = PatientRecord {
        pseudonym: pseudonym.into(),
        created_at: 0.0,
        prescription: serde_json::to_string(rx).unwrap(),
    };
    store.put_patient(&record, &audit).unwrap();
}

fn start(st: &mut Station, store: &mut SqliteStore, patient: &str) -> WarmStart {
    let record = store.patient(patient).unwrap().unwrap();
    let start = SessionStart {
        patient: patient.into(),
        prescription: serde_json::from_str(&record.prescription).unwrap(),
        carryover: store.carryover(patient, KEEP_HISTORY).unwrap(),
        calibrate: false,
    };
    st.start_session(&start, "anna", store).unwrap()
}

#[test]
fn an_idle_station_holds_and_refuses_until_a_session_starts_and_after_it_ends() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = SqliteStore::open(&dir.path().join("db")).unwrap();
    let mut st = open(idle_spec("s1"), &mut store);
    let idle = |st: &Station| {
        let s = st.status();
        assert_eq!((s.state, s.patient.clone()), (LearningState::Idle, None));
        assert!(st.trajectory().halt, "the hold pose with halt");
    };
    idle(&st);
    let mut p = LegPressPatient::new(KneeType::Normal, 0.1, SimulationOptions::default());
    let mut c = rehab_ilc::robot::run_cycle(&mut p, &st.trajectory());
    c.cycle = 1;
    assert_eq!(
        st.submit(&c, &mut store).unwrap_err().code,
        ErrorCode::Halted
    );
    register(&mut store, "P-101", &Prescription::default());
    assert_eq!(start(&mut st, &mut store, "P-101"), WarmStart::Nominal);
    assert_eq!(st.status().patient.as_deref(), Some("P-101"));
    assert_eq!(st.status().state, LearningState::Learning);
    // a second start is refused while the session runs
    let again = SessionStart {
        patient: "P-101".into(),
        prescription: Prescription::default(),
        carryover: None,
        calibrate: false,
    };
    assert!(st.start_session(&again, "anna", &mut store).is_err());
    train(&mut st, &mut store, &mut p, 2);
    assert!(st.end_session("anna", &mut store).unwrap());
    idle(&st);
    assert!(!st.end_session("anna", &mut store).unwrap(), "idle already");
    // a restart keeps it idle
    drop(st);
    let st = open(idle_spec("s1"), &mut store);
    idle(&st);
    let trail = store.audit_trail(Some("s1")).unwrap();
    let actions: Vec<String> = trail.iter().map(|a| a.action.as_str()).collect();
    assert_eq!(actions, ["session_start", "refused", "session_end"]);
}

/// The warm start, measured: session 1 on station s1 from the nominal model, 10 cycles;
/// session 2 of the same patient on station s2 (a later day: a new noise seed) starts from
/// what session 1 learned. Its first cycle's max |M| must be at most 25 % of session 1's.
#[test]
fn the_next_session_on_another_station_starts_from_what_the_last_one_learned() {
    let mut rows = Vec::new();
    for law in [LawName::Aoilc, LawName::Noilc] {
        for (k, knee) in [KneeType::Varus, KneeType::Normal, KneeType::Valgus]
            .into_iter()
            .enumerate()
        {
            let dir = tempfile::tempdir().unwrap();
            let mut store = SqliteStore::open(&dir.path().join("db")).unwrap();
            let rx = Prescription {
                law,
                ..Prescription::default()
            };
            let patient = format!("P-{k}");
            register(&mut store, &patient, &rx);
            let mut s1 = open(idle_spec("s1"), &mut store);
            let mut s2 = open(idle_spec("s2"), &mut store);
            let day = |seed| SimulationOptions {
                seed,
                ..SimulationOptions::default()
            };
            let mut p = LegPressPatient::new(knee, 0.1, day(1));
            assert_eq!(start(&mut s1, &mut store, &patient), WarmStart::Nominal);
            let first = train(&mut s1, &mut store, &mut p, 10);
            s1.end_session("anna", &mut store).unwrap();
            let mut p = LegPressPatient::new(knee, 0.1, day(2));
            let warm = start(&mut s2, &mut store, &patient);
            assert!(
                matches!(warm, WarmStart::Carried { mapped: false, .. }),
                "{warm:?}"
            );
            let second = train(&mut s2, &mut store, &mut p, 3);
            let ratio = second[0] / first[0];
            rows.push(format!(
                "{law} {knee:?}: session 1 cycle 1 {:.2} Nm, cycle 10 {:.2} Nm; session 2 cycle 1 {:.2} Nm ({:.0} %)",
                first[0],
                first[9],
                second[0],
                100.0 * ratio
            ));
            assert!(ratio <= 0.25, "{}", rows.last().unwrap());
            // and the restart of station s2 keeps the carried history (same next step)
            let next = s2.trajectory();
            drop(s2);
            let s2 = open(idle_spec("s2"), &mut store);
            assert_eq!(s2.trajectory(), next);
        }
    }
    for r in &rows {
        eprintln!("warm start: {r}");
    }
}

/// A changed prescription (range of motion 30-60 deg, 6 s cycles) carries the learned
/// trajectory over by path phase: its sampling follows the prescription, it stays within the
/// limits, and the first cycle of the new session is still far better than the nominal start.
#[test]
fn a_changed_prescription_carries_the_learning_over_by_path_phase() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = SqliteStore::open(&dir.path().join("db")).unwrap();
    register(&mut store, "P-7", &Prescription::default());
    let mut st = open(idle_spec("s1"), &mut store);
    let mut p = LegPressPatient::new(KneeType::Valgus, 0.1, SimulationOptions::default());
    start(&mut st, &mut store, "P-7");
    let first = train(&mut st, &mut store, &mut p, 10);
    st.end_session("anna", &mut store).unwrap();
    let changed = Prescription {
        flexion_deg: [30.0, 60.0],
        duration_s: 6.0,
        ..Prescription::default()
    };
    register(&mut store, "P-7", &changed);
    let warm = start(&mut st, &mut store, "P-7");
    assert!(
        matches!(warm, WarmStart::Carried { mapped: true, .. }),
        "{warm:?}"
    );
    let t = st.trajectory();
    assert_eq!(t.alpha.len(), 61);
    let u = interleave(&[t.alpha.clone(), t.y.clone()]);
    st.limits().check(&u).unwrap();
    // the reference follows the prescription: from 60 deg flexion to 30 and back
    let r = st.reference();
    assert!((r[1] + 60.0).abs() < 1e-9 && (r[61] + 30.0).abs() < 1e-9);
    let second = train(&mut st, &mut store, &mut p, 2);
    eprintln!(
        "prescription change: session 1 cycle 1 {:.2} Nm, cycle 10 {:.2} Nm; new prescription cycle 1 {:.2} Nm",
        first[0], first[9], second[0]
    );
    assert!(second[0] <= 0.5 * first[0], "{second:?} vs {first:?}");
}

#[test]
fn carrying_over_to_the_same_prescription_is_the_learned_trajectory_itself() {
    let limits = InputLimits::paper();
    let rx = Prescription::default();
    let t = TrajectoryMsg {
        station: "s".into(),
        cycle: 12,
        ts: 0.1,
        alpha: (0..71).map(|k| (k as f64 * 0.1).sin().min(0.9)).collect(),
        y: (0..71)
            .map(|k| 0.7 + 0.05 * (k as f64 * 0.05).sin())
            .collect(),
        halt: false,
        calibration: false,
    };
    let mut t = t;
    t.alpha[70] = t.alpha[69];
    t.y[70] = t.y[69];
    let c = carry_over(&t, &rx, &rx, 71, 0.1, -255.0, &limits);
    assert_eq!((c.alpha, c.y, c.cycle), (t.alpha, t.y, 1));
}

/// A database written by the version before patients (schema version 0: two stations, their
/// sessions and cycles, an account) opens with all its history: migrated once, the stations
/// resume where they stopped, the account is there.
#[test]
fn a_database_of_the_previous_version_opens_with_all_its_history() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("rehab-ilc.sqlite");
    std::fs::copy(
        concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/schema-v0.sqlite"
        ),
        &db,
    )
    .unwrap();
    let version = |db: &std::path::Path| -> i64 {
        common::sql(db)
            .query_row("PRAGMA user_version", [], |r| r.get(0))
            .unwrap()
    };
    assert_eq!(version(&db), 0);
    let before: (i64, i64) = common::sql(&db)
        .query_row(
            "SELECT (SELECT COUNT(*) FROM sessions), (SELECT COUNT(*) FROM cycles)",
            [],
            |r| Ok((r.get(0)?, r.get(1)?)),
        )
        .unwrap();
    assert_eq!(before, (2, 9));
    for _ in 0..2 {
        let mut store = SqliteStore::open(&db).unwrap();
        assert_eq!(version(&db), 3);
        let s1 = open(common::station::spec("s1", "P-001"), &mut store);
        assert_eq!(s1.trajectory().cycle, 7, "6 cycles were accepted on s1");
        assert_eq!(s1.accepted().len(), 6);
        assert_eq!(s1.status().patient.as_deref(), Some("P-001"));
        let s2 = open(common::station::spec("s2", "P-002"), &mut store);
        assert_eq!(s2.trajectory().cycle, 4);
        use rehab_ilc::storage::AccountStore;
        assert!(store.user("anna").unwrap().is_some());
        assert!(store.patients().unwrap().is_empty());
        let sessions = store.patient_sessions("P-001").unwrap();
        assert_eq!(sessions.len(), 1);
        assert_eq!(sessions[0].metrics.len(), 6);
    }
}

/// `rehab-ilc patient`: the same rules from the command line, on the service database.
#[test]
fn patients_from_the_command_line() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("rehab-ilc.toml");
    std::fs::write(&cfg, format!("data_dir = {:?}\n", dir.path())).unwrap();
    let cli = |args: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_rehab-ilc"))
            .arg("patient")
            .args(args)
            .arg("--config")
            .arg(&cfg)
            .output()
            .unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stdout).to_string(),
            String::from_utf8_lossy(&out.stderr).to_string(),
        )
    };
    let (code, out, _) = cli(&["add", "P-555", "--flexion", "25", "65", "--law", "noilc"]);
    assert_eq!(code, Some(0));
    assert!(
        out.contains("flexion 25-65 deg") && out.contains("noilc"),
        "{out}"
    );
    let (code, _, err) = cli(&["add", "John-Smith"]);
    assert_eq!(code, Some(1));
    assert!(err.contains("pseudonym"), "{err}");
    let (code, _, err) = cli(&["add", "P-555"]);
    assert_eq!(code, Some(1));
    assert!(err.contains("registered already"), "{err}");
    let (code, _, err) = cli(&["prescribe", "P-555", "--duration", "30"]);
    assert_eq!(code, Some(1));
    assert!(err.contains("prescription.duration_s"), "{err}");
    let (code, out, _) = cli(&["prescribe", "P-555", "--duration", "6"]);
    assert_eq!(code, Some(0));
    assert!(out.contains("flexion 25-65 deg, 6 s cycles"), "{out}");
    let (_, out, _) = cli(&["list"]);
    assert_eq!(out.lines().count(), 1);
    assert!(out.starts_with("P-555\t"), "{out}");
    let (code, out, _) = cli(&["show", "P-555"]);
    assert_eq!(code, Some(0));
    assert!(out.contains("6 s cycles"), "{out}");
}
