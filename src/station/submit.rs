//! What a finished cycle does to a station, as a pipeline:
//! [`validate`](Station::admit) -> [`decide`](Station::decide) (learn, check the proposal,
//! raise alarms) -> [`commit`](Station::commit) (one transaction) -> [`apply`](Station::apply)
//! (memory). A refusal stops at the first two steps and changes nothing; a failed commit takes
//! back what `decide` learned.

use std::time::Duration;

use super::alarms::{alarm, measured_alarm, now, Ending, NewAlarm};
use super::config::FaultPolicy;
use super::learner::record;
use super::station::end_pose;
use super::station::{stored_state, trajectory_msg, Station, CONVERGED_ALPHA_CHANGE};
use super::validate::{check_lengths, deviation, implausible, Refusal};
use crate::law::{MomentCalibration, StepStatus};
use crate::protocol::{
    wire_name, AlarmCode, AlarmPriority, CycleMetrics, CycleMsg, CycleStatus, ErrorCode, FaultCode,
    LearningState, SessionHold, TrajectoryMsg,
};
use crate::signal::interleave;
use crate::storage::{AcceptedCycle, AlarmEvent, AuditAction, AuditEntry, Effect, Store};

/// Whether a valid submission is new or a retry of the last accepted one.
enum Admission {
    /// The cycle expected next.
    New,
    /// The last accepted cycle again, with the same data: same answer, nothing learned twice.
    Retry,
    /// The cycle expected next, reporting a value that is not finite or implausible (why): a
    /// hazard, answered by halting the station, never by a refusal that leaves it running.
    Implausible(String),
}

/// What the station decided for an admitted cycle, before it is committed.
pub(super) struct Decision {
    /// The cycle as it will be stored.
    pub(super) accepted: AcceptedCycle,
    /// The alarms it raises.
    pub(super) alarms: Vec<NewAlarm>,
    /// The trajectory for the next cycle (passed the safety envelope, or the station halts).
    pub(super) next: TrajectoryMsg,
    /// Why the station halts with this cycle, if it does.
    pub(super) halt: Option<String>,
    /// Conditions of present alarms that go on without a new occurrence (the moment's sign
    /// taken as reversed: learning on it stays stopped), so their alarms do not end.
    pub(super) persisting: Vec<AlarmCode>,
    /// A calibration cycle's usable fit: the law steps on the model it schedules from now on.
    pub(super) calibration: Option<MomentCalibration>,
}

/// The law's step status as a cycle status.
fn cycle_status(s: StepStatus) -> CycleStatus {
    match s {
        StepStatus::Solved => CycleStatus::Solved,
        StepStatus::AlmostSolved => CycleStatus::AlmostSolved,
        StepStatus::Stalled => CycleStatus::Stalled,
        StepStatus::Direct => CycleStatus::Direct,
        StepStatus::Projected => CycleStatus::Projected,
    }
}

/// The largest reading an implausible cycle's figures are computed from (its magnitude);
/// beyond any plausible value and far below where a sum of squares overflows.
const FIGURE_BOUND: f64 = 1e9;

impl Station {
    /// Handles a finished cycle: validates it, learns from it, checks the next trajectory
    /// against the safety envelope, commits both to `store` and returns the next trajectory.
    /// A refusal leaves the station and the store unchanged.
    pub fn submit(
        &mut self,
        msg: &CycleMsg,
        store: &mut dyn Store,
    ) -> Result<TrajectoryMsg, Refusal> {
        let decision = match self.admit(msg)? {
            Admission::Retry => return Ok(self.trajectory()),
            Admission::New if self.ran_calibration(msg) => self.decide_calibration(msg),
            Admission::New => self.decide(msg),
            Admission::Implausible(why) => self.decide_implausible(msg, why),
        };
        let mut events = self.alarm_events(&decision);
        // storing works again: the storage alarm ends, and what was shown unstored is stored
        events.extend(self.alarms.end(
            Ending::StorageBack,
            &[],
            decision.accepted.msg.cycle,
            now(),
        ));
        let stored: Vec<AlarmEvent> = self
            .unstored_alarms
            .iter()
            .chain(&events)
            .cloned()
            .collect();
        if let Err(r) = self.commit(&decision, &stored, store) {
            if r.code == ErrorCode::Storage {
                self.storage_failed(msg.cycle, &r.message);
            }
            return Err(r);
        }
        self.unstored_alarms.clear();
        self.apply(decision, &events);
        Ok(self.trajectory())
    }

