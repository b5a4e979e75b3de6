//! A new patient's calibration at the station (issue #25, `docs/conventions.md` section 4),
//! on a real SQLite store: a session of a patient without a learned session starts with a
//! calibration cycle at a light push; its fit is stored with the session's cycles, the first
//! loaded cycle starts from it and the law steps on the force-scheduled model; a restart
//! during or after the calibration resumes it exactly; a cycle without a measured force, a
//! fit refused twice, a therapist's repeat and skip; a returning patient starts warm.
//! Population members from seeds the other tests do not use (4000-4019).

use rehab_ilc::limits::InputLimits;
use rehab_ilc::plant::{KneeType, LegPressPatient, Population, SimulationOptions};
use rehab_ilc::protocol::{AlarmCode, CycleMsg, CycleStatus, LearningState};
use rehab_ilc::robot::run_cycle;
use rehab_ilc::station::{
    Control, Prescription, SessionStart, Station, StationConfig, StationId, StationSpec, WarmStart,
    KEEP_HISTORY,
};
use rehab_ilc::storage::{
    AuditAction, AuditEntry, PatientRecord, PatientStore, SqliteStore, Store,
};

fn store(db: &std::path::Path) -> SqliteStore {
    SqliteStore::open(db).unwrap()
}

/// The moment alarm of the station's default configuration [Nm].
const MOMENT_ALARM: f64 = 40.0;

fn idle_spec(id: &str) -> StationSpec {
    let mut s = StationSpec::new(StationId::parse(id).unwrap(), "P-0");
    s.patient = None;
    s.safety.law_deadline_ms = 20_000;
    s
}

fn open(store: &mut dyn Store) -> Station {
    let device = InputLimits::paper();
    Station::open(
        StationConfig::new(idle_spec("s1"), &device).unwrap(),
        &device,
        store,
    )
    .unwrap()
}

fn register<S: Store + PatientStore>(store: &mut S, pseudonym: &str) {
    let audit = AuditEntry::new(
        "anna",
        "",
        AuditAction::Prescription,
        String::new(),
        pseudonym.into(),
    );
    let record = PatientRecord {
        pseudonym: pseudonym.into(),
        created_at: 0.0,
        prescription: serde_json::to_string(&Prescription::default()).unwrap(),
    };
    store.put_patient(&record, &audit).unwrap();
}

/// Starts a session of `patient` as the dashboard does by default (a calibration cycle
/// exactly when the patient has no learned session).
fn start<S: Store + PatientStore>(st: &mut Station, store: &mut S, patient: &str) -> WarmStart {
    let start = SessionStart::new(
        patient,
        Prescription::default(),
        store.carryover(patient, KEEP_HISTORY).unwrap(),
    );
    st.start_session(&start, "anna", store).unwrap()
}

fn peak(c: &CycleMsg) -> f64 {
    c.m.iter().fold(0.0_f64, |a, v| a.max(v.abs()))
}

fn member(seed: u64) -> LegPressPatient {
    let m = Population::default().member(seed);
    LegPressPatient::with_parameters(m.params, 0.1, m.session)
}

/// A member's session at the station: the calibration (if asked) and `loaded` loaded cycles.
struct MemberRun {
    /// The calibration's fit was usable (`None`: no calibration ran to its end).
    fitted: Option<bool>,
    /// max |M| of each loaded cycle that ran [Nm].
    peaks: Vec<f64>,
    /// The alarm the station halted with, if it did.
    halted: Option<(AlarmCode, String)>,
}

