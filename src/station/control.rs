//! What a therapist can do to a station: pause, resume, halt, reset learning, switch law and
//! override the safety limits. Every change is validated first, then stored together with its
//! audit entry, and only then applied in memory; a refused change changes nothing.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::alarms::{now, AckRefusal, Ending};
use super::config::{moment_alarm_in_range, within_device};
use super::overrides::{Overrides, StoredOverrides};
use super::prescription::MAX_SETS;
use super::safety::SafetyEnvelope;
use super::station::{first_trajectory, stored_state, trajectory_msg, Session, Station};
use crate::law::LawConfig;
use crate::limits::InputLimits;
use crate::problem::{LawName, LawSpec, LimitsSpec};
use crate::protocol::{LearningState, SessionHold, TrajectoryMsg};
use crate::solver::project_onto_limits;
use crate::storage::{AuditAction, AuditEntry, Effect, NewSession, Store, StoreError};

/// A change of the safety limits; absent fields keep their current value. Units: alpha deg,
/// y m, rates per sample (0.1 s), moment Nm.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LimitsOverride {
    /// `[min, max]` of alpha [deg].
    #[serde(default)]
    pub alpha: Option<[f64; 2]>,
    /// `[min, max]` of y [m].
    #[serde(default)]
    pub y: Option<[f64; 2]>,
    /// Largest `|alpha(k) - alpha(k-1)|` [deg per sample].
    #[serde(default)]
    pub alpha_rate: Option<f64>,
    /// Largest `|y(k) - y(k-1)|` [m per sample].
    #[serde(default)]
    pub y_rate: Option<f64>,
    /// Alarm threshold on |M| [Nm], in `[5, 150]`: towards zero it would halt ordinary cycles
    /// (halting is the `halt` action's job), above 150 it could never fire.
    #[serde(default)]
    #[schemars(range(min = 5.0, max = 150.0))]
    pub moment_alarm: Option<f64>,
}

/// A therapist's command; a field its action does not have is refused.
// decoded through `ControlWire`, so that the unit actions refuse other fields too (as the
// schema's `additionalProperties: false` says)
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(
    tag = "action",
    rename_all = "snake_case",
    deny_unknown_fields,
    from = "ControlWire"
)]
pub enum Control {
    /// Stop learning; the robot repeats the last trajectory.
    Pause,
    /// Learn again (from paused or halted).
    Resume,
    /// The next trajectory says `halt`; submissions are refused until resumed.
    Halt,
    /// Start a new session from the first trajectory; learning history is cleared.
    Reset,
    /// Switch the learning law (the configured weights if it is the configured law, otherwise
    /// the paper's).
    Law {
        /// The law.
        law: LawName,
    },
    /// Override the safety limits.
    Limits(LimitsOverride),
    /// Acknowledge a shown alarm: the therapist has seen it (attributable, audited). A
    /// latched alarm whose condition has ended is no longer shown; one whose condition is
    /// still present stays shown, acknowledged, until it ends.
    Acknowledge {
        /// The alarm's number (`id` in the status).
        alarm: u64,
    },
    /// Release the robot the station serves: it serves the robot present longest other than
    /// it from now on (a spare controller that should take over), or, if that robot is gone,
    /// whichever announces itself next. Refused while the bound robot is the only one present,
    /// and while the station expects a robot.
    Release,
    /// Name the robot the station serves (admins only): bound to it alone from now on,
    /// present or not; `null` goes back to binding the first robot to announce itself.
    Robot {
        /// The robot's id ([`super::check_robot_id`]), or `null`.
        robot: Option<String>,
    },
    /// Make the pending cycle a calibration cycle (`docs/conventions.md` section 4): the
    /// patient pushes lightly, the fit replaces the session's calibration, and the next cycle
    /// starts loaded from it.
    Calibrate,
    /// Skip the pending calibration cycle: the session goes on loaded (from the trajectory the
    /// calibration replaced, or the nominal first one).
    SkipCalibration,
    /// End the rest between two sets now: the next repetition may start.
    GoOn,
    /// Add a set to the active session's prescription (after it completed, say).
    AddSet,
}

