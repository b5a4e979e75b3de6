//! The station as a state machine, tested as one (issue #31, point 4). A property test drives
//! one `Station` on a real SQLite store through random sequences of what can happen to it
//! (a robot's submissions: good, deviating, aborted, of the wrong length or number, stale,
//! hazardous; retries and altered retries; a therapist's controls and limit overrides; robots
//! joining and leaving; sessions starting and ending; the service restarting between any two
//! steps) and checks after every step a small model of what the product promises:
//!
//! 1. every trajectory offered (`trajectory()`, every answer) lies within the limits in force
//!    and the device's hard limits; the limits and the moment alarm in force are the ones the
//!    therapist's overrides and the session's prescription set; a moving answer to a cycle
//!    starts within reach of where that cycle ended;
//! 2. nothing acknowledged is lost: the store holds exactly the acknowledged cycles of every
//!    session, in order, after any restart; the next expected cycle never goes backwards;
//! 3. a retried submission gets the trajectory the station offers, changes nothing, and (as
//!    nothing but the documented causes changes the pending trajectory) the same answer as
//!    the first time, also across restarts;
//! 4. every hazard (a non-finite or implausible value, a moment above the alarm threshold,
//!    Theta outside its range, an implausible jump) is acknowledged with the halt trajectory,
//!    halts the station with a high alarm about that cycle and is not learned from; a halted,
//!    idle or holding station offers only the hold pose and refuses new cycles;
//! 5. one robot is served: the binding follows the documented rules (first to announce
//!    itself, moved only when it leaves or is released, kept across restarts), every other
//!    robot is refused `station_busy` and changes nothing, `station_busy` is present exactly
//!    while another robot is;
//! 6. the alarm lifecycle (`src/station/alarms.rs`, `proto/README.md` "Alarms"): shown means
//!    present or latched and unacknowledged; high and one-off alarms are latched; a raised
//!    high alarm stays shown until acknowledged; only acknowledgements acknowledge (resume and
//!    reset do not); acknowledging does not resume; a refused acknowledgement stores nothing;
//!    the signal is the highest unacknowledged priority; one present alarm per condition; a
//!    clean cycle ends the measured-data and deviation conditions, a full cycle
//!    `repeated_aborts` (raised by the third abort in a row), a new session the cycle
//!    conditions; a restart shows the same;
//!
//! and, besides: every control that changed something, every refusal and every halt by the
//! station is audited (one entry, by whom), nothing else is; the patient, law, prescription
//! and state (learning, paused, halted, idle) are the ones the steps leave.
//!
//! It found two defects, fixed since and kept as regression tests at the end (a Pause took a
//! halted station out of its halt; a rest ended by `go_on` came back after a restart).
//! `STATION_MACHINE_CASES` sets the number of sequences (default [`CI_CASES`]); the ignored
//! test runs 10^4. A failing sequence is shrunk by proptest and its seed kept in
//! `tests/station_machine.proptest-regressions`.

mod common;

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use proptest::prelude::*;
use proptest::test_runner::{Config, FileFailurePersistence, TestCaseError, TestRunner};
use rehab_ilc::law::LawName;
use rehab_ilc::limits::{ChannelLimits, InputLimits};
use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::protocol::{
    AlarmCode, AlarmPriority, CycleMsg, ErrorCode, LearningState, SessionHold, StatusMsg,
    TrajectoryMsg,
};
use rehab_ilc::signal::interleave;
use rehab_ilc::station::{
    Control, ControlError, LimitsOverride, Prescription, SessionStart, Station, StationSpec,
    APPLIED_MARGIN, FORCE_RANGE, ISSUED_TOLERANCE, KEEP_HISTORY, M_RANGE, THETA_RANGE,
};
use rehab_ilc::storage::{AlarmChange, AuditAction, AuditEntry, PatientStore, Store};

/// Sequences per CI run (14-18 s on the 2-core machine, see `docs/testing.md`).
const CI_CASES: u32 = 500;
/// Sequences of the on-demand run.
const ON_DEMAND_CASES: u32 = 10_000;
/// The station's id.
const STATION: &str = "s";
/// Robot controllers that may announce themselves.
const ROBOTS: [&str; 3] = ["arm-a", "arm-b", "arm-c"];
/// Patients sessions may be started for (the configuration's own patient first).
const PATIENTS: [&str; 2] = ["P-001", "P-002"];
/// The moment alarm of the configuration [Nm].
const CONFIG_MOMENT_ALARM: f64 = 40.0;
/// `[station.safety]` defaults this station runs with.
const THETA_ALLOWED: [f64; 2] = [-110.0, 0.0];
const MAX_JUMP_M: f64 = 15.0;
const MAX_JUMP_THETA: f64 = 10.0;
const TRANSFER_SAMPLES: f64 = 10.0;

// ---------------------------------------------------------------------------------------
// Steps

/// Who a submission comes from.
#[derive(Debug, Clone, Copy)]
enum Who {
    /// The robot the station serves (or `arm-a` while none is bound).
    Bound,
    /// Robot `ROBOTS[i]`, whoever is bound.
    Robot(usize),
    /// A query naming no robot.
    Anonymous,
}

/// A hazard written into a reading.
#[derive(Debug, Clone, Copy)]
enum Hazard {
    NotFinite,
    MomentImplausible,
    ThetaImplausible,
    ForceNegative,
    MomentAboveAlarm,
    ThetaOutOfRange,
    Jump,
}

/// What the robot submits, from the trajectory it fetched (at a sample given in percent of
/// the cycle).
#[derive(Debug, Clone, Copy)]
enum Reading {
    /// What it ran and measured.
    Good,
    /// It applied another alpha at one sample than it was sent.
    Deviating(u8),
    /// The patient broke the cycle off after this share of it.
    Aborted(u8),
    /// One M value is missing.
    BadLength,
    /// The cycle number after the one it ran.
    WrongNumber,
    /// It ran the trajectory it had fetched before (a control replaced it meanwhile).
    Stale,
    /// A hazard at one sample.
    Hazard(Hazard, u8),
    /// A hazard at one sample of a cycle broken off after the second share.
    AbortedHazard(Hazard, u8, u8),
}

/// A therapist's control.
#[derive(Debug, Clone, Copy)]
enum Act {
    Pause,
    Resume,
    Halt,
    Reset,
    Law(LawName),
    /// The k-th shown alarm (one beyond the shown: an alarm that is not shown).
    Acknowledge(usize),
    GoOn,
    AddSet,
    Calibrate,
    SkipCalibration,
}

/// A limits override: each field kept (`None`) or one of a few values, some outside the
/// device's hard limits.
#[derive(Debug, Clone, Copy)]
struct Override {
    alpha: Option<[f64; 2]>,
    y: Option<[f64; 2]>,
    alpha_rate: Option<f64>,
    y_rate: Option<f64>,
    moment_alarm: Option<f64>,
}

/// One thing that happens to the station.
#[derive(Debug, Clone)]
enum Step {
    Submit(Who, Reading),
    /// The robot the station serves runs this many cycles as it is sent them.
    Run(u8),
    /// The robot sends its last acknowledged submission again (altered: with other data).
    Retry {
        altered: bool,
    },
    Control(Act),
    Limits(Override),
    Release,
    Join(usize),
    Leave(usize),
    StartSession {
        patient: usize,
        rx: usize,
        calibrate: bool,
    },
    EndSession,
    Restart,
}

impl Step {
    /// The step's kind, for the coverage summary.
    fn kind(&self) -> String {
        match self {
            Step::Submit(_, Reading::Hazard(h, _)) => format!("submit hazard {h:?}"),
            Step::Submit(_, Reading::AbortedHazard(..)) => "submit aborted hazard".into(),
            Step::Submit(_, r) => {
                let name = format!("{r:?}");
                format!("submit {}", name.split('(').next().unwrap_or(&name))
            }
            Step::Run(_) => "run".into(),
            Step::Retry { altered: false } => "retry".into(),
            Step::Retry { altered: true } => "retry altered".into(),
            Step::Control(Act::Law(_)) => "control law".into(),
            Step::Control(Act::Acknowledge(_)) => "control acknowledge".into(),
            Step::Control(a) => format!("control {a:?}"),
            Step::Limits(_) => "limits override".into(),
            Step::Release => "release".into(),
            Step::Join(_) => "robot join".into(),
            Step::Leave(_) => "robot leave".into(),
            Step::StartSession { .. } => "session start".into(),
            Step::EndSession => "session end".into(),
            Step::Restart => "restart".into(),
        }
    }
}

/// Prescriptions a session may be started with: a short set, two sets with a long rest, a
/// shorter cycle (51 samples) under another law and alarm, and the most sets there may be.
fn prescriptions() -> [Prescription; 4] {
    [
        Prescription {
            sets: 1,
            repetitions: 2,
            rest_s: 0.0,
            ..Prescription::default()
        },
        Prescription {
            sets: 2,
            repetitions: 2,
            rest_s: 3600.0,
            ..Prescription::default()
        },
        Prescription {
            duration_s: 5.0,
            sets: 3,
            repetitions: 3,
            rest_s: 0.0,
            moment_alarm: 25.0,
            law: LawName::Noilc,
            ..Prescription::default()
        },
        Prescription {
            flexion_deg: [30.0, 60.0],
            sets: 20,
            repetitions: 1,
            rest_s: 3600.0,
            ..Prescription::default()
        },
    ]
}

