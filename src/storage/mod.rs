//! Durable storage behind small interfaces: [`Store`] (stations), [`AccountStore`]
//! (dashboard accounts), [`PatientStore`] (patients) and, for several instances sharing one
//! database, [`LeaseStore`] (station leases and fencing); [`Database`] is the first three.
//! Two backends: [`SqliteStore`] (embedded, the default) and [`PgStore`] (PostgreSQL, shared
//! by several instances); the composition root chooses.
//!
//! Every accepted cycle, every issued trajectory and every configuration change is committed
//! before the service replies.

mod accounts;
pub mod chain;
mod commit_queue;
mod lease;
mod patients;
mod postgres;
mod sqlite;

pub use self::postgres::{PgLeases, PgSettings, PgStore};
pub use accounts::{AccountStore, LoginRecord, Role, UserRecord};
pub use lease::{Fence, Lease, LeaseStore};
pub use patients::{Carryover, PatientRecord, PatientStore, SessionSummary};
pub use sqlite::{backup as sqlite_backup, SqliteStore};

use std::sync::{Arc, Mutex};

use thiserror::Error;

use commit_queue::CommitQueue;

use crate::protocol::{
    AlarmCode, AlarmPriority, CycleMetrics, CycleMsg, LearningState, TrajectoryMsg,
};

/// A storage failure; the operation that met it changed nothing.
#[derive(Debug, Clone, Error)]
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

/// One step in the life of a station's alarm (IEC 60601-1-8 style: raised, its condition
/// ended, acknowledged by a person), kept append-only: the station's alarms are the fold of
/// its log (`station::alarms`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AlarmEvent {
    /// Station id.
    pub station: String,
    /// The alarm's number within the station (1, 2, ...).
    pub alarm: u64,
    /// Unix time [s] of the step.
    pub at: f64,
    /// What happened.
    pub change: AlarmChange,
}

/// What happened to an alarm.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "change", rename_all = "snake_case")]
pub enum AlarmChange {
    /// The alarm condition was detected.
    Raised {
        /// Priority.
        priority: AlarmPriority,
        /// What it is about.
        code: AlarmCode,
        /// Detail.
        message: String,
        /// The cycle it refers to.
        cycle: u64,
        /// Whether its signal stays after the condition ends, until acknowledged.
        latched: bool,
    },
    /// The alarm condition is no longer present (found at `cycle`).
    Ended {
        /// The station's pending cycle when the end was found.
        cycle: u64,
    },
    /// A person acknowledged the alarm (an audited action).
    Acknowledged {
        /// Account name.
        by: String,
    },
}

/// The active session of a station as stored.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredSession {
    /// Session id.
    pub id: i64,
    /// Patient pseudonym.
    pub patient: String,
    /// Accepted cycles in order.
    pub cycles: Vec<AcceptedCycle>,
    /// The last issued trajectory.
    pub trajectory: TrajectoryMsg,
    /// The trajectory issued for the same (pending) cycle before a limits override replaced
    /// it, if any: the robot may be running it.
    pub superseded: Option<TrajectoryMsg>,
    /// The trajectories issued for the session's aborted cycles, in their order: what the
    /// learner completes them with (`law::CycleRecord::aborted`).
    pub issued_for_aborted: Vec<TrajectoryMsg>,
    /// The prescription it runs (JSON), `None` for a session of the configuration file.
    pub prescription: Option<String>,
    /// What the session it started from had learned (warm start), if any.
    pub carried: Option<Carryover>,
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
    /// What was done.
    pub action: AuditAction,
    /// Value before (JSON or text).
    pub old: String,
    /// Value after (JSON or text).
    pub new: String,
}

impl AuditEntry {
    /// An entry to be time-stamped by the store.
    pub fn new(user: &str, station: &str, action: AuditAction, old: String, new: String) -> Self {
        Self {
            at: 0.0,
            user: user.into(),
            station: station.into(),
            action,
            old,
            new,
        }
    }
}

