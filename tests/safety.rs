//! The safety net around the learner: deliberately faulty laws injected through the same
//! `LearningLaw` interface, measured-data alarms, and the envelope's checks as properties.

mod common;

use std::time::Duration;

use nalgebra::DVector;
use proptest::prelude::*;
use rehab_ilc::law::{
    Diagnostics, LawError, LawName, LearningLaw, StepContext, StepOutcome, StepStatus,
};
use rehab_ilc::limits::InputLimits;
use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::protocol::{
    AlarmCode, AlarmPriority, CycleMsg, ErrorCode, LearningState, TrajectoryMsg,
};
use rehab_ilc::signal::interleave;
use rehab_ilc::station::{
    Control, FaultPolicy, SafetyEnvelope, Station, StationConfig, StationSpec,
};
use rehab_ilc::storage::{AlarmChange, Store};

/// What a faulty law does instead of learning.
#[derive(Debug, Clone, Copy)]
enum Fault {
    Errs,
    Nan,
    OutsideBounds,
    TooFast,
    FarStart,
    Slow,
    Panics,
}

struct Faulty(Fault);

fn outcome(input: DVector<f64>) -> StepOutcome {
    StepOutcome {
        input,
        diagnostics: Diagnostics {
            status: StepStatus::Direct,
            lambda: None,
            objective: None,
            worst_case_objective: None,
            uncertainty: None,
            iterations: 0,
            solve_seconds: 0.0,
        },
    }
}

impl LearningLaw for Faulty {
    fn kind(&self) -> LawName {
        LawName::Noilc
    }
    fn next_input(&mut self, ctx: &StepContext<'_>) -> Result<StepOutcome, LawError> {
        let last = &ctx.history.last().unwrap().input;
        let n = last.len();
        let mut u = last.clone();
        match self.0 {
            Fault::Errs => return Err(LawError::Dimensions("injected fault".into())),
            Fault::Nan => u[10] = f64::NAN,
            Fault::OutsideBounds => u[20] = 3.0, // alpha beyond 2.5 deg
            Fault::TooFast => u[20] += 0.29 + (u[18] - u[20]).abs().max(0.0) + 0.2,
            Fault::FarStart => {
                // a ramp down from 2.4 deg: within bounds and rates, but farther than 1.5 deg
                // from the hold pose (the first trajectory's end, 0 deg)
                for k in 0..n / 2 {
                    u[2 * k] = (2.4 - 0.2 * k as f64).max(last[2 * k]);
                }
            }
            Fault::Slow => std::thread::sleep(Duration::from_millis(400)),
            Fault::Panics => panic!("injected panic"),
        }
        Ok(outcome(u))
    }
}

fn spec(policy: FaultPolicy) -> StationSpec {
    let mut s = common::station::spec("s", "P-001");
    s.safety.law_deadline_ms = 5000;
    s.safety.start_transfer_samples = 5; // 1.5 deg, 0.1 m between cycles
    s.safety.on_law_fault = policy;
    s
}

fn open(dir: &std::path::Path, spec: StationSpec) -> (Station, impl Store) {
    common::station::open(spec, &dir.join("db.sqlite"))
}

/// The cycle a simulated normal knee gives on trajectory `t`.
fn run(p: &mut LegPressPatient, t: &TrajectoryMsg) -> CycleMsg {
    rehab_ilc::robot::run_cycle(p, t)
}

fn patient(ts: f64) -> LegPressPatient {
    LegPressPatient::new(KneeType::Normal, ts, SimulationOptions::default())
}

fn stored_status(dir: &std::path::Path, cycle: u64) -> String {
    let m: String = common::sql(&dir.join("db.sqlite"))
        .query_row(
            "SELECT metrics FROM cycles WHERE cycle = ?1",
            [cycle as i64],
            |r| r.get(0),
        )
        .unwrap();
    serde_json::from_str::<serde_json::Value>(&m).unwrap()["status"]
        .as_str()
        .unwrap()
        .to_string()
}

