//! Messages of the station protocol (key expressions and session sequence in
//! `proto/README.md`, JSON Schemas in `proto/`). Transport-neutral: the Zenoh adapter and the
//! virtual robot both use these types.
//!
//! Units: alpha deg, y m, M Nm, Theta deg, ts s. Arrays hold one value per sample, sample k at
//! time `k * ts`; cycles are numbered from 1.

use schemars::JsonSchema;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Deserializer, Serialize};
use thiserror::Error;

mod objects;

pub use objects::ObjectsOnly;

/// The trajectory the robot runs next (reply of `<prefix>/<station>/trajectory` and of a
/// successful `<prefix>/<station>/cycle`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TrajectoryMsg {
    /// Station id.
    pub station: String,
    /// 1-based number of the cycle this trajectory is for.
    pub cycle: u64,
    /// Sample time [s].
    pub ts: f64,
    /// Plate tilt per sample [deg].
    pub alpha: Vec<f64>,
    /// Plate position per sample [m].
    pub y: Vec<f64>,
    /// `true`: do not move; `alpha` and `y` then hold the safe hold pose.
    pub halt: bool,
    /// `true`: a new patient's calibration cycle (`docs/conventions.md` section 4): the
    /// therapist asks the patient for a light, steady push; the robot runs it like any
    /// trajectory and submits it with the measured plate force. Absent is `false`.
    #[serde(default)]
    pub calibration: bool,
}

/// A finished cycle, submitted to `<prefix>/<station>/cycle` as the query payload.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CycleMsg {
    /// Number of the cycle that was run (the `cycle` of the trajectory it ran).
    pub cycle: u64,
    /// Applied plate tilt [deg]; `null` entries stand for values that are not finite.
    #[serde(deserialize_with = "samples")]
    #[schemars(with = "Vec<Option<f64>>")]
    pub alpha: Vec<f64>,
    /// Applied plate position [m].
    #[serde(deserialize_with = "samples")]
    #[schemars(with = "Vec<Option<f64>>")]
    pub y: Vec<f64>,
    /// Measured knee adduction moment [Nm].
    #[serde(deserialize_with = "samples")]
    #[schemars(with = "Vec<Option<f64>>")]
    pub m: Vec<f64>,
    /// Measured knee flexion [deg].
    #[serde(deserialize_with = "samples")]
    #[schemars(with = "Vec<Option<f64>>")]
    pub theta: Vec<f64>,
    /// `true` when the patient broke the cycle off: the arrays then hold only the samples
    /// actually run, `1 <= length < N + 1`, all of the same length, from sample 0
    /// (`proto/README.md`, "Aborted cycles"). Absent or `false` for a full cycle.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub aborted: bool,
    /// Measured plate normal force [N] (the force plate's reading, positive pushing against
    /// the plate), one value per sample like the other arrays; absent when the robot does not
    /// measure it (the cycle is learned from all the same).
    #[serde(
        default,
        deserialize_with = "optional_samples",
        skip_serializing_if = "Option::is_none"
    )]
    #[schemars(with = "Option<Vec<Option<f64>>>")]
    pub force: Option<Vec<f64>>,
}

impl CycleMsg {
    /// This cycle as the robot submits it when the patient breaks it off after its first
    /// `samples` samples (`aborted: true`, every array cut to that length).
    pub fn broken_off(mut self, samples: usize) -> Self {
        for v in [&mut self.alpha, &mut self.y, &mut self.m, &mut self.theta] {
            v.truncate(samples);
        }
        if let Some(f) = &mut self.force {
            f.truncate(samples);
        }
        self.aborted = true;
        self
    }

    /// Samples the robot ran (the length of its arrays).
    pub fn samples_run(&self) -> usize {
        self.alpha.len()
    }
}

/// Numbers, with `null` (how JSON encoders write NaN) read as NaN so that validation can
/// answer `not_finite` rather than `malformed`.
fn samples<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
    let v: Vec<Option<f64>> = Vec::deserialize(d)?;
    Ok(v.into_iter().map(|x| x.unwrap_or(f64::NAN)).collect())
}

/// An optional channel of [`samples`]: absent or `null` is `None`.
fn optional_samples<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Vec<f64>>, D::Error> {
    let v: Option<Vec<Option<f64>>> = Option::deserialize(d)?;
    Ok(v.map(|v| v.into_iter().map(|x| x.unwrap_or(f64::NAN)).collect()))
}

