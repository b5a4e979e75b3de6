//! Station leases of several service instances sharing one database: the fourth small
//! storage interface. A lease names the instance that owns a station and an **epoch** that
//! grows with every change of owner; every commit for a station checks, in its own
//! transaction, that the committing instance still holds the epoch it was granted
//! (**fencing**), so an instance that lost its lease (paused, partitioned, slow) commits
//! nothing for that station again. The policy (which instance takes which station, when) is
//! the host's (`host::ownership`); this is only the record.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use super::StoreError;

/// One station's lease as stored.
#[derive(Debug, Clone, PartialEq)]
pub struct Lease {
    /// Station id.
    pub station: String,
    /// The owning instance (`None`: released).
    pub owner: Option<String>,
    /// Grows by one with every grant.
    pub epoch: i64,
    /// Seconds until it expires by the database's clock (negative: expired).
    pub expires_in: f64,
    /// Where the owner's dashboard answers other instances ([`LeaseStore::announce`]).
    pub dashboard: Option<String>,
}

/// The epochs this instance was granted, shared by its lease keeper (which grants and
/// renews) and its store (which checks them in every commit).
#[derive(Debug, Clone)]
pub struct Fence {
    instance: String,
    held: Arc<Mutex<BTreeMap<String, i64>>>,
}

impl Fence {
    /// The fence of instance `instance`, holding nothing yet.
    pub fn new(instance: &str) -> Self {
        Self {
            instance: instance.to_string(),
            held: Arc::default(),
        }
    }

    /// The instance's name.
    pub fn instance(&self) -> &str {
        &self.instance
    }

    /// The epoch held for `station`, if any.
    pub fn epoch(&self, station: &str) -> Option<i64> {
        self.held.lock().ok()?.get(station).copied()
    }

    /// Whether `station` is held.
    pub fn holds(&self, station: &str) -> bool {
        self.epoch(station).is_some()
    }

    /// Records a grant.
    pub fn grant(&self, station: &str, epoch: i64) {
        if let Ok(mut held) = self.held.lock() {
            held.insert(station.to_string(), epoch);
        }
    }

    /// Forgets `station` (released, or found lost).
    pub fn drop_station(&self, station: &str) {
        if let Ok(mut held) = self.held.lock() {
            held.remove(station);
        }
    }

    /// Every held station with its epoch.
    pub fn held(&self) -> BTreeMap<String, i64> {
        self.held.lock().map(|h| h.clone()).unwrap_or_default()
    }
}

/// The lease record of a shared database.
pub trait LeaseStore: Send {
    /// Grants `station` to this instance for `ttl` if it is unowned, released, expired or
    /// held by an earlier run of this instance; returns the new epoch and records it in the
    /// fence. `None`: another instance holds it.
    fn acquire(&mut self, station: &str, ttl: Duration) -> Result<Option<i64>, StoreError>;
    /// Extends every lease this instance holds by `ttl` from now; returns the stations whose
    /// lease was lost (another epoch, another owner), which leave the fence.
    fn renew(&mut self, ttl: Duration) -> Result<Vec<String>, StoreError>;
    /// Gives `station` up (if still held at its epoch) so another instance may take it at
    /// once; it leaves the fence.
    fn release(&mut self, station: &str) -> Result<(), StoreError>;
    /// Every lease, by station, with its owner's dashboard address.
    fn leases(&mut self) -> Result<Vec<Lease>, StoreError>;
    /// Records where this instance's dashboard answers the other instances (`None`: it does
    /// not), so that they can forward requests for its stations.
    fn announce(&mut self, dashboard: Option<&str>) -> Result<(), StoreError>;
    /// Records the layout (station list and device limits, JSON) this instance serves.
    /// Refused while another instance holding an unexpired lease serves a different one;
    /// otherwise it becomes the database's layout.
    fn claim_layout(&mut self, layout: &str) -> Result<(), StoreError>;
}