/// Runs member `seed` through a station from a new session (with a calibration cycle first
/// when `calibrate`), checking the calibration's rules on the way, up to `loaded` loaded
/// cycles or a halt.
fn station_run(seed: u64, calibrate: bool, loaded: usize) -> MemberRun {
    let dir = tempfile::tempdir().unwrap();
    let mut store = store(&dir.path().join("db"));
    let mut st = open(&mut store);
    register(&mut store, "P-1");
    let mut start = SessionStart::new("P-1", Prescription::default(), None);
    start.calibrate = calibrate;
    st.start_session(&start, "anna", &mut store).unwrap();
    let mut p = member(seed);
    let halted = |st: &Station| {
        (st.status().state == LearningState::Halted).then(|| {
            let a = &st.status().alarms[0];
            (a.code, a.message.clone())
        })
    };
    let mut fitted = None;
    if calibrate {
        let t = st.trajectory();
        assert!(t.calibration && !t.halt && st.status().calibrating);
        assert!(
            t.alpha.iter().all(|a| a.abs() <= 0.5 + 1e-12),
            "{:?}",
            t.alpha
        );
        let cal = run_cycle(&mut p, &t);
        let full = p.params.force;
        let light = cal.force.as_ref().unwrap().iter().sum::<f64>() / cal.m.len() as f64;
        // the member's light push: about 300 N (150-600 N) with its own variation
        assert!(
            light < 700.0 && light < full,
            "a light push: {light} N of {full} N"
        );
        let next = st.submit(&cal, &mut store).unwrap();
        if let Some(h) = halted(&st) {
            // halted on the calibration cycle: it stays pending for after the resume
            assert!(next.halt);
            st.control(&Control::Resume, "anna", &mut store).unwrap();
            assert!(st.trajectory().calibration, "member {seed}");
            return MemberRun {
                fitted,
                peaks: Vec::new(),
                halted: Some(h),
            };
        }
        let m = st.accepted()[0].metrics.clone();
        assert_eq!((m.status, m.learned), (CycleStatus::Calibration, false));
        let outcome = m.calibration.expect("the calibration's outcome");
        let status = st.status();
        assert_eq!(
            status.progress.unwrap().repetition,
            1,
            "a calibration is no repetition"
        );
        fitted = Some(outcome.fit.is_some());
        match outcome.fit {
            Some(fit) => {
                assert_eq!(status.calibration, Some(fit));
                assert!(!next.calibration && next.cycle == 2);
            }
            None => assert!(
                status
                    .alarms
                    .iter()
                    .any(|a| a.code == AlarmCode::CalibrationUnusable),
                "member {seed}: {outcome:?} {:?}",
                status.alarms
            ),
        }
    }
    let mut peaks = Vec::new();
    while peaks.len() < loaded {
        let t = st.trajectory();
        let c = run_cycle(&mut p, &t);
        st.submit(&c, &mut store).unwrap();
        if !t.calibration {
            peaks.push(peak(&c));
        }
        if let Some(h) = halted(&st) {
            return MemberRun {
                fitted,
                peaks,
                halted: Some(h),
            };
        }
    }
    MemberRun {
        fitted,
        peaks,
        halted: None,
    }
}

/// On 20 members (0.5x-3x the model's moment gain, their own leg lengths, noise, force
/// variation and foot repositioning): the calibration cycle fits, the first loaded cycle
/// starts from it (the member's own plate path and cancelling tilt), no cycle halts (the
/// nominal plate path stretches some members' knees to full extension, `theta_out_of_range`;
/// the calibration's path stops short of it), and the first loaded cycles reach the issue's
/// goals through the station.
#[test]
fn a_new_patient_calibrates_then_starts_loaded_from_the_fit() {
    let (mut firsts, mut by_second, mut by_third, mut fitted) = (Vec::new(), 0, 0, 0);
    let n = 20_usize;
    for seed in 4000..4000 + n as u64 {
        let run = station_run(seed, true, 3);
        fitted += usize::from(run.fitted == Some(true));
        assert_eq!(run.halted, None, "member {seed}: {:?}", run.peaks);
        let peaks = run.peaks;
        assert!(
            peaks.iter().all(|m| *m < MOMENT_ALARM),
            "member {seed}: {peaks:?}"
        );
        firsts.push(peaks[0]);
        by_second += usize::from(peaks[..2].iter().any(|m| *m < 1.0));
        by_third += usize::from(peaks.iter().any(|m| *m < 1.0));
        eprintln!("member {seed}: first loaded {peaks:.2?}");
    }
    let within_3 = firsts.iter().filter(|m| **m <= 3.0).count();
    eprintln!(
        "fitted {fitted}/{n}, first loaded <= 3 Nm {within_3}/{n}, < 1 Nm by the 2nd \
         {by_second}/{n}, by the 3rd {by_third}/{n}"
    );
    assert!(fitted + 1 >= n, "fitted {fitted}/{n}");
    assert!(
        within_3 * 10 >= n * 8,
        "first loaded <= 3 Nm: {within_3}/{n}"
    );
    assert!(
        by_second * 10 >= n * 8,
        "< 1 Nm by the 2nd: {by_second}/{n}"
    );
    assert!(by_third * 10 >= n * 9, "< 1 Nm by the 3rd: {by_third}/{n}");
}