/// Samples of the cycle that is running, published (put) by the robot to
/// `<prefix>/<station>/live` while the cycle runs, for the therapists' live trace. Display
/// only: never learned from, never stored, never a reason to change anything; the cycle's
/// submission is the record (`proto/README.md`, "Live samples").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LiveMsg {
    /// The cycle that is running (the pending trajectory's `cycle`).
    pub cycle: u64,
    /// Index of the first sample in `m` (0-based, from the start of the cycle).
    pub first: usize,
    /// Measured knee adduction moment [Nm] of samples `first, first + 1, ...`.
    pub m: Vec<f64>,
    /// Measured plate normal force [N] of the same samples, if the robot measures it (display
    /// only; `null` entries, a broken sensor's, do not cost the M samples).
    #[serde(
        default,
        deserialize_with = "optional_samples",
        skip_serializing_if = "Option::is_none"
    )]
    #[schemars(with = "Option<Vec<Option<f64>>>")]
    pub force: Option<Vec<f64>>,
}

/// Why [`decode_strict`] refused a JSON document.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("{}{message}", if path.is_empty() { String::new() } else { format!("{path}: ") })]
pub struct DecodeError {
    /// JSON path of the offending value (`alpha[3]`, `law.kind`); empty when the document as
    /// a whole is at fault (not JSON, trailing data, an unknown field, which the message
    /// names).
    pub path: String,
    /// What is wrong with it.
    pub message: String,
}

/// Decodes exactly one JSON value of type `T` from `bytes`, the one decoder of every JSON
/// interface (Zenoh cycle messages, dashboard request bodies, `step` problems): an array
/// where an object is expected is refused ([`ObjectsOnly`]: serde would take a struct's
/// fields by position); anything but
/// whitespace after the value is refused ("trailing data"), so two concatenated documents
/// never run as one; unknown fields are refused by the types (`deny_unknown_fields`). The
/// error names the JSON path of the offending value where there is one.
pub fn decode_strict<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, DecodeError> {
    let mut de = serde_json::Deserializer::from_slice(bytes);
    // the plain decoder first (the path tracking costs a third of the decoding time); it
    // accepts exactly what the tracked one accepts, which runs again only to name the path
    if let Ok(value) = T::deserialize(ObjectsOnly::root(&mut de)) {
        return finish(de).map(|()| value);
    }
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let mut track = serde_path_to_error::Track::new();
    let tracked = serde_path_to_error::Deserializer::new(&mut de, &mut track);
    let decoded = T::deserialize(ObjectsOnly::root(tracked));
    let value = decoded.map_err(|e| {
        let path = track.path().to_string();
        DecodeError {
            path: if path == "." { String::new() } else { path },
            message: e.to_string(),
        }
    })?;
    finish(de).map(|()| value)
}

/// Nothing but whitespace after the value.
fn finish(
    mut de: serde_json::Deserializer<serde_json::de::SliceRead<'_>>,
) -> Result<(), DecodeError> {
    de.end().map_err(|e| DecodeError {
        path: String::new(),
        message: format!(
            "trailing data after the JSON value at line {} column {}",
            e.line(),
            e.column()
        ),
    })
}

/// Stable error codes of a refused request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCode {
    /// The cycle number is not the one expected next (see `expected_cycle`).
    WrongCycle,
    /// A different payload for a cycle that was already accepted.
    Duplicate,
    /// An array does not hold one value per sample.
    BadLength,
    /// A value is NaN, infinite or null.
    NotFinite,
    /// A value lies outside the physiologically or physically plausible range.
    OutOfRange,
    /// No station with this id is hosted here.
    UnknownStation,
    /// The payload is not valid JSON of the expected shape.
    Malformed,
    /// The payload is larger than any valid message (refused before parsing).
    TooLarge,
    /// The station is halted; a therapist must resume it.
    Halted,
    /// The submission could not be stored; nothing was accepted. Retry.
    Storage,
    /// The station is bound to another robot controller; this one is not served until that
    /// one is gone or a therapist releases the binding.
    StationBusy,
    /// An internal fault of the service (a station task stopped, a reply could not be
    /// encoded). The cycle may have been committed: resend the same cycle (a committed one
    /// gets the same answer).
    Internal,
}

/// Largest cycle payload accepted [bytes] (1 MiB; a valid 71-sample cycle with the plate
/// force is about 7 kB, a 10 000-sample one about 0.95 MB).
pub const MAX_CYCLE_BYTES: usize = 1 << 20;