    /// A cycle could not be stored: the ward sees the medium alarm `storage_failed` at once
    /// (shown, not stored: storing is what fails; stored with the first commit that works).
    fn storage_failed(&mut self, cycle: u64, why: &str) {
        if self.alarms.present(AlarmCode::StorageFailed) {
            return;
        }
        let raised = self.alarms.raise(
            &[alarm(
                AlarmPriority::Medium,
                AlarmCode::StorageFailed,
                format!("cycle {cycle} could not be stored: {why}"),
                cycle,
            )],
            now(),
        );
        self.alarms.apply(&raised);
        self.unstored_alarms.extend(raised);
    }

    /// Validate: the cycle number (retry, duplicate, out of order), the station's state and
    /// the lengths (protocol mistakes, refused); then whether every value is finite and
    /// plausible (a hazard otherwise).
    fn admit(&self, msg: &CycleMsg) -> Result<Admission, Refusal> {
        let expected = self.session.trajectory.cycle;
        let refuse = |code, message| Refusal {
            code,
            message,
            expected_cycle: Some(expected),
        };
        if let Some(last) = self.session.accepted.last() {
            if msg.cycle == last.msg.cycle {
                return if same_content(&last.msg, msg) {
                    Ok(Admission::Retry)
                } else {
                    Err(refuse(
                        ErrorCode::Duplicate,
                        format!("cycle {} was already accepted with other data", msg.cycle),
                    ))
                };
            }
        }
        if self.state == LearningState::Halted {
            return Err(refuse(
                ErrorCode::Halted,
                "the station is halted; a therapist must resume it".into(),
            ));
        }
        if self.state == LearningState::Idle {
            return Err(refuse(
                ErrorCode::Halted,
                "the station is idle: no session; a therapist must start one for a patient".into(),
            ));
        }
        match self.session_hold() {
            Some(SessionHold::Complete) => {
                return Err(refuse(
                    ErrorCode::Halted,
                    "every prescribed repetition ran: a therapist ends the session or adds a set"
                        .into(),
                ))
            }
            Some(SessionHold::Rest { until }) => {
                return Err(refuse(
                    ErrorCode::Halted,
                    format!(
                        "the patient rests between sets for {:.0} s more",
                        (until - now()).max(0.0)
                    ),
                ))
            }
            None => {}
        }
        if msg.cycle != expected {
            return Err(refuse(
                ErrorCode::WrongCycle,
                format!("cycle {} submitted, expected {expected}", msg.cycle),
            ));
        }
        check_lengths(msg, self.config.spec.samples, &self.device)?;
        Ok(match implausible(msg, &self.device) {
            Some(why) => Admission::Implausible(why),
            None => Admission::New,
        })
    }