#[test]
fn every_faulty_law_falls_back_to_the_last_safe_trajectory_and_the_station_recovers() {
    for (fault, code) in [
        (Fault::Errs, AlarmCode::LawFailed),
        (Fault::Nan, AlarmCode::UnsafeTrajectory),
        (Fault::OutsideBounds, AlarmCode::UnsafeTrajectory),
        (Fault::TooFast, AlarmCode::UnsafeTrajectory),
        (Fault::FarStart, AlarmCode::UnsafeTrajectory),
        (Fault::Slow, AlarmCode::LawDeadline),
        (Fault::Panics, AlarmCode::LawPanicked),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let mut sp = spec(FaultPolicy::Repeat);
        if matches!(fault, Fault::Slow) {
            // the others get a generous deadline: a panic's backtrace can take a while
            sp.safety.law_deadline_ms = 100;
        }
        let (mut st, mut store) = open(dir.path(), sp);
        st.replace_law(Box::new(Faulty(fault)));
        let first = st.trajectory();
        let mut p = patient(first.ts);
        let next = st.submit(&run(&mut p, &first), &mut store).unwrap();
        // the last trajectory that passed, for the next cycle
        assert_eq!((next.cycle, next.halt), (2, false), "{fault:?}");
        assert_eq!(
            (&next.alpha, &next.y),
            (&first.alpha, &first.y),
            "{fault:?}"
        );
        let status = st.status();
        assert!(
            status
                .alarms
                .iter()
                .any(|a| a.code == code && a.priority == AlarmPriority::High),
            "{fault:?}: {:?}",
            status.alarms
        );
        assert_eq!(
            status.state,
            LearningState::Learning,
            "{fault:?}: a fault is no convergence"
        );
        assert!(
            !st.accepted()[0].learned,
            "{fault:?}: recorded, not learned"
        );
        // recorded with the cycle and in the alarm table
        assert_eq!(stored_status(dir.path(), 1), code.to_string(), "{fault:?}");
        assert!(store.alarm_log("s").unwrap().iter().any(|e| matches!(
            &e.change,
            AlarmChange::Raised { code: c, .. } if *c == code
        )));
        // a fault that lost the law (panic, deadline) rebuilds the configured one; the
        // others keep the faulty law, so put the real one back as a therapist would
        if !matches!(fault, Fault::Slow | Fault::Panics) {
            st.replace_law(
                StationConfig::new(spec(FaultPolicy::Repeat), &InputLimits::paper())
                    .unwrap()
                    .law
                    .build(),
            );
        }
        let learned = st.submit(&run(&mut p, &next), &mut store).unwrap();
        let m2 = &st.accepted().last().unwrap().metrics;
        assert_ne!(
            learned.alpha,
            next.alpha,
            "{fault:?}: learning resumes {m2:?} {:?}",
            st.status().alarms
        );
        assert!(st.accepted().last().unwrap().metrics.learned);
    }
}

#[test]
fn with_the_halt_policy_a_fault_halts_is_audited_and_survives_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let (mut st, mut store) = open(dir.path(), spec(FaultPolicy::Halt));
    st.replace_law(Box::new(Faulty(Fault::OutsideBounds)));
    let first = st.trajectory();
    let mut p = patient(first.ts);
    let reply = st.submit(&run(&mut p, &first), &mut store).unwrap();
    assert!(reply.halt);
    assert_eq!(st.status().state, LearningState::Halted);
    let audit = store.audit_trail(Some("s")).unwrap();
    assert_eq!(audit.len(), 1);
    assert_eq!(
        (audit[0].user.as_str(), audit[0].action.as_str().as_str()),
        ("system", "halt")
    );
    assert!(
        audit[0].new.contains("unsafe_trajectory"),
        "{}",
        audit[0].new
    );
    drop(st);
    let (mut st, mut store) = open(dir.path(), spec(FaultPolicy::Halt));
    assert_eq!(st.status().state, LearningState::Halted);
    assert!(st.trajectory().halt);
    assert!(st
        .status()
        .alarms
        .iter()
        .any(|a| a.code == AlarmCode::UnsafeTrajectory));
    // only a therapist resumes
    let next = run(&mut p, &st.trajectory());
    assert_eq!(
        st.submit(&next, &mut store).unwrap_err().code,
        ErrorCode::Halted
    );
    st.control(&Control::Resume, "tom", &mut store).unwrap();
    assert!(!st.trajectory().halt);
}

