//! One training station: its configuration, its active session and learning state. How it
//! opens (resuming a stored session) is in `open.rs`, what a submission does in `submit.rs`,
//! what a therapist's control does in `control.rs`.

use std::collections::VecDeque;

use nalgebra::DVector;
use thiserror::Error;

use super::alarms::{alarm, now, Alarms, Ending};
use super::learner::{resume, trim, Learner};
use super::overrides::Overrides;
use super::prescription::Prescription;
use super::robots::{admit_robot, RobotBinding};
use super::safety::SafetyEnvelope;
use super::validate::Refusal;
use super::{StationConfig, METRICS_HISTORY};
use crate::law::LearningLaw;
use crate::limits::InputLimits;
use crate::model::LiftedSystem;
use crate::plant::nominal_first_input;
use crate::protocol::{
    AlarmCode, AlarmPriority, CycleMetrics, LearningState, SessionHold, SessionProgress, StatusMsg,
    TrajectoryMsg,
};
use crate::reference::paper_theta;
use crate::signal::{deinterleave, interleave};
use crate::storage::{AcceptedCycle, AlarmEvent, Effect, Store, StoreError};

/// Why a station cannot be opened.
#[derive(Debug, Error)]
pub enum StationError {
    /// Storage failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The model or the first trajectory is unusable.
    #[error("station {0}: {1}")]
    Invalid(String, String),
}

/// Accepted cycles kept in memory: enough for the retry rule (the last one) and the live
/// plots (the last five); a long session stays flat in memory.
pub const KEEP_CYCLES: usize = 32;
/// RMS change of alpha below which a learning station counts as converged [deg].
pub const CONVERGED_ALPHA_CHANGE: f64 = 0.01;

/// The active session: what was accepted and what is pending.
pub(super) struct Session {
    /// Session id in the store.
    pub(super) id: i64,
    /// The trajectory issued for the pending cycle.
    pub(super) trajectory: TrajectoryMsg,
    /// The trajectory issued for the pending cycle before a limits override replaced it (the
    /// robot may be running it).
    pub(super) superseded: Option<TrajectoryMsg>,
    /// The latest accepted cycles (at most [`KEEP_CYCLES`] after trimming; all of them are
    /// in the store).
    pub(super) accepted: Vec<AcceptedCycle>,
    /// Figures of the accepted cycles (exactly the latest [`METRICS_HISTORY`]).
    pub(super) metrics: VecDeque<CycleMetrics>,
    /// Accepted cycles of the session.
    pub(super) cycles: u64,
    /// Of them, those the patient broke off.
    pub(super) aborted: u64,
    /// Of them, how many in a row up to the last accepted cycle.
    pub(super) aborts_in_row: u32,
    /// Of them, the calibration cycles (no repetitions of the prescription).
    pub(super) calibration_cycles: u64,
    /// Calibration cycles in a row up to the last accepted cycle whose fit was refused.
    pub(super) refused_calibrations: u32,
}

impl Session {
    /// A session resumed with its accepted cycles (trimmed to the latest) and figures.
    pub(super) fn new(
        id: i64,
        trajectory: TrajectoryMsg,
        mut accepted: Vec<AcceptedCycle>,
    ) -> Self {
        let metrics = accepted
            .iter()
            .skip(accepted.len().saturating_sub(METRICS_HISTORY))
            .map(|c| c.metrics.clone())
            .collect();
        let cycles = accepted.len() as u64;
        let aborted = accepted.iter().filter(|c| c.msg.aborted).count() as u64;
        let aborts_in_row = accepted.iter().rev().take_while(|c| c.msg.aborted).count() as u32;
        let calibration_cycles = accepted
            .iter()
            .filter(|c| c.metrics.calibration.is_some())
            .count() as u64;
        let refused_calibrations = refused_in_row(&accepted);
        resume(&mut accepted, KEEP_CYCLES);
        Self {
            id,
            trajectory,
            superseded: None,
            accepted,
            metrics,
            cycles,
            aborted,
            aborts_in_row,
            calibration_cycles,
            refused_calibrations,
        }
    }

    /// A fresh session starting at `first`.
    pub(super) fn start(id: i64, first: TrajectoryMsg) -> Self {
        Self::new(id, first, Vec::new())
    }

