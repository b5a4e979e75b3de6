//! SQLite storage (embedded, WAL, `synchronous = FULL`: a commit survives a crash and a power
//! loss before the reply goes out).

use std::path::Path;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use rusqlite::{params, Connection, OptionalExtension};

mod accounts;
pub mod backup;
mod chain;
mod migrate;
mod patients;

use super::{
    AcceptedCycle, AlarmEvent, AuditEntry, CycleCommit, CycleJson, Effect, NewSession, Store,
    StoreError, StoredSession,
};
use crate::protocol::{
    from_wire_name, wire_name, CycleMetrics, CycleMsg, LearningState, TrajectoryMsg,
};

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS config_changes (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    station TEXT NOT NULL,
    at REAL NOT NULL,
    by TEXT NOT NULL,
    config TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS state_changes (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    station TEXT NOT NULL,
    at REAL NOT NULL,
    by TEXT NOT NULL,
    state TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS sessions (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    station TEXT NOT NULL,
    patient TEXT NOT NULL,
    started_at REAL NOT NULL,
    active INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS cycles (
    session INTEGER NOT NULL REFERENCES sessions(id),
    cycle INTEGER NOT NULL,
    at REAL NOT NULL,
    payload TEXT NOT NULL,
    learned INTEGER NOT NULL,
    flag TEXT,
    metrics TEXT NOT NULL,
    PRIMARY KEY (session, cycle)
);
CREATE TABLE IF NOT EXISTS alarm_log (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    station TEXT NOT NULL,
    alarm INTEGER NOT NULL,
    at REAL NOT NULL,
    change TEXT NOT NULL,
    payload TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS alarm_log_station ON alarm_log (station, id);
CREATE TRIGGER IF NOT EXISTS alarm_log_no_update BEFORE UPDATE ON alarm_log
BEGIN SELECT RAISE(ABORT, 'the alarm log is append-only'); END;
CREATE TRIGGER IF NOT EXISTS alarm_log_no_delete BEFORE DELETE ON alarm_log
BEGIN SELECT RAISE(ABORT, 'the alarm log is append-only'); END;
CREATE TABLE IF NOT EXISTS robot_bindings (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    station TEXT NOT NULL,
    at REAL NOT NULL,
    by TEXT NOT NULL,
    robot TEXT
);
CREATE TABLE IF NOT EXISTS overrides (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    station TEXT NOT NULL,
    at REAL NOT NULL,
    overrides TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS audit (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    at REAL NOT NULL,
    user TEXT NOT NULL,
    station TEXT NOT NULL,
    action TEXT NOT NULL,
    old TEXT NOT NULL,
    new TEXT NOT NULL
);
CREATE TRIGGER IF NOT EXISTS audit_no_update BEFORE UPDATE ON audit
BEGIN SELECT RAISE(ABORT, 'the audit trail is append-only'); END;
CREATE TRIGGER IF NOT EXISTS audit_no_delete BEFORE DELETE ON audit
BEGIN SELECT RAISE(ABORT, 'the audit trail is append-only'); END;
CREATE TABLE IF NOT EXISTS superseded (
    session INTEGER NOT NULL REFERENCES sessions(id),
    cycle INTEGER NOT NULL,
    at REAL NOT NULL,
    payload TEXT NOT NULL,
    PRIMARY KEY (session, cycle)
);
CREATE TABLE IF NOT EXISTS trajectories (
    session INTEGER NOT NULL REFERENCES sessions(id),
    cycle INTEGER NOT NULL,
    at REAL NOT NULL,
    payload TEXT NOT NULL,
    PRIMARY KEY (session, cycle)
);
";

/// A connection to the service database (shared by the stations through
/// [`super::SharedStore`]).
pub struct SqliteStore {
    conn: Connection,
}

fn err(e: impl std::fmt::Display) -> StoreError {
    StoreError(e.to_string())
}

/// `sql` with `params`, its statement prepared once per connection (the per-cycle inserts).
fn execute_cached(
    tx: &Connection,
    sql: &str,
    params: impl rusqlite::Params,
) -> rusqlite::Result<usize> {
    tx.prepare_cached(sql)?.execute(params)
}

/// Runs `f` inside a savepoint of `tx`: its writes stay if it succeeds and are undone if it
/// fails (the statements are prepared once per connection, as the cycle inserts are).
fn in_savepoint(
    tx: &Connection,
    f: impl FnOnce(&Connection) -> Result<(), StoreError>,
) -> Result<(), StoreError> {
    execute_cached(tx, "SAVEPOINT cycle", []).map_err(err)?;
    match f(tx) {
        Ok(()) => execute_cached(tx, "RELEASE cycle", [])
            .map(|_| ())
            .map_err(err),
        Err(e) => {
            let _ = execute_cached(tx, "ROLLBACK TO cycle", []);
            let _ = execute_cached(tx, "RELEASE cycle", []);
            Err(e)
        }
    }
}

/// Appends an audit entry inside `tx`, linked into its station's chain (the clinic's chain
/// for an entry of no station).
fn insert_audit(tx: &Connection, a: &AuditEntry) -> Result<(), StoreError> {
    let at = now();
    let action = a.action.as_str();
    let content = super::chain::audit_content(at, &a.user, &a.station, &action, &a.old, &a.new);
    let l = chain::append(tx, &a.station, &content)?;
    execute_cached(
        tx,
        "INSERT INTO audit (at, user, station, action, old, new, chain_seq, chain_prev, hash)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
        params![at, a.user, a.station, action, a.old, a.new, l.seq, l.prev, l.hash],
    )
    .map(|_| ())
    .map_err(err)
}

fn insert_trajectory(tx: &Connection, session: i64, t: &TrajectoryMsg) -> Result<(), StoreError> {
    execute_cached(
        tx,
        "INSERT OR REPLACE INTO trajectories (session, cycle, at, payload) VALUES (?1, ?2, ?3, ?4)",
        params![
            session,
            t.cycle as i64,
            now(),
            serde_json::to_string(t).map_err(err)?
        ],
    )
    .map(|_| ())
    .map_err(err)
}

/// The rows of one accepted cycle: the cycle, the trajectory issued after it, its alarm events.
fn insert_cycle(
    tx: &Connection,
    session: i64,
    cycle: &AcceptedCycle,
    next: &TrajectoryMsg,
    alarms: &[AlarmEvent],
    json: &CycleJson,
) -> Result<(), StoreError> {
    let at = now();
    let number = cycle.msg.cycle as i64;
    let content = json.chain_content(session, cycle, at);
    // the chain of the station the trajectory is for: the session's
    let l = chain::append(tx, &next.station, &content)?;
    execute_cached(
        tx,
        "INSERT INTO cycles (session, cycle, at, payload, learned, flag, metrics,
                             chain_seq, chain_prev, hash)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
        params![
            session,
            number,
            at,
            json.cycle,
            cycle.learned,
            cycle.flag,
            json.metrics,
            l.seq,
            l.prev,
            l.hash,
        ],
    )
    .map_err(err)?;
    execute_cached(
        tx,
        "INSERT INTO trajectories (session, cycle, at, payload) VALUES (?1, ?2, ?3, ?4)",
        params![session, next.cycle as i64, now(), json.next],
    )
    .map_err(err)?;
    for e in alarms {
        insert_alarm(tx, e)?;
    }
    Ok(())
}

fn insert_alarm(tx: &Connection, e: &AlarmEvent) -> Result<(), StoreError> {
    let change = match e.change {
        super::AlarmChange::Raised { .. } => "raised",
        super::AlarmChange::Ended { .. } => "ended",
        super::AlarmChange::Acknowledged { .. } => "acknowledged",
    };
    execute_cached(
        tx,
        "INSERT INTO alarm_log (station, alarm, at, change, payload) VALUES (?1, ?2, ?3, ?4, ?5)",
        params![
            e.station,
            e.alarm as i64,
            e.at,
            change,
            serde_json::to_string(&e.change).map_err(err)?
        ],
    )
    .map(|_| ())
    .map_err(err)
}

fn insert_session(
    tx: &Connection,
    station: &str,
    start: &NewSession<'_>,
) -> Result<i64, StoreError> {
    end_sessions(tx, station)?;
    tx.execute(
        "INSERT INTO sessions (station, patient, started_at, active, prescription, carried_from) \
         VALUES (?1, ?2, ?3, 1, ?4, ?5)",
        params![
            station,
            start.patient,
            now(),
            start.prescription,
            start.carried_from
        ],
    )
    .map_err(err)?;
    let first = start.first;
    let id = tx.last_insert_rowid();
    insert_trajectory(tx, id, first)?;
    Ok(id)
}

/// Ends the active session of `station`, if any.
fn end_sessions(tx: &Connection, station: &str) -> Result<(), StoreError> {
    tx.execute(
        "UPDATE sessions SET active = 0, ended_at = ?2 WHERE station = ?1 AND active = 1",
        params![station, now()],
    )
    .map(|_| ())
    .map_err(err)
}

/// The accepted cycles of session `id`, in order.
fn session_cycles(conn: &Connection, id: i64) -> Result<Vec<AcceptedCycle>, StoreError> {
    let mut stmt = conn
        .prepare(
            "SELECT payload, learned, flag, metrics FROM cycles WHERE session = ?1 ORDER BY cycle",
        )
        .map_err(err)?;
    let rows = stmt
        .query_map(params![id], |r| {
            Ok((
                r.get::<_, String>(0)?,
                r.get::<_, bool>(1)?,
                r.get::<_, Option<String>>(2)?,
                r.get::<_, String>(3)?,
            ))
        })
        .map_err(err)?;
    let mut cycles = Vec::new();
    for row in rows {
        let (payload, learned, flag, metrics) = row.map_err(err)?;
        cycles.push(AcceptedCycle {
            msg: serde_json::from_str::<CycleMsg>(&payload).map_err(err)?,
            learned,
            flag,
            metrics: serde_json::from_str::<CycleMetrics>(&metrics).map_err(err)?,
        });
    }
    Ok(cycles)
}

/// The trajectories issued in session `id` for the aborted ones of `cycles`, in order.
fn issued_for_aborted(
    conn: &Connection,
    id: i64,
    cycles: &[AcceptedCycle],
) -> Result<Vec<TrajectoryMsg>, StoreError> {
    let mut issued = Vec::new();
    for c in cycles.iter().filter(|c| c.msg.aborted) {
        let payload: String = conn
            .query_row(
                "SELECT payload FROM trajectories WHERE session = ?1 AND cycle = ?2",
                params![id, c.msg.cycle as i64],
                |r| r.get(0),
            )
            .map_err(err)?;
        issued.push(serde_json::from_str(&payload).map_err(err)?);
    }
    Ok(issued)
}

/// A stored snake_case name read back as its enum; an unknown name is a storage error.
fn named<T: for<'de> serde::Deserialize<'de>>(column: usize, text: String) -> rusqlite::Result<T> {
    from_wire_name(&text).ok_or_else(|| {
        rusqlite::Error::FromSqlConversionFailure(
            column,
            rusqlite::types::Type::Text,
            format!("unknown name {text:?}").into(),
        )
    })
}

/// Applies `effects` on `station`, made by `by`, inside `tx`; the id of a session started by
/// [`Effect::NewSession`].
fn apply_effects(
    tx: &Connection,
    station: &str,
    by: &str,
    effects: &[Effect<'_>],
) -> Result<Option<i64>, StoreError> {
    let mut session = None;
    for effect in effects {
        match *effect {
            Effect::State(state) => {
                tx.execute(
                    "INSERT INTO state_changes (station, at, by, state) VALUES (?1, ?2, ?3, ?4)",
                    params![station, now(), by, wire_name(&state)],
                )
                .map_err(err)?;
            }
            Effect::Overrides(json) => {
                tx.execute(
                    "INSERT INTO overrides (station, at, overrides) VALUES (?1, ?2, ?3)",
                    params![station, now(), json],
                )
                .map_err(err)?;
            }
            Effect::Reissue(id, t) => insert_trajectory(tx, id, t)?,
            Effect::Alarm(e) => insert_alarm(tx, e)?,
            Effect::Binding(robot) => {
                tx.execute(
                    "INSERT INTO robot_bindings (station, at, by, robot) VALUES (?1, ?2, ?3, ?4)",
                    params![station, now(), by, robot],
                )
                .map_err(err)?;
            }
            Effect::Supersede(id, t) => {
                tx.execute(
                    "INSERT OR REPLACE INTO superseded (session, cycle, at, payload)
                     VALUES (?1, ?2, ?3, ?4)",
                    params![
                        id,
                        t.cycle as i64,
                        now(),
                        serde_json::to_string(t).map_err(err)?
                    ],
                )
                .map_err(err)?;
            }
            Effect::NewSession(ref start) => {
                session = Some(insert_session(tx, station, start)?);
            }
            Effect::EndSession => end_sessions(tx, station)?,
        }
    }
    Ok(session)
}

/// Applies `effects` and appends `audit` inside `tx`; the id of a session started by
/// [`Effect::NewSession`].
fn apply_action(
    tx: &Connection,
    audit: &AuditEntry,
    effects: &[Effect<'_>],
) -> Result<Option<i64>, StoreError> {
    let session = apply_effects(tx, &audit.station, &audit.user, effects)?;
    insert_audit(tx, audit)?;
    Ok(session)
}

fn now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

impl SqliteStore {
    /// Opens (creating if needed) the database at `path`.
    pub fn open(path: &Path) -> Result<Self, StoreError> {
        if let Some(dir) = path.parent() {
            if !dir.as_os_str().is_empty() {
                std::fs::create_dir_all(dir).map_err(err)?;
            }
        }
        let conn = Connection::open(path).map_err(err)?;
        conn.busy_timeout(Duration::from_secs(10)).map_err(err)?;
        conn.pragma_update(None, "journal_mode", "WAL")
            .map_err(err)?;
        conn.pragma_update(None, "synchronous", "FULL")
            .map_err(err)?;
        conn.pragma_update(None, "foreign_keys", "ON")
            .map_err(err)?;
        conn.execute_batch(SCHEMA).map_err(err)?;
        conn.execute_batch(accounts::SCHEMA).map_err(err)?;
        migrate::migrate(&conn)?;
        Ok(Self { conn })
    }
}

impl Store for SqliteStore {
    fn config(&mut self, station: &str) -> Result<Option<String>, StoreError> {
        self.conn
            .query_row(
                "SELECT config FROM config_changes WHERE station = ?1 ORDER BY id DESC LIMIT 1",
                params![station],
                |r| r.get(0),
            )
            .optional()
            .map_err(err)
    }

    fn record_config(&mut self, station: &str, config: &str, by: &str) -> Result<(), StoreError> {
        self.conn
            .execute(
                "INSERT INTO config_changes (station, at, by, config) VALUES (?1, ?2, ?3, ?4)",
                params![station, now(), by, config],
            )
            .map(|_| ())
            .map_err(err)
    }

    fn state(&mut self, station: &str) -> Result<Option<LearningState>, StoreError> {
        self.conn
            .query_row(
                "SELECT state FROM state_changes WHERE station = ?1 ORDER BY id DESC LIMIT 1",
                params![station],
                |r| named(0, r.get(0)?),
            )
            .optional()
            .map_err(err)
    }

    fn overrides(&mut self, station: &str) -> Result<Option<String>, StoreError> {
        self.conn
            .query_row(
                "SELECT overrides FROM overrides WHERE station = ?1 ORDER BY id DESC LIMIT 1",
                params![station],
                |r| r.get(0),
            )
            .optional()
            .map_err(err)
    }

    fn record_action(
        &mut self,
        audit: &AuditEntry,
        effects: &[Effect<'_>],
    ) -> Result<Option<i64>, StoreError> {
        let tx = self.conn.transaction().map_err(err)?;
        let session = apply_action(&tx, audit, effects)?;
        tx.commit().map_err(err)?;
        Ok(session)
    }

    fn audit_trail(&mut self, station: Option<&str>) -> Result<Vec<AuditEntry>, StoreError> {
        let mut stmt = self
            .conn
            .prepare(
                "SELECT at, user, station, action, old, new FROM audit
                 WHERE ?1 IS NULL OR station = ?1 ORDER BY id",
            )
            .map_err(err)?;
        let rows = stmt
            .query_map(params![station], |r| {
                Ok(AuditEntry {
                    at: r.get(0)?,
                    user: r.get(1)?,
                    station: r.get(2)?,
                    action: named(3, r.get(3)?)?,
                    old: r.get(4)?,
                    new: r.get(5)?,
                })
            })
            .map_err(err)?;
        rows.collect::<Result<_, _>>().map_err(err)
    }

    fn chain_rows(
        &mut self,
        chain: Option<&str>,
    ) -> Result<(Vec<super::chain::ChainRow>, Vec<super::chain::ChainHead>), StoreError> {
        chain::rows(&self.conn, chain)
    }

    fn active_session(&mut self, station: &str) -> Result<Option<StoredSession>, StoreError> {
        let found: Option<(i64, String)> = self
            .conn
            .query_row(
                "SELECT id, patient FROM sessions WHERE station = ?1 AND active = 1 ORDER BY id DESC LIMIT 1",
                params![station],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .optional()
            .map_err(err)?;
        let Some((id, patient)) = found else {
            return Ok(None);
        };
        let cycles = session_cycles(&self.conn, id)?;
        let payload: String = self
            .conn
            .query_row(
                "SELECT payload FROM trajectories WHERE session = ?1 ORDER BY cycle DESC LIMIT 1",
                params![id],
                |r| r.get(0),
            )
            .map_err(err)?;
        let trajectory: TrajectoryMsg = serde_json::from_str(&payload).map_err(err)?;
        let superseded: Option<String> = self
            .conn
            .query_row(
                "SELECT payload FROM superseded WHERE session = ?1 AND cycle = ?2",
                params![id, trajectory.cycle as i64],
                |r| r.get(0),
            )
            .optional()
            .map_err(err)?;
        let issued_for_aborted = issued_for_aborted(&self.conn, id, &cycles)?;
        let (prescription, carried_from): (Option<String>, Option<i64>) = self
            .conn
            .query_row(
                "SELECT prescription, carried_from FROM sessions WHERE id = ?1",
                params![id],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .map_err(err)?;
        let carried = match carried_from {
            // every learned cycle it carried over; the learner keeps what it needs
            Some(from) => patients::carryover_of(&self.conn, from, usize::MAX)?,
            None => None,
        };
        Ok(Some(StoredSession {
            id,
            patient,
            cycles,
            trajectory,
            issued_for_aborted,
            prescription,
            carried,
            superseded: superseded
                .map(|p| serde_json::from_str(&p))
                .transpose()
                .map_err(err)?,
        }))
    }

    fn has_sessions(&mut self, station: &str) -> Result<bool, StoreError> {
        self.conn
            .query_row(
                "SELECT EXISTS (SELECT 1 FROM sessions WHERE station = ?1)",
                params![station],
                |r| r.get(0),
            )
            .map_err(err)
    }

    fn start_session(&mut self, station: &str, start: &NewSession<'_>) -> Result<i64, StoreError> {
        let tx = self.conn.transaction().map_err(err)?;
        let id = insert_session(&tx, station, start)?;
        tx.commit().map_err(err)?;
        Ok(id)
    }

    fn reissue(&mut self, session: i64, trajectory: &TrajectoryMsg) -> Result<(), StoreError> {
        insert_trajectory(&self.conn, session, trajectory)
    }

    fn commit_cycle(
        &mut self,
        session: i64,
        cycle: &AcceptedCycle,
        next: &TrajectoryMsg,
        alarms: &[AlarmEvent],
        action: Option<(&AuditEntry, &[Effect<'_>])>,
    ) -> Result<(), StoreError> {
        let json = CycleJson::encode(cycle, next)?;
        let tx = self.conn.transaction().map_err(err)?;
        insert_cycle(&tx, session, cycle, next, alarms, &json)?;
        if let Some((audit, effects)) = action {
            apply_action(&tx, audit, effects)?;
        }
        tx.commit().map_err(err)
    }

    /// One transaction (one log flush) for the whole batch; each cycle in a savepoint of its
    /// own, so that one that fails leaves the others in. If the transaction fails to commit,
    /// every cycle fails.
    fn commit_cycles(&mut self, batch: &[&CycleCommit]) -> Vec<Result<(), StoreError>> {
        let tx = match self.conn.transaction() {
            Ok(tx) => tx,
            Err(e) => return batch.iter().map(|_| Err(err(&e))).collect(),
        };
        let results: Vec<_> = match batch {
            // alone in its transaction: it fails with it
            [c] => vec![insert_cycle(
                &tx,
                c.session(),
                c.cycle(),
                c.next(),
                c.alarms(),
                c.json(),
            )],
            _ => batch
                .iter()
                .map(|c| {
                    in_savepoint(&tx, |sp| {
                        insert_cycle(sp, c.session(), c.cycle(), c.next(), c.alarms(), c.json())
                    })
                })
                .collect(),
        };
        if results.iter().all(Result::is_err) {
            // nothing to keep (a lone cycle that failed may have written part of its rows)
            return results;
        }
        match tx.commit() {
            Ok(()) => results,
            Err(e) => batch.iter().map(|_| Err(err(&e))).collect(),
        }
    }

    fn record_system(&mut self, station: &str, effects: &[Effect<'_>]) -> Result<(), StoreError> {
        let tx = self.conn.transaction().map_err(err)?;
        apply_effects(&tx, station, "system", effects)?;
        tx.commit().map_err(err)
    }

    fn robot_binding(&mut self, station: &str) -> Result<Option<String>, StoreError> {
        self.conn
            .query_row(
                "SELECT robot FROM robot_bindings WHERE station = ?1 ORDER BY id DESC LIMIT 1",
                params![station],
                |r| r.get::<_, Option<String>>(0),
            )
            .optional()
            .map(Option::flatten)
            .map_err(err)
    }

    fn alarm_log(&mut self, station: &str) -> Result<Vec<AlarmEvent>, StoreError> {
        let mut stmt = self
            .conn
            .prepare("SELECT alarm, at, payload FROM alarm_log WHERE station = ?1 ORDER BY id")
            .map_err(err)?;
        let rows = stmt
            .query_map(params![station], |r| {
                Ok((
                    r.get::<_, i64>(0)?,
                    r.get::<_, f64>(1)?,
                    r.get::<_, String>(2)?,
                ))
            })
            .map_err(err)?;
        let mut log = Vec::new();
        for row in rows {
            let (alarm, at, payload) = row.map_err(err)?;
            log.push(AlarmEvent {
                station: station.to_string(),
                alarm: alarm as u64,
                at,
                change: serde_json::from_str(&payload).map_err(err)?,
            });
        }
        Ok(log)
    }
}
