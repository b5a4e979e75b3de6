//! Patients and what their sessions learned: the third small storage interface. The store
//! keeps a patient's prescription as the JSON it is given (the station logic reads it) and
//! answers what the patient's sessions hold; no rule lives here.

use super::{AcceptedCycle, AuditEntry, StoreError};
use crate::protocol::{CycleMetrics, TrajectoryMsg};

/// A patient as stored: a pseudonym, never a name.
#[derive(Debug, Clone, PartialEq)]
pub struct PatientRecord {
    /// Pseudonym (the rule of `station::StationSpec::patient`).
    pub pseudonym: String,
    /// Unix time [s] it was registered.
    pub created_at: f64,
    /// The prescription (JSON of `station::Prescription`).
    pub prescription: String,
}

/// One session of a patient, for the patient's page and progress.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionSummary {
    /// Session id.
    pub id: i64,
    /// The station it ran on.
    pub station: String,
    /// Unix time [s] it started ...
    pub started_at: f64,
    /// ... and ended (`None` while active, or for a session a newer version never ended).
    pub ended_at: Option<f64>,
    /// Whether it is the station's active session.
    pub active: bool,
    /// The session whose learning it started from (warm start), if any.
    pub carried_from: Option<i64>,
    /// The prescription it ran (JSON), `None` for sessions of the configuration file.
    pub prescription: Option<String>,
    /// Figures of its accepted cycles, in order.
    pub metrics: Vec<CycleMetrics>,
}

/// What a session learned, to start another one from: its last issued trajectory and its last
/// learned cycles.
#[derive(Debug, Clone, PartialEq)]
pub struct Carryover {
    /// The session it comes from.
    pub session: i64,
    /// The prescription that session ran (JSON), `None` for a session of the configuration.
    pub prescription: Option<String>,
    /// The last trajectory it issued (the input its learning arrived at).
    pub last: TrajectoryMsg,
    /// Its last learned cycles (at most the number asked for), oldest first ...
    pub learned: Vec<AcceptedCycle>,
    /// ... and the trajectories issued for those of them that were aborted, in order.
    pub issued_for_aborted: Vec<TrajectoryMsg>,
}

/// The patients' storage interface.
pub trait PatientStore: Send {
    /// Every patient, by pseudonym.
    fn patients(&mut self) -> Result<Vec<PatientRecord>, StoreError>;
    /// One patient.
    fn patient(&mut self, pseudonym: &str) -> Result<Option<PatientRecord>, StoreError>;
    /// Registers a patient or replaces its prescription (keeping its registration time), and
    /// appends `audit`, all or nothing.
    fn put_patient(&mut self, record: &PatientRecord, audit: &AuditEntry)
        -> Result<(), StoreError>;
    /// The patient's sessions, oldest first.
    fn patient_sessions(&mut self, pseudonym: &str) -> Result<Vec<SessionSummary>, StoreError>;
    /// Every accepted cycle of session `session`, in order (for export).
    fn cycles_of(&mut self, session: i64) -> Result<Vec<AcceptedCycle>, StoreError>;
    /// What the patient's latest session with a learned cycle learned (its last `keep`
    /// learned cycles), if any.
    fn carryover(&mut self, pseudonym: &str, keep: usize) -> Result<Option<Carryover>, StoreError>;
}