/// Payload of `reply_err`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ErrorMsg {
    /// What went wrong, as a stable snake_case word.
    pub code: ErrorCode,
    /// Human-readable detail.
    pub message: String,
    /// The cycle the station expects next, where it applies.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expected_cycle: Option<u64>,
}

/// Learning state of a station.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum LearningState {
    /// Every accepted cycle is learned from.
    Learning,
    /// Learning, and the last update changed alpha by less than 0.01 deg RMS.
    Converged,
    /// The robot repeats the last trajectory; nothing is learned.
    Paused,
    /// Trajectories say `halt`; submissions are refused until a therapist resumes.
    Halted,
    /// No session: the trajectory is the hold pose with `halt`, submissions are refused with
    /// `halted`, until a therapist starts a session for a patient (never stored: a station
    /// without an active session is idle).
    Idle,
}

/// Where a session stands in its prescription: the pending cycle is repetition `repetition`
/// of `repetitions` in set `set` of `sets` (1-based); `done` once every prescribed cycle ran
/// (then `set = sets`, `repetition = repetitions`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct SessionProgress {
    /// Set of the pending cycle.
    pub set: u32,
    /// Sets prescribed.
    pub sets: u32,
    /// Repetition of the pending cycle within its set.
    pub repetition: u32,
    /// Repetitions per set.
    pub repetitions: u32,
    /// Every prescribed cycle ran.
    pub done: bool,
}

impl SessionProgress {
    /// The progress after `accepted` accepted cycles of `sets` x `repetitions`.
    pub fn after(accepted: u64, sets: u32, repetitions: u32) -> Self {
        let reps = u64::from(repetitions.max(1));
        let total = u64::from(sets) * reps;
        if accepted >= total {
            return Self {
                set: sets,
                sets,
                repetition: repetitions,
                repetitions,
                done: true,
            };
        }
        Self {
            set: (accepted / reps + 1) as u32,
            sets,
            repetition: (accepted % reps + 1) as u32,
            repetitions,
            done: false,
        }
    }
}

/// Figures of the last accepted cycle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CycleMetrics {
    /// Cycle number.
    pub cycle: u64,
    /// RMS of M - r_M [Nm].
    pub rmse_m: f64,
    /// RMS of Theta - r_Theta [deg].
    pub rmse_theta: f64,
    /// Largest |M| [Nm].
    pub max_abs_m: f64,
    /// Largest |Theta - r_Theta| [deg].
    pub max_abs_theta_error: f64,
    /// RMS change of alpha from this cycle's trajectory to the next [deg].
    pub rms_alpha_change: f64,
    /// The paper's lambda of the step (robust laws), null when undefined or infinite.
    pub lambda: Option<f64>,
    /// How the step of this cycle ended.
    pub status: CycleStatus,
    /// Time the law took [s].
    pub solve_seconds: f64,
    /// Whether the cycle was learned from.
    pub learned: bool,
    /// Samples the cycle ran when the patient broke it off (the figures cover only those);
    /// absent for a full cycle.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub samples_run: Option<usize>,
    /// For a calibration cycle: the fit it gave, or why it gave none; absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration: Option<CalibrationOutcome>,
}

/// What a calibration cycle gave (`docs/conventions.md` section 4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CalibrationOutcome {
    /// The fit, when it passed the quality check; the session's loaded cycles start from it.
    pub fit: Option<crate::law::MomentCalibration>,
    /// Why no fit was usable (no measured force, too few samples, a poor or implausible fit).
    pub refused: Option<String>,
}

/// How the learning step of a cycle ended: the law's own status, or why the last safe
/// trajectory was repeated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum CycleStatus {
    /// The optimiser reached its tolerances.
    Solved,
    /// The optimiser stopped at reduced tolerances; the input still passed the limit check.
    AlmostSolved,
    /// Robust step whose optimum is no change.
    Stalled,
    /// Law without optimiser; its update was already within the limits.
    Direct,
    /// A calibration cycle: fitted (`CycleMetrics::calibration`), not learned from.
    Calibration,
    /// Law without optimiser; its update was projected onto the limits.
    Projected,
    /// Nothing was learned (paused, flagged or alarmed cycle): the trajectory is repeated.
    Repeated,
    /// The law returned an error; the last safe trajectory is repeated.
    LawFailed,
    /// The law panicked; the last safe trajectory is repeated.
    LawPanicked,
    /// The law missed its deadline; the last safe trajectory is repeated.
    LawDeadline,
    /// The law's proposal failed the safety envelope; the last safe trajectory is repeated.
    UnsafeTrajectory,
    /// A reported value was not finite or implausible: recorded as evidence, not learned
    /// from, and the station halted.
    Implausible,
}

