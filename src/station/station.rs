//! One training station: its configuration, its active session's learning state, and the
//! rules by which a finished cycle becomes the next trajectory.

use std::collections::VecDeque;
use std::time::Duration;

use nalgebra::DVector;
use thiserror::Error;

use super::config::FaultPolicy;
use super::control::{check_moment_alarm, law_for, StoredOverrides};
use super::guard::{LawFault, LawInput, LawRunner};
use super::safety::SafetyEnvelope;
use super::validate::{check_payload, deviation, Refusal};
use super::{StationConfig, METRICS_HISTORY};
use crate::law::{CycleRecord, LearningLaw, StepOutcome};
use crate::limits::InputLimits;
use crate::model::LiftedSystem;
use crate::plant::nominal_first_input;
use crate::protocol::{
    AlarmMsg, CycleMetrics, CycleMsg, ErrorCode, LearningState, StatusMsg, TrajectoryMsg,
};
use crate::reference::{paper_reference, paper_theta};
use crate::signal::{deinterleave, interleave};
use crate::solver::project_onto_limits;
use crate::storage::{AcceptedCycle, Store, StoreError};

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
/// Learned cycles kept for the law (HOILC uses three, AOILC two, the others one).
pub const KEEP_HISTORY: usize = 16;

/// Keeps the last `keep` of `v`, trimming in batches so that pushes stay O(1) amortised.
fn trim<T>(v: &mut Vec<T>, keep: usize) {
    if v.len() > 2 * keep {
        v.drain(..v.len() - keep);
    }
}

/// RMS change of alpha below which a learning station counts as converged [deg].
pub const CONVERGED_ALPHA_CHANGE: f64 = 0.01;

/// A station and its active session.
pub struct Station {
    pub(super) config: StationConfig,
    pub(super) device: InputLimits,
    pub(super) envelope: SafetyEnvelope,
    pub(super) system: LiftedSystem,
    reference: DVector<f64>,
    /// The law (taken while it runs on its thread; rebuilt if lost to a fault).
    pub(super) law: Option<Box<dyn LearningLaw>>,
    /// The thread the law runs on.
    runner: LawRunner,
    pub(super) session: i64,
    pub(super) history: Vec<CycleRecord>,
    /// The latest accepted cycles (at most [`KEEP_CYCLES`] after trimming; all of them are
    /// in the store).
    pub(super) accepted: Vec<AcceptedCycle>,
    /// Figures of the accepted cycles (exactly the latest [`METRICS_HISTORY`]).
    pub(super) metrics: VecDeque<CycleMetrics>,
    pub(super) trajectory: TrajectoryMsg,
    /// The trajectory issued for the pending cycle before a limits override replaced it (the
    /// robot may be running it).
    pub(super) superseded: Option<TrajectoryMsg>,
    pub(super) state: LearningState,
    pub(super) alarms: Vec<AlarmMsg>,
    robot_online: bool,
    /// Alarm threshold on |M| [Nm].
    pub(super) moment_alarm: f64,
    /// Therapist overrides in force.
    pub(super) overrides: StoredOverrides,
}

pub(super) fn state_name(s: LearningState) -> &'static str {
    match s {
        LearningState::Learning | LearningState::Converged => "learning",
        LearningState::Paused => "paused",
        LearningState::Halted => "halted",
    }
}