fn who() -> impl Strategy<Value = Who> {
    prop_oneof![
        8 => Just(Who::Bound),
        1 => (0..ROBOTS.len()).prop_map(Who::Robot),
        1 => Just(Who::Anonymous),
    ]
}

fn hazard() -> impl Strategy<Value = Hazard> {
    prop_oneof![
        Just(Hazard::NotFinite),
        Just(Hazard::MomentImplausible),
        Just(Hazard::ThetaImplausible),
        Just(Hazard::ForceNegative),
        Just(Hazard::MomentAboveAlarm),
        Just(Hazard::ThetaOutOfRange),
        Just(Hazard::Jump),
    ]
}

fn reading() -> impl Strategy<Value = Reading> {
    prop_oneof![
        12 => Just(Reading::Good),
        1 => (0u8..100).prop_map(Reading::Deviating),
        2 => (1u8..100).prop_map(Reading::Aborted),
        1 => Just(Reading::BadLength),
        1 => Just(Reading::WrongNumber),
        1 => Just(Reading::Stale),
        2 => (hazard(), 0u8..100).prop_map(|(h, at)| Reading::Hazard(h, at)),
        1 => (hazard(), 0u8..100, 1u8..100).prop_map(|(h, at, keep)| Reading::AbortedHazard(h, at, keep)),
    ]
}

fn act() -> impl Strategy<Value = Act> {
    prop_oneof![
        1 => Just(Act::Pause),
        10 => Just(Act::Resume),
        1 => Just(Act::Halt),
        1 => Just(Act::Reset),
        1 => prop::sample::select(LawName::ALL.to_vec()).prop_map(Act::Law),
        2 => (0usize..3).prop_map(Act::Acknowledge),
        2 => Just(Act::GoOn),
        2 => Just(Act::AddSet),
        1 => Just(Act::Calibrate),
        1 => Just(Act::SkipCalibration),
    ]
}

fn limits_override() -> impl Strategy<Value = Override> {
    let alpha = prop::option::of(prop::sample::select(vec![
        [-2.5, 2.5],
        [-1.0, 1.0],
        [-0.5, 1.5],
        [-3.0, 1.0], // outside the device's limits
        [1.0, 1.0],  // empty
    ]));
    let y = prop::option::of(prop::sample::select(vec![
        [0.655, 0.8],
        [0.67, 0.76],
        [0.6, 0.8], // outside
    ]));
    let alpha_rate = prop::option::of(prop::sample::select(vec![0.3, 0.1, 0.02, 0.5, 0.0]));
    let y_rate = prop::option::of(prop::sample::select(vec![0.02, 0.005, 0.03]));
    let moment_alarm = prop::option::of(prop::sample::select(vec![40.0, 25.0, 5.0, 150.0, 4.0]));
    (alpha, y, alpha_rate, y_rate, moment_alarm).prop_map(|(alpha, y, alpha_rate, y_rate, m)| {
        Override {
            alpha,
            y,
            alpha_rate,
            y_rate,
            moment_alarm: m,
        }
    })
}

fn step() -> impl Strategy<Value = Step> {
    prop_oneof![
        10 => (who(), reading()).prop_map(|(w, r)| Step::Submit(w, r)),
        2 => (1u8..5).prop_map(Step::Run),
        3 => prop::bool::weighted(0.25).prop_map(|altered| Step::Retry { altered }),
        6 => act().prop_map(Step::Control),
        2 => limits_override().prop_map(Step::Limits),
        1 => Just(Step::Release),
        2 => (0..ROBOTS.len()).prop_map(Step::Join),
        1 => (0..ROBOTS.len()).prop_map(Step::Leave),
        6 => (0..PATIENTS.len(), 0..prescriptions().len(), any::<bool>())
            .prop_map(|(patient, rx, calibrate)| Step::StartSession { patient, rx, calibrate }),
        1 => Just(Step::EndSession),
        2 => Just(Step::Restart),
    ]
}

fn sequence() -> impl Strategy<Value = Vec<Step>> {
    prop::collection::vec(step(), 1..40)
}

// ---------------------------------------------------------------------------------------
// The model

/// What the model knows of the station: its own account of the state, the sessions and what
/// was acknowledged in them, the robots, the limits in force and the acknowledgements made.
#[derive(Debug, Clone)]
struct Model {
    idle: bool,
    halted: bool,
    paused: bool,
    /// The active session's id (0 while idle), its patient and its prescription.
    session: i64,
    patient: Option<String>,
    rx: Option<Prescription>,
    /// The law in force, and the one a therapist switched to (stored with the overrides,
    /// cleared by a session start).
    law: LawName,
    stored_law: Option<LawName>,
    /// Every session seen, with the cycles acknowledged in it, in order.
    sessions: Vec<(i64, Vec<CycleMsg>)>,
    /// Aborted cycles acknowledged in the active session.
    aborted: u64,
    /// The last acknowledged new submission (any session) and the answer it got.
    last_ack: Option<(CycleMsg, TrajectoryMsg)>,
    /// The trajectory the robot fetched last (what a stale robot still runs).
    fetched: Option<TrajectoryMsg>,
    /// The trajectory a control (limits, calibrate, skip) replaced for the pending cycle,
    /// which the robot may still be running.
    superseded: Option<TrajectoryMsg>,
    /// A therapist ended the rest due after the last accepted cycle (`go_on`).
    went_on: bool,
    bound: Option<String>,
    present: Vec<String>,
    limits: InputLimits,
    moment_alarm: f64,
    /// The moment alarm stored with the overrides (cleared by a session start).
    stored_moment: Option<f64>,
    /// The alarms acknowledged by the steps.
    acknowledged: Vec<u64>,
}

impl Model {
    fn online(&self) -> bool {
        self.bound
            .as_ref()
            .is_some_and(|b| self.present.contains(b))
    }

    fn contested(&self) -> bool {
        self.present
            .iter()
            .any(|r| Some(r.as_str()) != self.bound.as_deref())
    }

    /// The robots after `robot`'s token appeared or vanished (`proto/README.md`, "One robot
    /// per station"): the first to appear is bound; the bound one gone, the robot present
    /// longest is.
    fn presence(&mut self, robot: &str, present: bool) {
        self.present.retain(|r| r != robot);
        if present {
            self.present.push(robot.to_string());
            if self.bound.is_none() {
                self.bound = Some(robot.to_string());
            }
        } else if self.bound.as_deref() == Some(robot) {
            self.bound = self.present.first().cloned();
        }
    }

    /// The cycles acknowledged in the active session.
    fn acked(&self) -> &[CycleMsg] {
        self.sessions
            .iter()
            .find(|(id, _)| *id == self.session)
            .map_or(&[], |(_, c)| c.as_slice())
    }

    fn samples(&self) -> usize {
        self.rx
            .as_ref()
            .map_or(71, |rx| (rx.duration_s / 0.1).round() as usize + 1)
    }

    fn new_session(&mut self, id: i64, rx: Option<Prescription>) -> Result<(), TestCaseError> {
        prop_assert!(
            self.sessions.iter().all(|(s, _)| *s != id),
            "session id {id} reused"
        );
        self.sessions.push((id, Vec::new()));
        self.session = id;
        self.rx = rx;
        self.idle = false;
        self.halted = false;
        self.paused = false;
        self.aborted = 0;
        self.superseded = None;
        self.went_on = false;
        Ok(())
    }
}

/// What the model expects of a submission.
#[derive(Debug, Clone, PartialEq)]
enum Expect {
    Refused(ErrorCode),
    /// The last accepted cycle again: the same answer, nothing changes.
    Retry,
    /// A new cycle, acknowledged; with the codes of the hazards it reports.
    New(Vec<AlarmCode>),
}

/// The alarm codes whose condition ends with the next cycle that does not raise it again, or
/// with a new session (`proto/README.md`, "Alarms").
fn cycle_condition(code: AlarmCode) -> bool {
    use AlarmCode::*;
    matches!(
        code,
        InputDeviation
            | MomentAboveThreshold
            | ThetaOutOfRange
            | ImplausibleJump
            | ImplausibleMeasurement
            | LawFailed
            | LawPanicked
            | LawDeadline
            | UnsafeTrajectory
            | NoSafeTrajectory
            | LearningBackedOff
            | RepeatedAborts
    )
}

/// The one-off events: over once raised, latched to be seen.
fn one_off(code: AlarmCode) -> bool {
    matches!(
        code,
        AlarmCode::OverridesDropped
            | AlarmCode::TrajectoryReissued
            | AlarmCode::CalibrationUnusable
    )
}