/// What an audited action did; stored as its snake_case name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AuditAction {
    /// Learning paused.
    Pause,
    /// Learning resumed.
    Resume,
    /// Station halted (by a therapist, or by `system` on a measured-data alarm).
    Halt,
    /// New session from the first trajectory.
    Reset,
    /// Learning law switched.
    Law,
    /// An alarm acknowledged.
    Acknowledge,
    /// The station's robot released: it serves the next robot present.
    Release,
    /// The robot a station expects named (or cleared) by an admin.
    Robot,
    /// A command refused by the station (who tried what, and why it was refused); it
    /// changed nothing.
    Refused,
    /// Safety limits overridden.
    Limits,
    /// Account created or replaced.
    UserAdd,
    /// Account deleted.
    UserDelete,
    /// A session started for a patient on an idle station.
    SessionStart,
    /// The active session ended; the station is idle.
    SessionEnd,
    /// A patient registered, or its prescription changed.
    Prescription,
    /// A calibration cycle asked for (the next cycle calibrates again).
    Calibrate,
    /// The pending calibration cycle skipped: the session starts loaded.
    SkipCalibration,
    /// The rest between two sets ended early by a therapist.
    GoOn,
    /// A set added to the active session's prescription.
    AddSet,
}

impl AuditAction {
    /// The stable name stored and shown.
    pub fn as_str(self) -> String {
        crate::protocol::wire_name(&self)
    }
}

