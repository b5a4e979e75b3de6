//! Durable storage of stations behind one small interface.
//!
//! Every accepted cycle, every issued trajectory and every configuration change is committed
//! before the service replies.

mod sqlite;

pub use sqlite::SqliteStore;

use std::sync::{Arc, Mutex};

use thiserror::Error;

use crate::protocol::{CycleMetrics, CycleMsg, TrajectoryMsg};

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

/// The storage interface the station logic needs.
pub trait Store: Send {
    /// The latest stored configuration (JSON) of a station, if any.
    fn config(&mut self, station: &str) -> Result<Option<String>, StoreError>;
    /// Records a configuration change (JSON) with who made it.
    fn record_config(&mut self, station: &str, config: &str, by: &str) -> Result<(), StoreError>;
    /// The latest recorded learning state (`learning`, `paused`, `halted`), if any.
    fn state(&mut self, station: &str) -> Result<Option<String>, StoreError>;
    /// Records a learning-state change with who made it.
    fn record_state(&mut self, station: &str, state: &str, by: &str) -> Result<(), StoreError>;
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

impl<S: Store> SharedStore<S> {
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
    fn record_state(&mut self, station: &str, state: &str, by: &str) -> Result<(), StoreError> {
        self.with(|s| s.record_state(station, state, by))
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