/// [`Control`] as decoded: serde accepts any other field next to the tag of a unit variant of
/// an internally tagged enum even with `deny_unknown_fields`, so the unit actions are decoded
/// as empty struct variants, which refuse them.
#[derive(Deserialize)]
#[serde(tag = "action", rename_all = "snake_case", deny_unknown_fields)]
enum ControlWire {
    Pause {},
    Resume {},
    Halt {},
    Reset {},
    Law { law: LawName },
    Limits(LimitsOverride),
    Acknowledge { alarm: u64 },
    Release {},
    Robot { robot: Option<String> },
    Calibrate {},
    SkipCalibration {},
    GoOn {},
    AddSet {},
}

impl From<ControlWire> for Control {
    fn from(w: ControlWire) -> Self {
        match w {
            ControlWire::Pause {} => Control::Pause,
            ControlWire::Resume {} => Control::Resume,
            ControlWire::Halt {} => Control::Halt,
            ControlWire::Reset {} => Control::Reset,
            ControlWire::Law { law } => Control::Law { law },
            ControlWire::Limits(o) => Control::Limits(o),
            ControlWire::Acknowledge { alarm } => Control::Acknowledge { alarm },
            ControlWire::Release {} => Control::Release,
            ControlWire::Robot { robot } => Control::Robot { robot },
            ControlWire::Calibrate {} => Control::Calibrate,
            ControlWire::SkipCalibration {} => Control::SkipCalibration,
            ControlWire::GoOn {} => Control::GoOn,
            ControlWire::AddSet {} => Control::AddSet,
        }
    }
}

impl Control {
    /// The audit trail's word for it.
    pub fn action(&self) -> AuditAction {
        match self {
            Control::Pause => AuditAction::Pause,
            Control::Resume => AuditAction::Resume,
            Control::Halt => AuditAction::Halt,
            Control::Reset => AuditAction::Reset,
            Control::Law { .. } => AuditAction::Law,
            Control::Limits(_) => AuditAction::Limits,
            Control::Acknowledge { .. } => AuditAction::Acknowledge,
            Control::Release => AuditAction::Release,
            Control::Robot { .. } => AuditAction::Robot,
            Control::Calibrate => AuditAction::Calibrate,
            Control::SkipCalibration => AuditAction::SkipCalibration,
            Control::GoOn => AuditAction::GoOn,
            Control::AddSet => AuditAction::AddSet,
        }
    }
}

/// Why a command was not applied; nothing changed.
#[derive(Debug, Error)]
pub enum ControlError {
    /// The command is not admissible (a value outside the device's hard limits, say).
    #[error("{field}: {message}")]
    Refused {
        /// Offending field.
        field: String,
        /// Why.
        message: String,
    },
    /// Storing the change failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The station could not be reached (its task stopped); nothing changed.
    #[error("internal: {0}")]
    Internal(String),
}

pub(super) fn refused(field: &str, message: impl Into<String>) -> ControlError {
    ControlError::Refused {
        field: field.into(),
        message: message.into(),
    }
}

/// The law config for `name`: the configured spec if it names that law, else the paper's.
pub(super) fn law_for(name: LawName, configured: &LawSpec) -> Result<LawConfig, ControlError> {
    let spec = if configured.kind == name {
        configured.clone()
    } else {
        LawSpec::paper(name)
    };
    spec.to_config().map_err(|e| refused("law", e.to_string()))
}

/// Checks a moment alarm threshold (a dashboard override or a stored one) against
/// [`super::MOMENT_ALARM_RANGE`]; refused naming `moment_alarm`.
pub(super) fn check_moment_alarm(v: f64) -> Result<f64, ControlError> {
    moment_alarm_in_range(v).map_err(|message| refused("moment_alarm", message))
}

pub(super) fn json<T: Serialize>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_default()
}

impl Station {
    /// Applies a therapist's command on behalf of `user`: validated, stored with its audit
    /// entry, then applied. A command that changes nothing (pausing a paused station) is
    /// accepted and not audited. A refused command changes nothing and is recorded in the
    /// audit trail as `refused` (who tried what, and why; if even that cannot be stored, the
    /// refusal is still the answer). Returns whether anything changed.
    pub fn control(
        &mut self,
        command: &Control,
        user: &str,
        store: &mut dyn Store,
    ) -> Result<bool, ControlError> {
        let result = self.apply_control(command, user, store);
        self.record_refusal(
            &result,
            user,
            &json(command),
            &command.action().as_str(),
            store,
        );
        result
    }

