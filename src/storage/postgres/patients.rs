//! [`PatientStore`] on PostgreSQL: the `patients` table and queries over the sessions of a
//! patient.

use postgres::GenericClient;

use super::PgStore;
use super::{col, err, insert_audit, issued_for_aborted, now, session_cycles, trajectory_of};
use crate::storage::{
    AcceptedCycle, AuditEntry, Carryover, PatientRecord, PatientStore, SessionSummary, StoreError,
};

/// What session `id` learned: its last issued trajectory and its last `keep` learned cycles;
/// `None` when it learned nothing.
pub(super) fn carryover_of(
    c: &mut impl GenericClient,
    id: i64,
    keep: usize,
) -> Result<Option<Carryover>, StoreError> {
    let mut learned: Vec<_> = session_cycles(c, id)?
        .into_iter()
        .filter(|c| c.learned)
        .collect();
    if learned.is_empty() {
        return Ok(None);
    }
    learned.drain(..learned.len().saturating_sub(keep));
    let issued = issued_for_aborted(c, id, &learned)?;
    let last = trajectory_of(c, id, None)?;
    let row = c
        .query_one("SELECT prescription FROM sessions WHERE id = $1", &[&id])
        .map_err(err)?;
    Ok(Some(Carryover {
        session: id,
        prescription: col(&row, 0)?,
        last,
        learned,
        issued_for_aborted: issued,
    }))
}

fn patient_row(r: &postgres::Row) -> Result<PatientRecord, StoreError> {
    Ok(PatientRecord {
        pseudonym: col(r, 0)?,
        created_at: col(r, 1)?,
        prescription: col(r, 2)?,
    })
}

impl PatientStore for PgStore {
    fn patients(&mut self) -> Result<Vec<PatientRecord>, StoreError> {
        self.run(|c, _| {
            c.query(
                "SELECT pseudonym, created_at, prescription FROM patients ORDER BY pseudonym",
                &[],
            )
            .map_err(err)?
            .iter()
            .map(patient_row)
            .collect()
        })
    }

    fn patient(&mut self, pseudonym: &str) -> Result<Option<PatientRecord>, StoreError> {
        self.run(|c, _| {
            c.query_opt(
                "SELECT pseudonym, created_at, prescription FROM patients WHERE pseudonym = $1",
                &[&pseudonym],
            )
            .map_err(err)?
            .map(|r| patient_row(&r))
            .transpose()
        })
    }

    fn put_patient(
        &mut self,
        record: &PatientRecord,
        audit: &AuditEntry,
    ) -> Result<(), StoreError> {
        self.transaction(|tx, _| {
            tx.execute(
                "INSERT INTO patients (pseudonym, created_at, prescription) VALUES ($1, $2, $3)
                 ON CONFLICT (pseudonym) DO UPDATE SET prescription = EXCLUDED.prescription",
                &[&record.pseudonym, &now(), &record.prescription],
            )
            .map_err(err)?;
            insert_audit(tx, audit)
        })
    }

    fn patient_sessions(&mut self, pseudonym: &str) -> Result<Vec<SessionSummary>, StoreError> {
        self.transaction(|tx, _| {
            let rows = tx
                .query(
                    "SELECT id, station, started_at, ended_at, active, carried_from, prescription
                     FROM sessions WHERE patient = $1 ORDER BY id",
                    &[&pseudonym],
                )
                .map_err(err)?;
            let mut sessions = Vec::with_capacity(rows.len());
            for r in &rows {
                let id: i64 = col(r, 0)?;
                sessions.push(SessionSummary {
                    id,
                    station: col(r, 1)?,
                    started_at: col(r, 2)?,
                    ended_at: col(r, 3)?,
                    active: col(r, 4)?,
                    carried_from: col(r, 5)?,
                    prescription: col(r, 6)?,
                    metrics: session_cycles(tx, id)?
                        .into_iter()
                        .map(|c| c.metrics)
                        .collect(),
                });
            }
            Ok(sessions)
        })
    }

    fn cycles_of(&mut self, session: i64) -> Result<Vec<AcceptedCycle>, StoreError> {
        self.run(|c, _| session_cycles(c, session))
    }

    fn carryover(&mut self, pseudonym: &str, keep: usize) -> Result<Option<Carryover>, StoreError> {
        self.transaction(|tx, _| {
            let latest = tx
                .query_opt(
                    "SELECT s.id FROM sessions s WHERE s.patient = $1 AND EXISTS
                     (SELECT 1 FROM cycles c WHERE c.session = s.id AND c.learned)
                     ORDER BY s.id DESC LIMIT 1",
                    &[&pseudonym],
                )
                .map_err(err)?;
            match latest {
                Some(r) => carryover_of(tx, col(&r, 0)?, keep),
                None => Ok(None),
            }
        })
    }
}