    /// Decide: the input-deviation flag and the measured-data alarms, the law's step (if the
    /// cycle is learned from), the safety envelope's verdict on the proposal and the fault
    /// policy. A learned record stays in the learner's history; [`Station::commit`] takes it
    /// back if the commit fails.
    fn decide(&mut self, msg: &CycleMsg) -> Decision {
        let expected = self.session.trajectory.cycle;
        let flag = self.deviation_flag(msg);
        let measured = measured_alarm(msg, &self.config.spec.safety, self.moment_alarm());
        let learn = flag.is_none()
            && measured.is_none()
            && matches!(
                self.state,
                LearningState::Learning | LearningState::Converged
            );
        let mut alarms = Vec::new();
        let mut persisting = Vec::new();
        let mut halt: Option<String> = None;
        if let Some(f) = &flag {
            alarms.push(alarm(
                AlarmPriority::Medium,
                AlarmCode::InputDeviation,
                f.clone(),
                expected,
            ));
        }
        if let Some((code, message)) = measured {
            halt = Some(format!("{code}: {message}"));
            alarms.push(alarm(AlarmPriority::High, code, message, expected));
        }
        if msg.aborted {
            let (in_row, after) = (
                self.session.aborts_in_row + 1,
                self.config.spec.safety.abort_alarm_after,
            );
            if in_row == after {
                alarms.push(alarm(
                    AlarmPriority::Medium,
                    AlarmCode::RepeatedAborts,
                    format!(
                        "the patient broke off {in_row} cycles in a row (the last after {} of {} \
                         samples): check pain, fatigue and the set-up",
                        msg.samples_run(),
                        self.config.spec.samples
                    ),
                    expected,
                ));
            } else if in_row > after {
                persisting.push(AlarmCode::RepeatedAborts);
            }
        }

        let (mut next_input, mut status, mut lambda, mut seconds) =
            (self.session.input(), CycleStatus::Repeated, None, 0.0);
        let mut fault: Option<(FaultCode, String)> = None;
        let mut stepped = false;
        if learn {
            let r = record(msg, &self.session.trajectory, self.reference());
            let r = self.learner.rebase(r, &self.config.limits);
            let deadline = Duration::from_millis(self.config.spec.safety.law_deadline_ms);
            match self
                .learner
                .learn(r, &self.config.limits, &self.config.law, deadline)
            {
                Ok((out, took)) => {
                    next_input = out.input;
                    status = cycle_status(out.diagnostics.status);
                    lambda = out.diagnostics.lambda;
                    seconds = took;
                    stepped = true;
                    let reversed = self
                        .learner
                        .supervision()
                        .is_some_and(|r| r.gain.first().is_some_and(|g| *g <= 0.0));
                    if reversed {
                        persisting.push(AlarmCode::LearningBackedOff);
                    }
                    if let Some(r) = self.learner.supervision().filter(|r| r.alarm) {
                        let gain = r.gain.first().copied().unwrap_or(1.0);
                        // a moment answering the tilt against the model is a set-up fault no
                        // learning can mend: halt for a therapist (high, latched); else learn on
                        let (priority, then) = if gain <= 0.0 {
                            (
                                AlarmPriority::High,
                                "the moment answers the tilt against the model: the station \
                                 halts; check the plate's mounting and the leg side, then resume \
                                 (learning on the moment stays stopped this session)",
                            )
                        } else {
                            (AlarmPriority::Medium, "learning goes on with shorter steps")
                        };
                        let message = format!(
                            "the moment error grew after the last step (gain {gain:.2}x the \
                             model's): the next trajectory returns to cycle {}'s tilt; {then}",
                            r.best_cycle + 1
                        );
                        if gain <= 0.0 && halt.is_none() {
                            halt = Some(format!("{}: {message}", AlarmCode::LearningBackedOff));
                        }
                        alarms.push(alarm(
                            priority,
                            AlarmCode::LearningBackedOff,
                            message,
                            expected,
                        ));
                    }
                }
                Err(f) => {
                    status = f.code.status();
                    fault = Some((f.code, f.message));
                }
            }
        }
        let end_pose = end_pose(msg);
        let repeat = TrajectoryMsg {
            cycle: expected + 1,
            ..self.session.trajectory.clone()
        };
        let mut next = trajectory_msg(self.id(), expected + 1, self.config.spec.ts, &next_input);
        if fault.is_none() {
            if let Err(e) = self.envelope_check(&next, end_pose) {
                // never send it: repeat the trajectory that passed before
                fault = Some((FaultCode::UnsafeTrajectory, e));
                status = CycleStatus::UnsafeTrajectory;
                next = repeat;
            }
        } else {
            next = repeat;
        }
        // `next` is the repeated trajectory exactly when there was a fault
        let fell_back = fault.is_some();
        if stepped && fell_back {
            // recorded, not learned: the next cycle repeats this input
            self.learner.forget_last();
            stepped = false;
        }
        if let Some((code, message)) = fault {
            if self.config.spec.safety.on_law_fault == FaultPolicy::Halt && halt.is_none() {
                halt = Some(format!("{code}: {message}"));
            }
            alarms.push(alarm(AlarmPriority::High, code.alarm(), message, expected));
        }
        if fell_back && halt.is_none() {
            // not even the last trajectory may be sent from here: stop
            if let Some((why, a)) = self.no_safe_trajectory(&next, end_pose, expected) {
                halt = Some(why);
                alarms.push(a);
            }
        }
        let metrics = self.metrics(msg, &next, status, lambda, seconds, stepped);
        Decision {
            accepted: AcceptedCycle {
                msg: msg.clone(),
                learned: stepped,
                flag,
                metrics,
            },
            alarms,
            next,
            halt,
            persisting,
            calibration: None,
        }
    }

