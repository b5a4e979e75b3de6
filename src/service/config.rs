//! Zenoh session settings (`[zenoh]` in the service configuration; also the virtual robot's).

use serde::{Deserialize, Serialize};

/// Zenoh session settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohSettings {
    /// `peer` (default) or `client`.
    pub mode: String,
    /// Endpoints to listen on (default `tcp/127.0.0.1:7447`).
    pub listen: Vec<String>,
    /// Endpoints to connect to (a clinic's `zenohd` router).
    pub connect: Vec<String>,
    /// Multicast scouting (default off: explicit endpoints only).
    pub multicast_scouting: bool,
    /// A zenoh configuration file (JSON5) to start from, for TLS and access control (see
    /// `deploy/zenoh-service-tls.json5`); `mode`, `listen`, `connect` and scouting above
    /// override it.
    pub config_file: Option<std::path::PathBuf>,
}

impl Default for ZenohSettings {
    fn default() -> Self {
        Self {
            mode: "peer".into(),
            listen: vec!["tcp/127.0.0.1:7447".into()],
            connect: Vec::new(),
            multicast_scouting: false,
            config_file: None,
        }
    }
}

impl ZenohSettings {
    /// The zenoh configuration.
    pub fn to_zenoh(&self) -> Result<zenoh::Config, String> {
        let mut c = match &self.config_file {
            None => zenoh::Config::default(),
            Some(path) => zenoh::Config::from_file(path)
                .map_err(|e| format!("zenoh config {}: {e}", path.display()))?,
        };
        let entries = [
            ("mode", serde_json::json!(self.mode)),
            ("listen/endpoints", serde_json::json!(self.listen)),
            ("connect/endpoints", serde_json::json!(self.connect)),
            (
                "scouting/multicast/enabled",
                serde_json::json!(self.multicast_scouting),
            ),
        ];
        for (key, value) in entries {
            c.insert_json5(key, &value.to_string())
                .map_err(|e| format!("zenoh {key}: {e}"))?;
        }
        Ok(c)
    }
}