/// The hazards a cycle reports (`proto/README.md`, "Hazards are never refused"), as the
/// codes of the alarms they raise: a value not finite or outside the plausible ranges, max
/// |M| above the moment alarm, Theta outside the allowed range, an implausible jump.
fn hazards(msg: &CycleMsg, device: &InputLimits, moment_alarm: f64) -> Vec<AlarmCode> {
    let d = device.channels();
    let outside =
        |v: &[f64], lo: f64, hi: f64| v.iter().any(|x| !x.is_finite() || *x < lo || *x > hi);
    let mut codes = Vec::new();
    if outside(
        &msg.alpha,
        d[0].min - APPLIED_MARGIN[0],
        d[0].max + APPLIED_MARGIN[0],
    ) || outside(
        &msg.y,
        d[1].min - APPLIED_MARGIN[1],
        d[1].max + APPLIED_MARGIN[1],
    ) || outside(&msg.m, M_RANGE.0, M_RANGE.1)
        || outside(&msg.theta, THETA_RANGE.0, THETA_RANGE.1)
        || msg
            .force
            .as_ref()
            .is_some_and(|f| outside(f, FORCE_RANGE.0, FORCE_RANGE.1))
    {
        codes.push(AlarmCode::ImplausibleMeasurement);
    }
    if msg.m.iter().any(|m| m.abs() > moment_alarm) {
        codes.push(AlarmCode::MomentAboveThreshold);
    }
    if msg
        .theta
        .iter()
        .any(|t| *t < THETA_ALLOWED[0] || *t > THETA_ALLOWED[1])
    {
        codes.push(AlarmCode::ThetaOutOfRange);
    }
    let jumps = |v: &[f64], limit: f64| v.windows(2).any(|w| (w[1] - w[0]).abs() > limit);
    if jumps(&msg.m, MAX_JUMP_M) || jumps(&msg.theta, MAX_JUMP_THETA) {
        codes.push(AlarmCode::ImplausibleJump);
    }
    codes
}

/// Whether the applied input deviates from `issued` beyond the tolerance.
fn deviates(msg: &CycleMsg, issued: &TrajectoryMsg) -> bool {
    let off = |a: &[f64], s: &[f64], tol: f64| a.iter().zip(s).any(|(a, s)| (a - s).abs() > tol);
    off(&msg.alpha, &issued.alpha, ISSUED_TOLERANCE[0])
        || off(&msg.y, &issued.y, ISSUED_TOLERANCE[1])
}

/// Bit for bit the same submission.
fn same(a: &CycleMsg, b: &CycleMsg) -> bool {
    let eq = |x: &[f64], y: &[f64]| {
        x.len() == y.len() && x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits())
    };
    a.cycle == b.cycle
        && a.aborted == b.aborted
        && eq(&a.alpha, &b.alpha)
        && eq(&a.y, &b.y)
        && eq(&a.m, &b.m)
        && eq(&a.theta, &b.theta)
        && match (&a.force, &b.force) {
            (None, None) => true,
            (Some(x), Some(y)) => eq(x, y),
            _ => false,
        }
}

fn same_all(a: &[CycleMsg], b: &[CycleMsg]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| same(x, y))
}

/// The status as a restart must reproduce it: the robots' presence is not stored (their
/// tokens come back), `converged` is a reading stored as `learning`, and a rest due starts
/// again in full.
fn durable(s: &StatusMsg) -> StatusMsg {
    let mut s = s.clone();
    s.robot_online = false;
    if s.state == LearningState::Converged {
        s.state = LearningState::Learning;
    }
    if let Some(SessionHold::Rest { .. }) = s.hold {
        s.hold = Some(SessionHold::Rest { until: 0.0 });
    }
    s
}

/// Tally of what the runs did, for the coverage line.
#[derive(Debug, Default)]
struct Tally {
    sequences: u64,
    steps: u64,
    kinds: BTreeMap<String, u64>,
    outcomes: BTreeMap<String, u64>,
}

impl Tally {
    fn outcome(&mut self, what: impl Into<String>) {
        *self.outcomes.entry(what.into()).or_default() += 1;
    }

