//! Sessions of the clinic's workflow: a therapist starts one for a patient on an idle station,
//! with the patient's prescription and what the patient's last session learned (warm start),
//! and ends it. Both are stored with their audit entry first; the station then reopens from
//! the store, exactly as after a restart.

use super::control::{json, refused, ControlError};
use super::open::apply_prescription;
use super::overrides::StoredOverrides;
use super::prescription::{path_phase, Prescription};
use super::safety::SafetyEnvelope;
use super::station::{first_trajectory, trajectory_msg, Station};
use super::{check_pseudonym, StationConfig};
use crate::limits::InputLimits;
use crate::protocol::{LearningState, TrajectoryMsg};
use crate::signal::interleave;
use crate::storage::{AuditAction, AuditEntry, Carryover, Effect, NewSession, Store};

use super::alarms::{now, Ending};
use super::calibrate::calibration_trajectory;

/// A session to start: the patient, its prescription, and what its last session learned.
#[derive(Debug, Clone)]
pub struct SessionStart {
    /// Patient pseudonym.
    pub patient: String,
    /// The prescription the session runs.
    pub prescription: Prescription,
    /// The patient's last learned session, if any (`storage::PatientStore::carryover`).
    pub carryover: Option<Carryover>,
    /// Start with a calibration cycle (`docs/conventions.md` section 4) instead of the
    /// carried over or nominal first trajectory: the default for a patient without a learned
    /// session ([`SessionStart::new`]); a therapist may ask for it or skip it.
    pub calibrate: bool,
}

impl SessionStart {
    /// A session of `patient` (in its canonical form, [`super::canonical_pseudonym`]) under
    /// `prescription`, warm from `carryover` if there is one, else starting with a
    /// calibration cycle.
    pub fn new(patient: &str, prescription: Prescription, carryover: Option<Carryover>) -> Self {
        let calibrate = carryover.as_ref().map_or(true, |c| c.last.calibration);
        Self {
            patient: super::canonical_pseudonym(patient),
            prescription,
            carryover,
            calibrate,
        }
    }
}

/// How a session started: from what it learned before, or from the nominal model.
#[derive(Debug, Clone, PartialEq)]
pub enum WarmStart {
    /// The first trajectory is the nominal model's inverse (no learned session, or its
    /// carried trajectory failed the safety envelope).
    Nominal,
    /// The first cycle is a calibration cycle; the first loaded cycle starts from its fit
    /// (nothing is carried over).
    Calibration,
    /// Carried over from session `from`, by path phase (`proto/README.md`, "Path phase").
    Carried {
        /// The session it came from.
        from: i64,
        /// Whether the sampling or the range of motion changed (mapped, not copied).
        mapped: bool,
    },
}

impl Station {
    /// Starts `start` on this idle station for `user`: the session runs the prescription;
    /// its first trajectory is the patient's last learned trajectory carried over by path
    /// phase ([`carry_over`]) when it passes the safety envelope, else the nominal one. The
    /// law and moment threshold switched by a therapist on the previous session give way to
    /// the prescription's; limit overrides stay. Refused (`station`) unless idle.
    pub fn start_session(
        &mut self,
        start: &SessionStart,
        user: &str,
        store: &mut dyn Store,
    ) -> Result<WarmStart, ControlError> {
        let result = self.try_start_session(start, user, store);
        let tried = format!("session of {}", start.patient);
        self.record_refusal(&result, user, &tried, "session_start", store);
        result
    }

    fn try_start_session(
        &mut self,
        start: &SessionStart,
        user: &str,
        store: &mut dyn Store,
    ) -> Result<WarmStart, ControlError> {
        if self.state != LearningState::Idle {
            return Err(refused(
                "station",
                format!(
                    "station {} runs a session of {}: end it first",
                    self.id(),
                    self.patient.as_deref().unwrap_or("?")
                ),
            ));
        }
        check_pseudonym(&start.patient).map_err(|m| refused("patient", m))?;
        let start = &SessionStart {
            patient: super::canonical_pseudonym(&start.patient),
            ..start.clone()
        };
        let rx = &start.prescription;
        let mut config: StationConfig = self.base.clone();
        apply_prescription(&mut config, rx).map_err(|m| refused("prescription", m))?;
        config.limits = self.config.limits.clone();
        let (samples, ts) = (config.spec.samples, config.spec.ts);
        let envelope = SafetyEnvelope::new(
            &config.limits,
            samples,
            config.spec.safety.start_transfer_samples,
        );
        // a session that ended with a calibration pending carries no trajectory over
        let carryover = start
            .carryover
            .as_ref()
            .filter(|c| !start.calibrate && !c.last.calibration);
        let carried = carryover.and_then(|c| {
            let before: Prescription = c
                .prescription
                .as_deref()
                .and_then(|t| serde_json::from_str(t).ok())
                .unwrap_or_default();
            let t = carry_over(
                &c.last,
                &before,
                rx,
                samples,
                ts,
                config.model[1].gain,
                &config.limits,
            );
            let t = TrajectoryMsg {
                station: self.id().to_string(),
                ..t
            };
            envelope.check(&t).ok().map(|()| {
                let mapped = c.last.alpha.len() != samples || before.flexion_deg != rx.flexion_deg;
                (
                    t,
                    WarmStart::Carried {
                        from: c.session,
                        mapped,
                    },
                )
            })
        });
        let (first, warm) = match carried {
            Some(c) => c,
            None if start.calibrate => (
                calibration_trajectory(&config, &envelope, 1, &reference_theta(rx, samples, ts))
                    .map_err(|e| refused("prescription", e))?,
                WarmStart::Calibration,
            ),
            None => (
                first_trajectory(&config, &envelope).map_err(|e| refused("prescription", e))?,
                WarmStart::Nominal,
            ),
        };
        let carried_from = match warm {
            WarmStart::Carried { from, .. } => Some(from),
            WarmStart::Nominal | WarmStart::Calibration => None,
        };
        let rx_json = json(rx);
        let overrides = StoredOverrides {
            law: None,
            moment_alarm: None,
            extra_sets: None,
            rest_ended_after: None,
            ..self.overrides.stored.clone()
        };
        let overrides_json = json(&overrides);
        let ended = self.alarms.end(Ending::NextCycle, &[], 1, now());
        let mut effects = vec![
            Effect::NewSession(NewSession {
                patient: &start.patient,
                first: &first,
                prescription: Some(&rx_json),
                carried_from,
            }),
            Effect::State(LearningState::Learning),
            Effect::Overrides(&overrides_json),
        ];
        effects.extend(ended.iter().map(Effect::Alarm));
        let audit = AuditEntry::new(
            user,
            self.id(),
            AuditAction::SessionStart,
            "idle".into(),
            format!(
                "session of {} ({}), prescription {rx_json}",
                start.patient,
                match &warm {
                    WarmStart::Nominal => "from the nominal model".to_string(),
                    WarmStart::Calibration => "with a calibration cycle".to_string(),
                    WarmStart::Carried { from, .. } => format!("carried over from session {from}"),
                }
            ),
        );
        store.record_action(&audit, &effects)?;
        self.reopen(store)?;
        Ok(warm)
    }