    /// Records an accepted cycle and the trajectory issued after it.
    pub(super) fn push(&mut self, accepted: AcceptedCycle, next: TrajectoryMsg) {
        if self.metrics.len() == METRICS_HISTORY {
            self.metrics.pop_front();
        }
        self.metrics.push_back(accepted.metrics.clone());
        self.cycles += 1;
        if accepted.msg.aborted {
            self.aborted += 1;
            self.aborts_in_row += 1;
        } else {
            self.aborts_in_row = 0;
        }
        if let Some(outcome) = &accepted.metrics.calibration {
            self.calibration_cycles += 1;
            self.refused_calibrations = if outcome.fit.is_none() {
                self.refused_calibrations + 1
            } else {
                0
            };
        } else {
            self.refused_calibrations = 0;
        }
        self.accepted.push(accepted);
        trim(&mut self.accepted, KEEP_CYCLES);
        self.trajectory = next;
        self.superseded = None;
    }

    /// Accepted cycles that count as repetitions of the prescription (not the calibration
    /// cycles).
    pub(super) fn repetitions(&self) -> u64 {
        self.cycles - self.calibration_cycles
    }

    /// The pending trajectory's input, lifted.
    pub(super) fn input(&self) -> DVector<f64> {
        interleave(&[self.trajectory.alpha.clone(), self.trajectory.y.clone()])
    }
}

/// Calibration cycles whose fit was refused, in a row at the end of `accepted`.
fn refused_in_row(accepted: &[AcceptedCycle]) -> u32 {
    accepted
        .iter()
        .rev()
        .map_while(|c| c.metrics.calibration.as_ref())
        .take_while(|o| o.fit.is_none())
        .count() as u32
}

/// A station and its active session.
pub struct Station {
    /// The configuration the station was opened with (the file's), before the session's
    /// prescription and the therapist's overrides.
    pub(super) base: StationConfig,
    /// The active session's patient (`None` while idle).
    pub(super) patient: Option<String>,
    /// The active session's prescription (`None`: the configuration's cycle, law and alarm).
    pub(super) prescription: Option<Prescription>,
    /// Configuration in force (the session's prescription, then the therapist's overrides).
    pub(super) config: StationConfig,
    /// The device's hard limits.
    pub(super) device: InputLimits,
    /// The independent check of every outgoing trajectory.
    pub(super) envelope: SafetyEnvelope,
    /// The active session.
    pub(super) session: Session,
    /// Model, reference, learned history and the law.
    pub(super) learner: Learner,
    /// The alarms shown, from the store's alarm log.
    pub(super) alarms: Alarms,
    /// The therapist's overrides in force.
    pub(super) overrides: Overrides,
    /// Learning state.
    pub(super) state: LearningState,
    /// The robot served and the robots present.
    pub(super) robots: RobotBinding,
    /// The end of the rest between two sets [Unix s], while one is due (`StatusMsg.hold`).
    pub(super) rest_until: Option<f64>,
    /// Alarm events shown but not stored yet (storing failed): stored with the next commit
    /// that works.
    pub(super) unstored_alarms: Vec<AlarmEvent>,
}

/// The learning state as stored: `converged` is a reading of the learning, stored as
/// `learning`.
pub(super) fn stored_state(s: LearningState) -> LearningState {
    match s {
        LearningState::Converged => LearningState::Learning,
        s => s,
    }
}

impl Station {
    /// Station id.
    pub fn id(&self) -> &str {
        self.config.spec.id.as_str()
    }

    /// The configuration.
    pub fn config(&self) -> &StationConfig {
        &self.config
    }

    /// The trajectory to run next (a halt trajectory when halted or idle, and while the
    /// prescription holds the robot: [`Station::session_hold`]).
    pub fn trajectory(&self) -> TrajectoryMsg {
        if matches!(self.state, LearningState::Halted | LearningState::Idle)
            || self.session_hold().is_some()
        {
            self.hold(self.session.trajectory.cycle)
        } else {
            self.session.trajectory.clone()
        }
    }

    /// Why the prescription holds the robot now: every prescribed repetition ran, or the rest
    /// between two sets is not over. `None` while halted or idle (those hold anyway) and for a
    /// session without a prescription.
    pub fn session_hold(&self) -> Option<SessionHold> {
        if matches!(self.state, LearningState::Halted | LearningState::Idle) {
            return None;
        }
        let rx = self.prescription.as_ref()?;
        let progress = SessionProgress::after(self.session.repetitions(), rx.sets, rx.repetitions);
        if progress.done {
            return Some(SessionHold::Complete);
        }
        self.rest_until
            .filter(|until| now() < *until)
            .map(|until| SessionHold::Rest { until })
    }