    fn line(&self) -> String {
        let list = |m: &BTreeMap<String, u64>| {
            m.iter()
                .map(|(k, v)| format!("{k} {v}"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        format!(
            "{} sequences, {} steps; steps by kind: {}; outcomes: {}",
            self.sequences,
            self.steps,
            list(&self.kinds),
            list(&self.outcomes)
        )
    }
}

// ---------------------------------------------------------------------------------------
// The harness: the station, its store, the robot's patient and the model

fn spec() -> StationSpec {
    let mut spec = common::station::spec(STATION, PATIENTS[0]);
    // a loaded machine must not turn a step into a missed deadline (a fault path of its own)
    spec.safety.law_deadline_ms = 20_000;
    spec
}

/// The store's interfaces the harness uses.
trait StoreAll: Store + PatientStore {
    fn store(&mut self) -> &mut dyn Store;
}

impl<S: Store + PatientStore> StoreAll for S {
    fn store(&mut self) -> &mut dyn Store {
        self
    }
}

/// The two defects the property test found and that are fixed: the model holds the product
/// to both rules unless `STATION_MACHINE_STRICT=0` asks it to tolerate them again.
#[derive(Debug, Clone, Copy, Default)]
struct Strict {
    /// A halted station stays halted through a pause.
    pause: bool,
    /// A rest ended by `go_on` stays ended after a restart.
    rest: bool,
}

impl Strict {
    const ALL: Strict = Strict {
        pause: true,
        rest: true,
    };

    /// Both defects are fixed (issue #31): the model holds the product to both rules unless
    /// `STATION_MACHINE_STRICT=0` asks it to tolerate them again (to see what the
    /// tolerance was).
    fn from_env() -> Self {
        if std::env::var("STATION_MACHINE_STRICT").as_deref() == Ok("0") {
            Strict::default()
        } else {
            Strict::ALL
        }
    }
}

struct Harness {
    db: PathBuf,
    station: Station,
    store: Box<dyn StoreAll>,
    patient: LegPressPatient,
    model: Model,
    /// Whether the documented causes alone changed the pending trajectory since the last
    /// acknowledgement: then a retry must get the same answer.
    answer_kept: bool,
    /// Which of the two rules the product once broke (the regression tests at the end) the
    /// model holds it to, instead of tolerating what it did.
    strict: Strict,
    tally: Tally,
}

fn open_store(db: &Path) -> Box<dyn StoreAll> {
    Box::new(common::station::clinic_store(db))
}

fn fail(e: impl std::fmt::Display) -> TestCaseError {
    TestCaseError::fail(e.to_string())
}

impl Harness {
    fn new(dir: &Path, strict: Strict) -> Result<Self, TestCaseError> {
        let db = dir.join("station.sqlite");
        let mut store = open_store(&db);
        let station = common::station::open_on(spec(), store.store());
        let device = station.device().clone();
        let session = station.snapshot().session;
        let model = Model {
            idle: false,
            halted: false,
            paused: false,
            session,
            patient: Some(PATIENTS[0].to_string()),
            rx: None,
            law: LawName::Aoilc,
            stored_law: None,
            sessions: vec![(session, Vec::new())],
            aborted: 0,
            last_ack: None,
            fetched: None,
            superseded: None,
            went_on: false,
            bound: None,
            present: Vec::new(),
            limits: device,
            moment_alarm: CONFIG_MOMENT_ALARM,
            stored_moment: None,
            acknowledged: Vec::new(),
        };
        let mut h = Self {
            db,
            station,
            store,
            patient: LegPressPatient::new(KneeType::Normal, 0.1, SimulationOptions::default()),
            model,
            answer_kept: false,
            strict,
            tally: Tally::default(),
        };
        h.check()?;
        Ok(h)
    }

    fn status(&self) -> StatusMsg {
        self.station.status()
    }

    fn audit(&mut self) -> Result<Vec<AuditEntry>, TestCaseError> {
        self.store.audit_trail(Some(STATION)).map_err(fail)
    }

    /// The audit trail grew by `entries`, the last by `user` for `action`.
    fn audited(
        &mut self,
        before: usize,
        entries: usize,
        user: &str,
        action: AuditAction,
    ) -> Result<(), TestCaseError> {
        let trail = self.audit()?;
        prop_assert_eq!(trail.len(), before + entries, "audit entries");
        if entries > 0 {
            let last = trail.last().expect("audited");
            prop_assert_eq!(
                (last.user.as_str(), last.action),
                (user, action),
                "audit entry {:?}",
                last
            );
        }
        Ok(())
    }

    fn alarm_log_len(&mut self) -> usize {
        self.store.alarm_log(STATION).map(|l| l.len()).unwrap_or(0)
    }

    fn stored_cycles(&mut self) -> Result<Vec<CycleMsg>, TestCaseError> {
        Ok(self
            .store
            .active_session(STATION)
            .map_err(fail)?
            .map(|s| s.cycles.into_iter().map(|c| c.msg).collect())
            .unwrap_or_default())
    }

    /// Runs one step and checks what the model expects of it.
    fn step(&mut self, step: &Step) -> Result<(), TestCaseError> {
        *self.tally.kinds.entry(step.kind()).or_default() += 1;
        self.tally.steps += 1;
        let before = self.status();
        let trajectory = self.station.trajectory();
        // whether the step is one that, by the product's rules, leaves the pending trajectory
        // as it is (submissions check what they must themselves)
        let mut neutral = Some(false);
        match step {
            Step::Submit(who, reading) => {
                neutral = None;
                self.submit(*who, *reading)?;
            }
            Step::Run(n) => {
                neutral = None;
                for _ in 0..*n {
                    self.submit(Who::Bound, Reading::Good)?;
                }
            }
            Step::Retry { altered } => {
                neutral = None;
                let Some((mut msg, _)) = self.model.last_ack.clone() else {
                    self.tally.outcome("retry: nothing acknowledged yet");
                    return Ok(());
                };
                if *altered {
                    msg.m[0] += 0.01;
                }
                let robot = self.model.bound.clone();
                self.send(robot.as_deref(), msg, None, false)?;
            }
            Step::Control(act) => {
                neutral = Some(self.control(*act)?);
                if matches!(act, Act::Calibrate | Act::SkipCalibration) {
                    self.replaced(&trajectory);
                }
            }
            Step::Limits(o) => {
                neutral = Some(self.limits(o)?);
                self.replaced(&trajectory);
            }
            Step::Release => neutral = Some(self.release()?),
            Step::Join(i) | Step::Leave(i) => {
                let present = matches!(step, Step::Join(_));
                let was_online = self.model.online();
                self.station
                    .robot_presence(ROBOTS[*i], present, self.store.store())
                    .map_err(fail)?;
                self.model.presence(ROBOTS[*i], present);
                if was_online
                    && !self.model.online()
                    && !self.model.acked().is_empty()
                    && !self.model.halted
                    && !self.model.idle
                {
                    // the bound robot vanished mid-session with nobody to take over
                    prop_assert!(
                        self.present_alarm(AlarmCode::RobotOffline),
                        "no robot_offline: {:?}",
                        self.status().alarms
                    );
                    self.tally.outcome("robot_offline raised");
                }
                neutral = Some(true);
            }
            Step::StartSession {
                patient,
                rx,
                calibrate,
            } => self.start_session(*patient, *rx, *calibrate)?,
            Step::EndSession => self.end_session()?,
            Step::Restart => neutral = Some(self.restart()?),
        }
        let after = self.station.trajectory();
        match neutral {
            Some(true) => prop_assert_eq!(
                &after,
                &trajectory,
                "the pending trajectory changed (status before {:?})",
                before
            ),
            Some(false) if after != trajectory => self.answer_kept = false,
            _ => {}
        }
        if before.state == LearningState::Halted
            && !matches!(
                step,
                Step::Control(Act::Resume) | Step::StartSession { .. } | Step::EndSession
            )
        {
            prop_assert_eq!(self.status().state, LearningState::Halted, "left halted");
        }
        Ok(())
    }

    /// A submission of `who` with `reading` of the trajectory it fetches (or fetched).
    fn submit(&mut self, who: Who, reading: Reading) -> Result<(), TestCaseError> {
        let robot: Option<String> = match who {
            Who::Bound => Some(
                self.model
                    .bound
                    .clone()
                    .unwrap_or_else(|| ROBOTS[0].to_string()),
            ),
            Who::Robot(i) => Some(ROBOTS[i].to_string()),
            Who::Anonymous => None,
        };
        let fresh = self.station.trajectory();
        let ran = match (reading, &self.model.fetched) {
            (Reading::Stale, Some(old)) => old.clone(),
            _ => {
                // the robot fetches what to run (if the station serves it)
                if self.station.admit_robot(robot.as_deref()).is_ok() {
                    self.model.fetched = Some(fresh.clone());
                }
                fresh.clone()
            }
        };
        let mut msg = rehab_ilc::robot::run_cycle(&mut self.patient, &ran);
        let at = |msg: &CycleMsg, p: u8| (usize::from(p) * msg.m.len() / 100).min(msg.m.len() - 1);
        let abort = |msg: &mut CycleMsg, p: u8| {
            let keep = at(msg, p).max(1);
            msg.aborted = true;
            msg.alpha.truncate(keep);
            msg.y.truncate(keep);
            msg.m.truncate(keep);
            msg.theta.truncate(keep);
            if let Some(f) = msg.force.as_mut() {
                f.truncate(keep);
            }
        };
        let moment_alarm = self.model.moment_alarm;
        let spoil = |msg: &mut CycleMsg, h: Hazard, p: u8| {
            let (k, n) = (at(msg, p), msg.m.len());
            match h {
                Hazard::NotFinite => msg.m[k] = f64::NAN,
                Hazard::MomentImplausible => msg.m[k] = 250.0,
                Hazard::ThetaImplausible => msg.theta[k] = 60.0,
                Hazard::ForceNegative => msg.force.get_or_insert_with(|| vec![800.0; n])[k] = -10.0,
                Hazard::MomentAboveAlarm => msg.m[k] = moment_alarm + 2.0,
                Hazard::ThetaOutOfRange => msg.theta[k] = 5.0,
                Hazard::Jump => msg.m[k] += 16.0,
            }
        };
        match reading {
            Reading::Good | Reading::Stale => {}
            Reading::Deviating(p) => {
                let k = at(&msg, p);
                msg.alpha[k] += 0.2;
            }
            Reading::Aborted(p) => abort(&mut msg, p),
            Reading::BadLength => {
                msg.m.pop();
            }
            Reading::WrongNumber => msg.cycle += 1,
            Reading::Hazard(h, p) => spoil(&mut msg, h, p),
            Reading::AbortedHazard(h, p, keep) => {
                abort(&mut msg, keep);
                spoil(&mut msg, h, p);
            }
        }
        let clean = matches!(reading, Reading::Good) && ran == fresh;
        let plain = ran == fresh && !fresh.calibration;
        let replaced = self.model.superseded.as_ref() == Some(&ran) && ran != fresh;
        let cycle = msg.cycle;
        let acked = self.model.acked().len();
        self.send(robot.as_deref(), msg, clean.then_some(&fresh), plain)?;
        if replaced && matches!(reading, Reading::Stale) && self.model.acked().len() > acked {
            // running the trajectory a control replaced is no deviation
            let flagged = self
                .status()
                .alarms
                .iter()
                .any(|a| a.code == AlarmCode::InputDeviation && a.cycle == cycle && a.active);
            prop_assert!(
                !flagged,
                "the replaced trajectory run was flagged a deviation"
            );
            self.tally
                .outcome("accepted: ran the replaced trajectory, not flagged");
        }
        Ok(())
    }

    /// What the model expects of `msg` from `robot`.
    fn expect(&self, robot: Option<&str>, msg: &CycleMsg, hold: bool) -> Expect {
        if let Some(b) = &self.model.bound {
            if robot != Some(b.as_str()) {
                return Expect::Refused(ErrorCode::StationBusy);
            }
        }
        if let Some(last) = self.model.acked().last() {
            if last.cycle == msg.cycle {
                return if same(last, msg) {
                    Expect::Retry
                } else {
                    Expect::Refused(ErrorCode::Duplicate)
                };
            }
        }
        if self.model.halted || self.model.idle || hold {
            return Expect::Refused(ErrorCode::Halted);
        }
        if msg.cycle != self.model.acked().len() as u64 + 1 {
            return Expect::Refused(ErrorCode::WrongCycle);
        }
        let samples = self.model.samples();
        let lengths = [
            Some(msg.alpha.len()),
            Some(msg.y.len()),
            Some(msg.m.len()),
            Some(msg.theta.len()),
            msg.force.as_ref().map(Vec::len),
        ];
        let run = msg.alpha.len();
        let ok = if msg.aborted {
            (1..samples).contains(&run)
        } else {
            run == samples
        } && lengths.iter().flatten().all(|l| *l == run);
        if !ok {
            return Expect::Refused(ErrorCode::BadLength);
        }
        Expect::New(hazards(msg, self.station.device(), self.model.moment_alarm))
    }

    /// Sends `msg` as `robot` (the service admits the robot first, then submits); `clean`:
    /// the robot ran `clean` as it was sent and measured what it measured.
    fn send(
        &mut self,
        robot: Option<&str>,
        msg: CycleMsg,
        clean: Option<&TrajectoryMsg>,
        plain: bool,
    ) -> Result<(), TestCaseError> {
        let before = self.status();
        let pending = self.station.trajectory();
        let log = self.alarm_log_len();
        let stored = self.stored_cycles()?;
        let expect = self.expect(robot, &msg, before.hold.is_some());
        let trail = self.audit()?.len();
        let result = self
            .station
            .admit_robot(robot)
            .and_then(|()| self.station.submit(&msg, self.store.store()));
        match (&expect, result) {
            (Expect::Refused(code), Err(r)) => {
                prop_assert_eq!(r.code, *code, "{}", r.message);
                prop_assert_eq!(&self.status(), &before, "a refusal changed the status");
                prop_assert_eq!(&self.station.trajectory(), &pending);
                prop_assert_eq!(self.alarm_log_len(), log, "a refusal stored alarms");
                prop_assert!(same_all(&self.stored_cycles()?, &stored));
                self.audited(trail, 0, "", AuditAction::Halt)?;
                let why = match code {
                    ErrorCode::Halted if self.model.idle => " (idle)",
                    ErrorCode::Halted if self.model.halted => " (halted)",
                    ErrorCode::Halted => " (prescription holds)",
                    _ => "",
                };
                self.tally.outcome(format!("refused {code:?}{why}"));
            }
            (Expect::Retry, Ok(answer)) => {
                prop_assert_eq!(
                    &answer,
                    &pending,
                    "a retry's answer is the pending trajectory"
                );
                if self.answer_kept {
                    let (_, first) = self.model.last_ack.as_ref().expect("acknowledged");
                    prop_assert_eq!(&answer, first, "a retry got another answer");
                    self.tally.outcome("retry: same answer as the first time");
                }
                prop_assert_eq!(&self.status(), &before, "a retry changed the status");
                prop_assert_eq!(self.alarm_log_len(), log, "a retry stored alarms");
                prop_assert!(same_all(&self.stored_cycles()?, &stored), "a retry stored");
                self.audited(trail, 0, "", AuditAction::Halt)?;
                self.check_offered(&answer)?;
                self.tally.outcome(if msg.aborted {
                    "retry of an aborted cycle answered"
                } else {
                    "retry answered"
                });
            }
            (Expect::New(codes), Ok(answer)) => {
                self.accepted(&msg, &answer, codes, &pending, clean, plain)?;
                // a halt by the station is audited by `system` in the same commit
                let halted = self.status().state == LearningState::Halted;
                self.audited(trail, usize::from(halted), "system", AuditAction::Halt)?;
            }
            (expect, got) => {
                return Err(fail(format!(
                    "expected {expect:?}, got {got:?} (status before {before:?})"
                )))
            }
        }
        Ok(())
    }

    /// Checks an acknowledged new cycle `msg` answered with `answer`.
    fn accepted(
        &mut self,
        msg: &CycleMsg,
        answer: &TrajectoryMsg,
        codes: &[AlarmCode],
        pending: &TrajectoryMsg,
        clean: Option<&TrajectoryMsg>,
        plain: bool,
    ) -> Result<(), TestCaseError> {
        let status = self.status();
        prop_assert_eq!(
            answer,
            &self.station.trajectory(),
            "the answer is what is offered"
        );
        self.check_offered(answer)?;
        prop_assert_eq!(status.cycle, msg.cycle + 1, "the next cycle");
        let last = self.station.accepted().last().expect("accepted").clone();
        prop_assert!(same(&last.msg, msg), "not the cycle accepted");
        self.model
            .sessions
            .iter_mut()
            .find(|(id, _)| *id == self.model.session)
            .expect("session")
            .1
            .push(msg.clone());
        if msg.aborted {
            self.model.aborted += 1;
        }
        let in_row = self
            .model
            .acked()
            .iter()
            .rev()
            .take_while(|c| c.aborted)
            .count();
        let repeated = status
            .alarms
            .iter()
            .any(|a| a.active && a.code == AlarmCode::RepeatedAborts);
        if !msg.aborted {
            prop_assert!(!repeated, "repeated_aborts present after a full cycle");
        } else if in_row == 3 && plain && codes.is_empty() {
            // `abort_alarm_after` (3) aborted cycles in a row raise it
            prop_assert!(
                repeated,
                "no repeated_aborts after 3 aborted cycles in a row"
            );
            self.tally.outcome("repeated_aborts raised");
        }

        self.model.last_ack = Some((msg.clone(), answer.clone()));
        self.model.fetched = Some(answer.clone());
        self.model.superseded = None;
        self.model.went_on = false;
        self.answer_kept = true;
        if !codes.is_empty() {
            // a hazard: acknowledged with the halt trajectory, halted, a high alarm about
            // this cycle, not learned; the trajectory kept for after a resume is the
            // pending one again
            prop_assert!(answer.halt, "a hazard answered with a moving trajectory");
            prop_assert_eq!(status.state, LearningState::Halted, "a hazard did not halt");
            let raised = status.alarms.iter().any(|a| {
                a.priority == AlarmPriority::High
                    && a.cycle == msg.cycle
                    && a.active
                    && codes.contains(&a.code)
            });
            prop_assert!(raised, "no high alarm of {:?}: {:?}", codes, status.alarms);
            prop_assert!(!last.learned, "learned from a hazard");
            let issued = self
                .store
                .active_session(STATION)
                .map_err(fail)?
                .expect("session")
                .trajectory;
            prop_assert_eq!(issued.cycle, msg.cycle + 1);
            if !pending.calibration {
                prop_assert!(
                    issued.alpha == pending.alpha && issued.y == pending.y,
                    "the trajectory after a hazard is not the one before"
                );
            }
            self.model.halted = true;
            let code = status
                .alarms
                .iter()
                .find(|a| a.cycle == msg.cycle && codes.contains(&a.code))
                .map_or_else(|| "?".to_string(), |a| format!("{:?}", a.code));
            self.tally.outcome(format!("hazard halted ({code})"));
            return Ok(());
        }
        if status.state == LearningState::Halted {
            // the station may halt by itself on a fault of the learning, with a high alarm
            let why = status.alarms.iter().find(|a| {
                a.priority == AlarmPriority::High
                    && a.cycle == msg.cycle
                    && matches!(
                        a.code,
                        AlarmCode::LearningBackedOff
                            | AlarmCode::NoSafeTrajectory
                            | AlarmCode::LawFailed
                            | AlarmCode::LawPanicked
                            | AlarmCode::LawDeadline
                            | AlarmCode::UnsafeTrajectory
                    )
            });
            let Some(why) = why else {
                return Err(fail(format!(
                    "halted without a hazard or alarm: {:?}",
                    status.alarms
                )));
            };
            self.model.halted = true;
            self.tally
                .outcome(format!("halted by the learning ({:?})", why.code));
            return Ok(());
        }
        prop_assert_eq!(
            status.state == LearningState::Paused,
            self.model.paused,
            "state {:?}",
            status.state
        );
        if !answer.halt {
            // the robot can reach the start of the answer from where the cycle ended
            let reach = |c: usize| self.model.limits.channels()[c].rate * TRANSFER_SAMPLES + 1e-9;
            let end = (msg.alpha.last().unwrap(), msg.y.last().unwrap());
            prop_assert!(
                (answer.alpha[0] - end.0).abs() <= reach(0)
                    && (answer.y[0] - end.1).abs() <= reach(1),
                "the answer starts out of reach of the pose the cycle ended in"
            );
            prop_assert_eq!(answer.cycle, msg.cycle + 1);
        }
        if let Some(issued) = clean {
            if !msg.aborted && !deviates(msg, issued) {
                // a clean full cycle ends the measured-data and deviation conditions
                for a in &status.alarms {
                    let ends = matches!(
                        a.code,
                        AlarmCode::MomentAboveThreshold
                            | AlarmCode::ThetaOutOfRange
                            | AlarmCode::ImplausibleJump
                            | AlarmCode::ImplausibleMeasurement
                            | AlarmCode::InputDeviation
                            | AlarmCode::RepeatedAborts
                    );
                    prop_assert!(
                        !(ends && a.active),
                        "{a:?} still present after a clean cycle"
                    );
                }
            }
        }
        self.tally
            .outcome(match (pending.calibration, msg.aborted) {
                (true, _) => "accepted calibration cycle",
                (false, true) => "accepted aborted",
                (false, false) => "accepted",
            });
        Ok(())
    }

    /// A therapist's control; whether it is one that keeps the pending trajectory.
    fn control(&mut self, act: Act) -> Result<bool, TestCaseError> {
        let before = self.status();
        let log = self.alarm_log_len();
        let acks_before = self.acks_in_log()?;
        let trail = self.audit()?.len();
        let command = match act {
            Act::Pause => Control::Pause,
            Act::Resume => Control::Resume,
            Act::Halt => Control::Halt,
            Act::Reset => Control::Reset,
            Act::Law(law) => Control::Law { law },
            Act::Acknowledge(k) => Control::Acknowledge {
                alarm: before.alarms.get(k).map_or(1000 + k as u64, |a| a.id),
            },
            Act::GoOn => Control::GoOn,
            Act::AddSet => Control::AddSet,
            Act::Calibrate => Control::Calibrate,
            Act::SkipCalibration => Control::SkipCalibration,
        };
        let result = self.station.control(&command, "anna", self.store.store());
        let m = &self.model;
        let state_control = matches!(act, Act::Pause | Act::Resume | Act::Halt | Act::Reset);
        // the documented answer, where the model knows it: Some(Ok(changed)) or Some(Err(field))
        let expected: Option<Result<bool, &str>> = match act {
            _ if m.idle
                && (state_control || matches!(act, Act::Calibrate | Act::SkipCalibration)) =>
            {
                Some(Err("action"))
            }
            // strict: a halted station stays halted until resumed, whatever pause answers
            // only a resume ends a halt: pause and reset are refused then
            Act::Pause | Act::Reset if m.halted && self.strict.pause => Some(Err("action")),
            Act::Pause => Some(Ok(!m.paused || m.halted)),
            Act::Resume => Some(Ok(m.paused || m.halted)),
            Act::Halt => Some(Ok(!m.halted)),
            Act::Reset => Some(Ok(true)),
            Act::Law(law) => Some(Ok(law != m.law)),
            Act::Acknowledge(k) => Some(match before.alarms.get(k) {
                Some(a) if a.acknowledged_by.is_none() => Ok(true),
                _ => Err("alarm"),
            }),
            Act::GoOn => Some(Ok(matches!(before.hold, Some(SessionHold::Rest { .. })))),
            Act::AddSet => Some(match &m.rx {
                Some(rx) if rx.sets < 20 => Ok(true),
                _ => Err("action"),
            }),
            Act::Calibrate | Act::SkipCalibration => None,
        };
        let changed = match (&expected, &result) {
            (Some(Ok(c)), Ok(got)) => {
                prop_assert_eq!(got, c, "{:?}", command);
                *got
            }
            (Some(Err(field)), Err(ControlError::Refused { field: got, .. })) => {
                prop_assert_eq!(got.as_str(), *field);
                false
            }
            (None, Ok(got)) => *got,
            (None, Err(ControlError::Refused { .. })) => false,
            (e, got) => {
                return Err(fail(format!(
                    "{command:?}: expected {e:?}, got {got:?} (status before {before:?})"
                )))
            }
        };
        let (entries, action) = match &result {
            Ok(true) => (1, command.action()),
            Ok(false) => (0, command.action()),
            Err(_) => (1, AuditAction::Refused),
        };
        self.audited(trail, entries, "anna", action)?;
        self.tally.outcome(format!(
            "{} {}",
            command.action().as_str(),
            match &result {
                Ok(true) => "changed",
                Ok(false) => "unchanged",
                Err(_) => "refused",
            }
        ));
        if !changed {
            prop_assert_eq!(
                &self.status(),
                &before,
                "{:?} changed nothing, said so",
                command
            );
            prop_assert_eq!(self.alarm_log_len(), log);
            return Ok(true);
        }
        // only an acknowledgement acknowledges
        let acks = self.acks_in_log()?;
        if !matches!(act, Act::Acknowledge(_)) {
            prop_assert_eq!(acks, acks_before, "{:?} acknowledged an alarm", command);
        }
        let status = self.status();
        match act {
            Act::Pause if self.model.halted && self.strict.pause => {}
            Act::Pause => {
                if self.model.halted {
                    // tolerated on request only: the product once made a halted station
                    // paused (the regression test `pausing_a_halted_station_keeps_it_halted`)
                    self.tally
                        .outcome("known defect: pause took a halted station out of its halt");
                }
                self.model.halted = false;
                self.model.paused = true;
            }
            Act::Resume => {
                self.model.halted = false;
                self.model.paused = false;
            }
            Act::Halt => self.model.halted = true,
            Act::Reset => {
                let old = self.model.session;
                let id = self.station.snapshot().session;
                prop_assert!(id != old, "a reset kept session {old}");
                let rx = self.model.rx.clone();
                self.model.new_session(id, rx)?;
                prop_assert_eq!(status.cycle, 1);
                self.no_cycle_conditions("reset")?;
            }
            Act::Acknowledge(k) => {
                let id = before.alarms[k].id;
                self.model.acknowledged.push(id);
                prop_assert_eq!(acks, acks_before + 1);
                match status.alarms.iter().find(|a| a.id == id) {
                    Some(a) => prop_assert!(
                        a.active && a.acknowledged_by.as_deref() == Some("anna"),
                        "{a:?}"
                    ),
                    None => prop_assert!(
                        !before.alarms[k].active,
                        "a present alarm vanished on acknowledgement"
                    ),
                }
                // acknowledging does not resume
                prop_assert_eq!(status.state, before.state);
            }
            Act::AddSet => {
                if let Some(rx) = self.model.rx.as_mut() {
                    rx.sets += 1;
                }
            }
            Act::GoOn => {
                prop_assert_eq!(status.hold, None);
                self.model.went_on = true;
            }
            Act::Law(law) => {
                self.model.law = law;
                self.model.stored_law = Some(law);
            }
            Act::Calibrate | Act::SkipCalibration => {}
        }
        Ok(matches!(act, Act::Acknowledge(_)))
    }

    fn acks_in_log(&mut self) -> Result<usize, TestCaseError> {
        Ok(self
            .store
            .alarm_log(STATION)
            .map_err(fail)?
            .iter()
            .filter(|e| matches!(e.change, AlarmChange::Acknowledged { .. }))
            .count())
    }

    fn present_alarm(&self, code: AlarmCode) -> bool {
        self.status()
            .alarms
            .iter()
            .any(|a| a.active && a.code == code)
    }

    /// A new session ended every cycle condition.
    fn no_cycle_conditions(&self, what: &str) -> Result<(), TestCaseError> {
        for a in self.status().alarms {
            prop_assert!(
                !(a.active && cycle_condition(a.code)),
                "{a:?} present after {what}"
            );
        }
        Ok(())
    }

    /// A limits override; whether it kept the pending trajectory (refused or no change).
    fn limits(&mut self, o: &Override) -> Result<bool, TestCaseError> {
        let before = self.status();
        let current = self.model.limits.channels().to_vec();
        let alpha = o.alpha.unwrap_or([current[0].min, current[0].max]);
        let y = o.y.unwrap_or([current[1].min, current[1].max]);
        let alpha_rate = o.alpha_rate.unwrap_or(current[0].rate);
        let y_rate = o.y_rate.unwrap_or(current[1].rate);
        let moment = o.moment_alarm.unwrap_or(self.model.moment_alarm);
        let device = self.station.device().channels().to_vec();
        let inside = |[lo, hi]: [f64; 2], d: &ChannelLimits| lo < hi && lo >= d.min && hi <= d.max;
        let valid = inside(alpha, &device[0])
            && inside(y, &device[1])
            && alpha_rate > 0.0
            && alpha_rate <= device[0].rate
            && y_rate > 0.0
            && y_rate <= device[1].rate
            && (5.0..=150.0).contains(&moment);
        let command = Control::Limits(LimitsOverride {
            alpha: o.alpha,
            y: o.y,
            alpha_rate: o.alpha_rate,
            y_rate: o.y_rate,
            moment_alarm: o.moment_alarm,
        });
        let trail = self.audit()?.len();
        let result = self.station.control(&command, "anna", self.store.store());
        let entries = match &result {
            Ok(changed) => usize::from(*changed),
            Err(_) => 1,
        };
        let action = match &result {
            Ok(_) => AuditAction::Limits,
            Err(_) => AuditAction::Refused,
        };
        self.audited(trail, entries, "anna", action)?;
        match (valid, result) {
            (true, Ok(changed)) => {
                let limits = InputLimits::new(vec![
                    ChannelLimits {
                        min: alpha[0],
                        max: alpha[1],
                        rate: alpha_rate,
                    },
                    ChannelLimits {
                        min: y[0],
                        max: y[1],
                        rate: y_rate,
                    },
                ])
                .unwrap();
                prop_assert_eq!(
                    changed,
                    limits != self.model.limits || moment != self.model.moment_alarm
                );
                self.tally.outcome(if changed {
                    "limits changed"
                } else {
                    "limits unchanged"
                });
                if changed {
                    self.model.limits = limits;
                    self.model.moment_alarm = moment;
                    self.model.stored_moment = Some(moment);
                }
                Ok(!changed)
            }
            (false, Err(ControlError::Refused { .. })) => {
                prop_assert_eq!(
                    &self.status(),
                    &before,
                    "a refused override changed the status"
                );
                self.tally.outcome("limits refused");
                Ok(true)
            }
            (valid, got) => Err(fail(format!(
                "override {o:?} (valid: {valid}): got {got:?}"
            ))),
        }
    }

    /// A therapist releases the robot; whether it kept the pending trajectory.
    fn release(&mut self) -> Result<bool, TestCaseError> {
        let before = self.status();
        let trail = self.audit()?.len();
        let result = self
            .station
            .control(&Control::Release, "anna", self.store.store());
        let entries = match &result {
            Ok(changed) => usize::from(*changed),
            Err(_) => 1,
        };
        let action = match &result {
            Ok(_) => AuditAction::Release,
            Err(_) => AuditAction::Refused,
        };
        self.audited(trail, entries, "anna", action)?;
        let m = &mut self.model;
        match (&m.bound, result) {
            (None, Ok(false)) => self.tally.outcome("release unchanged"),
            (Some(b), got) => {
                let next = m.present.iter().find(|r| *r != b).cloned();
                let refuse = next.is_none() && m.online();
                match got {
                    Err(ControlError::Refused { field, .. }) if refuse => {
                        prop_assert_eq!(field.as_str(), "release");
                        prop_assert_eq!(&self.station.status(), &before);
                        self.tally.outcome("release refused");
                    }
                    Ok(true) if !refuse => {
                        m.bound = next;
                        self.tally.outcome("release changed");
                    }
                    got => {
                        return Err(fail(format!(
                            "release: expected refusal {refuse}, got {got:?}"
                        )))
                    }
                }
            }
            (None, got) => return Err(fail(format!("release while unbound: {got:?}"))),
        }
        Ok(true)
    }

    fn start_session(
        &mut self,
        patient: usize,
        rx: usize,
        calibrate: bool,
    ) -> Result<(), TestCaseError> {
        let before = self.status();
        let rx = prescriptions()[rx].clone();
        let carryover = self
            .store
            .carryover(PATIENTS[patient], KEEP_HISTORY)
            .map_err(fail)?;
        let start = SessionStart {
            patient: PATIENTS[patient].into(),
            prescription: rx.clone(),
            carryover,
            calibrate,
        };
        let trail = self.audit()?.len();
        let result = self
            .station
            .start_session(&start, "anna", self.store.store());
        let action = match &result {
            Ok(_) => AuditAction::SessionStart,
            Err(_) => AuditAction::Refused,
        };
        self.audited(trail, 1, "anna", action)?;
        match (self.model.idle, result) {
            (true, Ok(_)) => {
                let id = self.station.snapshot().session;
                self.model.moment_alarm = rx.moment_alarm;
                self.model.law = rx.law;
                self.model.stored_law = None;
                self.model.patient = Some(PATIENTS[patient].to_string());
                self.model.stored_moment = None;
                self.model.new_session(id, Some(rx))?;
                let status = self.status();
                prop_assert_eq!(status.cycle, 1);
                prop_assert_eq!(status.patient.as_deref(), Some(PATIENTS[patient]));
                prop_assert_eq!(status.state, LearningState::Learning);
                self.no_cycle_conditions("a session start")?;
                self.tally.outcome("session started");
            }
            (false, Err(ControlError::Refused { field, .. })) => {
                prop_assert_eq!(field.as_str(), "station");
                prop_assert_eq!(&self.status(), &before);
                self.tally.outcome("session start refused");
            }
            (idle, got) => return Err(fail(format!("session start (idle {idle}): {got:?}"))),
        }
        Ok(())
    }

    fn end_session(&mut self) -> Result<(), TestCaseError> {
        let trail = self.audit()?.len();
        let changed = self
            .station
            .end_session("anna", self.store.store())
            .map_err(fail)?;
        prop_assert_eq!(changed, !self.model.idle);
        self.audited(trail, usize::from(changed), "anna", AuditAction::SessionEnd)?;
        if changed {
            let m = &mut self.model;
            m.idle = true;
            m.halted = false;
            m.paused = false;
            m.session = 0;
            m.rx = None;
            m.aborted = 0;
            m.superseded = None;
            m.went_on = false;
            m.moment_alarm = m.stored_moment.unwrap_or(CONFIG_MOMENT_ALARM);
            m.law = m.stored_law.unwrap_or(LawName::Aoilc);
            m.patient = None;
            self.tally.outcome("session ended");
        }
        Ok(())
    }

    /// The service stops and starts again on the same database; the robots' tokens come
    /// back in the order they were present. Whether the pending trajectory stayed as it was
    /// (not so only where the product breaks its rule and the model tolerates it).
    fn restart(&mut self) -> Result<bool, TestCaseError> {
        let status = self.status();
        let trajectory = self.station.trajectory();
        let accepted: Vec<CycleMsg> = self
            .station
            .accepted()
            .iter()
            .map(|c| c.msg.clone())
            .collect();
        let (limits, moment) = (self.station.limits().clone(), self.station.moment_alarm());
        let trail = self.audit()?.len();
        // a new process: a new connection (the old one closes), a station opened from what
        // is stored
        self.store = open_store(&self.db);
        self.station = common::station::open_on(spec(), self.store.store());
        let mut kept = true;
        let (mut was, now) = (durable(&status), durable(&self.status()));
        if !self.strict.rest
            && self.model.went_on
            && was.hold.is_none()
            && matches!(now.hold, Some(SessionHold::Rest { .. }))
        {
            // tolerated on request only: a rest a therapist ended (go_on) once started again
            // in full after a restart (`a_rest_ended_by_go_on_stays_ended_after_a_restart`)
            was.hold = now.hold;
            kept = false;
            self.tally
                .outcome("known defect: a restart brought back a rest ended by go_on");
        }
        prop_assert_eq!(now, was, "a restart changed the status");
        if kept {
            prop_assert_eq!(
                &self.station.trajectory(),
                &trajectory,
                "a restart changed the trajectory"
            );
        }
        prop_assert_eq!(self.station.limits(), &limits);
        prop_assert_eq!(self.station.moment_alarm(), moment);
        let reopened: Vec<CycleMsg> = self
            .station
            .accepted()
            .iter()
            .map(|c| c.msg.clone())
            .collect();
        prop_assert!(
            same_all(&reopened, &accepted),
            "a restart changed the accepted cycles"
        );
        for robot in self.model.present.clone() {
            self.station
                .robot_presence(&robot, true, self.store.store())
                .map_err(fail)?;
        }
        self.audited(trail, 0, "", AuditAction::Halt)?;
        self.check_sessions()?;
        Ok(kept)
    }

    /// After a control that may replace the pending trajectory `before` (not a hold): the
    /// robot may still be running it.
    fn replaced(&mut self, before: &TrajectoryMsg) {
        let now = self.station.trajectory();
        if now != *before && !before.halt && !now.halt && now.cycle == before.cycle {
            self.model.superseded = Some(before.clone());
        }
    }

    /// Every session's acknowledged cycles are stored, exactly, in order.
    fn check_sessions(&mut self) -> Result<(), TestCaseError> {
        for (id, cycles) in self.model.sessions.clone() {
            let stored: Vec<CycleMsg> = self
                .store
                .cycles_of(id)
                .map_err(fail)?
                .into_iter()
                .map(|c| c.msg)
                .collect();
            prop_assert!(
                same_all(&stored, &cycles),
                "session {id}: {} cycles stored, {} acknowledged",
                stored.len(),
                cycles.len()
            );
        }
        Ok(())
    }

    /// A trajectory offered: the station's length, finite, within the limits in force and
    /// the device's; a halt trajectory holds one pose.
    fn check_offered(&self, t: &TrajectoryMsg) -> Result<(), TestCaseError> {
        let samples = self.station.config().spec.samples;
        prop_assert_eq!(samples, self.model.samples(), "samples per cycle");
        prop_assert!(t.alpha.len() == samples && t.y.len() == samples, "length");
        let u = interleave(&[t.alpha.clone(), t.y.clone()]);
        if let Err(e) = self.station.limits().check(&u) {
            return Err(fail(format!("outside the limits in force: {e}")));
        }
        if let Err(e) = self.station.device().check(&u) {
            return Err(fail(format!("outside the device's limits: {e}")));
        }
        if t.halt {
            prop_assert!(
                t.alpha.iter().all(|a| *a == t.alpha[0]) && t.y.iter().all(|y| *y == t.y[0]),
                "a halt trajectory that moves"
            );
        }
        Ok(())
    }

    /// The model's invariants, after every step.
    fn check(&mut self) -> Result<(), TestCaseError> {
        let status = self.status();
        let t = self.station.trajectory();
        let m = self.model.clone();
        // (1) the limits in force and what is offered
        prop_assert_eq!(self.station.limits(), &m.limits, "limits in force");
        prop_assert_eq!(
            self.station.moment_alarm(),
            m.moment_alarm,
            "moment alarm in force"
        );
        self.check_offered(&t)?;
        // the session: its patient, law and prescription
        prop_assert_eq!(&status.patient, &m.patient, "patient");
        prop_assert_eq!(status.law, m.law, "law in force");
        match (&m.rx, status.progress) {
            (Some(rx), Some(p)) => prop_assert_eq!(
                (p.sets, p.repetitions),
                (rx.sets, rx.repetitions),
                "the prescription's sets"
            ),
            (None, None) => {}
            (rx, p) => return Err(fail(format!("prescription {rx:?}, progress {p:?}"))),
        }
        // (4) the state; halted, idle or holding: only the hold pose
        prop_assert_eq!(
            status.state == LearningState::Idle,
            m.idle,
            "idle: {:?}",
            status.state
        );
        prop_assert_eq!(
            status.state == LearningState::Halted,
            m.halted,
            "halted: {:?}",
            status.state
        );
        if !m.halted && !m.idle {
            prop_assert_eq!(status.state == LearningState::Paused, m.paused, "paused");
        }
        prop_assert_eq!(
            t.halt,
            m.halted || m.idle || status.hold.is_some(),
            "halt flag"
        );
        if status.progress.is_some_and(|p| p.done) && !m.halted {
            prop_assert_eq!(
                status.hold,
                Some(SessionHold::Complete),
                "a complete prescription holds"
            );
        }
        // (2) the acknowledged cycles are stored, the next cycle follows them
        let stored = self.stored_cycles()?;
        if m.idle {
            prop_assert!(self.store.active_session(STATION).map_err(fail)?.is_none());
            prop_assert_eq!(&status.patient, &None);
        } else {
            prop_assert!(
                same_all(&stored, m.acked()),
                "stored cycles differ from the acknowledged"
            );
            prop_assert_eq!(status.cycle, m.acked().len() as u64 + 1, "next cycle");
            prop_assert_eq!(t.cycle, status.cycle);
            prop_assert_eq!(status.aborted_cycles, m.aborted, "aborted cycles");
            let kept: Vec<CycleMsg> = self
                .station
                .accepted()
                .iter()
                .map(|c| c.msg.clone())
                .collect();
            prop_assert!(
                kept.len() <= stored.len(),
                "more accepted in memory than stored"
            );
            prop_assert!(
                same_all(&kept, &stored[stored.len() - kept.len()..]),
                "accepted in memory"
            );
        }
        // (5) one robot served
        prop_assert_eq!(&status.robot, &m.bound, "bound robot");
        prop_assert_eq!(status.robot_online, m.online(), "robot online");
        for r in ROBOTS {
            let admitted = self.station.admit_robot(Some(r)).is_ok();
            prop_assert_eq!(
                admitted,
                m.bound.as_deref().map_or(true, |b| b == r),
                "admits {}",
                r
            );
        }
        prop_assert_eq!(self.station.admit_robot(None).is_ok(), m.bound.is_none());
        let busy = status
            .alarms
            .iter()
            .any(|a| a.active && a.code == AlarmCode::StationBusy);
        prop_assert_eq!(
            busy,
            m.contested(),
            "station_busy present iff another robot is"
        );
        if status
            .alarms
            .iter()
            .any(|a| a.active && a.code == AlarmCode::RobotOffline)
        {
            prop_assert!(
                !status.robot_online,
                "robot_offline while the robot is online"
            );
        }
        // (6) the alarm lifecycle: a new occurrence of a present condition replaces its alarm
        for a in &status.alarms {
            let same_code = status
                .alarms
                .iter()
                .filter(|b| b.active && b.code == a.code)
                .count();
            prop_assert!(same_code <= 1, "two present alarms of {:?}", a.code);
            prop_assert!(
                a.active || (a.latched && a.acknowledged_by.is_none()),
                "{a:?} shown"
            );
            prop_assert_eq!(
                a.latched,
                a.priority == AlarmPriority::High || one_off(a.code),
                "{:?} latched",
                a
            );
        }
        let signal = status
            .alarms
            .iter()
            .filter(|a| a.acknowledged_by.is_none())
            .map(|a| a.priority)
            .min();
        prop_assert_eq!(status.alarm_signal, signal, "alarm signal");
        let log = self.store.alarm_log(STATION).map_err(fail)?;
        let mut acked: Vec<u64> = log
            .iter()
            .filter(|e| matches!(e.change, AlarmChange::Acknowledged { .. }))
            .map(|e| e.alarm)
            .collect();
        acked.sort_unstable();
        let mut ours = m.acknowledged.clone();
        ours.sort_unstable();
        prop_assert_eq!(&acked, &ours, "only acknowledgements acknowledge");
        for e in &log {
            if let AlarmChange::Raised {
                priority: AlarmPriority::High,
                ..
            } = e.change
            {
                let shown = status.alarms.iter().any(|a| a.id == e.alarm);
                prop_assert!(
                    shown || acked.contains(&e.alarm),
                    "high alarm {} gone unacknowledged",
                    e.alarm
                );
            }
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------
// Running sequences

/// Runs one sequence on a fresh station and database.
fn run_sequence(
    steps: &[Step],
    strict: Strict,
    tally: Option<&RefCell<Tally>>,
) -> Result<(), TestCaseError> {
    let dir = tempfile::tempdir().unwrap();
    let mut h = Harness::new(dir.path(), strict)?;
    for (i, s) in steps.iter().enumerate() {
        let context = |e: TestCaseError| match e {
            TestCaseError::Fail(r) => fail(format!("step {i} {s:?}: {}", r.message())),
            other => other,
        };
        h.step(s).map_err(context)?;
        h.check().map_err(context)?;
    }
    // and a last restart: what the sequence left is what the store holds
    h.restart()?;
    h.check()?;
    if let Some(t) = tally {
        let mut t = t.borrow_mut();
        t.sequences += 1;
        t.steps += h.tally.steps;
        for (k, v) in h.tally.kinds {
            *t.kinds.entry(k).or_default() += v;
        }
        for (k, v) in h.tally.outcomes {
            *t.outcomes.entry(k).or_default() += v;
        }
    }
    Ok(())
}

/// Sequences to run: `STATION_MACHINE_CASES`, else `default`.
fn cases(default: u32) -> u32 {
    std::env::var("STATION_MACHINE_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Runs `cases` random sequences, prints the coverage line; a failure is shrunk, its seed
/// kept in the regressions file, and reported.
fn run_machine(cases: u32) {
    let config = Config {
        cases,
        source_file: Some(file!()),
        failure_persistence: Some(Box::new(FileFailurePersistence::WithSource(
            "proptest-regressions",
        ))),
        ..Config::default()
    };
    let tally = RefCell::new(Tally::default());
    let started = Instant::now();
    // STATION_MACHINE_STRICT=0: tolerate the two fixed defects again
    let strict = Strict::from_env();
    let result = TestRunner::new(config).run(&sequence(), |steps| {
        run_sequence(&steps, strict, Some(&tally))
    });
    let seconds = started.elapsed().as_secs_f64();
    let t = tally.borrow();
    match result {
        Ok(()) => println!("station machine: {} in {seconds:.1} s", t.line()),
        Err(e) => panic!(
            "station machine: {e}\n(runs before the failure and while shrinking: {} in {seconds:.1} s)",
            t.line()
        ),
    }
}

/// A few hundred random sequences (`STATION_MACHINE_CASES`, default [`CI_CASES`]) keep
/// every rule of the model above, on a real store, with restarts between any two steps.
#[test]
fn random_sequences_keep_the_stations_promises() {
    run_machine(cases(CI_CASES));
}

/// The same over 10^4 sequences (or `STATION_MACHINE_CASES`), on demand:
/// `cargo test --locked --test station_machine ten_thousand -- --ignored --nocapture`.
#[test]
#[ignore = "on demand: 10^4 sequences take long"]
fn ten_thousand_sequences_keep_the_stations_promises() {
    run_machine(cases(ON_DEMAND_CASES));
}

/// Runs `steps` through the model (tolerating the known defects but those in `strict`);
/// panics with the step that broke a rule.
fn replay(steps: &[Step], strict: Strict) {
    if let Err(e) = run_sequence(steps, strict, None) {
        panic!("{e}");
    }
}

/// A hazard halts the station through restarts: the retried hazardous cycle gets the same
/// halt trajectory, an acknowledgement does not resume, only Resume does; then learning goes
/// on from the trajectory before the hazard.
#[test]
fn a_hazard_halts_through_restarts_until_resumed() {
    use Step::*;
    replay(
        &[
            Submit(Who::Bound, Reading::Good),
            Submit(Who::Bound, Reading::Hazard(Hazard::MomentAboveAlarm, 40)),
            Restart,
            Retry { altered: false },
            Control(Act::Acknowledge(0)),
            Submit(Who::Bound, Reading::Good),
            Restart,
            Control(Act::Resume),
            Submit(Who::Bound, Reading::Good),
            Retry { altered: true },
            Restart,
            Retry { altered: false },
        ],
        Strict::ALL,
    );
}

/// One robot is served: a second one is refused `station_busy` (with the alarm) before and
/// after a restart, a release moves the binding to it, and the first one is refused then.
#[test]
fn one_robot_is_served_across_restarts_and_a_release() {
    use Step::*;
    replay(
        &[
            Join(0),
            Submit(Who::Bound, Reading::Good),
            Join(1),
            Submit(Who::Robot(1), Reading::Good),
            Restart,
            Submit(Who::Anonymous, Reading::Good),
            Release,
            Submit(Who::Robot(0), Reading::Good),
            Submit(Who::Bound, Reading::Aborted(50)),
            Retry { altered: false },
            Leave(1),
            Submit(Who::Bound, Reading::Good),
            Control(Act::Acknowledge(0)),
        ],
        Strict::ALL,
    );
}

/// Defect (fixed: Pause on a halted station is refused), found by the property test; proptest shrinks it
/// to `[Control(Halt), Control(Pause)]`, first found as a hazard then a pause): a therapist's
/// Pause takes a halted station out of its halt. Halted by a therapist or by a non-finite
/// reading, the station is `paused` after Pause: `trajectory()` is the moving trajectory
/// again and new cycles are accepted, though nobody resumed it. The product promises the halt trajectory "and so is
/// every `trajectory` fetch until a therapist resumes" (`proto/README.md`, hazards), "Only a
/// therapist resumes" (README, then), `Control::Halt` "submissions are refused until resumed"; the
/// station page's Pause button stays enabled while halted.
#[test]
fn pausing_a_halted_station_keeps_it_halted() {
    use Step::*;
    replay(&[Control(Act::Halt), Control(Act::Pause)], Strict::ALL);
    replay(
        &[
            Submit(Who::Bound, Reading::Hazard(Hazard::NotFinite, 0)),
            Control(Act::Pause),
        ],
        Strict::ALL,
    );
}

/// Defect (fixed: `go_on` stores `rest_ended_after`), found by the property test; proptest shrinks it to
/// `[EndSession, StartSession { rx: 1 }, Submit(Good) x3, Control(GoOn)]` and the restart
/// that ends every sequence; shrunk further by hand here): a rest a therapist ended with `go_on` (audited, answered
/// `changed: true`) starts again in full after a restart, because `Station::open` re-arms
/// the rest due after the last accepted cycle (`rest_after_last`) without looking at the
/// `go_on`. The robot, sent a moving trajectory before the restart, gets the hold pose for a
/// whole rest after it (3600 s here; a restart while the next set's first cycle runs makes
/// its submission refused `halted`). The product promises that a restart resumes the station
/// as it was ("`trajectory` returns exactly what was issued before"); only "a restart
/// *during* a rest starts the rest again in full" (`docs/therapist.md`).
#[test]
fn a_rest_ended_by_go_on_stays_ended_after_a_restart() {
    use Step::*;
    replay(
        &[
            EndSession,
            StartSession {
                patient: 0,
                rx: 3,
                calibrate: false,
            },
            Submit(Who::Bound, Reading::Good),
            Control(Act::GoOn),
            Restart,
        ],
        Strict::ALL,
    );
}
