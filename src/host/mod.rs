//! The stations this process hosts, transport-neutral: each [`Station`] runs on its own task
//! behind a [`StationHandle`], and the Zenoh adapter ([`crate::service`]) and the HTTP adapter
//! ([`crate::dashboard`]) reach stations only through these handles, so a control and a
//! submission never interleave. Knows nothing of Zenoh or HTTP; the store is whatever
//! backend the composition root hands it.

mod handle;

pub use handle::{ExportError, LiveTrace, SessionExport, StationHandle, View};

use std::collections::BTreeMap;
use std::sync::Arc;

use thiserror::Error;

use crate::limits::InputLimits;
use crate::station::{Station, StationConfig, StationError, StationSpec};
use crate::storage::{SharedStore, StoreError};

/// Why the stations cannot be opened.
#[derive(Debug, Error)]
pub enum HostError {
    /// A station's configuration is unusable.
    #[error("configuration: {0}")]
    Config(String),
    /// A station could not be opened.
    #[error(transparent)]
    Station(#[from] StationError),
    /// Storage failed.
    #[error(transparent)]
    Store(#[from] StoreError),
}

/// Every hosted station by id (sorted), shared by the adapters.
#[derive(Clone)]
pub struct StationHost {
    stations: Arc<BTreeMap<String, StationHandle>>,
    store: SharedStore,
}

impl StationHost {
    /// Opens every station of `specs` within the device's hard limits `device` (resuming
    /// stored sessions from `store`) and starts its task. Must run inside a tokio runtime.
    pub fn open(
        specs: &[StationSpec],
        device: &InputLimits,
        store: SharedStore,
    ) -> Result<Self, HostError> {
        let mut stations = BTreeMap::new();
        for spec in specs {
            let id = spec.id.to_string();
            if stations.contains_key(&id) {
                return Err(HostError::Config(format!(
                    "station {id} is configured twice"
                )));
            }
            let config = StationConfig::new(spec.clone(), device)
                .map_err(|e| HostError::Config(e.to_string()))?;
            let mut station_store = store.clone();
            let station = Station::open(config, device, &mut station_store)?;
            stations.insert(id, StationHandle::spawn(station, station_store));
        }
        Ok(Self {
            stations: Arc::new(stations),
            store,
        })
    }

    /// A hosted station.
    pub fn station(&self, id: &str) -> Option<&StationHandle> {
        self.stations.get(id)
    }

    /// Every hosted station, by id.
    pub fn stations(&self) -> impl Iterator<Item = (&String, &StationHandle)> {
        self.stations.iter()
    }

    /// Ids of the hosted stations, sorted.
    pub fn ids(&self) -> Vec<String> {
        self.stations.keys().cloned().collect()
    }

    /// The database the stations write to (audit trail and accounts for the dashboard).
    pub fn store(&self) -> SharedStore {
        self.store.clone()
    }
}
