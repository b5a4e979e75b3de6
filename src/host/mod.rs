//! The stations this process hosts, transport-neutral: each [`Station`] runs on its own task
//! behind a [`StationHandle`], and the Zenoh adapter ([`crate::service`]) and the HTTP adapter
//! ([`crate::dashboard`]) reach stations only through these handles, so a control and a
//! submission never interleave. Knows nothing of Zenoh or HTTP; the store is whatever
//! backend the composition root hands it.
//!
//! Alone on its database the host hosts every configured station from the start
//! ([`StationHost::open`]). Sharing a database with other instances ([`StationHost::shared`])
//! it hosts the stations it holds the lease of: [`ownership`] adopts and releases them, and
//! the adapters follow [`StationHost::watch_hosted`].

mod handle;
pub mod ownership;

pub use handle::{ExportError, LiveTrace, SessionExport, StationHandle, View};

use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Arc, Mutex, RwLock};
use std::time::Instant;

use thiserror::Error;
use tokio::sync::watch;

use crate::limits::InputLimits;
use crate::station::{Station, StationConfig, StationError, StationSpec};
use crate::storage::{SharedStore, StoreError};
use crate::telemetry::Telemetry;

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

/// The configured stations and those hosted here (by id, sorted), shared by the adapters.
#[derive(Clone)]
pub struct StationHost {
    configs: Arc<BTreeMap<String, StationConfig>>,
    device: InputLimits,
    hosted: Arc<RwLock<BTreeMap<String, StationHandle>>>,
    hosted_ids: Arc<watch::Sender<BTreeSet<String>>>,
    /// Until when this instance's leases are surely its own (`None`: no leases, alone on its
    /// database); past it the hosted stations are not reachable.
    deadline: Arc<Mutex<Option<Instant>>>,
    store: SharedStore,
    /// What the stations write through: station `id` always through the same one.
    writers: Arc<Vec<SharedStore>>,
    /// The operator's meters: what the stations did and how fast.
    telemetry: Telemetry,
}

impl StationHost {
    /// Opens every station of `specs` within the device's hard limits `device` (resuming
    /// stored sessions from `store`) and starts its task. Must run inside a tokio runtime.
    pub fn open(
        specs: &[StationSpec],
        device: &InputLimits,
        store: SharedStore,
    ) -> Result<Self, HostError> {
        let host = Self::shared(specs, device, store)?;
        host.adopt_all()?;
        Ok(host)
    }

    /// Hosts every configured station ([`StationHost::adopt`] each).
    pub fn adopt_all(&self) -> Result<(), HostError> {
        for id in self.ids() {
            self.adopt(&id)?;
        }
        Ok(())
    }

    /// The stations of `specs`, none hosted yet: [`StationHost::adopt`] opens one once this
    /// instance holds its lease.
    pub fn shared(
        specs: &[StationSpec],
        device: &InputLimits,
        store: SharedStore,
    ) -> Result<Self, HostError> {
        let mut configs = BTreeMap::new();
        for spec in specs {
            let id = spec.id.to_string();
            if configs.contains_key(&id) {
                return Err(HostError::Config(format!(
                    "station {id} is configured twice"
                )));
            }
            let config = StationConfig::new(spec.clone(), device)
                .map_err(|e| HostError::Config(e.to_string()))?;
            configs.insert(id, config);
        }
        Ok(Self {
            configs: Arc::new(configs),
            device: device.clone(),
            hosted: Arc::default(),
            hosted_ids: Arc::new(watch::channel(BTreeSet::new()).0),
            deadline: Arc::default(),
            writers: Arc::new(vec![store.clone()]),
            store,
            telemetry: Telemetry::default(),
        })
    }

    /// The stations write through `writers` (connections to the same database) instead of
    /// the shared store: station `id` always through the same one, so its commits stay in
    /// order, while different stations commit side by side. Call before adopting any.
    pub fn with_writers(mut self, writers: Vec<SharedStore>) -> Self {
        if !writers.is_empty() {
            self.writers = Arc::new(writers);
        }
        self
    }

    /// The stations record what they do into `telemetry`. Call before adopting any.
    pub fn with_telemetry(mut self, telemetry: Telemetry) -> Self {
        self.telemetry = telemetry;
        self
    }

    /// The meters the stations record into (the adapters add theirs).
    pub fn telemetry(&self) -> &Telemetry {
        &self.telemetry
    }