    /// Whether `msg` ran another input than the pending trajectory (after a limits override
    /// or a calibration asked for or skipped, running the trajectory it replaced is no
    /// deviation).
    pub(super) fn deviation_flag(&self, msg: &CycleMsg) -> Option<String> {
        deviation(msg, &self.session.trajectory).filter(|_| {
            self.session
                .superseded
                .as_ref()
                .map_or(true, |old| deviation(msg, old).is_some())
        })
    }

    /// Decide for an implausible cycle: record it as evidence (not learned, flagged), raise the
    /// high-priority technical alarm `implausible_measurement` and halt; the trajectory kept
    /// for after a resume is the current one again. Its figures cover the finite samples only
    /// (a non-finite sample counts as on the reference).
    fn decide_implausible(&self, msg: &CycleMsg, why: String) -> Decision {
        let expected = self.session.trajectory.cycle;
        let next = TrajectoryMsg {
            cycle: expected + 1,
            ..self.session.trajectory.clone()
        };
        // the figures of the evidence: non-finite readings as the reference, finite ones
        // bounded so that no sum of squares overflows (`1e155` squared is infinite, which no
        // JSON can hold: the status and the stored cycle would not decode)
        let mut finite = msg.clone();
        let r = self.reference();
        let bound = |v: &mut f64| *v = v.clamp(-FIGURE_BOUND, FIGURE_BOUND);
        for (k, m) in finite.m.iter_mut().enumerate() {
            if !m.is_finite() {
                *m = r[2 * k];
            }
            bound(m);
        }
        for (k, theta) in finite.theta.iter_mut().enumerate() {
            if !theta.is_finite() {
                *theta = r[2 * k + 1];
            }
            bound(theta);
        }
        for v in finite
            .alpha
            .iter_mut()
            .chain(finite.y.iter_mut())
            .chain(finite.force.iter_mut().flatten())
        {
            if !v.is_finite() {
                *v = 0.0;
            }
            bound(v);
        }
        let mut metrics = self.metrics(&finite, &next, CycleStatus::Implausible, None, 0.0, false);
        if self.ran_calibration(msg) {
            // a calibration cycle stays one (no repetition), with nothing fitted
            metrics.calibration = Some(crate::protocol::CalibrationOutcome {
                fit: None,
                refused: Some(format!("implausible measurement: {why}")),
            });
        }
        Decision {
            accepted: AcceptedCycle {
                msg: msg.clone(),
                learned: false,
                flag: Some(format!("implausible measurement: {why}")),
                metrics,
            },
            alarms: vec![alarm(
                AlarmPriority::High,
                AlarmCode::ImplausibleMeasurement,
                why.clone(),
                expected,
            )],
            next,
            halt: Some(format!("{}: {why}", AlarmCode::ImplausibleMeasurement)),
            persisting: Vec::new(),
            calibration: None,
        }
    }

    /// The alarm events of a decision: the cycle's conditions of the last cycle it neither
    /// raises again nor reports as persisting end, its new alarms are raised.
    fn alarm_events(&self, d: &Decision) -> Vec<AlarmEvent> {
        let at = now();
        let mut kept: Vec<AlarmCode> = d.alarms.iter().map(|a| a.code).collect();
        kept.extend(&d.persisting);
        let mut events = self
            .alarms
            .end(Ending::NextCycle, &kept, d.accepted.msg.cycle, at);
        events.extend(self.alarms.raise(&d.alarms, at));
        events
    }

