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
    /// Patient pseudonym ([`check_pseudonym`]) whose session the station starts when it has
    /// none; absent: the station waits idle for a therapist to start one (`POST
    /// /api/stations/<id>/session`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub patient: Option<String>,
    /// The id of the robot this station serves ([`super::check_robot_id`]); absent: the first
    /// robot to announce itself is bound (`proto/README.md`, "One robot per station").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot: Option<String>,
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
    /// Alarm threshold on the measured |M| [Nm] (default 40), in `[5, 150]`
    /// ([`MOMENT_ALARM_RANGE`]); therapists may change it from the dashboard.
    #[serde(default = "default_moment_alarm")]
    pub moment_alarm: f64,
    /// Measured-data alarms, the law's deadline and what a fault does (`[station.safety]`).
    #[serde(default)]
    pub safety: SafetySpec,
}

/// What to do when the law errs, misses its deadline or proposes a trajectory that fails the
/// safety envelope.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultPolicy {
    /// Send the last trajectory that passed again (learning resumes at the next cycle).
    Repeat,
    /// Halt the station; a therapist must resume it.
    Halt,
}

/// Safety settings of a station; every field has a default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SafetySpec {
    /// Longest time the law may take for one step [ms] (default 1000; 1..=60000).
    pub law_deadline_ms: u64,
    /// On a law fault or an unsafe proposal: `repeat` (default) or `halt`.
    pub on_law_fault: FaultPolicy,
    /// Measured Theta outside `[min, max]` [deg] halts the station (default [-110, 0]).
    pub theta_range: [f64; 2],
    /// A per-sample change of measured M larger than this [Nm] is implausible and halts the
    /// station (default 15).
    pub max_jump_m: f64,
    /// The same for Theta [deg] (default 10).
    pub max_jump_theta: f64,
    /// Samples the robot has between cycles to move from where the last cycle ended to the
    /// next trajectory's start, at the rate limit (default 10: 1 s); a start farther away
    /// fails the safety envelope.
    pub start_transfer_samples: usize,
    /// This many aborted cycles in a row raise the medium alarm `repeated_aborts` for the
    /// therapist (default 3; 1..=100).
    pub abort_alarm_after: u32,
}

impl Default for SafetySpec {
    fn default() -> Self {
        Self {
            law_deadline_ms: 1000,
            on_law_fault: FaultPolicy::Repeat,
            theta_range: [-110.0, 0.0],
            max_jump_m: 15.0,
            max_jump_theta: 10.0,
            start_transfer_samples: 10,
            abort_alarm_after: 3,
        }
    }
}

impl SafetySpec {
    fn check(&self) -> Result<(), (String, String)> {
        let bad = |f: &str, m: String| Err((format!("safety.{f}"), m));
        if !(1..=60_000).contains(&self.law_deadline_ms) {
            return bad("law_deadline_ms", "must lie in 1..=60000".into());
        }
        if !(1..=100).contains(&self.abort_alarm_after) {
            return bad("abort_alarm_after", "must lie in 1..=100".into());
        }
        let [lo, hi] = self.theta_range;
        let (plo, phi) = super::validate::THETA_RANGE;
        if !(lo.is_finite() && hi.is_finite() && lo < hi && lo >= plo && hi <= phi) {
            return bad(
                "theta_range",
                format!("[{lo}, {hi}] must be increasing within [{plo}, {phi}]"),
            );
        }
        for (f, v) in [
            ("max_jump_m", self.max_jump_m),
            ("max_jump_theta", self.max_jump_theta),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(f, format!("{v} must be positive"));
            }
        }
        if self.start_transfer_samples == 0 {
            return bad("start_transfer_samples", "must be at least 1".into());
        }
        Ok(())
    }
}

/// Default alarm threshold on |M| [Nm]: above every simulated knee's first cycle (varus
/// 25.9 Nm), well below the plausibility bound of 150 Nm.
pub const DEFAULT_MOMENT_ALARM: f64 = 40.0;

/// Admissible alarm thresholds on |M| [Nm], `[5, 150]`, for the configuration file and the
/// dashboard's overrides alike.
///
/// - 5 Nm at least: the threshold guards against excessive moments, it is no way to stop the
///   station. Towards zero it sinks to the level of the measurement noise (0.05 Nm) and of
///   the tracking error of a converged session (RMS about 0.07 Nm, `docs/reproduction.md`),
///   so every cycle would halt the station: 1e-300 Nm halts the very next cycle, a halt in
///   disguise (the `halt` action is there for that). 5 Nm is well above both yet below an
///   untrained cycle of every simulated knee (the normal knee's first cycle reaches 8.5 Nm),
///   so the tightest admissible alarm still means something.
/// - 150 Nm at most: the plausible range of a measured moment (`validate::M_RANGE`); a
///   larger threshold could never fire, as such a measurement is refused as implausible.
pub const MOMENT_ALARM_RANGE: (f64, f64) = (5.0, super::validate::M_RANGE.1);