/// Alarm priority (IEC 60601-1-8 style); ordered from the most urgent. Shown in the colours
/// of IEC 60601-1-8: high red, medium yellow, low cyan.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum AlarmPriority {
    /// Immediate response needed; halts or faults.
    High,
    /// Prompt response needed.
    Medium,
    /// Awareness.
    Low,
}

/// Stable codes of the alarms a station raises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum AlarmCode {
    /// The applied input differs from the issued trajectory.
    InputDeviation,
    /// max |M| exceeded the moment alarm threshold (halts).
    MomentAboveThreshold,
    /// Theta left its allowed range (halts).
    ThetaOutOfRange,
    /// A sample-to-sample jump no leg produces (halts).
    ImplausibleJump,
    /// A reported value is not finite or outside its plausible range: a broken or overloaded
    /// sensor, or a robot outside its hard limits (technical alarm; halts).
    ImplausibleMeasurement,
    /// The robot's liveliness token vanished mid-session.
    RobotOffline,
    /// Stored therapist overrides no longer apply to the configuration.
    OverridesDropped,
    /// The stored trajectory violated the current limits and was clamped into them.
    TrajectoryReissued,
    /// The law returned an error.
    LawFailed,
    /// The law panicked.
    LawPanicked,
    /// The law missed its deadline.
    LawDeadline,
    /// The law's proposal failed the safety envelope.
    UnsafeTrajectory,
    /// Not even the last safe trajectory may be sent (halts).
    NoSafeTrajectory,
    /// A second robot controller announced itself for a station bound to another one; its
    /// queries are refused with `station_busy`.
    StationBusy,
    /// The learning supervisor found the moment error growing after a step (the model is
    /// wrong for this patient) and backed off: the next trajectory returns to the best input
    /// seen, with shorter steps.
    LearningBackedOff,
    /// The patient broke off several cycles in a row (`safety.abort_alarm_after`, default 3):
    /// pain, fatigue or a set-up that does not fit; a therapist should look. Ends with the next
    /// full cycle.
    RepeatedAborts,
    /// A calibration cycle gave no usable fit (no measured force, a poor or implausible fit):
    /// the calibration is repeated once, then the session starts from the nominal model.
    CalibrationUnusable,
    /// A submitted cycle could not be stored (a full disk, a database gone): the robot's
    /// cycles are refused with `storage` and retried; nothing is accepted until storing works
    /// again, which ends it. Shown at once; stored with the first commit that works.
    StorageFailed,
}

/// Why a law gave no usable answer (a fault of the learning step).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum FaultCode {
    /// The law returned an error.
    LawFailed,
    /// The law panicked.
    LawPanicked,
    /// The law missed its deadline.
    LawDeadline,
    /// The law's proposal failed the safety envelope.
    UnsafeTrajectory,
}

impl FaultCode {
    /// The alarm this fault raises.
    pub fn alarm(self) -> AlarmCode {
        match self {
            Self::LawFailed => AlarmCode::LawFailed,
            Self::LawPanicked => AlarmCode::LawPanicked,
            Self::LawDeadline => AlarmCode::LawDeadline,
            Self::UnsafeTrajectory => AlarmCode::UnsafeTrajectory,
        }
    }

    /// The cycle status it leaves.
    pub fn status(self) -> CycleStatus {
        match self {
            Self::LawFailed => CycleStatus::LawFailed,
            Self::LawPanicked => CycleStatus::LawPanicked,
            Self::LawDeadline => CycleStatus::LawDeadline,
            Self::UnsafeTrajectory => CycleStatus::UnsafeTrajectory,
        }
    }
}

/// The stable snake_case name of a unit enum variant (its serde name), for text columns and
/// messages. Panics never: every type passed here serialises to a JSON string.
pub fn wire_name<T: Serialize>(v: &T) -> String {
    match serde_json::to_value(v) {
        Ok(serde_json::Value::String(s)) => s,
        _ => String::new(),
    }
}

/// Parses a stable snake_case name (as [`wire_name`] wrote it).
pub fn from_wire_name<T: for<'de> Deserialize<'de>>(s: &str) -> Option<T> {
    serde_json::from_value(serde_json::Value::String(s.to_string())).ok()
}

/// `Display` as the stable snake_case name (the serde name), for messages and logs.
macro_rules! display_wire_name {
    ($($t:ty),*) => {$(
        impl std::fmt::Display for $t {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(&wire_name(self))
            }
        }
    )*};
}