    /// If `result` is a refusal, records it in the audit trail as `refused`: who (`user`)
    /// tried what (`tried`, the action `what`), and why; if even that cannot be stored, the
    /// refusal is still the answer.
    pub(super) fn record_refusal<T>(
        &self,
        result: &Result<T, ControlError>,
        user: &str,
        tried: &str,
        what: &str,
        store: &mut dyn Store,
    ) {
        if let Err(ControlError::Refused { field, message }) = result {
            let entry = AuditEntry::new(
                user,
                self.id(),
                AuditAction::Refused,
                tried.to_string(),
                format!("{what}: {field}: {message}"),
            );
            let _ = store.record_action(&entry, &[]);
        }
    }

    fn apply_control(
        &mut self,
        command: &Control,
        user: &str,
        store: &mut dyn Store,
    ) -> Result<bool, ControlError> {
        let id = self.id().to_string();
        let audit =
            |old: String, new: String| AuditEntry::new(user, &id, command.action(), old, new);
        if self.state == LearningState::Idle
            && matches!(
                command,
                Control::Pause | Control::Resume | Control::Halt | Control::Reset
            )
        {
            return Err(refused(
                "action",
                "the station is idle: start a session for a patient first",
            ));
        }
        match command {
            Control::Pause | Control::Reset if self.state == LearningState::Halted => Err(refused(
                "action",
                "the station is halted: only Resume ends a halt (Pause or Reset would let it \
                 move again without one)",
            )),
            Control::Pause | Control::Resume | Control::Halt => {
                let target = match command {
                    Control::Pause => LearningState::Paused,
                    Control::Halt => LearningState::Halted,
                    _ => LearningState::Learning,
                };
                let old = self.state;
                let same = match target {
                    LearningState::Learning => {
                        matches!(old, LearningState::Learning | LearningState::Converged)
                    }
                    t => old == t,
                };
                if same {
                    return Ok(false);
                }
                store.record_action(
                    &audit(json(&old), json(&target)),
                    &[Effect::State(stored_state(target))],
                )?;
                self.state = target;
                Ok(true)
            }
            Control::Reset => {
                let first = first_trajectory(&self.config, &self.envelope)
                    .map_err(|e| refused("reset", e))?;
                let old = format!(
                    "session {} at cycle {}",
                    self.session.id, self.session.trajectory.cycle
                );
                // the old session's cycle conditions end with it; latched alarms stay
                // shown until acknowledged
                let ended = self.alarms.end(Ending::NextCycle, &[], first.cycle, now());
                let prescription = self
                    .prescription
                    .as_ref()
                    .map(serde_json::to_string)
                    .transpose()
                    .map_err(|e| refused("reset", e.to_string()))?;
                let patient = self.patient.clone().unwrap_or_default();
                // the new session stores the sets in force (a set added included): the added
                // sets are not counted again on top of them
                let overrides = StoredOverrides {
                    extra_sets: None,
                    rest_ended_after: None,
                    ..self.overrides.stored.clone()
                };
                let overrides_json = json(&overrides);
                let mut effects = vec![
                    Effect::NewSession(NewSession {
                        patient: &patient,
                        first: &first,
                        prescription: prescription.as_deref(),
                        carried_from: None,
                    }),
                    Effect::State(LearningState::Learning),
                    Effect::Overrides(&overrides_json),
                ];
                effects.extend(ended.iter().map(Effect::Alarm));
                let session = store
                    .record_action(&audit(old, "new session at cycle 1".into()), &effects)?
                    .ok_or_else(|| StoreError("no session id returned".into()))?;
                self.session = Session::start(session, first);
                self.overrides.stored = overrides;
                self.rest_until = None;
                self.learner.reset(&self.config.law);
                self.state = LearningState::Learning;
                self.alarms.apply(&ended);
                Ok(true)
            }
            Control::Law { law } => {
                let old = self.config.law.kind().as_str().to_string();
                let config = law_for(*law, &self.config.spec.law)?;
                if config.kind() == self.config.law.kind() {
                    return Ok(false);
                }
                let new = config.kind().as_str().to_string();
                let overrides = StoredOverrides {
                    law: Some(*law),
                    ..self.overrides.stored.clone()
                };
                store.record_action(&audit(old, new), &[Effect::Overrides(&json(&overrides))])?;
                self.learner.switch_law(&config);
                self.config.law = config;
                self.overrides.stored = overrides;
                Ok(true)
            }
            Control::Limits(o) => self.override_limits(o, user, store),
            Control::Acknowledge { alarm } => {
                let event = self
                    .alarms
                    .acknowledge(*alarm, user, now())
                    .map_err(|r| match r {
                        AckRefusal::NotShown(id) => {
                            refused("alarm", format!("no alarm {id} is shown at this station"))
                        }
                        AckRefusal::Already(id, by) => {
                            refused("alarm", format!("alarm {id} was acknowledged by {by}"))
                        }
                    })?;
                let shown = self.alarms.shown();
                let a = shown.iter().find(|a| a.id == *alarm);
                let old = a.map_or_else(String::new, |a| {
                    format!(
                        "alarm {} ({} {}, cycle {}, {}): unacknowledged",
                        a.id,
                        a.priority,
                        a.code,
                        a.cycle,
                        if a.active { "present" } else { "ended" }
                    )
                });
                store.record_action(
                    &audit(old, format!("acknowledged by {user}")),
                    &[Effect::Alarm(&event)],
                )?;
                self.alarms.apply(std::slice::from_ref(&event));
                Ok(true)
            }
            Control::Release => {
                let Some(old) = self.robots.bound.clone() else {
                    return Ok(false);
                };
                if self.robots.expected.is_some() {
                    return Err(refused(
                        "release",
                        format!(
                            "the station expects robot {old}; an admin names another robot (or \
                             none) instead"
                        ),
                    ));
                }
                let next = self.robots.released();
                if next.bound.is_none() && self.robots.online() {
                    return Err(refused(
                        "release",
                        format!(
                            "robot {old} is the only one present; it is served until it is gone"
                        ),
                    ));
                }
                let events = self.robot_alarms(&next);
                let mut effects: Vec<Effect<'_>> = events.iter().map(Effect::Alarm).collect();
                effects.push(Effect::Binding(next.bound.as_deref()));
                let new = next
                    .bound
                    .clone()
                    .unwrap_or_else(|| "nobody (the next robot to announce itself)".into());
                store.record_action(&audit(old, new), &effects)?;
                self.robots = next;
                self.alarms.apply(&events);
                Ok(true)
            }
            Control::Robot { robot } => self.expect_robot(robot.as_deref(), user, store),
            Control::Calibrate => self.control_calibration(true, user, store),
            Control::SkipCalibration => self.control_calibration(false, user, store),
            Control::GoOn => {
                let Some(SessionHold::Rest { until }) = self.session_hold() else {
                    return Ok(false);
                };
                let left = format!("resting, {:.0} s left", (until - now()).max(0.0));
                // stored, so that a restart does not start the ended rest again
                let overrides = StoredOverrides {
                    rest_ended_after: Some(self.session.repetitions()),
                    ..self.overrides.stored.clone()
                };
                store.record_action(
                    &audit(left, "rest ended".into()),
                    &[Effect::Overrides(&json(&overrides))],
                )?;
                self.overrides.stored = overrides;
                self.rest_until = None;
                Ok(true)
            }
            Control::AddSet => {
                let Some(rx) = self.prescription.as_ref() else {
                    return Err(refused(
                        "action",
                        "the session runs no prescription: there are no sets to add to",
                    ));
                };
                let sets = rx.sets;
                if sets >= MAX_SETS {
                    return Err(refused(
                        "action",
                        format!("the session has {sets} sets, the most a prescription may have"),
                    ));
                }
                let overrides = StoredOverrides {
                    extra_sets: Some(self.overrides.stored.extra_sets.unwrap_or(0) + 1),
                    ..self.overrides.stored.clone()
                };
                store.record_action(
                    &audit(format!("{sets} sets"), format!("{} sets", sets + 1)),
                    &[Effect::Overrides(&json(&overrides))],
                )?;
                self.overrides.stored = overrides;
                if let Some(rx) = self.prescription.as_mut() {
                    rx.sets += 1;
                }
                // after a complete prescription the added set follows the rest between sets,
                // as a restart would hold it; a rest already running goes on as it is
                if !self.rest_until.is_some_and(|until| until > now()) {
                    self.rest_until = self.rest_after_last();
                }
                Ok(true)
            }
        }
    }