impl Station {
    /// Opens a station: resumes its active session from `store`, or starts one with the
    /// documented first trajectory. Records the configuration if it changed; applies the
    /// therapist overrides stored for this configuration (a changed configuration drops them,
    /// with an alarm).
    pub fn open(
        mut config: StationConfig,
        device: &InputLimits,
        store: &mut dyn Store,
    ) -> Result<Self, StationError> {
        let id = config.spec.id.to_string();
        let invalid = |m: String| StationError::Invalid(id.clone(), m);
        let spec_json = serde_json::to_string(&config.spec).map_err(|e| invalid(e.to_string()))?;
        if store.config(&id)?.as_deref() != Some(spec_json.as_str()) {
            store.record_config(&id, &spec_json, "config-file")?;
        }
        let mut alarms = Vec::new();
        let mut moment_alarm = config.spec.moment_alarm;
        let mut overrides = StoredOverrides {
            base: spec_json.clone(),
            ..StoredOverrides::default()
        };
        if let Some(text) = store.overrides(&id)? {
            match apply_overrides(&text, &spec_json, &mut config, device) {
                Ok(Some((o, m))) => {
                    overrides = o;
                    moment_alarm = m;
                }
                Ok(None) => {}
                Err(why) => alarms.push(AlarmMsg {
                    priority: "medium".into(),
                    code: "overrides_dropped".into(),
                    message: format!("the therapist overrides no longer apply: {why}"),
                    cycle: 0,
                }),
            }
        }
        let (samples, ts) = (config.spec.samples, config.spec.ts);
        let system = LiftedSystem::from_channels(&config.model, samples, ts)
            .map_err(|e| invalid(e.to_string()))?;
        let reference = paper_reference(samples, ts);
        let envelope = SafetyEnvelope::new(
            &config.limits,
            samples,
            config.spec.safety.start_transfer_samples,
        );
        let state = match store.state(&id)?.as_deref() {
            Some("paused") => LearningState::Paused,
            Some("halted") => LearningState::Halted,
            _ => LearningState::Learning,
        };
        let (session, accepted, trajectory) = match store.active_session(&id)? {
            Some(s) if envelope.check(&s.trajectory).is_ok() => (s.id, s.cycles, s.trajectory),
            Some(s) => {
                // the limits changed under the pending trajectory: never send it as stored;
                // reissue its closest admissible version (forward clamp) and say so
                let mut u = interleave(&[s.trajectory.alpha.clone(), s.trajectory.y.clone()]);
                config.limits.clamp_forward(&mut u);
                let t = trajectory_msg(&id, s.trajectory.cycle, ts, &u);
                envelope
                    .check(&t)
                    .map_err(|e| invalid(format!("reissued trajectory: {e}")))?;
                store.reissue(s.id, &t)?;
                alarms.push(AlarmMsg {
                    priority: "medium".into(),
                    code: "trajectory_reissued".into(),
                    message: "the stored trajectory violated the current limits; it was clamped into them".into(),
                    cycle: t.cycle,
                });
                (s.id, s.cycles, t)
            }
            None => {
                let u0 = nominal_first_input(
                    &paper_theta(samples, ts),
                    config.model[1],
                    config.op,
                    &config.limits,
                );
                let first = trajectory_msg(&id, 1, ts, &u0);
                envelope
                    .check(&first)
                    .map_err(|e| invalid(format!("first trajectory: {e}")))?;
                let session = store.start_session(&id, &config.spec.patient, &first)?;
                (session, Vec::new(), first)
            }
        };
        for a in store.alarms(session)? {
            // the latest of each code, as when they were raised
            alarms.retain(|b: &AlarmMsg| b.code != a.code);
            alarms.push(a);
        }
        let mut history: Vec<CycleRecord> = accepted
            .iter()
            .filter(|c| c.learned)
            .map(|c| record(&c.msg))
            .collect();
        trim(&mut history, KEEP_HISTORY);
        let metrics: VecDeque<CycleMetrics> = accepted
            .iter()
            .skip(accepted.len().saturating_sub(METRICS_HISTORY))
            .map(|c| c.metrics.clone())
            .collect();
        let mut accepted = accepted;
        trim(&mut accepted, KEEP_CYCLES);
        Ok(Self {
            law: Some(config.law.build()),
            runner: LawRunner::default(),
            device: device.clone(),
            config,
            envelope,
            system,
            reference,
            session,
            history,
            accepted,
            metrics,
            trajectory,
            superseded: None,
            state,
            alarms,
            robot_online: false,
            moment_alarm,
            overrides,
        })
    }

