//! Backups of the SQLite database while the service runs (`rehab-ilc backup` and `restore`;
//! `docs/operator.md`, "Backups and restore"). The copy is SQLite's `VACUUM INTO`: one read
//! transaction on the live database, so the copy is the database as of one commit (every
//! cycle acknowledged before the backup began is in it; the service goes on committing
//! meanwhile, WAL readers do not block writers), written compact and checked before it is
//! called a backup.

use std::path::Path;

use rusqlite::{Connection, OpenFlags};

use crate::storage::StoreError;

/// What a backup holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BackupReport {
    /// Stored cycles, over every station.
    pub cycles: u64,
    /// Its schema version (`PRAGMA user_version`).
    pub schema: i64,
    /// Its size [bytes].
    pub bytes: u64,
}

fn err(what: &str, e: impl std::fmt::Display) -> StoreError {
    StoreError(format!("{what}: {e}"))
}

/// Copies the database at `database` to a new file `out` (refused if it exists) and checks
/// the copy ([`check`]).
pub fn backup(database: &Path, out: &Path) -> Result<BackupReport, StoreError> {
    if out.exists() {
        return Err(StoreError(format!(
            "{} exists; a backup never overwrites",
            out.display()
        )));
    }
    let source = Connection::open_with_flags(database, OpenFlags::SQLITE_OPEN_READ_WRITE)
        .map_err(|e| err(&database.display().to_string(), e))?;
    source
        .busy_timeout(std::time::Duration::from_secs(10))
        .map_err(|e| err("busy timeout", e))?;
    let target = out
        .to_str()
        .ok_or_else(|| StoreError(format!("{} is not UTF-8", out.display())))?;
    source
        .execute("VACUUM INTO ?1", [target])
        .map_err(|e| err("VACUUM INTO", e))?;
    check(out)
}

/// Opens a backup read-only and checks it: `PRAGMA integrity_check` is `ok` and it is a
/// rehab-ilc database (its tables of cycles and sessions are there).
pub fn check(file: &Path) -> Result<BackupReport, StoreError> {
    let conn = Connection::open_with_flags(file, OpenFlags::SQLITE_OPEN_READ_ONLY)
        .map_err(|e| err(&file.display().to_string(), e))?;
    let integrity: String = conn
        .query_row("PRAGMA integrity_check", [], |r| r.get(0))
        .map_err(|e| err("integrity_check", e))?;
    if integrity != "ok" {
        return Err(StoreError(format!(
            "{}: integrity_check: {integrity}",
            file.display()
        )));
    }
    let cycles: i64 = conn
        .query_row("SELECT COUNT(*) FROM cycles", [], |r| r.get(0))
        .map_err(|e| err(&format!("{} is no rehab-ilc database", file.display()), e))?;
    conn.query_row("SELECT COUNT(*) FROM sessions", [], |r| r.get::<_, i64>(0))
        .map_err(|e| err(&format!("{} is no rehab-ilc database", file.display()), e))?;
    let schema: i64 = conn
        .query_row("PRAGMA user_version", [], |r| r.get(0))
        .map_err(|e| err("user_version", e))?;
    let bytes = std::fs::metadata(file).map_err(|e| err("size", e))?.len();
    Ok(BackupReport {
        cycles: u64::try_from(cycles).unwrap_or(0),
        schema,
        bytes,
    })
}

/// Installs the backup `from` as the database `database`, with the service stopped: checks
/// it, copies it beside the database, removes the database's WAL and shared-memory files (a
/// WAL of the old database must never be replayed onto the new one), then renames the copy
/// into place. An existing database is replaced only with `replace`.
pub fn restore(from: &Path, database: &Path, replace: bool) -> Result<BackupReport, StoreError> {
    let report = check(from)?;
    if database.exists() && !replace {
        return Err(StoreError(format!(
            "{} exists: stop the service, then restore with --replace",
            database.display()
        )));
    }
    if let Some(dir) = database.parent() {
        std::fs::create_dir_all(dir).map_err(|e| err("data directory", e))?;
    }
    let staged = database.with_extension("sqlite.restoring");
    std::fs::copy(from, &staged).map_err(|e| err("copy", e))?;
    std::fs::File::open(&staged)
        .and_then(|f| f.sync_all())
        .map_err(|e| err("sync", e))?;
    for suffix in ["-wal", "-shm"] {
        let side = format!("{}{suffix}", database.display());
        match std::fs::remove_file(&side) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(err(&side, e)),
        }
    }
    std::fs::rename(&staged, database).map_err(|e| err("rename", e))?;
    Ok(report)
}
