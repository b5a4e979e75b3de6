//! A new patient's calibration cycle at a station (`docs/conventions.md` section 4): the
//! session's first cycle runs `law::calibration_input` at a light push the therapist asks
//! for, along the reference shortened at its extended end (`law::calibration_theta`); its
//! fit (`law::MomentCalibration::identify`) gives the first loaded cycle's plate path and tilt
//! along the session's knee-angle reference (`MomentCalibration::first_input`) and the
//! moment's gain per newton, on which the law steps from then on (`learner::supervised`).
//!
//! A calibration cycle is stored like any cycle (its trajectory says `calibration: true`, its
//! figures hold the fit), so a restart resumes it: a pending calibration is sent again, a
//! fit made is read back from the session's cycles. It is never learned from and is no
//! repetition of the prescription. A refused fit is repeated once
//! ([`CALIBRATION_ATTEMPTS`]), then the session starts from the nominal model, with the
//! alarm `calibration_unusable` either way; without a measured force it starts from the
//! nominal model at once. A therapist may ask for a calibration again, or skip a pending one.

use super::alarms::{alarm, measured_alarm, NewAlarm};
use super::control::{refused, ControlError};
use super::learner::record;
use super::safety::SafetyEnvelope;
use super::station::{end_pose, nominal_input_along, trajectory_msg, Station};
use super::submit::Decision;
use super::validate::deviation;
use super::StationConfig;
use crate::law::{calibration_input, calibration_theta, CalibrationError, MomentCalibration};
use crate::protocol::{
    AlarmCode, AlarmPriority, CalibrationOutcome, CycleMsg, CycleStatus, LearningState,
    TrajectoryMsg,
};
use crate::storage::{AcceptedCycle, AuditAction, AuditEntry, Effect, Store};

/// Calibration cycles in a row whose fit may be refused before the session starts from the
/// nominal model.
pub const CALIBRATION_ATTEMPTS: u32 = 2;

/// The calibration trajectory of `config` for `cycle`: `law::calibration_input` on the
/// nominal plate path of the session's knee-angle reference `theta` [deg] shortened at its
/// extended end (`law::calibration_theta`), checked by `envelope`.
pub(super) fn calibration_trajectory(
    config: &StationConfig,
    envelope: &SafetyEnvelope,
    cycle: u64,
    theta: &[f64],
) -> Result<TrajectoryMsg, String> {
    let base = nominal_input_along(config, &calibration_theta(theta));
    let u = calibration_input(&base, &config.limits);
    let t = TrajectoryMsg {
        calibration: true,
        ..trajectory_msg(config.spec.id.as_str(), cycle, config.spec.ts, &u)
    };
    envelope
        .check(&t)
        .map_err(|e| format!("calibration trajectory: {e}"))?;
    Ok(t)
}

/// The session's calibration fit: the last usable one among its `cycles`.
pub(super) fn session_fit(cycles: &[AcceptedCycle]) -> Option<MomentCalibration> {
    cycles
        .iter()
        .rev()
        .find_map(|c| c.metrics.calibration.as_ref().and_then(|o| o.fit))
}

/// A fit in words for the therapist and the audit trail.
pub fn describe_fit(fit: &MomentCalibration) -> String {
    format!(
        "gain {:.2} Nm/deg at 1000 N, R^2 {:.3}, RMS residual {:.3} Nm at a push of {:.0} N",
        fit.gain_per_newton * 1000.0,
        fit.r_squared,
        fit.rms_residual,
        fit.force
    )
}

impl Station {
    /// Whether `msg` ran a calibration trajectory: the pending one's flag, or, when it ran the
    /// trajectory a control replaced (`superseded`), that one's.
    pub(super) fn ran_calibration(&self, msg: &CycleMsg) -> bool {
        let pending = &self.session.trajectory;
        match &self.session.superseded {
            Some(old) if deviation(msg, pending).is_some() && deviation(msg, old).is_none() => {
                old.calibration
            }
            _ => pending.calibration,
        }
    }