    /// Station id.
    pub fn id(&self) -> &str {
        self.config.spec.id.as_str()
    }

    /// The configuration.
    pub fn config(&self) -> &StationConfig {
        &self.config
    }

    /// The trajectory to run next (a halt trajectory when halted).
    pub fn trajectory(&self) -> TrajectoryMsg {
        if self.state == LearningState::Halted {
            self.hold(self.trajectory.cycle)
        } else {
            self.trajectory.clone()
        }
    }

    /// The latest accepted cycles of the active session (at least the last
    /// [`KEEP_CYCLES`]; the store holds all of them).
    pub fn accepted(&self) -> &[AcceptedCycle] {
        &self.accepted
    }

    /// The safe hold pose: the first sample of the current trajectory, held for the whole
    /// cycle (where the robot rests between cycles).
    fn hold(&self, cycle: u64) -> TrajectoryMsg {
        let n = self.config.spec.samples;
        TrajectoryMsg {
            station: self.id().to_string(),
            cycle,
            ts: self.config.spec.ts,
            alpha: vec![self.trajectory.alpha[0]; n],
            y: vec![self.trajectory.y[0]; n],
            halt: true,
        }
    }

    /// Status as published.
    pub fn status(&self) -> StatusMsg {
        let mut alarms = self.alarms.clone();
        alarms.sort_by_key(|a| match a.priority.as_str() {
            "high" => 0,
            "medium" => 1,
            _ => 2,
        });
        StatusMsg {
            station: self.id().to_string(),
            patient: self.config.spec.patient.clone(),
            cycle: self.trajectory.cycle,
            law: self.config.law.kind(),
            state: self.state,
            robot_online: self.robot_online,
            last: self.accepted.last().map(|c| c.metrics.clone()),
            alarms,
        }
    }

    /// Records the robot's presence (from its liveliness token).
    /// Losing the robot mid-session (cycles accepted, not halted) raises `robot_offline`;
    /// its return clears it and the session continues where it stopped.
    pub fn set_robot_online(&mut self, online: bool) {
        self.robot_online = online;
        if online {
            self.alarms.retain(|a| a.code != "robot_offline");
        } else if !self.accepted.is_empty() && self.state != LearningState::Halted {
            let cycle = self.trajectory.cycle;
            self.raise(
                "medium",
                "robot_offline",
                format!("the robot's liveliness token vanished; cycle {cycle} is pending"),
                cycle,
            );
        }
    }

    /// Replaces the learning law: a custom law, or a deliberately faulty one to test the
    /// safety net. After a fault that loses it (panic, missed deadline) the configured law is
    /// rebuilt; the status keeps naming the configured law.
    pub fn replace_law(&mut self, law: Box<dyn LearningLaw>) {
        self.law = Some(law);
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
        self.moment_alarm
    }

    /// The lifted reference `[r_M, r_Theta]` per sample, interleaved.
    pub fn reference(&self) -> &DVector<f64> {
        &self.reference
    }

