//! Station configuration: limits within the device's hard limits, law and weights, patient
//! pseudonym.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::StationId;
use crate::law::LawConfig;
use crate::limits::InputLimits;
use crate::model::FirstOrderChannel;
use crate::plant::OperatingPoint;
use crate::problem::{LawName, LawSpec, LimitsSpec, ModelSpec, ProblemError};

/// A station as written in the configuration file (TOML) and stored with every change (JSON).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StationSpec {
    /// Station id, `[a-z0-9-]{1,32}`.
    pub id: StationId,
    /// Patient pseudonym: 1-32 characters of `[A-Za-z0-9_-]` containing at least one digit
    /// (e.g. `P-017`), so that a plain name cannot be entered by mistake.
    pub patient: String,
    /// Samples per cycle (default 71).
    #[serde(default = "default_samples")]
    pub samples: usize,
    /// Sample time [s] (default 0.1).
    #[serde(default = "default_ts")]
    pub ts: f64,
    /// Law and weights (default AOILC with the paper's weights).
    #[serde(default = "default_law")]
    pub law: LawSpec,
    /// Station limits; must lie within the device's hard limits (default: the hard limits).
    #[serde(default)]
    pub limits: Option<LimitsSpec>,
    /// Nominal model (default: the paper's).
    #[serde(default)]
    pub model: Option<ModelSpec>,
    /// Operating point of the nominal model: plate position [m] (default 0.692 m) ...
    #[serde(default = "default_y_op")]
    pub y_op: f64,
    /// ... and the knee angle it gives [deg] (default -30 deg, the simulated normal knee's
    /// step-response operating point). The first trajectory is the model's inverse of the
    /// reference around it.
    #[serde(default = "default_theta_op")]
    pub theta_op: f64,
    /// Alarm threshold on the measured |M| [Nm] (default 40), in (0, 150]; therapists may
    /// change it from the dashboard.
    #[serde(default = "default_moment_alarm")]
    pub moment_alarm: f64,
}

/// Default alarm threshold on |M| [Nm]: above every simulated knee's first cycle (varus
/// 25.9 Nm), well below the plausibility bound of 150 Nm.
pub const DEFAULT_MOMENT_ALARM: f64 = 40.0;

fn default_moment_alarm() -> f64 {
    DEFAULT_MOMENT_ALARM
}

fn default_samples() -> usize {
    71
}
fn default_ts() -> f64 {
    0.1
}
fn default_y_op() -> f64 {
    OperatingPoint::leg_press().y_op
}
fn default_theta_op() -> f64 {
    OperatingPoint::leg_press().theta_op
}
fn default_law() -> LawSpec {
    LawSpec::paper(LawName::Aoilc)
}

impl StationSpec {
    /// A station with every default.
    pub fn new(id: StationId, patient: &str) -> Self {
        Self {
            id,
            patient: patient.to_string(),
            samples: default_samples(),
            ts: default_ts(),
            law: default_law(),
            limits: None,
            model: None,
            y_op: default_y_op(),
            theta_op: default_theta_op(),
            moment_alarm: default_moment_alarm(),
        }
    }
}

/// A configuration that cannot be used.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ConfigError {
    /// A field is invalid.
    #[error("station {station}: {source}")]
    Field {
        /// Station id.
        station: String,
        /// The offending field.
        source: ProblemError,
    },
}

/// A validated station configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct StationConfig {
    /// What was configured (stored as JSON with every change).
    pub spec: StationSpec,
    /// The law.
    pub law: LawConfig,
    /// Station limits (within the device's hard limits).
    pub limits: InputLimits,
    /// Nominal model channels.
    pub model: Vec<FirstOrderChannel>,
    /// Linearisation point for the first trajectory.
    pub op: OperatingPoint,
}

fn field(station: &StationId, field: &str, message: String) -> ConfigError {
    ConfigError::Field {
        station: station.to_string(),
        source: ProblemError {
            field: field.to_string(),
            message,
        },
    }
}

/// Checks that `limits` lie within `device`: min not below, max not above, rates not larger.
pub fn within_device(limits: &InputLimits, device: &InputLimits) -> Result<(), ProblemError> {
    for (c, (l, d)) in limits.channels().iter().zip(device.channels()).enumerate() {
        let name = crate::limits::INPUT_NAMES[c];
        if l.min < d.min || l.max > d.max {
            return Err(ProblemError {
                field: format!("limits.{name}"),
                message: format!(
                    "[{}, {}] exceeds the device's hard limits [{}, {}]",
                    l.min, l.max, d.min, d.max
                ),
            });
        }
        if l.rate > d.rate {
            return Err(ProblemError {
                field: format!("limits.{name}_rate"),
                message: format!("{} exceeds the device's hard limit {}", l.rate, d.rate),
            });
        }
    }
    Ok(())
}

impl StationConfig {
    /// Validates a spec against the device's hard limits.
    pub fn new(spec: StationSpec, device: &InputLimits) -> Result<Self, ConfigError> {
        let id = spec.id.clone();
        let p = &spec.patient;
        let pseudonym_ok = !p.is_empty()
            && p.len() <= 32
            && p.bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
            && p.bytes().any(|b| b.is_ascii_digit());
        if !pseudonym_ok {
            return Err(field(
                &id,
                "patient",
                "a pseudonym is 1-32 characters of [A-Za-z0-9_-] with at least one digit (e.g. P-017), never a name".into(),
            ));
        }
        if spec.samples < 2 {
            return Err(field(&id, "samples", "need at least 2 samples".into()));
        }
        if !(spec.ts.is_finite() && spec.ts > 0.0) {
            return Err(field(
                &id,
                "ts",
                format!("must be positive, got {}", spec.ts),
            ));
        }
        let wrap = |source: ProblemError| ConfigError::Field {
            station: id.to_string(),
            source,
        };
        let limits = match &spec.limits {
            None => device.clone(),
            Some(l) => l.to_limits().map_err(wrap)?,
        };
        within_device(&limits, device).map_err(wrap)?;
        let law = spec.law.to_config().map_err(wrap)?;
        let model = spec
            .model
            .unwrap_or_else(ModelSpec::paper)
            .to_channels()
            .map_err(wrap)?;
        let theta_op = spec.theta_op;
        if !(theta_op.is_finite() && (-140.0..=10.0).contains(&theta_op)) {
            return Err(field(
                &id,
                "theta_op",
                format!("{theta_op} is not a plausible knee angle"),
            ));
        }
        if !(spec.y_op.is_finite()
            && spec.y_op >= device.channels()[1].min
            && spec.y_op <= device.channels()[1].max)
        {
            return Err(field(
                &id,
                "y_op",
                format!("{} lies outside the device's y limits", spec.y_op),
            ));
        }
        let m = spec.moment_alarm;
        if !(m.is_finite() && m > 0.0 && m <= super::validate::M_RANGE.1) {
            return Err(field(
                &id,
                "moment_alarm",
                format!("{m} Nm is not in (0, {}]", super::validate::M_RANGE.1),
            ));
        }
        Ok(Self {
            op: OperatingPoint {
                y_op: spec.y_op,
                theta_op,
            },
            spec,
            law,
            limits,
            model,
        })
    }
}