    /// Decide for a calibration cycle: the measured-data alarms halt as for any cycle (the
    /// calibration is then run again after a resume); a paused station, or a cycle that ran
    /// another input, fits nothing and calibrates again; otherwise the fit, and the next
    /// trajectory it gives (the calibrated first loaded input, the calibration again, or the
    /// nominal first input), checked by the safety envelope. Nothing is learned.
    pub(super) fn decide_calibration(&self, msg: &CycleMsg) -> Decision {
        let expected = self.session.trajectory.cycle;
        let (ts, end_pose) = (self.config.spec.ts, end_pose(msg));
        let flag = self.deviation_flag(msg);
        let mut alarms: Vec<NewAlarm> = Vec::new();
        if let Some(f) = &flag {
            alarms.push(alarm(
                AlarmPriority::Medium,
                AlarmCode::InputDeviation,
                f.clone(),
                expected,
            ));
        }
        let theta = self.reference_theta();
        let pending = TrajectoryMsg {
            cycle: expected + 1,
            ..self.session.trajectory.clone()
        };
        // the calibration again, unless a therapist skipped it while this cycle ran
        let again = if pending.calibration {
            calibration_trajectory(&self.config, &self.envelope, expected + 1, &theta)
                .unwrap_or(pending)
        } else {
            pending
        };
        let nominal_u = nominal_input_along(&self.config, &theta);
        let nominal = trajectory_msg(self.id(), expected + 1, ts, &nominal_u);
        let refused = |why: String| CalibrationOutcome {
            fit: None,
            refused: Some(why),
        };
        let mut halt = None;
        let (next, outcome, fit) = if let Some((code, message)) =
            measured_alarm(msg, &self.config.spec.safety, self.moment_alarm())
        {
            halt = Some(format!("{code}: {message}"));
            alarms.push(alarm(AlarmPriority::High, code, message, expected));
            (again, refused(format!("the cycle raised {code}")), None)
        } else if self.state == LearningState::Paused {
            // paused: nothing is learned, and nothing is fitted either
            (again, refused("the station is paused".into()), None)
        } else if flag.is_some() {
            (again, refused("the robot ran another input".into()), None)
        } else {
            let r = record(msg, &self.session.trajectory, self.reference());
            match MomentCalibration::identify(&r, self.config.model[0], ts) {
                Ok(fit) => {
                    let u = fit.first_input(&nominal_u, &theta, self.limits());
                    let first = trajectory_msg(self.id(), expected + 1, ts, &u);
                    let next = match self.envelope_check(&first, end_pose) {
                        Ok(()) => first,
                        Err(e) => {
                            alarms.push(alarm(
                                AlarmPriority::Medium,
                                AlarmCode::CalibrationUnusable,
                                format!(
                                    "calibration cycle {expected}: the calibrated first trajectory \
                                     fails the safety envelope ({e}); the nominal first \
                                     trajectory instead"
                                ),
                                expected,
                            ));
                            nominal.clone()
                        }
                    };
                    let outcome = CalibrationOutcome {
                        fit: Some(fit),
                        refused: None,
                    };
                    (next, outcome, Some(fit))
                }
                Err(e) => {
                    let attempts = self.session.refused_calibrations + 1;
                    let repeat =
                        !matches!(e, CalibrationError::NoForce) && attempts < CALIBRATION_ATTEMPTS;
                    let then = if repeat {
                        "the calibration is repeated with the next cycle: ask the patient for a \
                         light, steady push with the foot kept in place"
                    } else {
                        "the session starts from the nominal model (a therapist may ask for a \
                         calibration again)"
                    };
                    alarms.push(alarm(
                        AlarmPriority::Medium,
                        AlarmCode::CalibrationUnusable,
                        format!("calibration cycle {expected}: {e}; {then}"),
                        expected,
                    ));
                    let next = if repeat { again } else { nominal.clone() };
                    (next, refused(e.to_string()), None)
                }
            }
        };
        if halt.is_none() {
            if let Some((why, a)) = self.no_safe_trajectory(&next, end_pose, expected) {
                halt = Some(why);
                alarms.push(a);
            }
        }
        let mut metrics = self.metrics(msg, &next, CycleStatus::Calibration, None, 0.0, false);
        metrics.calibration = Some(outcome);
        Decision {
            accepted: AcceptedCycle {
                msg: msg.clone(),
                learned: false,
                flag,
                metrics,
            },
            alarms,
            next,
            halt,
            persisting: Vec::new(),
            calibration: fit,
        }
    }

    /// The knee-angle reference per sample [deg].
    pub(super) fn reference_theta(&self) -> Vec<f64> {
        self.reference()
            .iter()
            .skip(1)
            .step_by(2)
            .copied()
            .collect()
    }

    /// `calibrate` (a therapist's control): the pending cycle becomes a calibration cycle
    /// (the patient pushes lightly; what it fits replaces the session's calibration).
    /// `skip_calibration`: the pending calibration cycle gives way to the trajectory it
    /// replaced, or the nominal first one. Both keep the replaced trajectory as superseded
    /// (the robot may be running it) and are stored with their audit entry first.
    pub(super) fn control_calibration(
        &mut self,
        calibrate: bool,
        user: &str,
        store: &mut dyn Store,
    ) -> Result<bool, ControlError> {
        if self.state == LearningState::Idle {
            return Err(refused(
                "action",
                "the station is idle: start a session for a patient first",
            ));
        }
        let pending = &self.session.trajectory;
        if pending.calibration == calibrate {
            return if calibrate {
                Ok(false)
            } else {
                Err(refused("action", "no calibration cycle is pending"))
            };
        }
        let cycle = pending.cycle;
        let theta = self.reference_theta();
        let next = if calibrate {
            calibration_trajectory(&self.config, &self.envelope, cycle, &theta)
                .map_err(|e| refused("calibrate", e))?
        } else {
            match &self.session.superseded {
                Some(t) if !t.calibration => TrajectoryMsg { cycle, ..t.clone() },
                _ => trajectory_msg(
                    self.id(),
                    cycle,
                    self.config.spec.ts,
                    &nominal_input_along(&self.config, &theta),
                ),
            }
        };
        if let Some(last) = self.session.accepted.last() {
            self.envelope_check(&next, end_pose(&last.msg))
                .map_err(|e| refused("calibrate", e))?;
        } else {
            self.envelope
                .check(&next)
                .map_err(|e| refused("calibrate", e))?;
        }
        let action = if calibrate {
            AuditAction::Calibrate
        } else {
            AuditAction::SkipCalibration
        };
        let say = |t: &TrajectoryMsg| {
            if t.calibration {
                format!("cycle {} calibrates", t.cycle)
            } else {
                format!("cycle {} is loaded", t.cycle)
            }
        };
        let effects = [
            Effect::Reissue(self.session.id, &next),
            Effect::Supersede(self.session.id, pending),
        ];
        store.record_action(
            &AuditEntry::new(user, self.id(), action, say(pending), say(&next)),
            &effects,
        )?;
        self.session.superseded = Some(std::mem::replace(&mut self.session.trajectory, next));
        Ok(true)
    }
}
