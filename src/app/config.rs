//! Configuration of `rehab-ilc serve` (TOML; commented example in `deploy/rehab-ilc.toml`).

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::dashboard::DashboardSettings;
use crate::limits::InputLimits;
use crate::problem::LimitsSpec;
use crate::service::ZenohSettings;
use crate::station::{StationId, StationSpec};

/// The whole service configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServeConfig {
    /// Key-expression prefix (default `rehab`).
    #[serde(default = "default_prefix")]
    pub prefix: String,
    /// Instance name in the liveliness key `<prefix>/service/<instance>` (default `main`).
    #[serde(default = "default_instance")]
    pub instance: String,
    /// Directory of the SQLite database `rehab-ilc.sqlite` (default `./data`).
    #[serde(default = "default_data_dir")]
    pub data_dir: PathBuf,
    /// Zenoh session.
    #[serde(default)]
    pub zenoh: ZenohSettings,
    /// The device's hard limits; station limits must lie within them (default Tab. B.1).
    #[serde(default)]
    pub device: Option<LimitsSpec>,
    /// The therapists' dashboard (`[dashboard]`; default on, `127.0.0.1:8080`).
    #[serde(default)]
    pub dashboard: DashboardSettings,
    /// Hosted stations (`[[station]]` blocks).
    #[serde(default, rename = "station")]
    pub stations: Vec<StationSpec>,
}

fn default_prefix() -> String {
    "rehab".into()
}
fn default_instance() -> String {
    "main".into()
}
fn default_data_dir() -> PathBuf {
    PathBuf::from("./data")
}

impl Default for ServeConfig {
    /// The embedded defaults of `rehab-ilc serve` without `--config`: peer listening on
    /// `tcp/127.0.0.1:7447`, multicast scouting off, SQLite in `./data/`, and three stations
    /// `station-1`..`station-3` (patients `P-001`..`P-003`) with the default law (AOILC).
    fn default() -> Self {
        let stations = (1..=3)
            .filter_map(|i| {
                let id = StationId::parse(&format!("station-{i}")).ok()?;
                Some(StationSpec::new(id, &format!("P-{i:03}")))
            })
            .collect();
        Self {
            prefix: default_prefix(),
            instance: default_instance(),
            data_dir: default_data_dir(),
            zenoh: ZenohSettings::default(),
            device: None,
            dashboard: DashboardSettings::default(),
            stations,
        }
    }
}

impl ServeConfig {
    /// Parses TOML.
    pub fn from_toml(text: &str) -> Result<Self, String> {
        toml::from_str(text).map_err(|e| e.to_string().replace('\n', " "))
    }

    /// The device's hard limits.
    pub fn device_limits(&self) -> Result<InputLimits, String> {
        match &self.device {
            None => Ok(InputLimits::paper()),
            Some(d) => d.to_limits().map_err(|e| format!("device: {e}")),
        }
    }
}
