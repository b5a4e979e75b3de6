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
    /// The robot an admin set the station to expect, if set (`Some(None)`: any robot, the
    /// first to announce itself, whatever the configuration names).
    #[serde(
        default,
        skip_serializing_if = "Option::is_none",
        deserialize_with = "present"
    )]
    pub robot: Option<Option<String>>,
    /// Sets a therapist added to the active session's prescription (`add_set`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub extra_sets: Option<u32>,
    /// The repetitions done when a therapist ended the rest after them (`go_on`): the rest
    /// due after those repetitions stays ended across a restart.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rest_ended_after: Option<u64>,
}

/// A field that is present (`null` included) is `Some`; an absent one is `None` (serde's
/// `default`).
fn present<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<Option<String>>, D::Error> {
    Option::<String>::deserialize(d).map(Some)
}

impl StoredOverrides {
    /// The robot the station expects: the admin's choice if made, else the configuration's.
    pub fn expected_robot(&self, configured: Option<&str>) -> Option<String> {
        match &self.robot {
            Some(chosen) => chosen.clone(),
            None => configured.map(str::to_string),
        }
    }
}

/// What a therapist changed and is in force.
pub(super) struct Overrides {
    /// As stored.
    pub(super) stored: StoredOverrides,
    /// Alarm threshold on |M| [Nm].
    pub(super) moment_alarm: f64,
}
