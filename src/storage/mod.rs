//! Durable storage of stations behind one small interface.
//!
//! Every accepted cycle, every issued trajectory and every configuration change is committed
//! before the service replies.

mod accounts;
mod sqlite;

pub use accounts::{AccountStore, LoginRecord, UserRecord};
pub use sqlite::SqliteStore;

use std::sync::{Arc, Mutex};

use thiserror::Error;

use crate::protocol::{AlarmMsg, CycleMetrics, CycleMsg, TrajectoryMsg};

/// A storage failure; the operation that met it changed nothing.
#[derive(Debug, Error)]
#[error("storage: {0}")]
pub struct StoreError(pub String);

/// An accepted cycle as stored.
#[derive(Debug, Clone, PartialEq)]
pub struct AcceptedCycle {
    /// What the robot submitted.
    pub msg: CycleMsg,
    /// Whether the learner used it.
    pub learned: bool,
    /// Why it was not learned from, if it was flagged.
    pub flag: Option<String>,
    /// Figures of the cycle.
    pub metrics: CycleMetrics,
    /// Alarms this cycle raised (stored with it).
    pub alarms: Vec<AlarmMsg>,
    /// Why this cycle halted the station, if it did (the halt is stored and audited with the
    /// cycle, as done by `system`).
    pub halt: Option<String>,
}

/// The active session of a station as stored.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredSession {
    /// Session id.
    pub id: i64,
    /// Accepted cycles in order.
    pub cycles: Vec<AcceptedCycle>,
    /// The last issued trajectory.
    pub trajectory: TrajectoryMsg,
}

/// One attributable action (who, when, on which station, old and new value), kept
/// append-only: the database refuses to change or delete an entry.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct AuditEntry {
    /// Unix time [s]; set by the store when the entry is written.
    pub at: f64,
    /// Account name, or `config-file` / `system` for changes not made by a person.
    pub user: String,
    /// Station id (empty for account actions).
    pub station: String,
    /// What was done: `pause`, `resume`, `halt`, `reset`, `law`, `limits`, `user_add`, ...
    pub action: String,
    /// Value before (JSON or text).
    pub old: String,
    /// Value after (JSON or text).
    pub new: String,
}

impl AuditEntry {
    /// An entry to be time-stamped by the store.
    pub fn new(user: &str, station: &str, action: &str, old: String, new: String) -> Self {
        Self {
            at: 0.0,
            user: user.into(),
            station: station.into(),
            action: action.into(),
            old,
            new,
        }
    }
}