    /// Ends the active session for `user`: the station becomes idle (hold pose, `halt`).
    /// `Ok(false)` when it was idle already.
    pub fn end_session(&mut self, user: &str, store: &mut dyn Store) -> Result<bool, ControlError> {
        if self.state == LearningState::Idle {
            return Ok(false);
        }
        let ended = self
            .alarms
            .end(Ending::NextCycle, &[], self.session.trajectory.cycle, now());
        let mut effects = vec![Effect::EndSession];
        effects.extend(ended.iter().map(Effect::Alarm));
        let audit = AuditEntry::new(
            user,
            self.id(),
            AuditAction::SessionEnd,
            format!(
                "session {} of {} at cycle {}",
                self.session.id,
                self.patient.as_deref().unwrap_or("?"),
                self.session.trajectory.cycle
            ),
            "idle".into(),
        );
        store.record_action(&audit, &effects)?;
        self.reopen(store)?;
        Ok(true)
    }

    /// Opens the station again from `store` (as a restart would), keeping the robots present
    /// (they are known from their liveliness tokens, not from the store).
    fn reopen(&mut self, store: &mut dyn Store) -> Result<(), ControlError> {
        let mut next = Station::open(self.base.clone(), &self.device, store)
            .map_err(|e| refused("station", e.to_string()))?;
        next.robots = std::mem::take(&mut self.robots);
        *self = next;
        Ok(())
    }
}

/// The knee-angle reference of prescription `rx` per sample [deg].
fn reference_theta(rx: &Prescription, samples: usize, ts: f64) -> Vec<f64> {
    rx.reference(samples, ts)
        .iter()
        .skip(1)
        .step_by(2)
        .copied()
        .collect()
}

/// The trajectory `last` learned under prescription `before`, carried over to prescription
/// `after` with `samples` samples at `ts` (`proto/README.md`, "Path phase"): every new
/// sample takes the input at the same path phase of `last` (linear interpolation between its
/// samples), and the plate position is moved by the change of the prescribed knee angle at
/// that phase through the model's static flexion gain `flexion_gain` [deg/m],
/// `y_new(p) = y_old(p) + (r_new(p) - r_old(p)) / K_Theta`. The result is made admissible
/// for `limits` (forward clamp, last sample held). The same sampling and range of motion give
/// `last` itself.
pub fn carry_over(
    last: &TrajectoryMsg,
    before: &Prescription,
    after: &Prescription,
    samples: usize,
    ts: f64,
    flexion_gain: f64,
    limits: &InputLimits,
) -> TrajectoryMsg {
    let old = last.alpha.len();
    let (alpha, y) = if old == samples && before.flexion_deg == after.flexion_deg {
        (last.alpha.clone(), last.y.clone())
    } else {
        let phases: Vec<f64> = (0..old).map(|j| path_phase(j, old, last.ts)).collect();
        let at = |v: &[f64], p: f64| -> f64 {
            let j = phases.partition_point(|q| *q <= p).clamp(1, old.max(2) - 1);
            let (p0, p1) = (phases[j - 1], phases[j]);
            let f = if p1 > p0 {
                ((p - p0) / (p1 - p0)).clamp(0.0, 1.0)
            } else {
                0.0
            };
            v[j - 1] + f * (v[j] - v[j - 1])
        };
        let theta = |rx: &Prescription, p: f64| {
            let [least, most] = rx.flexion_deg;
            let s = if p <= 1.0 { p } else { 2.0 - p };
            -most + (most - least) * s
        };
        (0..samples)
            .map(|k| {
                let p = path_phase(k, samples, ts);
                let dy = if flexion_gain != 0.0 {
                    (theta(after, p) - theta(before, p)) / flexion_gain
                } else {
                    0.0
                };
                (at(&last.alpha, p), at(&last.y, p) + dy)
            })
            .unzip()
    };
    let mut u = interleave(&[alpha, y]);
    let n = u.len();
    if n >= 4 {
        // the last-sample rule: u(N) = u(N-1)
        u[n - 2] = u[n - 4];
        u[n - 1] = u[n - 3];
    }
    limits.clamp_forward(&mut u);
    trajectory_msg(&last.station, 1, ts, &u)
}
