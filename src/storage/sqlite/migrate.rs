//! Schema versions (`PRAGMA user_version`). Version 0 is the schema of `SCHEMA` as the first
//! release wrote it; each migration brings a database one version up, in one transaction, so
//! a database written by any earlier version opens with all its history.

use rusqlite::Connection;

use super::err;
use crate::storage::StoreError;

/// The migrations, in order: entry `i` brings version `i` to `i + 1`.
const MIGRATIONS: &[&str] = &[
    // 1: patients and their prescriptions (issue #11); a session records the prescription it
    // runs, when it ended and the session its learning started from
    "CREATE TABLE patients (
        pseudonym TEXT PRIMARY KEY,
        created_at REAL NOT NULL,
        prescription TEXT NOT NULL
    );
    ALTER TABLE sessions ADD COLUMN prescription TEXT;
    ALTER TABLE sessions ADD COLUMN ended_at REAL;
    ALTER TABLE sessions ADD COLUMN carried_from INTEGER REFERENCES sessions(id);
    CREATE INDEX sessions_patient ON sessions (patient, id);",
    // 2: pseudonyms in their one canonical form, ASCII capitals (`station::canonical_pseudonym`,
    // issue #31); two patients whose pseudonyms differ only by case stop the migration (the
    // primary key), since which of them is whom is for the clinic to say
    "UPDATE patients SET pseudonym = upper(pseudonym);
    UPDATE sessions SET patient = upper(patient);",
    // 3: the tamper-evident record (`storage::chain`, issue #31): every audit entry and cycle
    // a link of its station's hash chain; the rows written before are chained by the
    // migration ([`super::chain::backfill`], with the audit trail's append-only triggers
    // lifted for it alone)
    "ALTER TABLE audit ADD COLUMN chain_seq INTEGER;
    ALTER TABLE audit ADD COLUMN chain_prev TEXT;
    ALTER TABLE audit ADD COLUMN hash TEXT;
    ALTER TABLE cycles ADD COLUMN chain_seq INTEGER;
    ALTER TABLE cycles ADD COLUMN chain_prev TEXT;
    ALTER TABLE cycles ADD COLUMN hash TEXT;
    CREATE TABLE chain_heads (
        chain TEXT PRIMARY KEY,
        seq INTEGER NOT NULL,
        hash TEXT NOT NULL
    );
    DROP TRIGGER audit_no_update;",
];

/// The schema version whose rows are chained by [`super::chain::backfill`] after its SQL.
const CHAINED: usize = 3;

/// What a failed migration most likely means, by the version it brings the database to.
fn hint(version: usize) -> &'static str {
    match version {
        2 => " (two patients' pseudonyms differ only by case: rename one in the database first)",
        _ => "",
    }
}

/// The audit trail's guard against UPDATE (the schema's own), put back after the backfill.
const AUDIT_NO_UPDATE: &str = "CREATE TRIGGER audit_no_update BEFORE UPDATE ON audit
BEGIN SELECT RAISE(ABORT, 'the audit trail is append-only'); END;";

/// The schema version this code writes.
pub const VERSION: usize = MIGRATIONS.len();

/// Brings `conn` to [`VERSION`]; refuses a database written by a newer version. Each step
/// reads the version inside its own write transaction, so two services opening the same
/// database migrate it once.
pub fn migrate(conn: &Connection) -> Result<(), StoreError> {
    loop {
        conn.execute_batch("BEGIN IMMEDIATE").map_err(err)?;
        let step = step(conn);
        let done = match step {
            Ok(done) => {
                conn.execute_batch("COMMIT").map_err(err)?;
                done
            }
            Err(e) => {
                let _ = conn.execute_batch("ROLLBACK");
                return Err(e);
            }
        };
        if done {
            return Ok(());
        }
    }
}

/// One migration inside the open transaction; `true` when the schema is current.
fn step(conn: &Connection) -> Result<bool, StoreError> {
    let version: i64 = conn
        .query_row("PRAGMA user_version", [], |r| r.get(0))
        .map_err(err)?;
    let version = usize::try_from(version).map_err(err)?;
    if version > VERSION {
        return Err(StoreError(format!(
            "the database has schema version {version}, newer than this version's {VERSION}"
        )));
    }
    let Some(sql) = MIGRATIONS.get(version) else {
        return Ok(true);
    };
    let chained = || {
        if version + 1 != CHAINED {
            return Ok(());
        }
        super::chain::backfill(conn)?;
        conn.execute_batch(AUDIT_NO_UPDATE)
            .map_err(|e| StoreError(e.to_string()))
    };
    conn.execute_batch(sql)
        .map_err(|e| StoreError(e.to_string()))
        .and_then(|()| chained())
        .and_then(|()| {
            conn.execute_batch(&format!("PRAGMA user_version = {};", version + 1))
                .map_err(|e| StoreError(e.to_string()))
        })
        .map_err(|e| {
            StoreError(format!(
                "migrating the schema to version {}: {e}{}",
                version + 1,
                hint(version + 1)
            ))
        })?;
    Ok(false)
}