/// The figures of `docs/reproduction.md` ("At the station"): the cohort's members 1000-1099
/// through the station, with and without the calibration, 10 loaded cycles each. A
/// measurement, not a check: `cargo test --test calibration_station -- --ignored --nocapture`.
#[test]
#[ignore = "a measurement: prints the station's figures over 100 members"]
fn station_figures_over_the_cohort_members() {
    for calibrate in [false, true] {
        let (mut above, mut firsts, mut by_second, mut by_third, mut halts) =
            (0, Vec::new(), 0, 0, std::collections::BTreeMap::new());
        let (mut fitted, mut calibrations, mut ran) = (0, 0, 0);
        for seed in 1000..1100 {
            let run = station_run(seed, calibrate, 10);
            calibrations += usize::from(run.fitted.is_some());
            fitted += usize::from(run.fitted == Some(true));
            above += usize::from(run.peaks.iter().any(|m| *m > MOMENT_ALARM));
            if let Some((code, _)) = &run.halted {
                *halts.entry(format!("{code}")).or_insert(0) += 1;
            }
            if run.peaks.len() < 3 {
                continue;
            }
            ran += 1;
            firsts.push(run.peaks[0]);
            by_second += usize::from(run.peaks[..2].iter().any(|m| *m < 1.0));
            by_third += usize::from(run.peaks[..3].iter().any(|m| *m < 1.0));
        }
        firsts.sort_by(f64::total_cmp);
        let median = firsts.get(firsts.len() / 2).copied().unwrap_or(f64::NAN);
        let within_3 = firsts.iter().filter(|m| **m <= 3.0).count();
        println!(
            "calibrate {calibrate}: fitted {fitted}/{calibrations}; members with a loaded cycle \
             above {MOMENT_ALARM} Nm: {above}; halts {halts:?}; of the {ran} with 3 loaded cycles: \
             first median {median:.2} Nm, first <= 3 Nm {within_3}, < 1 Nm by the 2nd {by_second}, \
             by the 3rd {by_third}"
        );
    }
}

/// A restart while the calibration is pending sends it again; a restart after it keeps the
/// fit (read back from the stored cycle) and the trajectory it gave; the learner steps on it.
#[test]
fn a_restart_during_or_after_the_calibration_resumes_it() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("db");
    let mut s = store(&db);
    let mut st = open(&mut s);
    register(&mut s, "P-2");
    start(&mut st, &mut s, "P-2");
    let pending = st.trajectory();
    drop(st);
    drop(s);
    let mut s = store(&db);
    let mut st = open(&mut s);
    assert_eq!(st.trajectory(), pending, "the calibration is sent again");
    assert!(st.status().calibrating);
    let mut p = member(4100);
    let next = st.submit(&run_cycle(&mut p, &pending), &mut s).unwrap();
    let fit = st.status().calibration.expect("a fit");
    drop(st);
    drop(s);
    let mut s = store(&db);
    let mut st = open(&mut s);
    assert_eq!(st.status().calibration, Some(fit), "the fit is read back");
    assert_eq!(st.trajectory(), next);
    assert!(!st.status().calibrating);
    // both go on alike from here: the reopened one and one that ran without a restart
    let c = run_cycle(&mut p, &next);
    let reopened = st.submit(&c, &mut s).unwrap();
    let dir2 = tempfile::tempdir().unwrap();
    let mut s2 = store(&dir2.path().join("db"));
    let mut st2 = open(&mut s2);
    register(&mut s2, "P-2");
    start(&mut st2, &mut s2, "P-2");
    let mut p2 = member(4100);
    st2.submit(&run_cycle(&mut p2, &st2.trajectory()), &mut s2)
        .unwrap();
    assert_eq!(st2.status().calibration, Some(fit));
    let c2 = run_cycle(&mut p2, &st2.trajectory());
    assert_eq!(c2, c);
    assert_eq!(st2.submit(&c2, &mut s2).unwrap(), reopened);
}