display_wire_name!(
    AlarmCode,
    AlarmPriority,
    FaultCode,
    CycleStatus,
    LearningState
);

/// An alarm raised by a station, with where it is in its life (IEC 60601-1-8 style; see
/// `proto/README.md`, "Alarms"). A station shows an alarm while its condition is present,
/// and a latched one after that until a person acknowledges it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct AlarmMsg {
    /// The alarm's number within the station (1, 2, ...; what an acknowledgement names).
    pub id: u64,
    /// Priority.
    pub priority: AlarmPriority,
    /// What it is about.
    pub code: AlarmCode,
    /// Detail.
    pub message: String,
    /// Cycle it refers to.
    pub cycle: u64,
    /// Unix time [s] it was raised.
    pub raised_at: f64,
    /// Whether its condition is still present (`false`: it ended; shown only while latched
    /// and not acknowledged).
    pub active: bool,
    /// Whether it stays shown after its condition ended until acknowledged (every high
    /// alarm, and the one-off events that would otherwise vanish unseen).
    pub latched: bool,
    /// Who acknowledged it, if anybody has.
    pub acknowledged_by: Option<String>,
}

/// Station status (`<prefix>/<station>/status`, queried and published on every change).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StatusMsg {
    /// Station id.
    pub station: String,
    /// Patient pseudonym of the active session (never a name); `null` while idle.
    pub patient: Option<String>,
    /// The cycle the station expects next.
    pub cycle: u64,
    /// Law name.
    pub law: crate::law::LawName,
    /// Learning state.
    pub state: LearningState,
    /// Whether the liveliness token of the robot the station serves is present.
    pub robot_online: bool,
    /// The robot controller the station serves (its id, as in its liveliness token
    /// `<prefix>/<station>/robot/<id>`); `null` while none has announced itself.
    pub robot: Option<String>,
    /// Figures of the last accepted cycle.
    pub last: Option<CycleMetrics>,
    /// The alarms shown (present, or latched and not acknowledged), highest priority first,
    /// oldest first within a priority.
    pub alarms: Vec<AlarmMsg>,
    /// The alarm signal to give (a robot's light tower, say): the highest priority among the
    /// shown alarms nobody has acknowledged; `null` when there is none.
    pub alarm_signal: Option<AlarmPriority>,
    /// Cycles of the session the patient broke off (`aborted: true`).
    #[serde(default)]
    pub aborted_cycles: u64,
    /// Where the session stands in its prescription (sets x repetitions), counting the
    /// pending cycle; `null` for a session without a prescription and while idle.
    #[serde(default)]
    pub progress: Option<SessionProgress>,
    /// Whether the pending cycle is a calibration cycle (ask the patient for a light push).
    #[serde(default)]
    pub calibrating: bool,
    /// The session's calibration fit in force, if one was made; `null` otherwise.
    #[serde(default)]
    pub calibration: Option<crate::law::MomentCalibration>,
    /// Why the station holds its robot at the hold pose (`halt: true` trajectories) though
    /// nobody halted it: the rest between two sets, or the prescription complete; `null`
    /// otherwise.
    #[serde(default)]
    pub hold: Option<SessionHold>,
}