    /// The rest due after the last accepted cycle: `rest_s` from now when it completed a set
    /// of the prescription that is not the last, else none (also when a therapist ended
    /// that rest, `go_on`, before a restart).
    pub(super) fn rest_after_last(&self) -> Option<f64> {
        let rx = self.prescription.as_ref()?;
        let done = self.session.repetitions();
        if self.overrides.stored.rest_ended_after == Some(done) {
            return None;
        }
        let last_counts = self
            .session
            .accepted
            .last()
            .is_some_and(|c| c.metrics.calibration.is_none());
        let reps = u64::from(rx.repetitions.max(1));
        let total = u64::from(rx.sets) * reps;
        (last_counts && done > 0 && done % reps == 0 && done < total && rx.rest_s > 0.0)
            .then(|| now() + rx.rest_s)
    }

    /// Whether the pending cycle is a calibration cycle (and the station runs it).
    pub fn calibrating(&self) -> bool {
        self.session.trajectory.calibration
            && !matches!(self.state, LearningState::Halted | LearningState::Idle)
    }

    /// The latest accepted cycles of the active session (at least the last
    /// [`KEEP_CYCLES`]; the store holds all of them).
    pub fn accepted(&self) -> &[AcceptedCycle] {
        &self.session.accepted
    }

    /// The safe hold pose: the first sample of the current trajectory, held for the whole
    /// cycle (where the robot rests between cycles).
    pub(super) fn hold(&self, cycle: u64) -> TrajectoryMsg {
        let n = self.config.spec.samples;
        TrajectoryMsg {
            station: self.id().to_string(),
            cycle,
            ts: self.config.spec.ts,
            alpha: vec![self.session.trajectory.alpha[0]; n],
            y: vec![self.session.trajectory.y[0]; n],
            halt: true,
            calibration: false,
        }
    }

    /// Status as published.
    pub fn status(&self) -> StatusMsg {
        StatusMsg {
            station: self.id().to_string(),
            patient: self.patient.clone(),
            cycle: self.session.trajectory.cycle,
            law: self.config.law.kind(),
            state: self.state,
            robot_online: self.robots.online(),
            robot: self.robots.bound.clone(),
            last: self.session.accepted.last().map(|c| c.metrics.clone()),
            alarms: self.alarms.shown(),
            alarm_signal: self.alarms.signal(),
            aborted_cycles: self.session.aborted,
            progress: self.prescription.as_ref().map(|rx| {
                SessionProgress::after(self.session.repetitions(), rx.sets, rx.repetitions)
            }),
            calibrating: self.calibrating(),
            calibration: self.learner.calibration().copied(),
            hold: self.session_hold(),
        }
    }

    /// Whether this station serves a query of `robot` (the robot it is bound to, or anybody
    /// while none is); `station_busy` if not.
    pub fn admit_robot(&self, robot: Option<&str>) -> Result<(), Refusal> {
        admit_robot(self.robots.bound.as_deref(), robot)
    }

    /// Records that `robot`'s liveliness token appeared (`present`) or vanished, and what
    /// follows (see `robots.rs`): the first robot is bound; a second one raises the high
    /// alarm `station_busy` (ended when only one is left); losing the bound robot mid-session
    /// (cycles accepted, not halted) with no other to take over raises `robot_offline`, its
    /// return ends it and the session continues where it stopped. The binding and the alarm
    /// events are stored first; they take effect in memory even if storing fails (an alarm
    /// shown but not stored is safer than one hidden); the error is returned to be logged.
    pub fn robot_presence(
        &mut self,
        robot: &str,
        present: bool,
        store: &mut dyn Store,
    ) -> Result<(), StoreError> {
        let next = self.robots.after(robot, present);
        let events = self.robot_alarms(&next);
        let bound = next.bound.clone();
        let mut effects: Vec<Effect<'_>> = events.iter().map(Effect::Alarm).collect();
        if bound != self.robots.bound {
            effects.push(Effect::Binding(bound.as_deref()));
        }
        let stored = if effects.is_empty() {
            Ok(())
        } else {
            store.record_system(self.id(), &effects)
        };
        self.robots = next;
        self.alarms.apply(&events);
        stored
    }

