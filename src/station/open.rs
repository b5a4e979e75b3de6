//! How a station opens: resume its active session from the store (or start one with the
//! documented first trajectory), restore the therapist overrides made on this configuration,
//! and rebuild the learner from the learned cycles.

use super::alarms::{alarm, now, Alarms, NewAlarm};
use super::calibrate::session_fit;
use super::control::{check_moment_alarm, law_for};
use super::learner::{record, Learner};
use super::overrides::{Overrides, StoredOverrides};
use super::prescription::Prescription;
use super::robots::RobotBinding;
use super::safety::SafetyEnvelope;
use super::station::{
    first_trajectory, stored_state, trajectory_msg, Session, Station, StationError,
};
use super::StationConfig;
use crate::law::CycleRecord;
use crate::limits::InputLimits;
use crate::model::LiftedSystem;
use crate::protocol::TrajectoryMsg;
use crate::protocol::{AlarmCode, AlarmPriority, LearningState};
use crate::reference::paper_reference;
use crate::signal::interleave;
use crate::storage::{AcceptedCycle, NewSession, Store};
use nalgebra::DVector;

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
        let base = config.clone();
        let stored = store.active_session(&id)?;
        // the session's prescription shapes its cycle (samples, reference), law and moment
        // alarm; the therapist's overrides apply on top of it
        let prescription = match stored.as_ref().and_then(|s| s.prescription.as_deref()) {
            Some(text) => Some(
                serde_json::from_str::<Prescription>(text)
                    .map_err(|e| invalid(format!("stored prescription: {e}")))?,
            ),
            None => None,
        };
        if let Some(rx) = &prescription {
            apply_prescription(&mut config, rx).map_err(invalid)?;
        }
        let mut raised: Vec<NewAlarm> = Vec::new();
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
                Err(why) => raised.push(alarm(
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
        let reference = prescription.as_ref().map_or_else(
            || paper_reference(samples, ts),
            |rx| rx.reference(samples, ts),
        );
        let envelope = SafetyEnvelope::new(
            &config.limits,
            samples,
            config.spec.safety.start_transfer_samples,
        );
        let mut state = store
            .state(&id)?
            .map_or(LearningState::Learning, stored_state);
        let mut patient = stored.as_ref().map(|s| s.patient.clone());
        let mut carried = None;
        let (session, accepted, trajectory, superseded, issued_for_aborted) = match stored {
            Some(s) if envelope.check(&s.trajectory).is_ok() => {
                carried = s.carried;
                (
                    s.id,
                    s.cycles,
                    s.trajectory,
                    s.superseded,
                    s.issued_for_aborted,
                )
            }
            Some(s) => {
                // the limits changed under the pending trajectory: never send it as stored;
                // reissue its closest admissible version (forward clamp) and say so
                let mut u = interleave(&[s.trajectory.alpha.clone(), s.trajectory.y.clone()]);
                config.limits.clamp_forward(&mut u);
                let t = TrajectoryMsg {
                    calibration: s.trajectory.calibration,
                    ..trajectory_msg(&id, s.trajectory.cycle, ts, &u)
                };
                envelope
                    .check(&t)
                    .map_err(|e| invalid(format!("reissued trajectory: {e}")))?;
                store.reissue(s.id, &t)?;
                raised.push(alarm(
                    AlarmPriority::Medium,
                    AlarmCode::TrajectoryReissued,
                    "the stored trajectory violated the current limits; it was clamped into them"
                        .into(),
                    t.cycle,
                ));
                carried = s.carried;
                (s.id, s.cycles, t, s.superseded, s.issued_for_aborted)
            }
            None => {
                let first = first_trajectory(&config, &envelope).map_err(invalid)?;
                let first_start = !store.has_sessions(&id)?;
                match &config.spec.patient {
                    // a patient of the configuration file: its first session starts by itself
                    Some(p) if first_start => {
                        let start = NewSession {
                            patient: p,
                            first: &first,
                            prescription: None,
                            carried_from: None,
                        };
                        patient = Some(p.clone());
                        let session = store.start_session(&id, &start)?;
                        (session, Vec::new(), first, None, Vec::new())
                    }
                    // no session: idle at the hold pose of the first trajectory
                    _ => {
                        state = LearningState::Idle;
                        (0, Vec::new(), first, None, Vec::new())
                    }
                }
            }
        };
        let mut alarms = Alarms::from_log(&id, &store.alarm_log(&id)?);
        // a one-off event still shown unacknowledged is not raised again at every start
        raised.retain(|a| !alarms.unacknowledged(a.code));
        let events = alarms.raise(&raised, now());
        if !events.is_empty() {
            let effects: Vec<_> = events.iter().map(crate::storage::Effect::Alarm).collect();
            store.record_system(&id, &effects)?;
            alarms.apply(&events);
        }
        // what the session started from (warm start: the patient's last learned cycles, when
        // they have this session's sampling), then the session's own learned cycles
        let mut history = carried
            .as_ref()
            .filter(|c| c.last.alpha.len() == samples && c.last.ts == ts)
            .map_or_else(Vec::new, |c| {
                learned_records(&c.learned, &c.issued_for_aborted, &c.last, &reference)
            });
        history.extend(learned_records(
            &accepted,
            &issued_for_aborted,
            &trajectory,
            &reference,
        ));
        let fit = session_fit(&accepted);
        let learner = Learner::new(system, reference, &config.law, history, fit);
        let expected = overrides.expected_robot(config.spec.robot.as_deref());
        // a set added by a therapist this session
        let prescription = prescription.map(|mut rx| {
            rx.sets = rx
                .sets
                .saturating_add(overrides.extra_sets.unwrap_or(0))
                .min(super::prescription::MAX_SETS);
            rx
        });
        let mut station = Self {
            device: device.clone(),
            base,
            patient,
            prescription,
            config,
            envelope,
            session: Session {
                superseded,
                ..Session::new(session, trajectory, accepted)
            },
            learner,
            alarms,
            overrides: Overrides {
                stored: overrides,
                moment_alarm,
            },
            state,
            robots: RobotBinding::restored(store.robot_binding(&id)?, expected),
            rest_until: None,
            unstored_alarms: Vec::new(),
        };
        // a rest due when the service stopped starts again in full (its start is not stored)
        station.rest_until = station.rest_after_last();
        Ok(station)
    }
}

/// The learner's records of the learned ones of `cycles`: an aborted cycle is completed with
/// the trajectory issued for it (`issued`, one per aborted cycle in order; `fallback` if the
/// store had none).
fn learned_records(
    cycles: &[AcceptedCycle],
    issued: &[TrajectoryMsg],
    fallback: &TrajectoryMsg,
    reference: &DVector<f64>,
) -> Vec<CycleRecord> {
    let mut issued = issued.iter();
    cycles
        .iter()
        .filter_map(|c| {
            // every aborted cycle has its issued trajectory, learned or not
            let ran = if c.msg.aborted { issued.next() } else { None };
            c.learned
                .then(|| record(&c.msg, ran.unwrap_or(fallback), reference))
        })
        .collect()
}

/// A session's prescription in `config`: its samples per cycle (at the station's sample
/// time), law and moment alarm threshold.
pub(super) fn apply_prescription(
    config: &mut StationConfig,
    rx: &Prescription,
) -> Result<(), String> {
    rx.check()
        .map_err(|(f, m)| format!("prescription.{f}: {m}"))?;
    config.spec.samples = rx.samples(config.spec.ts);
    config.spec.moment_alarm = rx.moment_alarm;
    config.law = law_for(rx.law, &config.spec.law).map_err(|e| e.to_string())?;
    Ok(())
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
