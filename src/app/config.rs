//! Configuration of `rehab-ilc serve` (TOML; commented example in `deploy/rehab-ilc.toml`).

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::dashboard::DashboardSettings;
use crate::limits::InputLimits;
use crate::problem::LimitsSpec;
use crate::service::{Ros2Settings, ZenohSettings};
use crate::station::{StationId, StationSpec};
use crate::storage::PgSettings;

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
    /// The database (`[storage]`; default SQLite in `data_dir`).
    #[serde(default)]
    pub storage: StorageSettings,
    /// Zenoh session.
    #[serde(default)]
    pub zenoh: ZenohSettings,
    /// The stations as ROS 2 services over the same Zenoh session (`[ros2]`; off unless
    /// present; `docs/ros2.md`).
    #[serde(default)]
    pub ros2: Option<Ros2Settings>,
    /// The device's hard limits; station limits must lie within them (default Tab. B.1).
    #[serde(default)]
    pub device: Option<LimitsSpec>,
    /// The therapists' dashboard (`[dashboard]`; default on, `127.0.0.1:8080`).
    #[serde(default)]
    pub dashboard: DashboardSettings,
    /// Prometheus metrics (`[metrics]`; off unless present, `listen` then defaults to
    /// `127.0.0.1:9464`).
    #[serde(default)]
    pub metrics: Option<MetricsSettings>,
    /// Hosted stations (`[[station]]` blocks).
    #[serde(default, rename = "station")]
    pub stations: Vec<StationSpec>,
}

/// `GET /metrics` for Prometheus on a listener of its own (`src/exporter.rs`): not behind
/// the dashboard's login, so keep it on loopback or a management network.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MetricsSettings {
    /// Address to listen on (default `127.0.0.1:9464`).
    #[serde(default = "default_metrics_listen")]
    pub listen: String,
}

/// The metrics listener's default address: loopback, Prometheus exporters' usual port.
pub const METRICS_LISTEN: &str = "127.0.0.1:9464";

fn default_metrics_listen() -> String {
    METRICS_LISTEN.to_string()
}

impl Default for MetricsSettings {
    fn default() -> Self {
        Self {
            listen: default_metrics_listen(),
        }
    }
}

/// Where the record is kept: SQLite in `data_dir` (the default), or a PostgreSQL database
/// shared by several instances (`deploy/ha.md`). The password is never in the configuration:
/// it is read from `password_file`, else from the environment variable
/// `REHAB_ILC_PG_PASSWORD`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StorageSettings {
    /// libpq-style connection string without a password, e.g.
    /// `host=db1 port=5432 user=rehab dbname=rehab`.
    #[serde(default)]
    pub postgres: Option<String>,
    /// File holding the PostgreSQL password (its first line).
    #[serde(default)]
    pub password_file: Option<PathBuf>,
    /// How long a station's lease lasts without renewal [ms] (default 1500): an instance that
    /// stops renewing loses its stations this long after its last renewal.
    #[serde(default = "default_lease_ms")]
    pub lease_ms: u64,
    /// How often the owner renews its leases and the instances rebalance [ms] (default 250).
    #[serde(default = "default_renew_ms")]
    pub renew_ms: u64,
    /// Connections the hosted stations write through on PostgreSQL (default 4, 1..=32): each
    /// station always uses the same one (its commits stay in order), and the database
    /// flushes concurrent commits of different stations together.
    #[serde(default = "default_connections")]
    pub connections: usize,
    /// File holding the key the instances on one PostgreSQL database share (at least 32
    /// bytes, e.g. `openssl rand -hex 32`; required with `postgres`): the dashboard requests
    /// they forward to each other are signed with it, and a request claiming to be forwarded
    /// without its signature is refused (`deploy/ha.md`).
    #[serde(default)]
    pub instance_key_file: Option<PathBuf>,
}

/// The environment variable of the PostgreSQL password.
pub const PASSWORD_ENV: &str = "REHAB_ILC_PG_PASSWORD";

fn default_lease_ms() -> u64 {
    1500
}
fn default_renew_ms() -> u64 {
    250
}
fn default_connections() -> usize {
    4
}

impl Default for StorageSettings {
    fn default() -> Self {
        Self {
            postgres: None,
            password_file: None,
            lease_ms: default_lease_ms(),
            renew_ms: default_renew_ms(),
            connections: default_connections(),
            instance_key_file: None,
        }
    }
}

impl StorageSettings {
    /// The PostgreSQL settings, with the password from its file or the environment; `None`
    /// for SQLite.
    pub fn postgres(&self) -> Result<Option<PgSettings>, String> {
        let Some(conninfo) = &self.postgres else {
            return Ok(None);
        };
        let password = match &self.password_file {
            Some(path) => Some(
                std::fs::read_to_string(path)
                    .map_err(|e| format!("storage.password_file {}: {e}", path.display()))?
                    .lines()
                    .next()
                    .unwrap_or_default()
                    .to_string(),
            ),
            None => std::env::var(PASSWORD_ENV).ok(),
        };
        let settings = PgSettings {
            conninfo: conninfo.clone(),
            password,
        };
        settings.config().map_err(|e| e.0)?;
        if self.renew_ms == 0 || self.renew_ms * 2 > self.lease_ms {
            return Err(format!(
                "storage: renew_ms ({}) must be positive and at most half of lease_ms ({})",
                self.renew_ms, self.lease_ms
            ));
        }
        if !(1..=32).contains(&self.connections) {
            return Err(format!(
                "storage: connections ({}) must lie in 1..=32",
                self.connections
            ));
        }
        Ok(Some(settings))
    }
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
            storage: StorageSettings::default(),
            zenoh: ZenohSettings::default(),
            ros2: None,
            device: None,
            dashboard: DashboardSettings::default(),
            metrics: None,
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