/// What an audited action changes; written in one transaction with its audit entry.
#[derive(Debug, Clone, Copy)]
pub enum Effect<'a> {
    /// The learning state becomes `learning`, `paused` or `halted`.
    State(&'a str),
    /// The station's therapist overrides (JSON) replace the previous ones.
    Overrides(&'a str),
    /// The pending trajectory of a session is replaced.
    Reissue(i64, &'a TrajectoryMsg),
    /// A new session starts (ending the active one) with its first trajectory.
    NewSession {
        /// Patient pseudonym.
        patient: &'a str,
        /// First trajectory.
        first: &'a TrajectoryMsg,
    },
}

/// The storage interface the station logic needs.
pub trait Store: Send {
    /// The latest stored configuration (JSON) of a station, if any.
    fn config(&mut self, station: &str) -> Result<Option<String>, StoreError>;
    /// Records a configuration change (JSON) with who made it.
    fn record_config(&mut self, station: &str, config: &str, by: &str) -> Result<(), StoreError>;
    /// The latest recorded learning state (`learning`, `paused`, `halted`), if any.
    fn state(&mut self, station: &str) -> Result<Option<String>, StoreError>;
    /// The latest therapist overrides (JSON), if any.
    fn overrides(&mut self, station: &str) -> Result<Option<String>, StoreError>;
    /// Applies `effects` and appends `audit`, all or nothing. Returns the id of a session
    /// started by [`Effect::NewSession`].
    fn record_action(
        &mut self,
        audit: &AuditEntry,
        effects: &[Effect<'_>],
    ) -> Result<Option<i64>, StoreError>;
    /// Every alarm raised in a session, oldest first.
    fn alarms(&mut self, session: i64) -> Result<Vec<AlarmMsg>, StoreError>;
    /// The audit trail, oldest first; of one station, or all of it.
    fn audit_trail(&mut self, station: Option<&str>) -> Result<Vec<AuditEntry>, StoreError>;
    /// The active session, if any.
    fn active_session(&mut self, station: &str) -> Result<Option<StoredSession>, StoreError>;
    /// Starts a new session (ending any active one) with its first trajectory.
    fn start_session(
        &mut self,
        station: &str,
        patient: &str,
        first: &TrajectoryMsg,
    ) -> Result<i64, StoreError>;
    /// Replaces the pending trajectory of a session (after the limits changed under it).
    fn reissue(&mut self, session: i64, trajectory: &TrajectoryMsg) -> Result<(), StoreError>;
    /// Atomically stores an accepted cycle and the trajectory issued after it.
    fn commit_cycle(
        &mut self,
        session: i64,
        cycle: &AcceptedCycle,
        next: &TrajectoryMsg,
    ) -> Result<(), StoreError>;
}

/// One store shared by several stations: each call takes the lock, so writers queue in
/// order instead of colliding on SQLite's file lock (whose busy handler sleeps up to 100 ms).
pub struct SharedStore<S>(Arc<Mutex<S>>);

impl<S> Clone for SharedStore<S> {
    fn clone(&self) -> Self {
        Self(Arc::clone(&self.0))
    }
}

impl<S> SharedStore<S> {
    /// Shares `store`.
    pub fn new(store: S) -> Self {
        Self(Arc::new(Mutex::new(store)))
    }

    fn with<T>(&self, f: impl FnOnce(&mut S) -> Result<T, StoreError>) -> Result<T, StoreError> {
        let mut guard = self
            .0
            .lock()
            .map_err(|_| StoreError("store lock poisoned".into()))?;
        f(&mut guard)
    }
}

impl<S: Store> Store for SharedStore<S> {
    fn config(&mut self, station: &str) -> Result<Option<String>, StoreError> {
        self.with(|s| s.config(station))
    }
    fn record_config(&mut self, station: &str, config: &str, by: &str) -> Result<(), StoreError> {
        self.with(|s| s.record_config(station, config, by))
    }
    fn state(&mut self, station: &str) -> Result<Option<String>, StoreError> {
        self.with(|s| s.state(station))
    }
    fn overrides(&mut self, station: &str) -> Result<Option<String>, StoreError> {
        self.with(|s| s.overrides(station))
    }
    fn record_action(
        &mut self,
        audit: &AuditEntry,
        effects: &[Effect<'_>],
    ) -> Result<Option<i64>, StoreError> {
        self.with(|s| s.record_action(audit, effects))
    }
    fn audit_trail(&mut self, station: Option<&str>) -> Result<Vec<AuditEntry>, StoreError> {
        self.with(|s| s.audit_trail(station))
    }
    fn alarms(&mut self, session: i64) -> Result<Vec<AlarmMsg>, StoreError> {
        self.with(|s| s.alarms(session))
    }
    fn active_session(&mut self, station: &str) -> Result<Option<StoredSession>, StoreError> {
        self.with(|s| s.active_session(station))
    }
    fn start_session(
        &mut self,
        station: &str,
        patient: &str,
        first: &TrajectoryMsg,
    ) -> Result<i64, StoreError> {
        self.with(|s| s.start_session(station, patient, first))
    }
    fn reissue(&mut self, session: i64, trajectory: &TrajectoryMsg) -> Result<(), StoreError> {
        self.with(|s| s.reissue(session, trajectory))
    }
    fn commit_cycle(
        &mut self,
        session: i64,
        cycle: &AcceptedCycle,
        next: &TrajectoryMsg,
    ) -> Result<(), StoreError> {
        self.with(|s| s.commit_cycle(session, cycle, next))
    }
}

impl<S: AccountStore> AccountStore for SharedStore<S> {
    fn user(&mut self, name: &str) -> Result<Option<UserRecord>, StoreError> {
        self.with(|s| s.user(name))
    }
    fn users(&mut self) -> Result<Vec<UserRecord>, StoreError> {
        self.with(|s| s.users())
    }
    fn put_user(&mut self, user: &UserRecord, audit: &AuditEntry) -> Result<(), StoreError> {
        self.with(|s| s.put_user(user, audit))
    }
    fn delete_user(&mut self, name: &str, audit: &AuditEntry) -> Result<bool, StoreError> {
        self.with(|s| s.delete_user(name, audit))
    }
    fn put_login(&mut self, login: &LoginRecord) -> Result<(), StoreError> {
        self.with(|s| s.put_login(login))
    }
    fn login(&mut self, token_hash: &str) -> Result<Option<LoginRecord>, StoreError> {
        self.with(|s| s.login(token_hash))
    }
    fn delete_login(&mut self, token_hash: &str) -> Result<(), StoreError> {
        self.with(|s| s.delete_login(token_hash))
    }
}