    /// Makes the station expect `robot` (`None`: any, the first to announce itself): stored
    /// with the binding it implies, its alarm events and the audit entry, then applied.
    fn expect_robot(
        &mut self,
        robot: Option<&str>,
        user: &str,
        store: &mut dyn Store,
    ) -> Result<bool, ControlError> {
        if let Some(Err(why)) = robot.map(super::check_robot_id) {
            return Err(refused("robot", why));
        }
        let expected = robot.map(str::to_string);
        if expected == self.robots.expected {
            return Ok(false);
        }
        let next = self.robots.expecting(expected.clone());
        let events = self.robot_alarms(&next);
        let overrides = StoredOverrides {
            robot: Some(expected.clone()),
            ..self.overrides.stored.clone()
        };
        let json_overrides = json(&overrides);
        let mut effects: Vec<Effect<'_>> = events.iter().map(Effect::Alarm).collect();
        effects.push(Effect::Binding(next.bound.as_deref()));
        effects.push(Effect::Overrides(&json_overrides));
        let say = |e: &Option<String>| {
            e.as_ref().map_or_else(
                || "any robot (the first to announce itself)".into(),
                |r| format!("robot {r}"),
            )
        };
        store.record_action(
            &AuditEntry::new(
                user,
                self.id(),
                AuditAction::Robot,
                say(&self.robots.expected),
                say(&expected),
            ),
            &effects,
        )?;
        self.robots = next;
        self.alarms.apply(&events);
        self.overrides.stored = overrides;
        Ok(true)
    }

