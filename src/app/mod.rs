//! The composition root of `rehab-ilc serve`: opens the database (the one place that names a
//! concrete store), hosts the stations ([`crate::host`]) and wires the Zenoh adapter
//! ([`crate::service`]) and the dashboard ([`crate::dashboard`]) to the same stations. The
//! adapters never import each other; they meet only here. Used by `cli/serve.rs` and by the
//! tests that run the whole service.

mod config;

pub use config::{MetricsSettings, ServeConfig, StorageSettings, METRICS_LISTEN, PASSWORD_ENV};

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use thiserror::Error;

use crate::dashboard::instance_key::InstanceKey;
use crate::dashboard::{Dashboard, DashboardSettings};
use crate::exporter::Exporter;
use crate::host::ownership::{LeaseSettings, Ownership};
use crate::host::{HostError, StationHandle, StationHost};
use crate::service::{Service, ServiceError};
use crate::storage::{Fence, LeaseStore, PgLeases, PgStore, SharedStore, SqliteStore, StoreError};
use crate::telemetry::Telemetry;

/// File name of the database inside `data_dir`.
pub const DATABASE: &str = "rehab-ilc.sqlite";

/// Why the service cannot start.
#[derive(Debug, Error)]
pub enum StartError {
    /// Invalid configuration.
    #[error("configuration: {0}")]
    Config(String),
    /// The database could not be opened.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The stations could not be opened.
    #[error(transparent)]
    Host(#[from] HostError),
    /// The Zenoh service could not start.
    #[error(transparent)]
    Service(#[from] ServiceError),
}

/// The database of a configuration: `data_dir/rehab-ilc.sqlite`.
pub fn database_path(config: &ServeConfig) -> PathBuf {
    config.data_dir.join(DATABASE)
}

/// Opens the database of `config` (SQLite, created if needed, or PostgreSQL), shared by
/// stations and dashboard. Blocks; call it off the async threads.
pub fn open_store(config: &ServeConfig) -> Result<SharedStore, StoreError> {
    match config.storage.postgres().map_err(StoreError)? {
        None => Ok(SharedStore::new(SqliteStore::open(&database_path(config))?)),
        Some(pg) => Ok(SharedStore::new(PgStore::open(&pg, None)?)),
    }
}

/// Where `config` keeps its record, for people: the SQLite file or the PostgreSQL database.
pub fn database_name(config: &ServeConfig) -> String {
    match &config.storage.postgres {
        None => database_path(config).display().to_string(),
        Some(conninfo) => format!("postgres ({conninfo})"),
    }
}

/// A running service: the hosted stations and their Zenoh adapter.
pub struct App {
    host: StationHost,
    service: Service,
    ownership: Option<Arc<Ownership>>,
    /// The instances' shared key (several instances on one database).
    instance_key: Option<InstanceKey>,
    /// This instance's name.
    instance: String,
}

impl App {
    /// Opens the database and every station (resuming stored sessions), then starts the
    /// Zenoh service over them. On PostgreSQL the instance hosts the stations it holds the
    /// lease of ([`crate::host::ownership`]). Must run inside a tokio runtime.
    pub async fn start(config: &ServeConfig) -> Result<Self, StartError> {
        let device = config.device_limits().map_err(StartError::Config)?;
        let Some(pg) = config.storage.postgres().map_err(StartError::Config)? else {
            let host = StationHost::shared(&config.stations, &device, open_store(config)?)?
                .with_telemetry(Telemetry::new());
            host.adopt_all()?;
            let mut service =
                Service::start(&config.zenoh, &config.prefix, &config.instance, &host, None)
                    .await?;
            if let Some(ros2) = &config.ros2 {
                service.serve_ros2(ros2, &host).await?;
            }
            return Ok(Self {
                host,
                service,
                ownership: None,
                instance_key: None,
                instance: config.instance.clone(),
            });
        };
        let fence = Fence::new(&config.instance);
        let layout =
            serde_json::json!({ "stations": config.stations, "device": config.device }).to_string();
        let connections = config.storage.connections;
        let opened = {
            let fence = fence.clone();
            tokio::task::spawn_blocking(move || -> Result<_, StoreError> {
                let store = PgStore::open(&pg, Some(fence.clone()))?;
                let mut leases = PgLeases::open(&pg, fence.clone())?;
                leases.claim_layout(&layout)?;
                let writers = (0..connections)
                    .map(|_| PgStore::open(&pg, Some(fence.clone())).map(SharedStore::new))
                    .collect::<Result<Vec<_>, _>>()?;
                Ok((store, leases, writers))
            })
            .await
            .map_err(|e| StartError::Config(e.to_string()))??
        };
        let (store, leases, writers) = opened;
        let key =
            match &config.storage.instance_key_file {
                Some(path) => InstanceKey::read(path).map_err(StartError::Config)?,
                None => return Err(StartError::Config(
                    "[storage] instance_key_file is required with postgres: the instances sign \
                     the dashboard requests they forward to each other with it (deploy/ha.md)"
                        .into(),
                )),
            };
        let host = StationHost::shared(&config.stations, &device, SharedStore::new(store))?
            .with_writers(writers)
            .with_telemetry(Telemetry::new());
        let settings = LeaseSettings {
            lease: Duration::from_millis(config.storage.lease_ms),
            renew: Duration::from_millis(config.storage.renew_ms),
        };
        let ownership = Arc::new(Ownership::start(
            host.clone(),
            Box::new(leases),
            fence,
            settings,
            tokio::runtime::Handle::current(),
            config.dashboard.advertised().as_deref(),
        ));
        let mut service = Service::start(
            &config.zenoh,
            &config.prefix,
            &config.instance,
            &host,
            Some(ownership.clone()),
        )
        .await?;
        if let Some(ros2) = &config.ros2 {
            service.serve_ros2(ros2, &host).await?;
        }
        Ok(Self {
            host,
            service,
            ownership: Some(ownership),
            instance_key: Some(key),
            instance: config.instance.clone(),
        })
    }

    /// Whether the Zenoh session is still open (for readiness and systemd's watchdog).
    pub fn zenoh_probe(&self) -> impl Fn() -> bool + Send + Sync + 'static {
        self.service.session_probe()
    }

    /// `GET /metrics` over the hosted stations and this instance's session.
    pub fn exporter(&self) -> Exporter {
        Exporter::new(self.host.clone(), Arc::new(self.zenoh_probe()))
    }

    /// The hosted stations.
    pub fn host(&self) -> &StationHost {
        &self.host
    }

    /// A hosted station.
    pub fn station(&self, id: &str) -> Option<StationHandle> {
        self.host.station(id)
    }

    /// Ids of the hosted stations, sorted.
    pub fn station_ids(&self) -> Vec<String> {
        self.host.ids()
    }

    /// The therapists' dashboard over the same stations and database (and, on a shared
    /// database, over the other instances' stations).
    pub async fn dashboard(&self, settings: &DashboardSettings) -> Dashboard {
        let dashboard = Dashboard::new(self.host.clone(), settings)
            .await
            .with_zenoh_probe(std::sync::Arc::new(self.zenoh_probe()));
        match (&self.ownership, &self.instance_key) {
            (Some(o), Some(key)) => {
                dashboard.with_peers(o.directory(), key.clone(), &self.instance)
            }
            _ => dashboard,
        }
    }

    /// Hands the stations over to the other instances (on PostgreSQL: their leases are
    /// released once their queued commands are done), then stops the Zenoh service.
    pub async fn close(self) {
        if let Some(ownership) = self.ownership {
            let _ = tokio::task::spawn_blocking(move || ownership.shutdown()).await;
        }
        self.service.close().await;
    }
}
