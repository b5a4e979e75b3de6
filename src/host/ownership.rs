//! Which instance hosts which station when several share one database (`deploy/ha.md`).
//!
//! Every `renew` interval the keeper of each instance, on a thread of its own:
//! 1. renews the leases it holds; a station whose lease was lost (another epoch) is released
//!    at once, and so is every station when no renewal succeeded for a whole lease (the
//!    lease may be anybody's by now: the instance stops answering for its stations);
//! 2. gives a station it hosts to the live instance that prefers it (rendezvous hashing over
//!    the live instances: about even spread, and few moves when one joins or leaves), a
//!    sixteenth of its stations (at least one) per interval;
//! 3. takes the stations it prefers that are free (released) or expired, and any expired
//!    one (its owner stopped renewing), and opens them from the store.
//!
//! Liveliness of instances comes from the adapter ([`Ownership::instance_presence`]): it
//! decides the preferences, and a departure wakes the keeper at once. It never takes an
//! unexpired lease: an instance cut off from Zenoh sees every other instance leave, and must
//! not take their stations. Correctness never rests on it: every commit is fenced by the
//! lease epoch in the database (`storage::lease`).

use std::collections::{BTreeMap, BTreeSet};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use sha2::{Digest, Sha256};

use super::StationHost;
use crate::storage::{Fence, LeaseStore};

/// Lease timing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeaseSettings {
    /// How long a lease lasts without renewal.
    pub lease: Duration,
    /// How often it is renewed (at most half of `lease`).
    pub renew: Duration,
}

/// Which other instance owns which station, as the keeper last read the leases: where the
/// dashboard forwards requests for stations hosted elsewhere.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Directory {
    /// Station id -> the dashboard address of its owner, for every station another instance
    /// holds an unexpired lease of (`None`: that instance announced no dashboard).
    pub owners: BTreeMap<String, Option<String>>,
}

impl Directory {
    /// The distinct dashboard addresses of the other owners.
    pub fn dashboards(&self) -> BTreeSet<String> {
        self.owners.values().flatten().cloned().collect()
    }
}

/// The instances this one sees alive.
#[derive(Debug, Default)]
struct Peers {
    live: BTreeSet<String>,
}

enum Wake {
    Tick,
    Stop(mpsc::Sender<()>),
}

/// The running keeper of this instance's leases.
pub struct Ownership {
    peers: Arc<Mutex<Peers>>,
    wake: mpsc::Sender<Wake>,
    directory: tokio::sync::watch::Receiver<Directory>,
}

/// The rendezvous score of `instance` for `station`.
fn score(instance: &str, station: &str) -> u64 {
    let digest = Sha256::digest(format!("{instance}\u{0}{station}").as_bytes());
    let mut bytes = [0u8; 8];
    bytes.copy_from_slice(&digest[..8]);
    u64::from_be_bytes(bytes)
}

/// The live instance that prefers `station` (highest score).
pub fn preferred<'a>(station: &str, live: impl IntoIterator<Item = &'a str>) -> Option<&'a str> {
    live.into_iter().max_by_key(|i| (score(i, station), *i))
}

impl Ownership {
    /// Starts the keeper of instance `fence.instance()` over `host` (built with
    /// [`StationHost::shared`]), granting through `leases`. `runtime` runs the stations'
    /// tasks. `dashboard`: where this instance's dashboard answers the others (announced in
    /// the database, see [`Directory`]).
    pub fn start(
        host: StationHost,
        leases: Box<dyn LeaseStore>,
        fence: Fence,
        settings: LeaseSettings,
        runtime: tokio::runtime::Handle,
        dashboard: Option<&str>,
    ) -> Self {
        let peers = Arc::new(Mutex::new(Peers::default()));
        let (wake, rx) = mpsc::channel();
        let (directory_tx, directory) = tokio::sync::watch::channel(Directory::default());
        let keeper = Keeper {
            host,
            leases,
            fence,
            settings,
            runtime,
            peers: peers.clone(),
            renewed: None,
            directory: directory_tx,
            dashboard: dashboard.map(str::to_string),
            announced: false,
        };
        std::thread::Builder::new()
            .name("lease-keeper".into())
            .spawn(move || keeper.run(&rx))
            .map_or_else(
                |e| tracing::error!(error = %e, "lease keeper not started"),
                |_| (),
            );
        Self {
            peers,
            wake,
            directory,
        }
    }

    /// The stations other instances own, updated every renewal interval.
    pub fn directory(&self) -> tokio::sync::watch::Receiver<Directory> {
        self.directory.clone()
    }

    /// Records that instance `name`'s liveliness token appeared or vanished.
    pub fn instance_presence(&self, name: &str, present: bool) {
        if let Ok(mut p) = self.peers.lock() {
            if present {
                p.live.insert(name.to_string());
            } else {
                p.live.remove(name);
            }
        }
        let _ = self.wake.send(Wake::Tick);
    }

    /// Hands every station over (releases its lease after its queued commands are done) and
    /// stops the keeper: the other instances take them at once instead of waiting for the
    /// lease to expire. Blocks; call it off the async threads.
    pub fn shutdown(&self) {
        let (tx, rx) = mpsc::channel();
        if self.wake.send(Wake::Stop(tx)).is_ok() {
            let _ = rx.recv_timeout(Duration::from_secs(30));
        }
    }
}