    /// Handles a finished cycle: validates it, learns from it, checks the next trajectory
    /// against the safety envelope, commits both to `store` and returns the next trajectory.
    /// A refusal leaves the station and the store unchanged.
    pub fn submit(
        &mut self,
        msg: &CycleMsg,
        store: &mut dyn Store,
    ) -> Result<TrajectoryMsg, Refusal> {
        let expected = self.trajectory.cycle;
        if let Some(last) = self.accepted.last() {
            if msg.cycle == last.msg.cycle {
                return if same_content(&last.msg, msg) {
                    Ok(self.trajectory()) // a retry: same answer, nothing learned twice
                } else {
                    Err(Refusal {
                        code: ErrorCode::Duplicate,
                        message: format!(
                            "cycle {} was already accepted with other data",
                            msg.cycle
                        ),
                        expected_cycle: Some(expected),
                    })
                };
            }
        }
        if self.state == LearningState::Halted {
            return Err(Refusal {
                code: ErrorCode::Halted,
                message: "the station is halted; a therapist must resume it".into(),
                expected_cycle: Some(expected),
            });
        }
        if msg.cycle != expected {
            return Err(Refusal {
                code: ErrorCode::WrongCycle,
                message: format!("cycle {} submitted, expected {expected}", msg.cycle),
                expected_cycle: Some(expected),
            });
        }
        check_payload(msg, self.config.spec.samples, &self.device)?;

        let flag = deviation(msg, &self.trajectory).filter(|_| {
            // after a limits override, running the trajectory it replaced is no deviation
            self.superseded
                .as_ref()
                .map_or(true, |old| deviation(msg, old).is_some())
        });
        let measured = self.measured_alarm(msg);
        let learn = flag.is_none()
            && measured.is_none()
            && matches!(
                self.state,
                LearningState::Learning | LearningState::Converged
            );
        let policy = self.config.spec.safety.on_law_fault;
        let mut alarms = Vec::new();
        let mut halt: Option<String> = None;
        if let Some(f) = &flag {
            alarms.push(alarm("medium", "input_deviation", f.clone(), expected));
        }
        if let Some((code, message)) = measured {
            halt = Some(format!("{code}: {message}"));
            alarms.push(alarm("high", code, message, expected));
        }
        let record = self.rebase(record(msg));
        let (mut next_input, mut status, mut lambda, mut seconds) =
            (self.current_input(), "repeated".to_string(), None, 0.0);
        let mut fault = None;
        if learn {
            // taken back below if the commit fails
            self.history.push(record);
            match self.step() {
                Ok((out, took)) => {
                    next_input = out.input;
                    status = out.diagnostics.status.as_str().to_string();
                    lambda = out.diagnostics.lambda;
                    seconds = took;
                }
                Err(f) => {
                    status = f.code.to_string();
                    fault = Some((f.code, f.message));
                }
            }
        }
        let end_pose = (
            msg.alpha.last().copied().unwrap_or(f64::NAN),
            msg.y.last().copied().unwrap_or(f64::NAN),
        );
        let repeat = TrajectoryMsg {
            cycle: expected + 1,
            ..self.trajectory.clone()
        };
        let mut next = trajectory_msg(self.id(), expected + 1, self.config.spec.ts, &next_input);
        if fault.is_none() {
            if let Err(e) = self.envelope_check(&next, end_pose) {
                // never send it: repeat the trajectory that passed before
                fault = Some(("unsafe_trajectory", e));
                status = "unsafe_trajectory".into();
                next = repeat.clone();
            }
        } else {
            next = repeat.clone();
        }
        // `next` is the repeated trajectory exactly when there was a fault
        let fell_back = fault.is_some();
        let stepped = learn && !fell_back;
        if learn && !stepped {
            // recorded, not learned: the next cycle repeats this input, and two cycles with
            // the same input tell the learner nothing (AOILC would identify W from 0 / 0)
            self.history.pop();
        }
        if let Some((code, message)) = fault {
            if policy == FaultPolicy::Halt && halt.is_none() {
                halt = Some(format!("{code}: {message}"));
            }
            alarms.push(alarm("high", code, message, expected));
        }
        if fell_back && halt.is_none() {
            if let Err(e) = self.envelope_check(&next, end_pose) {
                // not even the last trajectory may be sent from here: stop
                halt = Some(format!("no safe trajectory: {e}"));
                alarms.push(alarm("high", "no_safe_trajectory", e, expected));
            }
        }
        let metrics = self.metrics(msg, &next, status, lambda, seconds, stepped);
        let accepted = AcceptedCycle {
            msg: msg.clone(),
            learned: stepped,
            flag: flag.clone(),
            metrics,
            alarms: alarms.clone(),
            halt: halt.clone(),
        };
        if let Err(e) = store.commit_cycle(self.session, &accepted, &next) {
            if stepped {
                self.history.pop();
            }
            return Err(Refusal::new(ErrorCode::Storage, e.to_string()));
        }

        // committed: now change the rest of the in-memory state
        if halt.is_some() {
            self.state = LearningState::Halted;
        } else if self.state != LearningState::Paused {
            self.state = if stepped && accepted.metrics.rms_alpha_change < CONVERGED_ALPHA_CHANGE {
                LearningState::Converged
            } else {
                LearningState::Learning
            };
        }
        if self.metrics.len() == METRICS_HISTORY {
            self.metrics.pop_front();
        }
        self.metrics.push_back(accepted.metrics.clone());
        self.accepted.push(accepted);
        trim(&mut self.accepted, KEEP_CYCLES);
        trim(&mut self.history, KEEP_HISTORY);
        self.trajectory = next;
        self.superseded = None;
        for a in alarms {
            self.raise(&a.priority, &a.code, a.message, a.cycle);
        }
        Ok(self.trajectory())
    }