#[test]
fn implausible_or_alarming_measurements_halt_the_station_until_a_therapist_resumes() {
    type Corrupt = fn(&mut CycleMsg);
    // a worse reading never gets a milder answer: 45 Nm halts, and so do 250 Nm (beyond any
    // plausible knee moment), a non-finite sample, a robot outside its hard limits and a plate
    // force that is not finite, negative or beyond any leg press
    let cases: [(AlarmCode, Corrupt); 11] = [
        (AlarmCode::MomentAboveThreshold, |c| c.m[30] = 45.0),
        (AlarmCode::ThetaOutOfRange, |c| c.theta[40] = 4.0),
        (AlarmCode::ImplausibleJump, |c| c.m[50] += 16.0),
        (AlarmCode::ImplausibleMeasurement, |c| c.m[30] = 250.0),
        (AlarmCode::ImplausibleMeasurement, |c| c.m[3] = f64::NAN),
        (AlarmCode::ImplausibleMeasurement, |c| {
            c.theta[12] = f64::INFINITY
        }),
        (AlarmCode::ImplausibleMeasurement, |c| c.theta[20] = 60.0),
        (AlarmCode::ImplausibleMeasurement, |c| c.alpha[5] = 9.0),
        (AlarmCode::ImplausibleMeasurement, |c| {
            c.force.as_mut().unwrap()[3] = f64::NAN
        }),
        (AlarmCode::ImplausibleMeasurement, |c| {
            c.force.as_mut().unwrap()[40] = -20.0
        }),
        (AlarmCode::ImplausibleMeasurement, |c| {
            c.force.as_mut().unwrap()[60] = 1e6
        }),
    ];
    for (code, corrupt) in cases {
        let dir = tempfile::tempdir().unwrap();
        let (mut st, mut store) = open(dir.path(), spec(FaultPolicy::Repeat));
        let first = st.trajectory();
        let mut p = patient(first.ts);
        let mut c = run(&mut p, &first);
        corrupt(&mut c);
        let reply = st.submit(&c, &mut store).unwrap();
        assert!(reply.halt, "{code}");
        let status = st.status();
        assert_eq!(status.state, LearningState::Halted, "{code}");
        assert_eq!(
            status.alarms[0].code, code,
            "{code}: highest priority first"
        );
        assert_eq!(status.alarms[0].priority, AlarmPriority::High);
        assert!(
            !st.accepted()[0].metrics.learned,
            "{code}: not learned from"
        );
        let audit = store.audit_trail(Some("s")).unwrap();
        let entry = audit.last().unwrap();
        assert_eq!(
            (
                entry.user.as_str(),
                entry.action.as_str().as_str(),
                entry.old.as_str()
            ),
            ("system", "halt", "learning"),
            "{code}"
        );
        assert!(
            entry
                .new
                .starts_with(&format!("halted at cycle 1: {code}: ")),
            "{code}: {}",
            entry.new
        );
        // the robot's next submission is refused; the retry of this one gets the same answer
        assert_eq!(st.submit(&c, &mut store).unwrap(), reply, "{code}");
        st.control(&Control::Resume, "tom", &mut store).unwrap();
        let t = st.trajectory();
        assert!(!t.halt);
        assert_eq!(
            (t.cycle, &t.alpha),
            (2, &first.alpha),
            "{code}: nothing learned"
        );
    }
    // an implausible cycle is kept as evidence, not learned, and the halt survives a restart
    let dir = tempfile::tempdir().unwrap();
    let (mut st, mut store) = open(dir.path(), spec(FaultPolicy::Repeat));
    let first = st.trajectory();
    let mut c = run(&mut patient(first.ts), &first);
    c.m[30] = 250.0;
    c.theta[7] = f64::NAN;
    assert!(st.submit(&c, &mut store).unwrap().halt);
    drop(st);
    let (st, _store) = open(dir.path(), spec(FaultPolicy::Repeat));
    assert_eq!(st.status().state, LearningState::Halted);
    assert!(st.trajectory().halt);
    assert_eq!(
        st.status().alarms[0].code,
        AlarmCode::ImplausibleMeasurement
    );
    let kept = &st.accepted()[0];
    assert_eq!(kept.msg.m[30], 250.0);
    assert!(
        kept.msg.theta[7].is_nan(),
        "the raw submission is the evidence"
    );
    assert!(!kept.learned);
    assert!(kept.flag.as_deref().unwrap_or("").contains("implausible"));
    assert!(
        kept.metrics.max_abs_m == 250.0 && kept.metrics.rmse_theta.is_finite(),
        "{:?}",
        kept.metrics
    );

    // a lower threshold set by a therapist applies to the very next cycle
    let dir = tempfile::tempdir().unwrap();
    let (mut st, mut store) = open(dir.path(), spec(FaultPolicy::Repeat));
    st.control(
        &Control::Limits(rehab_ilc::station::LimitsOverride {
            moment_alarm: Some(5.0),
            ..Default::default()
        }),
        "tom",
        &mut store,
    )
    .unwrap();
    let first = st.trajectory();
    let mut valgus = LegPressPatient::new(KneeType::Valgus, first.ts, SimulationOptions::default());
    let reply = st.submit(&run(&mut valgus, &first), &mut store).unwrap();
    assert!(
        reply.halt,
        "valgus knee's first cycle reaches 19.5 Nm > 5 Nm"
    );
}

