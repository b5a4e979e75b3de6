//! The therapist's overrides of a station: as stored, and in force.

use serde::{Deserialize, Serialize};

use crate::law::LawName;
use crate::problem::LimitsSpec;

/// The therapist's overrides of a station as stored (JSON), on top of the configuration
/// `base` they were made on; a changed configuration file drops them.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StoredOverrides {
    /// The station spec (JSON) the overrides apply to.
    pub base: String,
    /// Limits in force, if overridden.
    pub limits: Option<LimitsSpec>,
    /// Moment alarm threshold [Nm], if overridden.
    pub moment_alarm: Option<f64>,
    /// Law in force, if switched.
    pub law: Option<LawName>,
}

/// What a therapist changed and is in force.
pub(super) struct Overrides {
    /// As stored.
    pub(super) stored: StoredOverrides,
    /// Alarm threshold on |M| [Nm].
    pub(super) moment_alarm: f64,
}