    /// Runs the law on the history under the station's deadline; the law is rebuilt if it
    /// was lost (panic, deadline).
    fn step(&mut self) -> Result<(StepOutcome, f64), LawFault> {
        let law = self.law.take().unwrap_or_else(|| self.config.law.build());
        let input = LawInput {
            system: self.system.clone(),
            limits: self.config.limits.clone(),
            reference: self.reference.clone(),
            history: self.history.clone(),
        };
        let deadline = Duration::from_millis(self.config.spec.safety.law_deadline_ms);
        let (law, result, seconds) = self.runner.run(law, input, deadline);
        self.law = Some(law.unwrap_or_else(|| self.config.law.build()));
        result.map(|out| (out, seconds))
    }

    /// The safety envelope's verdict on `t` sent to a robot resting at `pose`.
    fn envelope_check(&self, t: &TrajectoryMsg, pose: (f64, f64)) -> Result<(), String> {
        self.envelope.check(t)?;
        self.envelope.check_start(t, pose)
    }

    /// A measurement that must stop the station: |M| above the alarm threshold, Theta outside
    /// its allowed range, or a sample-to-sample jump no leg produces.
    fn measured_alarm(&self, msg: &CycleMsg) -> Option<(&'static str, String)> {
        let s = &self.config.spec.safety;
        let max_m = msg.m.iter().fold(0.0_f64, |a, v| a.max(v.abs()));
        if max_m > self.moment_alarm {
            return Some((
                "moment_above_threshold",
                format!(
                    "max |M| {max_m:.2} Nm exceeds the alarm threshold {:.2} Nm",
                    self.moment_alarm
                ),
            ));
        }
        let [lo, hi] = s.theta_range;
        if let Some((k, v)) = msg
            .theta
            .iter()
            .enumerate()
            .find(|(_, v)| **v < lo || **v > hi)
        {
            return Some((
                "theta_out_of_range",
                format!("Theta[{k}] = {v:.2} deg outside the allowed [{lo}, {hi}] deg"),
            ));
        }
        for (name, values, limit, unit) in [
            ("M", &msg.m, s.max_jump_m, "Nm"),
            ("Theta", &msg.theta, s.max_jump_theta, "deg"),
        ] {
            if let Some((k, w)) = values
                .windows(2)
                .enumerate()
                .find(|(_, w)| (w[1] - w[0]).abs() > limit)
            {
                return Some((
                    "implausible_jump",
                    format!(
                        "{name} jumps {:.2} {unit} from sample {k} to {} (at most {limit} {unit})",
                        w[1] - w[0],
                        k + 1
                    ),
                ));
            }
        }
        None
    }

    fn raise(&mut self, priority: &str, code: &str, message: String, cycle: u64) {
        self.alarms.retain(|a| a.code != code);
        self.alarms.push(AlarmMsg {
            priority: priority.into(),
            code: code.into(),
            message,
            cycle,
        });
    }