/// Why a station in a session holds its robot (`StatusMsg.hold`): the prescription says so.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "reason", rename_all = "snake_case", deny_unknown_fields)]
pub enum SessionHold {
    /// The rest between two sets (the prescription's `rest_s`): the station goes on by itself
    /// at `until`, or at once when a therapist says so (`go_on`).
    Rest {
        /// When the rest ends [Unix s].
        until: f64,
    },
    /// Every prescribed repetition ran: a therapist ends the session or adds a set
    /// (`add_set`).
    Complete,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The plate force is optional: absent (or `null`) is `None` and is not sent; `null`
    /// entries are NaN as in every other channel; `broken_off` cuts it with the others.
    #[test]
    fn the_plate_force_is_an_optional_channel_of_the_cycle() {
        let base =
            r#""cycle": 1, "alpha": [0, 0], "y": [0.7, 0.7], "m": [1, 2], "theta": [-30, -31]"#;
        let without: CycleMsg = decode_strict(format!("{{{base}}}").as_bytes()).unwrap();
        assert_eq!(without.force, None);
        assert!(!serde_json::to_string(&without).unwrap().contains("force"));
        let null: CycleMsg =
            decode_strict(format!(r#"{{{base}, "force": null}}"#).as_bytes()).unwrap();
        assert_eq!(null.force, None);
        let with: CycleMsg =
            decode_strict(format!(r#"{{{base}, "force": [1000.5, null]}}"#).as_bytes()).unwrap();
        let force = with.force.clone().unwrap();
        assert_eq!(force[0], 1000.5);
        assert!(force[1].is_nan());
        let again: CycleMsg =
            decode_strict(serde_json::to_string(&with).unwrap().as_bytes()).unwrap();
        assert_eq!(again.force.as_ref().map(Vec::len), Some(2));
        assert!(again.force.unwrap()[1].is_nan(), "NaN travels as null");
        let cut = with.broken_off(1);
        assert_eq!(cut.force, Some(vec![1000.5]));
        let e = decode_strict::<CycleMsg>(format!(r#"{{{base}, "force": [1, "x"]}}"#).as_bytes())
            .unwrap_err();
        assert_eq!(e.path, "force[1]", "{e}");
    }

    /// Every stored and published name, as it was written when these were strings: the
    /// database contents and the JSON on the wire must not change with the types.
    #[test]
    fn the_enums_keep_the_names_stored_and_sent_before_they_were_types() {
        fn pin<T>(pairs: &[(T, &str)])
        where
            T: Serialize + for<'de> Deserialize<'de> + PartialEq + std::fmt::Debug,
        {
            for (v, name) in pairs {
                assert_eq!(wire_name(v), *name);
                assert_eq!(from_wire_name::<T>(name).as_ref(), Some(v));
            }
        }
        pin(&[
            (AlarmPriority::High, "high"),
            (AlarmPriority::Medium, "medium"),
            (AlarmPriority::Low, "low"),
        ]);
        pin(&[
            (LearningState::Learning, "learning"),
            (LearningState::Converged, "converged"),
            (LearningState::Paused, "paused"),
            (LearningState::Halted, "halted"),
            (LearningState::Idle, "idle"),
        ]);
        pin(&[
            (AlarmCode::InputDeviation, "input_deviation"),
            (AlarmCode::MomentAboveThreshold, "moment_above_threshold"),
            (AlarmCode::ThetaOutOfRange, "theta_out_of_range"),
            (AlarmCode::ImplausibleJump, "implausible_jump"),
            (AlarmCode::RobotOffline, "robot_offline"),
            (AlarmCode::OverridesDropped, "overrides_dropped"),
            (AlarmCode::TrajectoryReissued, "trajectory_reissued"),
            (AlarmCode::LawFailed, "law_failed"),
            (AlarmCode::LawPanicked, "law_panicked"),
            (AlarmCode::LawDeadline, "law_deadline"),
            (AlarmCode::UnsafeTrajectory, "unsafe_trajectory"),
            (AlarmCode::NoSafeTrajectory, "no_safe_trajectory"),
            (AlarmCode::StationBusy, "station_busy"),
            (AlarmCode::LearningBackedOff, "learning_backed_off"),
            (AlarmCode::RepeatedAborts, "repeated_aborts"),
            (AlarmCode::CalibrationUnusable, "calibration_unusable"),
            (AlarmCode::StorageFailed, "storage_failed"),
        ]);
        pin(&[
            (CycleStatus::Solved, "solved"),
            (CycleStatus::AlmostSolved, "almost_solved"),
            (CycleStatus::Stalled, "stalled"),
            (CycleStatus::Direct, "direct"),
            (CycleStatus::Projected, "projected"),
            (CycleStatus::Calibration, "calibration"),
            (CycleStatus::Repeated, "repeated"),
            (CycleStatus::LawFailed, "law_failed"),
            (CycleStatus::LawPanicked, "law_panicked"),
            (CycleStatus::LawDeadline, "law_deadline"),
            (CycleStatus::UnsafeTrajectory, "unsafe_trajectory"),
        ]);
        pin(&[
            (ErrorCode::Storage, "storage"),
            (ErrorCode::StationBusy, "station_busy"),
            (ErrorCode::WrongCycle, "wrong_cycle"),
        ]);
        // a fault's alarm and cycle status carry its own name
        for f in [
            FaultCode::LawFailed,
            FaultCode::LawPanicked,
            FaultCode::LawDeadline,
            FaultCode::UnsafeTrajectory,
        ] {
            assert_eq!(wire_name(&f.alarm()), wire_name(&f));
            assert_eq!(wire_name(&f.status()), wire_name(&f));
        }
    }
}