/// What an audited action changes; written in one transaction with its audit entry.
#[derive(Debug, Clone, Copy)]
pub enum Effect<'a> {
    /// The learning state becomes `learning`, `paused` or `halted` (never `converged`:
    /// that is a reading of the learning, not a state anybody sets).
    State(LearningState),
    /// The station's therapist overrides (JSON) replace the previous ones.
    Overrides(&'a str),
    /// The pending trajectory of a session is replaced.
    Reissue(i64, &'a TrajectoryMsg),
    /// The trajectory a reissue replaced is kept for its cycle (the robot may be running it).
    Supersede(i64, &'a TrajectoryMsg),
    /// An alarm event is appended (raised, ended, acknowledged).
    Alarm(&'a AlarmEvent),
    /// The station serves this robot from now on (`None`: nobody is bound).
    Binding(Option<&'a str>),
    /// A new session starts (ending the active one) with its first trajectory.
    NewSession(NewSession<'a>),
    /// The active session ends; the station is idle.
    EndSession,
}

/// A session to start.
#[derive(Debug, Clone, Copy)]
pub struct NewSession<'a> {
    /// Patient pseudonym.
    pub patient: &'a str,
    /// First trajectory.
    pub first: &'a TrajectoryMsg,
    /// The prescription it runs (JSON), `None` for a patient of the configuration file
    /// without one.
    pub prescription: Option<&'a str>,
    /// The session whose learning it starts from (warm start).
    pub carried_from: Option<i64>,
}

/// The storage interface the station logic needs.
pub trait Store: Send {
    /// The latest stored configuration (JSON) of a station, if any.
    fn config(&mut self, station: &str) -> Result<Option<String>, StoreError>;
    /// Records a configuration change (JSON) with who made it.
    fn record_config(&mut self, station: &str, config: &str, by: &str) -> Result<(), StoreError>;
    /// The latest recorded learning state (`learning`, `paused`, `halted`), if any.
    fn state(&mut self, station: &str) -> Result<Option<LearningState>, StoreError>;
    /// The latest therapist overrides (JSON), if any.
    fn overrides(&mut self, station: &str) -> Result<Option<String>, StoreError>;
    /// Applies `effects` and appends `audit`, all or nothing. Returns the id of a session
    /// started by [`Effect::NewSession`].
    fn record_action(
        &mut self,
        audit: &AuditEntry,
        effects: &[Effect<'_>],
    ) -> Result<Option<i64>, StoreError>;
    /// Applies `effects` the station makes by itself, not tied to a cycle or a person's
    /// action (alarm events, the robot binding), all or nothing; not audited.
    fn record_system(&mut self, station: &str, effects: &[Effect<'_>]) -> Result<(), StoreError>;
    /// The robot the station was last bound to, if any.
    fn robot_binding(&mut self, station: &str) -> Result<Option<String>, StoreError>;
    /// Every alarm event of a station, oldest first.
    fn alarm_log(&mut self, station: &str) -> Result<Vec<AlarmEvent>, StoreError>;
    /// The audit trail, oldest first; of one station, or all of it.
    fn audit_trail(&mut self, station: Option<&str>) -> Result<Vec<AuditEntry>, StoreError>;
    /// Every row of the hash chain `chain` (every chain: `None`) and the chains' heads, for
    /// [`chain::verify`].
    fn chain_rows(
        &mut self,
        chain: Option<&str>,
    ) -> Result<(Vec<chain::ChainRow>, Vec<chain::ChainHead>), StoreError>;
    /// The active session, if any.
    fn active_session(&mut self, station: &str) -> Result<Option<StoredSession>, StoreError>;
    /// Whether the station ever had a session.
    fn has_sessions(&mut self, station: &str) -> Result<bool, StoreError>;
    /// Starts a new session (ending any active one) with its first trajectory.
    fn start_session(&mut self, station: &str, start: &NewSession<'_>) -> Result<i64, StoreError>;
    /// Replaces the pending trajectory of a session (after the limits changed under it).
    fn reissue(&mut self, session: i64, trajectory: &TrajectoryMsg) -> Result<(), StoreError>;
    /// Atomically stores an accepted cycle, the trajectory issued after it, the alarm events
    /// it caused and, if given, an audited action taken with the cycle (its effects and
    /// entry, as [`Store::record_action`]).
    fn commit_cycle(
        &mut self,
        session: i64,
        cycle: &AcceptedCycle,
        next: &TrajectoryMsg,
        alarms: &[AlarmEvent],
        action: Option<(&AuditEntry, &[Effect<'_>])>,
    ) -> Result<(), StoreError>;
    /// Commits several stations' cycles together, each all or nothing on its own, and
    /// returns each one's result in order; every `Ok` is durable when this returns. The
    /// default commits them one by one; a backend may share one durable commit among them
    /// (a group commit: one log flush instead of one per cycle).
    fn commit_cycles(&mut self, batch: &[&CycleCommit]) -> Vec<Result<(), StoreError>> {
        batch
            .iter()
            .map(|c| self.commit_cycle(c.session, &c.cycle, &c.next, &c.alarms, None))
            .collect()
    }
}

/// One cycle to commit, owned: what [`Store::commit_cycle`] stores when no audited action
/// comes with it, queued for a group commit ([`SharedStore`]). Its rows' JSON is encoded when
/// it is made, by the station's own thread, so that the commit every station waits for only
/// writes. Read-only once made (the JSON cannot fall out of step with the fields).
#[derive(Debug, Clone, PartialEq)]
pub struct CycleCommit {
    session: i64,
    cycle: AcceptedCycle,
    next: TrajectoryMsg,
    alarms: Vec<AlarmEvent>,
    json: CycleJson,
}

impl CycleCommit {
    /// The commit of `cycle` in `session`, with the trajectory issued after it and the alarm
    /// events it caused.
    pub fn new(
        session: i64,
        cycle: AcceptedCycle,
        next: TrajectoryMsg,
        alarms: Vec<AlarmEvent>,
    ) -> Result<Self, StoreError> {
        let json = CycleJson::encode(&cycle, &next)?;
        Ok(Self {
            session,
            cycle,
            next,
            alarms,
            json,
        })
    }

    /// Session id.
    pub fn session(&self) -> i64 {
        self.session
    }

    /// The accepted cycle.
    pub fn cycle(&self) -> &AcceptedCycle {
        &self.cycle
    }

    /// The trajectory issued after it.
    pub fn next(&self) -> &TrajectoryMsg {
        &self.next
    }

    /// The alarm events it caused.
    pub fn alarms(&self) -> &[AlarmEvent] {
        &self.alarms
    }

    /// The JSON its rows hold.
    pub(crate) fn json(&self) -> &CycleJson {
        &self.json
    }
}

/// The JSON texts of a cycle's rows: the cycle as received, its metrics, and the trajectory
/// issued after it.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct CycleJson {
    /// The [`CycleMsg`].
    pub(crate) cycle: String,
    /// The [`CycleMetrics`].
    pub(crate) metrics: String,
    /// The [`TrajectoryMsg`] issued after it.
    pub(crate) next: String,
}

impl CycleJson {
    /// The hashed content of `cycle` of `session` stored at `at` as these columns
    /// ([`chain::cycle_content`]), the same on every backend.
    pub(crate) fn chain_content(&self, session: i64, cycle: &AcceptedCycle, at: f64) -> String {
        chain::cycle_content(
            session,
            cycle.msg.cycle as i64,
            at,
            &self.cycle,
            cycle.learned,
            cycle.flag.as_deref(),
            &self.metrics,
        )
    }

    /// Encodes the rows of `cycle` and of `next`.
    pub(crate) fn encode(cycle: &AcceptedCycle, next: &TrajectoryMsg) -> Result<Self, StoreError> {
        let json = |e: serde_json::Result<String>| e.map_err(|e| StoreError(e.to_string()));
        Ok(Self {
            cycle: json(serde_json::to_string(&cycle.msg))?,
            metrics: json(serde_json::to_string(&cycle.metrics))?,
            next: json(serde_json::to_string(next))?,
        })
    }
}

/// A whole database: the stations' store and the accounts' store in one backend.
pub trait Database: Store + AccountStore + PatientStore {}

impl<T: Store + AccountStore + PatientStore> Database for T {}

/// One database shared by every station and the dashboard: each call takes the lock, so
/// writers queue in order instead of colliding on the backend's own locks (SQLite's busy
/// handler sleeps up to 100 ms). The backend is chosen by the composition root.
///
/// Cycle commits are grouped (`commit_queue.rs`): a station's cycle joins a queue, and a
/// station that finds no commit being made commits every queued cycle with
/// [`Store::commit_cycles`] (one durable commit for all of them) and hands each its own
/// result. A caller returns only once the commit holding its cycle is durable, so "committed
/// before the reply" holds for every station; while one commit is flushed, the next batch
/// gathers.
#[derive(Clone)]
pub struct SharedStore {
    db: Arc<Mutex<dyn Database>>,
    queue: Arc<CommitQueue<CycleCommit>>,
    /// Told how long each cycle commit took (its wait for the batch included) and whether
    /// it went through.
    commit_timer: Option<CommitTimer>,
}

/// Told how long a cycle's commit took and whether it went through (the operator's meters).
pub type CommitTimer = Arc<dyn Fn(std::time::Duration, bool) + Send + Sync>;

impl SharedStore {
    /// Shares `store`.
    pub fn new(store: impl Database + 'static) -> Self {
        Self {
            db: Arc::new(Mutex::new(store)),
            queue: Arc::new(CommitQueue::default()),
            commit_timer: None,
        }
    }

    /// The same store, telling `timer` how long each cycle commit took and whether it went
    /// through.
    pub fn timed(mut self, timer: CommitTimer) -> Self {
        self.commit_timer = Some(timer);
        self
    }

    fn with<T>(
        &self,
        f: impl FnOnce(&mut dyn Database) -> Result<T, StoreError>,
    ) -> Result<T, StoreError> {
        let mut guard = self.db.lock().map_err(|_| poisoned())?;
        f(&mut *guard)
    }

    /// Commits `commit` with every other station's cycle queued by the time its turn comes.
    fn group_commit(&self, commit: CycleCommit) -> Result<(), StoreError> {
        self.queue.commit(commit, |batch| match self.db.lock() {
            Ok(mut db) => db.commit_cycles(batch),
            Err(_) => batch.iter().map(|_| Err(poisoned())).collect(),
        })
    }

    /// Runs the commit `f`, timed for the [`CommitTimer`].
    fn timed_commit(&self, f: impl FnOnce() -> Result<(), StoreError>) -> Result<(), StoreError> {
        let started = std::time::Instant::now();
        let done = f();
        if let Some(timer) = &self.commit_timer {
            timer(started.elapsed(), done.is_ok());
        }
        done
    }
}

fn poisoned() -> StoreError {
    StoreError("store lock poisoned".into())
}

impl Store for SharedStore {
    fn config(&mut self, station: &str) -> Result<Option<String>, StoreError> {
        self.with(|s| s.config(station))
    }
    fn record_config(&mut self, station: &str, config: &str, by: &str) -> Result<(), StoreError> {
        self.with(|s| s.record_config(station, config, by))
    }
    fn state(&mut self, station: &str) -> Result<Option<LearningState>, StoreError> {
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
    fn chain_rows(
        &mut self,
        chain: Option<&str>,
    ) -> Result<(Vec<chain::ChainRow>, Vec<chain::ChainHead>), StoreError> {
        self.with(|s| s.chain_rows(chain))
    }
    fn record_system(&mut self, station: &str, effects: &[Effect<'_>]) -> Result<(), StoreError> {
        self.with(|s| s.record_system(station, effects))
    }
    fn robot_binding(&mut self, station: &str) -> Result<Option<String>, StoreError> {
        self.with(|s| s.robot_binding(station))
    }
    fn alarm_log(&mut self, station: &str) -> Result<Vec<AlarmEvent>, StoreError> {
        self.with(|s| s.alarm_log(station))
    }
    fn active_session(&mut self, station: &str) -> Result<Option<StoredSession>, StoreError> {
        self.with(|s| s.active_session(station))
    }
    fn start_session(&mut self, station: &str, start: &NewSession<'_>) -> Result<i64, StoreError> {
        self.with(|s| s.start_session(station, start))
    }
    fn has_sessions(&mut self, station: &str) -> Result<bool, StoreError> {
        self.with(|s| s.has_sessions(station))
    }
    fn reissue(&mut self, session: i64, trajectory: &TrajectoryMsg) -> Result<(), StoreError> {
        self.with(|s| s.reissue(session, trajectory))
    }
    fn commit_cycle(
        &mut self,
        session: i64,
        cycle: &AcceptedCycle,
        next: &TrajectoryMsg,
        alarms: &[AlarmEvent],
        action: Option<(&AuditEntry, &[Effect<'_>])>,
    ) -> Result<(), StoreError> {
        self.timed_commit(|| match action {
            // an audited action with the cycle is rare (a halt on a hazard): on its own
            Some(action) => {
                self.with(|s| s.commit_cycle(session, cycle, next, alarms, Some(action)))
            }
            None => self.group_commit(CycleCommit::new(
                session,
                cycle.clone(),
                next.clone(),
                alarms.to_vec(),
            )?),
        })
    }
    fn commit_cycles(&mut self, batch: &[&CycleCommit]) -> Vec<Result<(), StoreError>> {
        match self.db.lock() {
            Ok(mut db) => db.commit_cycles(batch),
            Err(_) => batch.iter().map(|_| Err(poisoned())).collect(),
        }
    }
}

impl PatientStore for SharedStore {
    fn patients(&mut self) -> Result<Vec<PatientRecord>, StoreError> {
        self.with(|s| s.patients())
    }
    fn patient(&mut self, pseudonym: &str) -> Result<Option<PatientRecord>, StoreError> {
        self.with(|s| s.patient(pseudonym))
    }
    fn put_patient(
        &mut self,
        record: &PatientRecord,
        audit: &AuditEntry,
    ) -> Result<(), StoreError> {
        self.with(|s| s.put_patient(record, audit))
    }
    fn patient_sessions(&mut self, pseudonym: &str) -> Result<Vec<SessionSummary>, StoreError> {
        self.with(|s| s.patient_sessions(pseudonym))
    }
    fn carryover(&mut self, pseudonym: &str, keep: usize) -> Result<Option<Carryover>, StoreError> {
        self.with(|s| s.carryover(pseudonym, keep))
    }
    fn cycles_of(&mut self, session: i64) -> Result<Vec<AcceptedCycle>, StoreError> {
        self.with(|s| s.cycles_of(session))
    }
}

impl AccountStore for SharedStore {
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
    fn put_login_failure(
        &mut self,
        keys: &[&str],
        at: f64,
        forget_before: f64,
    ) -> Result<(), StoreError> {
        self.with(|s| s.put_login_failure(keys, at, forget_before))
    }
    fn login_failures(&mut self, since: f64) -> Result<Vec<(String, f64)>, StoreError> {
        self.with(|s| s.login_failures(since))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The audit actions and roles keep the names stored before they were types.
    #[test]
    fn actions_and_roles_keep_their_stored_names() {
        for (a, name) in [
            (AuditAction::Pause, "pause"),
            (AuditAction::Resume, "resume"),
            (AuditAction::Halt, "halt"),
            (AuditAction::Reset, "reset"),
            (AuditAction::Law, "law"),
            (AuditAction::Limits, "limits"),
            (AuditAction::Acknowledge, "acknowledge"),
            (AuditAction::Release, "release"),
            (AuditAction::Robot, "robot"),
            (AuditAction::Refused, "refused"),
            (AuditAction::UserAdd, "user_add"),
            (AuditAction::UserDelete, "user_delete"),
            (AuditAction::SessionStart, "session_start"),
            (AuditAction::SessionEnd, "session_end"),
            (AuditAction::Prescription, "prescription"),
            (AuditAction::Calibrate, "calibrate"),
            (AuditAction::SkipCalibration, "skip_calibration"),
            (AuditAction::GoOn, "go_on"),
            (AuditAction::AddSet, "add_set"),
        ] {
            assert_eq!(a.as_str(), name);
        }
        for (r, name) in [
            (Role::Viewer, "viewer"),
            (Role::Therapist, "therapist"),
            (Role::Admin, "admin"),
        ] {
            assert_eq!(r.as_str(), name);
            assert_eq!(Role::parse(name), Some(r));
            assert_eq!(crate::protocol::wire_name(&r), name, "serde agrees");
        }
    }
}
