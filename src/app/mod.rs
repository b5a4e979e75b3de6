//! The composition root of `rehab-ilc serve`: opens the database (the one place that names a
//! concrete store), hosts the stations ([`crate::host`]) and wires the Zenoh adapter
//! ([`crate::service`]) and the dashboard ([`crate::dashboard`]) to the same stations. The
//! adapters never import each other; they meet only here. Used by `cli/serve.rs` and by the
//! tests that run the whole service.

mod config;

pub use config::ServeConfig;

use std::path::PathBuf;

use thiserror::Error;

use crate::dashboard::{Dashboard, DashboardSettings};
use crate::host::{HostError, StationHandle, StationHost};
use crate::service::{Service, ServiceError};
use crate::storage::{SharedStore, SqliteStore, StoreError};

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

/// Opens the database of `config` (SQLite, created if needed), shared by stations and
/// dashboard.
pub fn open_store(config: &ServeConfig) -> Result<SharedStore, StoreError> {
    Ok(SharedStore::new(SqliteStore::open(&database_path(config))?))
}

/// A running service: the hosted stations and their Zenoh adapter.
pub struct App {
    host: StationHost,
    service: Service,
}

impl App {
    /// Opens the database and every station (resuming stored sessions), then starts the
    /// Zenoh service over them. Must run inside a tokio runtime.
    pub async fn start(config: &ServeConfig) -> Result<Self, StartError> {
        let device = config.device_limits().map_err(StartError::Config)?;
        let host = StationHost::open(&config.stations, &device, open_store(config)?)?;
        let service =
            Service::start(&config.zenoh, &config.prefix, &config.instance, &host).await?;
        Ok(Self { host, service })
    }

    /// The hosted stations.
    pub fn host(&self) -> &StationHost {
        &self.host
    }

    /// A hosted station.
    pub fn station(&self, id: &str) -> Option<&StationHandle> {
        self.host.station(id)
    }

    /// Ids of the hosted stations, sorted.
    pub fn station_ids(&self) -> Vec<String> {
        self.host.ids()
    }

    /// The therapists' dashboard over the same stations and database.
    pub fn dashboard(&self, settings: &DashboardSettings) -> Dashboard {
        Dashboard::new(self.host.clone(), settings)
    }

    /// Stops the Zenoh service.
    pub async fn close(self) {
        self.service.close().await;
    }
}