    /// The writer of station `id`: by a hash of its id, timing its commits.
    fn writer(&self, id: &str) -> SharedStore {
        let telemetry = self.telemetry.clone();
        self.untimed_writer(id)
            .timed(Arc::new(move |took, ok| telemetry.commit(took, ok)))
    }

    fn untimed_writer(&self, id: &str) -> SharedStore {
        let digest = id.bytes().fold(0xcbf2_9ce4_8422_2325_u64, |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
        });
        let i = usize::try_from(digest % self.writers.len() as u64).unwrap_or(0);
        self.writers[i].clone()
    }

    /// Opens station `id` from the store (its stored session, state and alarms) and hosts it.
    /// Must run inside a tokio runtime, off its async threads (the store blocks).
    pub fn adopt(&self, id: &str) -> Result<(), HostError> {
        let config = self
            .configs
            .get(id)
            .ok_or_else(|| HostError::Config(format!("no station {id:?} is configured")))?;
        let mut store = self.writer(id);
        let station = Station::open(config.clone(), &self.device, &mut store)?;
        let handle = StationHandle::spawn_observed(station, store, self.telemetry.clone());
        if let Ok(mut hosted) = self.hosted.write() {
            hosted.insert(id.to_string(), handle);
        }
        self.telemetry.hosting(id, true);
        self.publish_hosted();
        Ok(())
    }

    /// Stops hosting station `id`: the adapters stop routing to it at once, and the call
    /// resolves once the commands already queued for it are done (nothing half-done is left
    /// for the next owner).
    pub async fn release(&self, id: &str) {
        let handle = self.hosted.write().ok().and_then(|mut h| h.remove(id));
        self.publish_hosted();
        if let Some(handle) = handle {
            self.telemetry.hosting(id, false);
            handle.stop().await;
        }
    }

    fn publish_hosted(&self) {
        let ids: BTreeSet<String> = self
            .hosted
            .read()
            .map(|h| h.keys().cloned().collect())
            .unwrap_or_default();
        self.hosted_ids.send_if_modified(|old| {
            let changed = *old != ids;
            *old = ids;
            changed
        });
    }

    /// A hosted station; `None` also while this instance's leases may have lapsed (it does
    /// not answer for a station another instance may own by now).
    pub fn station(&self, id: &str) -> Option<StationHandle> {
        if let Ok(deadline) = self.deadline.lock() {
            if deadline.is_some_and(|d| Instant::now() >= d) {
                return None;
            }
        }
        self.hosted.read().ok()?.get(id).cloned()
    }

    /// A hosted station even while this instance's leases may have lapsed (for the adapters'
    /// declarations, never for answers).
    pub fn hosted(&self, id: &str) -> Option<StationHandle> {
        self.hosted.read().ok()?.get(id).cloned()
    }

    /// Sets until when the hosted stations are surely this instance's (the lease keeper, after
    /// each renewal).
    pub fn set_deadline(&self, deadline: Option<Instant>) {
        if let Ok(mut d) = self.deadline.lock() {
            *d = deadline;
        }
    }

    /// Every hosted station, by id.
    pub fn stations(&self) -> Vec<(String, StationHandle)> {
        self.hosted
            .read()
            .map(|h| h.iter().map(|(k, v)| (k.clone(), v.clone())).collect())
            .unwrap_or_default()
    }

    /// Whether station `id` is configured (hosted here or not).
    pub fn is_configured(&self, id: &str) -> bool {
        self.configs.contains_key(id)
    }

    /// Ids of the configured stations, sorted.
    pub fn ids(&self) -> Vec<String> {
        self.configs.keys().cloned().collect()
    }

    /// Ids of the stations hosted here, as they change.
    pub fn watch_hosted(&self) -> watch::Receiver<BTreeSet<String>> {
        self.hosted_ids.subscribe()
    }

    /// The database the stations write to (audit trail and accounts for the dashboard).
    pub fn store(&self) -> SharedStore {
        self.store.clone()
    }

    /// Whether the database answers a read (a station's stored state): what readiness and
    /// systemd's watchdog ask. Blocks; call it off the async threads.
    pub fn database_answers(&self) -> bool {
        use crate::storage::Store;
        let station = self.configs.keys().next().cloned().unwrap_or_default();
        self.store.clone().state(&station).is_ok()
    }
}