fn limits() -> InputLimits {
    InputLimits::paper()
}

/// A trajectory within the paper's limits: a random walk inside bounds at most `rate` per step.
fn admissible() -> impl Strategy<Value = TrajectoryMsg> {
    (
        proptest::collection::vec(-1.0..1.0f64, 71),
        proptest::collection::vec(-1.0..1.0f64, 71),
        -2.5..2.5f64,
        0.655..0.8f64,
    )
        .prop_map(|(da, dy, a0, y0)| {
            let walk = |steps: &[f64], start: f64, lo: f64, hi: f64, rate: f64| {
                let mut v = vec![start];
                for s in &steps[1..] {
                    let last = *v.last().unwrap();
                    v.push((last + s * rate).clamp(lo, hi));
                }
                v
            };
            TrajectoryMsg {
                station: "s".into(),
                cycle: 1,
                ts: 0.1,
                alpha: walk(&da, a0, -2.5, 2.5, 0.3),
                y: walk(&dy, y0, 0.655, 0.8, 0.02),
                halt: false,
                calibration: false,
            }
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(500))]

    #[test]
    fn the_envelope_passes_admissible_trajectories(t in admissible()) {
        let env = SafetyEnvelope::new(&limits(), 71, 10);
        prop_assert!(env.check(&t).is_ok());
        // and agrees with the engine's own, separately written check
        let u = interleave(&[t.alpha.clone(), t.y.clone()]);
        prop_assert!(limits().check(&u).is_ok());
        prop_assert!(env.check_start(&t, (t.alpha[0], t.y[0])).is_ok());
    }

    #[test]
    fn the_envelope_refuses_any_single_violation(
        t in admissible(),
        k in 0usize..71,
        which in 0usize..6,
        amount in 0.001..5.0f64,
    ) {
        let env = SafetyEnvelope::new(&limits(), 71, 10);
        let mut bad = t.clone();
        match which {
            0 => bad.alpha[k] = 2.5 + amount,
            1 => bad.y[k] = 0.655 - amount / 50.0,
            2 => bad.alpha[k] = f64::NAN,
            3 => { bad.y.pop(); }
            4 => {
                // a step beyond the rate at k (k >= 1)
                let k = k.max(1);
                let dir = if bad.alpha[k - 1] > 0.0 { -1.0 } else { 1.0 };
                bad.alpha[k] = bad.alpha[k - 1] + dir * (0.3 + amount.min(2.0));
            }
            _ => {
                // a start the robot cannot reach from its pose in 10 samples (3 deg)
                let pose = (t.alpha[0] + 3.0 + amount, t.y[0]);
                prop_assert!(env.check_start(&bad, pose).is_err());
                let pose = (t.alpha[0], t.y[0] - 0.2 - amount);
                prop_assert!(env.check_start(&bad, pose).is_err());
                return Ok(());
            }
        }
        prop_assert!(env.check(&bad).is_err(), "{which} at {k} passed");
    }
}

#[test]
fn the_trajectory_an_override_superseded_survives_a_restart_so_running_it_is_no_deviation() {
    let dir = tempfile::tempdir().unwrap();
    let (mut st, mut store) = open(dir.path(), spec(FaultPolicy::Repeat));
    let first = st.trajectory();
    // the robot fetched `first` and runs it while a therapist tightens y under it
    let y_max = first.y.iter().cloned().fold(f64::MIN, f64::max) - 0.01;
    st.control(
        &Control::Limits(rehab_ilc::station::LimitsOverride {
            y: Some([0.655, y_max]),
            ..Default::default()
        }),
        "tom",
        &mut store,
    )
    .unwrap();
    assert_ne!(
        st.trajectory().y,
        first.y,
        "the pending trajectory was reissued"
    );
    let ran = run(&mut patient(first.ts), &first);
    // the service restarts before the robot submits
    drop((st, store));
    let (mut st, mut store) = open(dir.path(), spec(FaultPolicy::Repeat));
    st.submit(&ran, &mut store).unwrap();
    let accepted = st.accepted().last().unwrap();
    assert_eq!(
        accepted.flag, None,
        "running the superseded trajectory is no deviation"
    );
    assert!(accepted.learned);
    assert!(!st
        .status()
        .alarms
        .iter()
        .any(|a| a.code == AlarmCode::InputDeviation));
}
