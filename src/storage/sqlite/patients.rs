//! [`PatientStore`] on SQLite: the `patients` table (schema version 1) and queries over the
//! sessions of a patient.

use rusqlite::{params, Connection, OptionalExtension};

use super::{err, insert_audit, issued_for_aborted, now, session_cycles, SqliteStore};
use crate::protocol::TrajectoryMsg;
use crate::storage::{
    AcceptedCycle, AuditEntry, Carryover, PatientRecord, PatientStore, SessionSummary, StoreError,
};

/// What session `id` learned: its last issued trajectory and its last `keep` learned cycles;
/// `None` when it learned nothing.
pub(super) fn carryover_of(
    conn: &Connection,
    id: i64,
    keep: usize,
) -> Result<Option<Carryover>, StoreError> {
    let cycles = session_cycles(conn, id)?;
    let mut learned: Vec<_> = cycles.into_iter().filter(|c| c.learned).collect();
    if learned.is_empty() {
        return Ok(None);
    }
    learned.drain(..learned.len().saturating_sub(keep));
    let issued = issued_for_aborted(conn, id, &learned)?;
    let payload: String = conn
        .query_row(
            "SELECT payload FROM trajectories WHERE session = ?1 ORDER BY cycle DESC LIMIT 1",
            params![id],
            |r| r.get(0),
        )
        .map_err(err)?;
    let last: TrajectoryMsg = serde_json::from_str(&payload).map_err(err)?;
    let prescription: Option<String> = conn
        .query_row(
            "SELECT prescription FROM sessions WHERE id = ?1",
            params![id],
            |r| r.get(0),
        )
        .map_err(err)?;
    Ok(Some(Carryover {
        session: id,
        prescription,
        last,
        learned,
        issued_for_aborted: issued,
    }))
}

impl PatientStore for SqliteStore {
    fn patients(&mut self) -> Result<Vec<PatientRecord>, StoreError> {
        let mut stmt = self
            .conn
            .prepare("SELECT pseudonym, created_at, prescription FROM patients ORDER BY pseudonym")
            .map_err(err)?;
        let rows = stmt
            .query_map([], |r| {
                Ok(PatientRecord {
                    pseudonym: r.get(0)?,
                    created_at: r.get(1)?,
                    prescription: r.get(2)?,
                })
            })
            .map_err(err)?;
        rows.collect::<Result<_, _>>().map_err(err)
    }

    fn patient(&mut self, pseudonym: &str) -> Result<Option<PatientRecord>, StoreError> {
        self.conn
            .query_row(
                "SELECT pseudonym, created_at, prescription FROM patients WHERE pseudonym = ?1",
                params![pseudonym],
                |r| {
                    Ok(PatientRecord {
                        pseudonym: r.get(0)?,
                        created_at: r.get(1)?,
                        prescription: r.get(2)?,
                    })
                },
            )
            .optional()
            .map_err(err)
    }

    fn put_patient(
        &mut self,
        record: &PatientRecord,
        audit: &AuditEntry,
    ) -> Result<(), StoreError> {
        let tx = self.conn.transaction().map_err(err)?;
        tx.execute(
            "INSERT INTO patients (pseudonym, created_at, prescription) VALUES (?1, ?2, ?3)
             ON CONFLICT (pseudonym) DO UPDATE SET prescription = excluded.prescription",
            params![record.pseudonym, now(), record.prescription],
        )
        .map_err(err)?;
        insert_audit(&tx, audit)?;
        tx.commit().map_err(err)
    }

    fn patient_sessions(&mut self, pseudonym: &str) -> Result<Vec<SessionSummary>, StoreError> {
        let mut stmt = self
            .conn
            .prepare(
                "SELECT id, station, started_at, ended_at, active, carried_from, prescription
                 FROM sessions WHERE patient = ?1 ORDER BY id",
            )
            .map_err(err)?;
        let rows: Vec<_> = stmt
            .query_map(params![pseudonym], |r| {
                Ok(SessionSummary {
                    id: r.get(0)?,
                    station: r.get(1)?,
                    started_at: r.get(2)?,
                    ended_at: r.get(3)?,
                    active: r.get(4)?,
                    carried_from: r.get(5)?,
                    prescription: r.get(6)?,
                    metrics: Vec::new(),
                })
            })
            .map_err(err)?
            .collect::<Result<_, _>>()
            .map_err(err)?;
        let mut sessions = rows;
        for s in &mut sessions {
            s.metrics = session_cycles(&self.conn, s.id)?
                .into_iter()
                .map(|c| c.metrics)
                .collect();
        }
        Ok(sessions)
    }

    fn cycles_of(&mut self, session: i64) -> Result<Vec<AcceptedCycle>, StoreError> {
        session_cycles(&self.conn, session)
    }

    fn carryover(&mut self, pseudonym: &str, keep: usize) -> Result<Option<Carryover>, StoreError> {
        let latest: Option<i64> = self
            .conn
            .query_row(
                "SELECT s.id FROM sessions s WHERE s.patient = ?1 AND EXISTS
                 (SELECT 1 FROM cycles c WHERE c.session = s.id AND c.learned = 1)
                 ORDER BY s.id DESC LIMIT 1",
                params![pseudonym],
                |r| r.get(0),
            )
            .optional()
            .map_err(err)?;
        match latest {
            Some(id) => carryover_of(&self.conn, id, keep),
            None => Ok(None),
        }
    }
}