    /// A cycle whose applied input lies outside the current limits (the robot ran the
    /// trajectory a limits override superseded, or tracked a saturated bound with a small
    /// error) is learned from as if the closest admissible input `u'` had been applied: the
    /// output is moved by the nominal model, `y' = y + G (u' - u)`. The laws see the same
    /// predicted error `e - G (u_next - u)` as without the shift (so the step is unchanged
    /// in its tracking term), and their base input is admissible.
    fn rebase(&self, mut r: CycleRecord) -> CycleRecord {
        if self.config.limits.check(&r.input).is_ok() {
            return r;
        }
        let admissible = project_onto_limits(&self.system, &self.config.limits, &r.input)
            .unwrap_or_else(|_| {
                let mut u = r.input.clone();
                self.config.limits.clamp_forward(&mut u);
                u
            });
        r.output += self.system.apply(&(&admissible - &r.input));
        r.input = admissible;
        r
    }

    pub(super) fn current_input(&self) -> DVector<f64> {
        interleave(&[self.trajectory.alpha.clone(), self.trajectory.y.clone()])
    }

    fn metrics(
        &self,
        msg: &CycleMsg,
        next: &TrajectoryMsg,
        status: String,
        lambda: Option<f64>,
        solve_seconds: f64,
        learned: bool,
    ) -> CycleMetrics {
        let y = interleave(&[msg.m.clone(), msg.theta.clone()]);
        let f = crate::metrics::tracking(&self.reference, &y);
        CycleMetrics {
            cycle: msg.cycle,
            rmse_m: f.rmse_m,
            rmse_theta: f.rmse_theta,
            max_abs_m: f.max_abs_m,
            max_abs_theta_error: f.max_abs_theta_error,
            rms_alpha_change: crate::metrics::rms_change(&self.trajectory.alpha, &next.alpha),
            lambda,
            status,
            solve_seconds,
            learned,
        }
    }
}

fn alarm(priority: &str, code: &str, message: String, cycle: u64) -> AlarmMsg {
    AlarmMsg {
        priority: priority.into(),
        code: code.into(),
        message,
        cycle,
    }
}

fn record(msg: &CycleMsg) -> CycleRecord {
    CycleRecord {
        input: interleave(&[msg.alpha.clone(), msg.y.clone()]),
        output: interleave(&[msg.m.clone(), msg.theta.clone()]),
    }
}

fn same_content(a: &CycleMsg, b: &CycleMsg) -> bool {
    let eq = |x: &[f64], y: &[f64]| {
        x.len() == y.len() && x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits())
    };
    a.cycle == b.cycle
        && eq(&a.alpha, &b.alpha)
        && eq(&a.y, &b.y)
        && eq(&a.m, &b.m)
        && eq(&a.theta, &b.theta)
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
    }
}

/// Applies stored overrides (JSON) to `config` if they were made on `spec_json`; returns them
/// with the moment threshold, `None` if they belong to another configuration, or why they are
/// unusable now.
fn apply_overrides(
    text: &str,
    spec_json: &str,
    config: &mut StationConfig,
    device: &InputLimits,
) -> Result<Option<(StoredOverrides, f64)>, String> {
    let o: StoredOverrides = serde_json::from_str(text).map_err(|e| e.to_string())?;
    if o.base != spec_json {
        return Err("the configuration file changed since they were made".into());
    }
    if let Some(l) = &o.limits {
        let limits = l.to_limits().map_err(|e| e.to_string())?;
        super::within_device(&limits, device).map_err(|e| e.to_string())?;
        config.limits = limits;
    }
    if let Some(name) = o.law {
        config.law = law_for(name, &config.spec.law).map_err(|e| e.to_string())?;
    }
    let m = check_moment_alarm(o.moment_alarm.unwrap_or(config.spec.moment_alarm))
        .map_err(|e| e.to_string())?;
    Ok(Some((o, m)))
}
