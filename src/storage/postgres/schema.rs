//! The PostgreSQL schema and its versions. The service creates and migrates it: each
//! migration runs in one transaction under an advisory lock, so instances starting together
//! migrate a database once. The audit trail and the alarm log are append-only in the
//! database itself (triggers refuse UPDATE, DELETE and TRUNCATE).

use postgres::Client;

use super::err;
use crate::storage::StoreError;

/// The migrations, in order: entry `i` brings version `i` to `i + 1`. Version 1 is the
/// schema of SQLite's version 1 (`storage::sqlite`), plus the leases of several instances.
const MIGRATIONS: &[&str] = &[
    "
CREATE FUNCTION rehab_append_only() RETURNS trigger LANGUAGE plpgsql AS $$
BEGIN RAISE EXCEPTION 'the % is append-only', TG_ARGV[0]; END $$;
CREATE TABLE config_changes (
    id BIGSERIAL PRIMARY KEY,
    station TEXT NOT NULL,
    at DOUBLE PRECISION NOT NULL,
    by TEXT NOT NULL,
    config TEXT NOT NULL
);
CREATE INDEX config_changes_station ON config_changes (station, id);
CREATE TABLE state_changes (
    id BIGSERIAL PRIMARY KEY,
    station TEXT NOT NULL,
    at DOUBLE PRECISION NOT NULL,
    by TEXT NOT NULL,
    state TEXT NOT NULL
);
CREATE INDEX state_changes_station ON state_changes (station, id);
CREATE TABLE sessions (
    id BIGSERIAL PRIMARY KEY,
    station TEXT NOT NULL,
    patient TEXT NOT NULL,
    started_at DOUBLE PRECISION NOT NULL,
    active BOOLEAN NOT NULL,
    prescription TEXT,
    ended_at DOUBLE PRECISION,
    carried_from BIGINT REFERENCES sessions(id)
);
CREATE INDEX sessions_station ON sessions (station, active, id);
CREATE INDEX sessions_patient ON sessions (patient, id);
CREATE TABLE cycles (
    session BIGINT NOT NULL REFERENCES sessions(id),
    cycle BIGINT NOT NULL,
    at DOUBLE PRECISION NOT NULL,
    payload TEXT NOT NULL,
    learned BOOLEAN NOT NULL,
    flag TEXT,
    metrics TEXT NOT NULL,
    instance TEXT,
    epoch BIGINT,
    PRIMARY KEY (session, cycle)
);
CREATE TABLE alarm_log (
    id BIGSERIAL PRIMARY KEY,
    station TEXT NOT NULL,
    alarm BIGINT NOT NULL,
    at DOUBLE PRECISION NOT NULL,
    change TEXT NOT NULL,
    payload TEXT NOT NULL
);
CREATE INDEX alarm_log_station ON alarm_log (station, id);
CREATE TRIGGER alarm_log_append_only BEFORE UPDATE OR DELETE ON alarm_log
    FOR EACH ROW EXECUTE FUNCTION rehab_append_only('alarm log');
CREATE TRIGGER alarm_log_no_truncate BEFORE TRUNCATE ON alarm_log
    FOR EACH STATEMENT EXECUTE FUNCTION rehab_append_only('alarm log');
CREATE TABLE robot_bindings (
    id BIGSERIAL PRIMARY KEY,
    station TEXT NOT NULL,
    at DOUBLE PRECISION NOT NULL,
    by TEXT NOT NULL,
    robot TEXT
);
CREATE INDEX robot_bindings_station ON robot_bindings (station, id);
CREATE TABLE overrides (
    id BIGSERIAL PRIMARY KEY,
    station TEXT NOT NULL,
    at DOUBLE PRECISION NOT NULL,
    overrides TEXT NOT NULL
);
CREATE INDEX overrides_station ON overrides (station, id);
CREATE TABLE audit (
    id BIGSERIAL PRIMARY KEY,
    at DOUBLE PRECISION NOT NULL,
    actor TEXT NOT NULL,
    station TEXT NOT NULL,
    action TEXT NOT NULL,
    old TEXT NOT NULL,
    new TEXT NOT NULL
);
CREATE INDEX audit_station ON audit (station, id);
CREATE TRIGGER audit_append_only BEFORE UPDATE OR DELETE ON audit
    FOR EACH ROW EXECUTE FUNCTION rehab_append_only('audit trail');
CREATE TRIGGER audit_no_truncate BEFORE TRUNCATE ON audit
    FOR EACH STATEMENT EXECUTE FUNCTION rehab_append_only('audit trail');
CREATE TABLE superseded (
    session BIGINT NOT NULL REFERENCES sessions(id),
    cycle BIGINT NOT NULL,
    at DOUBLE PRECISION NOT NULL,
    payload TEXT NOT NULL,
    PRIMARY KEY (session, cycle)
);
CREATE TABLE trajectories (
    session BIGINT NOT NULL REFERENCES sessions(id),
    cycle BIGINT NOT NULL,
    at DOUBLE PRECISION NOT NULL,
    payload TEXT NOT NULL,
    PRIMARY KEY (session, cycle)
);
CREATE TABLE users (
    name TEXT PRIMARY KEY,
    role TEXT NOT NULL CHECK (role IN ('viewer', 'therapist', 'admin')),
    password_hash TEXT NOT NULL,
    changed_at DOUBLE PRECISION NOT NULL
);
CREATE TABLE login_failures (
    id BIGSERIAL PRIMARY KEY,
    key TEXT NOT NULL,
    at DOUBLE PRECISION NOT NULL
);
CREATE INDEX login_failures_at ON login_failures (at);
CREATE TABLE logins (
    token_hash TEXT PRIMARY KEY,
    account TEXT NOT NULL REFERENCES users(name) ON DELETE CASCADE,
    csrf TEXT NOT NULL,
    expires DOUBLE PRECISION NOT NULL
);
CREATE TABLE patients (
    pseudonym TEXT PRIMARY KEY,
    created_at DOUBLE PRECISION NOT NULL,
    prescription TEXT NOT NULL
);
CREATE TABLE leases (
    station TEXT PRIMARY KEY,
    owner TEXT,
    epoch BIGINT NOT NULL,
    expires_at DOUBLE PRECISION NOT NULL
);
CREATE TABLE layout (
    id INTEGER PRIMARY KEY CHECK (id = 1),
    layout TEXT NOT NULL,
    by TEXT NOT NULL,
    at DOUBLE PRECISION NOT NULL
);
",
    "
CREATE TABLE instances (
    instance TEXT PRIMARY KEY,
    dashboard TEXT,
    seen_at DOUBLE PRECISION NOT NULL
);
",
    // 3: pseudonyms in their one canonical form, ASCII capitals (SQLite's version 2)
    "
DO $$ BEGIN
    IF EXISTS (SELECT 1 FROM patients GROUP BY upper(pseudonym COLLATE \"C\") HAVING count(*) > 1) THEN
        RAISE EXCEPTION 'two patients'' pseudonyms differ only by case: rename one in the database first';
    END IF;
END $$;
UPDATE patients SET pseudonym = upper(pseudonym COLLATE \"C\");
UPDATE sessions SET patient = upper(patient COLLATE \"C\");
",
    // 4: the tamper-evident record (SQLite's version 3): the chain columns; the rows written
    // before are chained by the migration (`chain::backfill`, the audit trail's append-only
    // trigger disabled for it alone)
    "
ALTER TABLE audit ADD COLUMN chain_seq BIGINT, ADD COLUMN chain_prev TEXT, ADD COLUMN hash TEXT;
ALTER TABLE cycles ADD COLUMN chain_seq BIGINT, ADD COLUMN chain_prev TEXT, ADD COLUMN hash TEXT;
CREATE TABLE chain_heads (
    chain TEXT PRIMARY KEY,
    seq BIGINT NOT NULL,
    hash TEXT NOT NULL
);
",
];

/// The schema version whose rows are chained by `chain::backfill` after its SQL.
const CHAINED: usize = 4;

/// The schema version this code writes.
pub const VERSION: usize = MIGRATIONS.len();

/// Any fixed number: the advisory lock that serialises migrations.
const MIGRATION_LOCK: i64 = 0x7265_6861_625f_696c;

/// Brings the database of `client` to [`VERSION`]; refuses a database written by a newer
/// version.
pub fn migrate(client: &mut Client) -> Result<(), StoreError> {
    let mut tx = client.transaction().map_err(err)?;
    tx.execute("SELECT pg_advisory_xact_lock($1)", &[&MIGRATION_LOCK])
        .map_err(err)?;
    tx.batch_execute("CREATE TABLE IF NOT EXISTS schema_version (version INTEGER NOT NULL)")
        .map_err(err)?;
    let version: Option<i32> = tx
        .query_opt("SELECT version FROM schema_version", &[])
        .map_err(err)?
        .map(|r| r.get(0));
    let version = usize::try_from(version.unwrap_or(0)).map_err(err)?;
    if version > VERSION {
        return Err(StoreError(format!(
            "the database has schema version {version}, newer than this version's {VERSION}"
        )));
    }
    for (i, sql) in MIGRATIONS.iter().enumerate().skip(version) {
        let to = i + 1;
        let failed = |e: String| StoreError(format!("migrating the schema to version {to}: {e}"));
        tx.batch_execute(sql).map_err(|e| failed(e.to_string()))?;
        if to == CHAINED {
            tx.batch_execute("ALTER TABLE audit DISABLE TRIGGER audit_append_only")
                .map_err(|e| failed(e.to_string()))?;
            super::chain::backfill(&mut tx).map_err(|e| failed(e.0))?;
            tx.batch_execute("ALTER TABLE audit ENABLE TRIGGER audit_append_only")
                .map_err(|e| failed(e.to_string()))?;
        }
    }
    let current = i32::try_from(VERSION).map_err(err)?;
    tx.execute("DELETE FROM schema_version", &[]).map_err(err)?;
    tx.execute(
        "INSERT INTO schema_version (version) VALUES ($1)",
        &[&current],
    )
    .map_err(err)?;
    tx.commit().map_err(err)
}