    fn override_limits(
        &mut self,
        o: &LimitsOverride,
        user: &str,
        store: &mut dyn Store,
    ) -> Result<bool, ControlError> {
        let current = LimitsSpec::from(&self.config.limits);
        let spec = LimitsSpec {
            alpha: o.alpha.unwrap_or(current.alpha),
            y: o.y.unwrap_or(current.y),
            alpha_rate: o.alpha_rate.unwrap_or(current.alpha_rate),
            y_rate: o.y_rate.unwrap_or(current.y_rate),
        };
        let limits: InputLimits = spec.to_limits().map_err(|e| refused(&e.field, e.message))?;
        within_device(&limits, &self.device).map_err(|e| refused(&e.field, e.message))?;
        let moment_alarm = check_moment_alarm(o.moment_alarm.unwrap_or(self.moment_alarm()))?;
        if limits == self.config.limits && moment_alarm == self.moment_alarm() {
            return Ok(false);
        }
        // the pending trajectory: the closest one within the new limits, checked again
        let envelope = SafetyEnvelope::new(
            &limits,
            self.config.spec.samples,
            self.config.spec.safety.start_transfer_samples,
        );
        let pending = self.session.input();
        let projected = project_onto_limits(self.system(), &limits, &pending)
            .map_err(|e| refused("limits", format!("no trajectory within them: {e}")))?;
        let reissued = TrajectoryMsg {
            calibration: self.session.trajectory.calibration,
            ..trajectory_msg(
                self.id(),
                self.session.trajectory.cycle,
                self.config.spec.ts,
                &projected,
            )
        };
        envelope
            .check(&reissued)
            .map_err(|e| refused("limits", format!("recomputed trajectory: {e}")))?;
        let changed = reissued != self.session.trajectory;
        let overrides = StoredOverrides {
            limits: Some(spec),
            moment_alarm: Some(moment_alarm),
            ..self.overrides.stored.clone()
        };
        let old = serde_json::json!({ "limits": current, "moment_alarm": self.moment_alarm() });
        let new = serde_json::json!({ "limits": spec, "moment_alarm": moment_alarm });
        let json_overrides = json(&overrides);
        let mut effects = vec![Effect::Overrides(&json_overrides)];
        if changed {
            effects.push(Effect::Reissue(self.session.id, &reissued));
            // the robot may be running the one it replaces: keep it, a restart must not
            // turn a correct submission into a deviation
            effects.push(Effect::Supersede(self.session.id, &self.session.trajectory));
        }
        store.record_action(
            &AuditEntry::new(
                user,
                self.id(),
                AuditAction::Limits,
                old.to_string(),
                new.to_string(),
            ),
            &effects,
        )?;
        if changed {
            // the robot may be running the old one: its submission is not a deviation
            self.session.superseded =
                Some(std::mem::replace(&mut self.session.trajectory, reissued));
        }
        self.config.limits = limits;
        self.envelope = envelope;
        self.overrides = Overrides {
            stored: overrides,
            moment_alarm,
        };
        Ok(true)
    }
}