/// `v` if it is a finite threshold within [`MOMENT_ALARM_RANGE`], else why not.
pub(super) fn moment_alarm_in_range(v: f64) -> Result<f64, String> {
    let (lo, hi) = MOMENT_ALARM_RANGE;
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{v} Nm is not in [{lo}, {hi}] Nm"))
    }
}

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
            patient: Some(patient.to_string()),
            robot: None,
            samples: default_samples(),
            ts: default_ts(),
            law: default_law(),
            limits: None,
            model: None,
            y_op: default_y_op(),
            theta_op: default_theta_op(),
            moment_alarm: default_moment_alarm(),
            safety: SafetySpec::default(),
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

/// The one form of a pseudonym: ASCII capitals (`p-100` is `P-100`). Every registration and
/// look-up of a patient goes through it, so two spellings never name two patients (the
/// database was brought to it by schema version 2).
pub fn canonical_pseudonym(p: &str) -> String {
    p.to_ascii_uppercase()
}

/// A patient pseudonym is 1-32 characters of `[A-Za-z0-9_-]` containing at least one digit
/// (e.g. `P-017`), so that a plain name cannot be entered by mistake.
pub fn check_pseudonym(p: &str) -> Result<(), String> {
    let ok = !p.is_empty()
        && p.len() <= 32
        && p.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
        && p.bytes().any(|b| b.is_ascii_digit());
    if ok {
        Ok(())
    } else {
        Err("a pseudonym is 1-32 characters of [A-Za-z0-9_-] with at least one digit (e.g. P-017), never a name".into())
    }
}

impl StationConfig {
    /// Validates a spec against the device's hard limits.
    pub fn new(mut spec: StationSpec, device: &InputLimits) -> Result<Self, ConfigError> {
        let id = spec.id.clone();
        spec.patient = spec.patient.as_deref().map(canonical_pseudonym);
        if let Some(Err(why)) = spec.patient.as_deref().map(check_pseudonym) {
            return Err(field(&id, "patient", why));
        }
        if let Some(Err(why)) = spec.robot.as_deref().map(super::check_robot_id) {
            return Err(field(&id, "robot", why));
        }
        if spec.samples < 2 || spec.samples > crate::problem::MAX_SAMPLES {
            return Err(field(
                &id,
                "samples",
                format!("need 2..={} samples", crate::problem::MAX_SAMPLES),
            ));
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
        moment_alarm_in_range(spec.moment_alarm)
            .map_err(|message| field(&id, "moment_alarm", message))?;
        spec.safety
            .check()
            .map_err(|(f, message)| field(&id, &f, message))?;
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

#[cfg(test)]
mod tests {
    use super::*;

    fn station(law: &str) -> Result<StationSpec, toml::de::Error> {
        toml::from_str(&format!("id = \"s1\"\npatient = \"P-001\"\n[law]\n{law}\n"))
    }

    #[test]
    fn every_registered_law_is_configured_by_name() {
        for name in LawName::ALL {
            let spec = station(&format!("kind = \"{name}\"")).unwrap();
            let config = StationConfig::new(spec, &InputLimits::paper()).unwrap();
            assert_eq!(config.law, LawConfig::paper(name), "{name}");
        }
        let spec = station("kind = \"aoilc-n\"\nnoise = [0.02, 0.2]").unwrap();
        let config = StationConfig::new(spec, &InputLimits::paper()).unwrap();
        match config.law {
            LawConfig::AoilcN { adaptive, .. } => {
                assert_eq!(adaptive.noise, Some(vec![0.02, 0.2]));
            }
            other => panic!("not aoilc-n: {other:?}"),
        }
    }

    #[test]
    fn an_unknown_law_is_refused_with_the_valid_names() {
        for bad in ["aoilc_n", "AOILC", "pid"] {
            let e = station(&format!("kind = \"{bad}\""))
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("expected one of: ptype, hoilc, noilc, roilc, aoilc, aoilc-n"),
                "{bad}: {e}"
            );
        }
        // noise is AOILC-N's parameter; on AOILC it is refused, naming the variant
        let spec = station("kind = \"aoilc\"\nnoise = [0.05, 0.1]").unwrap();
        let e = StationConfig::new(spec, &InputLimits::paper())
            .unwrap_err()
            .to_string();
        assert!(e.contains("law.noise") && e.contains("aoilc-n"), "{e}");
    }
}
