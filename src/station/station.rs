//! One training station: its configuration, its active session and learning state, and
//! how it opens (resuming a stored session). What a submission does is in `submit.rs`, what a
//! therapist's control does in `control.rs`.

use std::collections::VecDeque;

use nalgebra::DVector;
use thiserror::Error;

use super::alarms::{alarm, ActiveAlarms};
use super::control::{check_moment_alarm, law_for, StoredOverrides};
use super::learner::{record, trim, Learner};
use super::safety::SafetyEnvelope;
use super::{StationConfig, METRICS_HISTORY};
use crate::law::LearningLaw;
use crate::limits::InputLimits;
use crate::model::LiftedSystem;
use crate::plant::nominal_first_input;
use crate::protocol::{
    AlarmCode, AlarmPriority, CycleMetrics, LearningState, StatusMsg, TrajectoryMsg,
};
use crate::reference::{paper_reference, paper_theta};
use crate::signal::{deinterleave, interleave};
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
}

impl Session {
    fn new(id: i64, trajectory: TrajectoryMsg, mut accepted: Vec<AcceptedCycle>) -> Self {
        let metrics = accepted
            .iter()
            .skip(accepted.len().saturating_sub(METRICS_HISTORY))
            .map(|c| c.metrics.clone())
            .collect();
        trim(&mut accepted, KEEP_CYCLES);
        Self {
            id,
            trajectory,
            superseded: None,
            accepted,
            metrics,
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
        self.accepted.push(accepted);
        trim(&mut self.accepted, KEEP_CYCLES);
        self.trajectory = next;
        self.superseded = None;
    }

    /// The pending trajectory's input, lifted.
    pub(super) fn input(&self) -> DVector<f64> {
        interleave(&[self.trajectory.alpha.clone(), self.trajectory.y.clone()])
    }
}

/// What a therapist changed and is in force.
pub(super) struct Overrides {
    /// As stored.
    pub(super) stored: StoredOverrides,
    /// Alarm threshold on |M| [Nm].
    pub(super) moment_alarm: f64,
}

/// A station and its active session.
pub struct Station {
    /// Configuration in force (limits and law include the therapist's overrides).
    pub(super) config: StationConfig,
    /// The device's hard limits.
    pub(super) device: InputLimits,
    /// The independent check of every outgoing trajectory.
    pub(super) envelope: SafetyEnvelope,
    pub(super) session: Session,
    pub(super) learner: Learner,
    pub(super) alarms: ActiveAlarms,
    pub(super) overrides: Overrides,
    pub(super) state: LearningState,
    robot_online: bool,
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
        let mut alarms = ActiveAlarms::default();
        let mut moment_alarm = config.spec.moment_alarm;
        let mut overrides = StoredOverrides {
            base: spec_json.clone(),
            ..StoredOverrides::default()
        };
        if let Some(text) = store.overrides(&id)? {
            match apply_overrides(&text, &spec_json, &mut config, device) {
                Ok((o, m)) => {
                    overrides = o;
                    moment_alarm = m;
                }
                Err(why) => alarms.raise(alarm(
                    AlarmPriority::Medium,
                    AlarmCode::OverridesDropped,
                    format!("the therapist overrides no longer apply: {why}"),
                    0,
                )),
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
        let state = store
            .state(&id)?
            .map_or(LearningState::Learning, stored_state);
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
                alarms.raise(alarm(
                    AlarmPriority::Medium,
                    AlarmCode::TrajectoryReissued,
                    "the stored trajectory violated the current limits; it was clamped into them"
                        .into(),
                    t.cycle,
                ));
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
            alarms.raise(a);
        }
        let history = accepted
            .iter()
            .filter(|c| c.learned)
            .map(|c| record(&c.msg))
            .collect();
        let learner = Learner::new(system, reference, &config.law, history);
        Ok(Self {
            device: device.clone(),
            config,
            envelope,
            session: Session::new(session, trajectory, accepted),
            learner,
            alarms,
            overrides: Overrides {
                stored: overrides,
                moment_alarm,
            },
            state,
            robot_online: false,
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
            self.hold(self.session.trajectory.cycle)
        } else {
            self.session.trajectory.clone()
        }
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
        }
    }

    /// Status as published.
    pub fn status(&self) -> StatusMsg {
        StatusMsg {
            station: self.id().to_string(),
            patient: self.config.spec.patient.clone(),
            cycle: self.session.trajectory.cycle,
            law: self.config.law.kind(),
            state: self.state,
            robot_online: self.robot_online,
            last: self.session.accepted.last().map(|c| c.metrics.clone()),
            alarms: self.alarms.by_priority(),
        }
    }

    /// Records the robot's presence (from its liveliness token).
    /// Losing the robot mid-session (cycles accepted, not halted) raises `robot_offline`;
    /// its return clears it and the session continues where it stopped.
    pub fn set_robot_online(&mut self, online: bool) {
        self.robot_online = online;
        if online {
            self.alarms.clear(AlarmCode::RobotOffline);
        } else if !self.session.accepted.is_empty() && self.state != LearningState::Halted {
            let cycle = self.session.trajectory.cycle;
            self.alarms.raise(alarm(
                AlarmPriority::Medium,
                AlarmCode::RobotOffline,
                format!("the robot's liveliness token vanished; cycle {cycle} is pending"),
                cycle,
            ));
        }
    }

    /// Replaces the learning law: a custom law, or a deliberately faulty one to test the
    /// safety net. After a fault that loses it (panic, missed deadline) the configured law is
    /// rebuilt; the status keeps naming the configured law.
    pub fn replace_law(&mut self, law: Box<dyn LearningLaw>) {
        self.learner.replace_law(law);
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
/// with the moment threshold, or why they are unusable now (made on another configuration, or
/// outside the device's limits).
fn apply_overrides(
    text: &str,
    spec_json: &str,
    config: &mut StationConfig,
    device: &InputLimits,
) -> Result<(StoredOverrides, f64), String> {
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
    Ok((o, m))
}
