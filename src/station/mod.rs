//! Station logic: configuration, validation, safety check and learning state. Knows nothing of
//! Zenoh or HTTP; storage is reached through [`crate::storage::Store`].

mod alarms;
mod calibrate;
mod config;
mod control;
mod guard;
mod id;
mod learner;
mod open;
mod overrides;
mod patients;
mod prescription;
mod pseudonym;
mod robots;
mod safety;
mod session;
mod snapshot;
#[allow(clippy::module_inception)]
mod station;
mod submit;
mod validate;

pub use calibrate::{describe_fit, CALIBRATION_ATTEMPTS};
pub use config::{
    canonical_pseudonym, check_pseudonym, within_device, ConfigError, FaultPolicy, SafetySpec,
    StationConfig, StationSpec, MOMENT_ALARM_RANGE,
};
pub use control::{Control, ControlError, LimitsOverride};
pub use guard::{LawFault, LawInput, LawRunner};
pub use id::StationId;
pub use learner::KEEP_HISTORY;
pub use overrides::StoredOverrides;
pub use patients::{change_prescription, prescription_of, register_configured, register_patient};
pub use prescription::{path_phase, Prescription, DURATION_RANGE, FLEXION_RANGE};
pub use pseudonym::{PseudonymRule, DEFAULT_PSEUDONYM_HINT, DEFAULT_PSEUDONYM_PATTERN};
pub use robots::{admit_robot, check_robot_id, MAX_ROBOT_ID};
pub use safety::SafetyEnvelope;
pub use session::{carry_over, SessionStart, WarmStart};
pub use snapshot::{StationSnapshot, METRICS_HISTORY, RECENT_CYCLES};
pub use station::{trajectory_msg, Station, StationError, CONVERGED_ALPHA_CHANGE, KEEP_CYCLES};
pub use validate::{
    check_lengths, deviation, implausible, Refusal, APPLIED_MARGIN, FORCE_RANGE, ISSUED_TOLERANCE,
    M_RANGE, THETA_RANGE,
};