struct Keeper {
    host: StationHost,
    leases: Box<dyn LeaseStore>,
    fence: Fence,
    settings: LeaseSettings,
    runtime: tokio::runtime::Handle,
    peers: Arc<Mutex<Peers>>,
    /// When the last renewal that succeeded started.
    renewed: Option<Instant>,
    directory: tokio::sync::watch::Sender<Directory>,
    /// Where this instance's dashboard answers the others, and whether that is recorded.
    dashboard: Option<String>,
    announced: bool,
}

impl Keeper {
    fn run(mut self, rx: &mpsc::Receiver<Wake>) {
        loop {
            self.tick();
            match rx.recv_timeout(self.settings.renew) {
                Ok(Wake::Tick) | Err(mpsc::RecvTimeoutError::Timeout) => {}
                Ok(Wake::Stop(done)) => {
                    self.hand_over_all();
                    let _ = done.send(());
                    return;
                }
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    self.hand_over_all();
                    return;
                }
            }
        }
    }

    fn release_locally(&self, id: &str) {
        tracing::warn!(
            station = id,
            instance = self.fence.instance(),
            "station released"
        );
        self.runtime.block_on(self.host.release(id));
        self.fence.drop_station(id);
    }

    fn hand_over(&mut self, id: &str) {
        self.runtime.block_on(self.host.release(id));
        if let Err(e) = self.leases.release(id) {
            tracing::warn!(station = id, error = %e, "lease not released (it expires)");
        }
        self.fence.drop_station(id);
        tracing::info!(
            station = id,
            instance = self.fence.instance(),
            "station handed over"
        );
    }

    fn hand_over_all(&mut self) {
        for (id, _) in self.host.stations() {
            self.hand_over(&id);
        }
    }

    fn tick(&mut self) {
        if !self.announced {
            match self.leases.announce(self.dashboard.as_deref()) {
                Ok(()) => self.announced = true,
                Err(e) => tracing::warn!(error = %e, "dashboard address not announced"),
            }
        }
        let started = Instant::now();
        match self.leases.renew(self.settings.lease) {
            Ok(lost) => {
                self.renewed = Some(started);
                for id in lost {
                    self.release_locally(&id);
                }
            }
            Err(e) => {
                tracing::warn!(error = %e, "leases not renewed");
                let expired = self
                    .renewed
                    .map_or(true, |t| t.elapsed() >= self.settings.lease);
                if expired {
                    for (id, _) in self.host.stations() {
                        self.release_locally(&id);
                    }
                }
                return;
            }
        }
        // a commit found its lease lost: the store dropped it from the fence
        for (id, _) in self.host.stations() {
            if !self.fence.holds(&id) {
                self.release_locally(&id);
            }
        }
        self.host
            .set_deadline(self.renewed.map(|t| t + self.settings.lease));
        self.balance();
    }

    fn balance(&mut self) {
        let me = self.fence.instance().to_string();
        let mut live = match self.peers.lock() {
            Ok(p) => p.live.clone(),
            Err(_) => return,
        };
        live.insert(me.clone());
        let Ok(leases) = self.leases.leases() else {
            return;
        };
        let directory = Directory {
            owners: leases
                .iter()
                .filter(|l| l.expires_in > 0.0 && l.owner.as_ref().is_some_and(|o| *o != me))
                .map(|l| (l.station.clone(), l.dashboard.clone()))
                .collect(),
        };
        self.directory.send_if_modified(|d| {
            let changed = *d != directory;
            *d = directory;
            changed
        });
        // a few per interval: a joining instance gets its share within about 16 intervals
        let mut hand_over = (self.host.stations().len() / 16).max(1);
        for id in self.host.ids() {
            let prefers = preferred(&id, live.iter().map(String::as_str)) == Some(me.as_str());
            if self.host.station(&id).is_some() {
                if !prefers && hand_over > 0 {
                    self.hand_over(&id);
                    hand_over -= 1;
                }
                continue;
            }
            let lease = leases.iter().find(|l| l.station == id);
            let stalled = lease.is_some_and(|l| l.owner.is_some() && l.expires_in < 0.0);
            let mine = lease.is_some_and(|l| l.owner.as_deref() == Some(me.as_str()));
            // another instance's unexpired lease: nothing to ask the database for
            let held_elsewhere = lease.is_some_and(|l| l.owner.is_some() && l.expires_in >= 0.0);
            if !(prefers || stalled || mine) || (held_elsewhere && !mine) {
                continue;
            }
            match self.leases.acquire(&id, self.settings.lease) {
                Ok(Some(epoch)) => {
                    let _guard = self.runtime.enter();
                    match self.host.adopt(&id) {
                        Ok(()) => {
                            tracing::info!(station = %id, instance = %me, epoch, "station taken")
                        }
                        Err(e) => {
                            tracing::error!(station = %id, error = %e, "station not opened");
                            let _ = self.leases.release(&id);
                        }
                    }
                }
                Ok(None) => {}
                Err(e) => tracing::warn!(station = %id, error = %e, "lease not acquired"),
            }
        }
    }
}