    /// Commit: the cycle, the next trajectory, its alarm events and, if the station halts,
    /// the halt (state change and audit entry by `system`) in one transaction. On failure the
    /// learned record is taken back and the submission is refused with `storage`.
    fn commit(
        &mut self,
        d: &Decision,
        alarms: &[AlarmEvent],
        store: &mut dyn Store,
    ) -> Result<(), Refusal> {
        let audit = d.halt.as_ref().map(|reason| {
            AuditEntry::new(
                "system",
                self.id(),
                AuditAction::Halt,
                wire_name(&stored_state(self.state)),
                format!("halted at cycle {}: {reason}", d.accepted.msg.cycle),
            )
        });
        let effects = [Effect::State(LearningState::Halted)];
        let action = audit.as_ref().map(|a| (a, &effects[..]));
        store
            .commit_cycle(self.session.id, &d.accepted, &d.next, alarms, action)
            .map_err(|e| {
                if d.accepted.learned {
                    self.learner.forget_last();
                }
                Refusal::new(ErrorCode::Storage, e.to_string())
            })
    }

    /// Apply: the committed decision becomes the station's state in memory.
    fn apply(&mut self, d: Decision, alarms: &[AlarmEvent]) {
        if d.halt.is_some() {
            self.state = LearningState::Halted;
        } else if self.state != LearningState::Paused {
            self.state = if d.accepted.learned
                && d.accepted.metrics.rms_alpha_change < CONVERGED_ALPHA_CHANGE
            {
                LearningState::Converged
            } else {
                LearningState::Learning
            };
        }
        if let Some(fit) = d.calibration {
            self.learner.calibrate(fit, &self.config.law);
        }
        self.session.push(d.accepted, d.next);
        self.rest_until = self.rest_after_last();
        self.learner.trim();
        self.alarms.apply(alarms);
    }

    /// When `next` fails the safety envelope from `pose`, the halt it calls for (its reason)
    /// and the high alarm `no_safe_trajectory` of cycle `cycle`.
    pub(super) fn no_safe_trajectory(
        &self,
        next: &TrajectoryMsg,
        pose: (f64, f64),
        cycle: u64,
    ) -> Option<(String, NewAlarm)> {
        let e = self.envelope_check(next, pose).err()?;
        Some((
            format!("no safe trajectory: {e}"),
            alarm(AlarmPriority::High, AlarmCode::NoSafeTrajectory, e, cycle),
        ))
    }

    /// The safety envelope's verdict on `t` sent to a robot resting at `pose`.
    pub(super) fn envelope_check(&self, t: &TrajectoryMsg, pose: (f64, f64)) -> Result<(), String> {
        self.envelope.check(t)?;
        self.envelope.check_start(t, pose)
    }

    pub(super) fn metrics(
        &self,
        msg: &CycleMsg,
        next: &TrajectoryMsg,
        status: CycleStatus,
        lambda: Option<f64>,
        solve_seconds: f64,
        learned: bool,
    ) -> CycleMetrics {
        let y = interleave(&[msg.m.clone(), msg.theta.clone()]);
        // an aborted cycle's figures cover the samples it ran
        let r = self.reference().rows(0, y.len()).into_owned();
        let f = crate::metrics::tracking(&r, &y);
        CycleMetrics {
            cycle: msg.cycle,
            rmse_m: f.rmse_m,
            rmse_theta: f.rmse_theta,
            max_abs_m: f.max_abs_m,
            max_abs_theta_error: f.max_abs_theta_error,
            rms_alpha_change: crate::metrics::rms_change(
                &self.session.trajectory.alpha,
                &next.alpha,
            ),
            lambda,
            status,
            solve_seconds,
            learned,
            samples_run: msg.aborted.then(|| msg.samples_run()),
            calibration: None,
        }
    }
}

fn same_content(a: &CycleMsg, b: &CycleMsg) -> bool {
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