    /// The alarm events of the robots' presence changing to `next`.
    pub(super) fn robot_alarms(&self, next: &RobotBinding) -> Vec<AlarmEvent> {
        let (cycle, at) = (self.session.trajectory.cycle, now());
        let mut events = Vec::new();
        if next.online() {
            events.extend(self.alarms.end(Ending::RobotBack, &[], cycle, at));
        } else if self.robots.online()
            && !self.session.accepted.is_empty()
            && self.state != LearningState::Halted
            && !self.alarms.present(AlarmCode::RobotOffline)
        {
            events.extend(self.alarms.raise(
                &[alarm(
                    AlarmPriority::Medium,
                    AlarmCode::RobotOffline,
                    format!("the robot's liveliness token vanished; cycle {cycle} is pending"),
                    cycle,
                )],
                at,
            ));
        }
        if !next.contested() {
            events.extend(self.alarms.end(Ending::SecondRobotGone, &[], cycle, at));
        } else if !self.alarms.present(AlarmCode::StationBusy) {
            let bound = next.bound.as_deref().unwrap_or("?");
            let others: Vec<&str> = next
                .present
                .iter()
                .map(String::as_str)
                .filter(|r| *r != bound)
                .collect();
            events.extend(self.alarms.raise(
                &[alarm(
                    AlarmPriority::High,
                    AlarmCode::StationBusy,
                    format!(
                        "another robot controller ({}) announced itself for this station, \
                         which serves robot {bound}; it is refused",
                        others.join(", ")
                    ),
                    cycle,
                )],
                at,
            ));
        }
        events
    }

    /// Replaces the learning law: a custom law, or a deliberately faulty one to test the
    /// safety net. After a fault that loses it (panic, missed deadline) the configured law is
    /// rebuilt; the status keeps naming the configured law.
    pub fn replace_law(&mut self, law: Box<dyn LearningLaw>) {
        self.learner.replace_law(law);
    }

    /// The active session's patient (`None` while idle).
    pub fn patient(&self) -> Option<&str> {
        self.patient.as_deref()
    }

    /// The active session's prescription, if it runs one.
    pub fn prescription(&self) -> Option<&Prescription> {
        self.prescription.as_ref()
    }

    /// Station limits in force.
    pub fn limits(&self) -> &InputLimits {
        &self.config.limits
    }

    /// The device's hard limits.
    pub fn device(&self) -> &InputLimits {
        &self.device
    }

    /// Alarm threshold on |M| [Nm].
    pub fn moment_alarm(&self) -> f64 {
        self.overrides.moment_alarm
    }

    /// The lifted reference `[r_M, r_Theta]` per sample, interleaved.
    pub fn reference(&self) -> &DVector<f64> {
        &self.learner.reference
    }

    /// The lifted nominal model G.
    pub(super) fn system(&self) -> &LiftedSystem {
        &self.learner.system
    }
}

/// The documented first input of a session's cycle at `config` (the nominal model's inverse
/// of the reference, `plant::nominal_first_input`), lifted.
pub(super) fn nominal_input(config: &StationConfig) -> DVector<f64> {
    nominal_input_along(config, &paper_theta(config.spec.samples, config.spec.ts))
}

/// The nominal model's inverse of the knee-angle path `theta` [deg] at `config`, lifted.
pub(super) fn nominal_input_along(config: &StationConfig, theta: &[f64]) -> DVector<f64> {
    nominal_first_input(theta, config.model[1], config.op, &config.limits)
}

/// The documented first trajectory of a session (cycle 1: [`nominal_input`]), checked by
/// `envelope`.
pub(super) fn first_trajectory(
    config: &StationConfig,
    envelope: &SafetyEnvelope,
) -> Result<TrajectoryMsg, String> {
    let first = trajectory_msg(
        config.spec.id.as_str(),
        1,
        config.spec.ts,
        &nominal_input(config),
    );
    envelope
        .check(&first)
        .map_err(|e| format!("first trajectory: {e}"))?;
    Ok(first)
}

/// A trajectory message from a lifted input.
pub fn trajectory_msg(station: &str, cycle: u64, ts: f64, input: &DVector<f64>) -> TrajectoryMsg {
    let mut ch = deinterleave(input, 2).into_iter();
    TrajectoryMsg {
        station: station.to_string(),
        cycle,
        ts,
        alpha: ch.next().unwrap_or_default(),
        y: ch.next().unwrap_or_default(),
        halt: false,
        calibration: false,
    }
}

/// Where the robot rests after `msg`: its last applied sample.
pub(super) fn end_pose(msg: &crate::protocol::CycleMsg) -> (f64, f64) {
    (
        msg.alpha.last().copied().unwrap_or(f64::NAN),
        msg.y.last().copied().unwrap_or(f64::NAN),
    )
}