/// A calibration cycle without a measured force starts the session from the nominal model
/// at once; a fit refused (a push that tells nothing) is repeated once, then the session
/// starts from the nominal model; each raises `calibration_unusable`.
#[test]
fn an_unusable_calibration_falls_back_to_the_nominal_model() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = store(&dir.path().join("db"));
    let mut st = open(&mut s);
    register(&mut s, "P-3");
    register(&mut s, "P-4");
    // the first trajectory a session without calibration starts with
    let nominal = {
        let d = tempfile::tempdir().unwrap();
        let mut s = store(&d.path().join("db"));
        let mut st = open(&mut s);
        register(&mut s, "P-3");
        let mut start = SessionStart::new("P-3", Prescription::default(), None);
        start.calibrate = false;
        assert_eq!(
            st.start_session(&start, "anna", &mut s).unwrap(),
            WarmStart::Nominal
        );
        st.trajectory()
    };
    start(&mut st, &mut s, "P-3");
    let mut p = LegPressPatient::new(KneeType::Normal, 0.1, SimulationOptions::default());
    let mut c = run_cycle(&mut p, &st.trajectory());
    c.force = None;
    let next = st.submit(&c, &mut s).unwrap();
    assert!(!next.calibration);
    assert_eq!(
        (next.alpha.clone(), next.y.clone()),
        (nominal.alpha.clone(), nominal.y.clone())
    );
    let alarms = st.status().alarms;
    assert!(
        alarms
            .iter()
            .any(|a| a.code == AlarmCode::CalibrationUnusable
                && a.message.contains("no measured force")),
        "{alarms:?}"
    );

    st.end_session("anna", &mut s).unwrap();
    start(&mut st, &mut s, "P-4");
    for attempt in 1..=2 {
        let t = st.trajectory();
        assert!(t.calibration, "attempt {attempt}");
        let mut c = run_cycle(&mut p, &t);
        // a moment the tilt does not explain: the fit is refused
        for (k, m) in c.m.iter_mut().enumerate() {
            *m = if k % 2 == 0 { 3.0 } else { -3.0 };
        }
        let next = st.submit(&c, &mut s).unwrap();
        let refused = st
            .accepted()
            .last()
            .unwrap()
            .metrics
            .calibration
            .clone()
            .unwrap();
        assert!(refused.fit.is_none() && refused.refused.is_some());
        assert_eq!(next.calibration, attempt == 1, "repeated once only");
    }
    assert_eq!(st.trajectory().alpha, nominal.alpha);
    assert_eq!(st.status().calibration, None);
    assert_eq!(st.status().progress.unwrap().repetition, 1);
}

/// A therapist skips a pending calibration (the nominal first trajectory instead, audited) or
/// asks for one mid-session (the pending cycle calibrates; its fit then steps the law); a
/// skip with nothing pending is refused and changes nothing; an idle station refuses both.
#[test]
fn a_therapist_skips_or_repeats_the_calibration() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = store(&dir.path().join("db"));
    let mut st = open(&mut s);
    assert!(st.control(&Control::Calibrate, "anna", &mut s).is_err());
    register(&mut s, "P-5");
    start(&mut st, &mut s, "P-5");
    let calibration = st.trajectory();
    assert!(st
        .control(&Control::SkipCalibration, "anna", &mut s)
        .unwrap());
    let loaded = st.trajectory();
    assert!(!loaded.calibration && loaded.cycle == 1);
    assert!(st
        .control(&Control::SkipCalibration, "anna", &mut s)
        .is_err());
    assert_eq!(st.trajectory(), loaded, "a refused skip changes nothing");
    let mut p = LegPressPatient::new(KneeType::Valgus, 0.1, SimulationOptions::default());
    for _ in 0..2 {
        let t = st.trajectory();
        st.submit(&run_cycle(&mut p, &t), &mut s).unwrap();
    }
    assert_eq!(st.status().calibration, None);
    assert!(st.control(&Control::Calibrate, "anna", &mut s).unwrap());
    assert!(
        !st.control(&Control::Calibrate, "anna", &mut s).unwrap(),
        "already pending"
    );
    let t = st.trajectory();
    assert!(t.calibration && t.cycle == 3);
    assert_eq!(
        (t.alpha.clone(), t.y.clone()),
        (calibration.alpha.clone(), calibration.y.clone())
    );
    let next = st.submit(&run_cycle(&mut p, &t), &mut s).unwrap();
    assert!(st.status().calibration.is_some() && !next.calibration);
    assert_eq!(
        st.status().progress.unwrap().repetition,
        3,
        "two loaded cycles ran"
    );
    let actions: Vec<AuditAction> = s
        .audit_trail(Some("s1"))
        .unwrap()
        .iter()
        .map(|e| e.action)
        .collect();
    assert!(actions.contains(&AuditAction::SkipCalibration));
    assert!(actions.contains(&AuditAction::Calibrate));
}

/// A returning patient (a learned session before) starts warm, without a calibration.
#[test]
fn a_returning_patient_starts_warm_without_calibration() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = store(&dir.path().join("db"));
    let mut st = open(&mut s);
    register(&mut s, "P-6");
    start(&mut st, &mut s, "P-6");
    let mut p = member(4200);
    for _ in 0..4 {
        let t = st.trajectory();
        st.submit(&run_cycle(&mut p, &t), &mut s).unwrap();
    }
    st.end_session("anna", &mut s).unwrap();
    assert!(matches!(
        start(&mut st, &mut s, "P-6"),
        WarmStart::Carried { .. }
    ));
    assert!(!st.trajectory().calibration);
}
