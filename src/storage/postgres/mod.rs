//! PostgreSQL storage, for several service instances sharing one database (`deploy/ha.md`).
//! The same tables and guarantees as SQLite (`storage::sqlite`): a cycle and the trajectory
//! issued after it in one transaction, committed before the reply; the audit trail and alarm
//! log append-only in the database. With a [`Fence`] every write for a station first checks,
//! in its transaction, that this instance still holds the station's lease epoch
//! (`SELECT ... FOR SHARE`, so a takeover waits for the commit and then sees it).
//!
//! A lost connection is reopened by the next call: while the database is away every call
//! fails with a [`StoreError`] (nothing is acknowledged that was not committed), and the
//! stations recover when it returns.

mod accounts;
mod chain;
mod leases;
mod patients;
mod schema;

pub use leases::PgLeases;

use std::time::{Duration, SystemTime, UNIX_EPOCH};

use postgres::types::FromSql;
use postgres::{Client, GenericClient, NoTls, Row};

use super::{
    AcceptedCycle, AlarmChange, AlarmEvent, AuditEntry, CycleCommit, CycleJson, Effect, Fence,
    NewSession, Store, StoreError, StoredSession,
};
use crate::protocol::{
    from_wire_name, wire_name, CycleMetrics, CycleMsg, LearningState, TrajectoryMsg,
};

/// How to reach the database: a libpq-style connection string without a password
/// (`host=... port=... user=... dbname=...`) and the password, read by the composition root
/// from a file or the environment.
#[derive(Clone)]
pub struct PgSettings {
    /// The connection string.
    pub conninfo: String,
    /// The password, if the server asks for one.
    pub password: Option<String>,
}

impl std::fmt::Debug for PgSettings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PgSettings")
            .field("conninfo", &self.conninfo)
            .field("password", &self.password.as_ref().map(|_| "***"))
            .finish()
    }
}

impl PgSettings {
    /// The driver's configuration; refuses a connection string that carries a password.
    pub fn config(&self) -> Result<postgres::Config, StoreError> {
        let mut config: postgres::Config = self
            .conninfo
            .parse()
            .map_err(|e| StoreError(format!("postgres connection string: {e}")))?;
        if config.get_password().is_some() {
            return Err(StoreError(
                "postgres connection string: the password belongs in a file or the environment, \
                 never in the configuration"
                    .into(),
            ));
        }
        if let Some(p) = &self.password {
            config.password(p);
        }
        if config.get_connect_timeout().is_none() {
            config.connect_timeout(Duration::from_secs(3));
        }
        // a paused or partitioned instance must not hold locks the others wait for: the
        // server ends a transaction left idle, and no statement waits long for a lock
        let ours = "-c idle_in_transaction_session_timeout=1000 -c lock_timeout=2000 \
                    -c statement_timeout=10000";
        let options = match config.get_options() {
            Some(theirs) => format!("{theirs} {ours}"),
            None => ours.to_string(),
        };
        config.options(&options);
        config.keepalives(true);
        config.keepalives_idle(Duration::from_secs(5));
        config.application_name("rehab-ilc");
        Ok(config)
    }

    /// Opens a connection.
    pub fn connect(&self) -> Result<Client, StoreError> {
        self.config()?
            .connect(NoTls)
            .map_err(|e| StoreError(format!("postgres: cannot connect: {e}")))
    }
}

/// A connection that reopens itself: after an error that closed it, the next call
/// connects again (the store's and the lease keeper's).
struct Connection {
    settings: PgSettings,
    client: Option<Client>,
}

/// The synchronous client runs a runtime of its own, which may not be entered from an
/// asynchronous task: a connection dropped on one (the service's tasks, cancelled at shutdown,
/// hold the last store) closes its client on a thread of its own, else the process aborts.
impl Drop for Connection {
    fn drop(&mut self) {
        if let Some(client) = self.client.take() {
            if tokio::runtime::Handle::try_current().is_ok() {
                let _ = std::thread::Builder::new()
                    .name("pg-close".into())
                    .spawn(move || drop(client));
            }
        }
    }
}

impl Connection {
    fn open(settings: &PgSettings) -> Result<Self, StoreError> {
        Ok(Self {
            settings: settings.clone(),
            client: Some(settings.connect()?),
        })
    }

    /// Runs `f` on the connection (reopened first if it was lost).
    fn run<T>(
        &mut self,
        f: impl FnOnce(&mut Client) -> Result<T, StoreError>,
    ) -> Result<T, StoreError> {
        if self.client.as_ref().map_or(true, Client::is_closed) {
            self.client = None;
            self.client = Some(self.settings.connect()?);
        }
        let Some(client) = self.client.as_mut() else {
            return Err(StoreError("postgres: no connection".into()));
        };
        let result = f(client);
        if result.is_err() && client.is_closed() {
            self.client = None;
        }
        result
    }
}

/// A connection to the shared database (shared by the stations of an instance through
/// [`super::SharedStore`]).
pub struct PgStore {
    connection: Connection,
    fence: Option<Fence>,
}

fn err(e: impl std::fmt::Display) -> StoreError {
    StoreError(format!("postgres: {e}"))
}

/// Column `i` of `row`.
fn col<'a, T: FromSql<'a>>(row: &'a Row, i: usize) -> Result<T, StoreError> {
    row.try_get(i).map_err(err)
}

/// A stored snake_case name read back as its enum; an unknown name is a storage error.
fn named<T: for<'de> serde::Deserialize<'de>>(text: &str) -> Result<T, StoreError> {
    from_wire_name(text).ok_or_else(|| StoreError(format!("unknown stored name {text:?}")))
}

fn json<T: serde::Serialize>(v: &T) -> Result<String, StoreError> {
    serde_json::to_string(v).map_err(err)
}

fn now() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

fn fenced(station: &str) -> StoreError {
    StoreError(format!(
        "station {station}'s lease is no longer held by this instance (fenced): nothing was \
         committed"
    ))
}

/// Checks, inside the open transaction `tx`, that this instance holds `station` at the epoch
/// it was granted, and holds the lease row until the commit. A lost lease leaves the fence.
fn check_lease(
    tx: &mut impl GenericClient,
    fence: Option<&Fence>,
    station: &str,
) -> Result<Option<i64>, StoreError> {
    let Some(fence) = fence else {
        return Ok(None);
    };
    if station.is_empty() {
        return Ok(None);
    }
    let Some(epoch) = fence.epoch(station) else {
        return Err(fenced(station));
    };
    let held = tx
        .query_opt(
            "SELECT 1 FROM leases WHERE station = $1 AND owner = $2 AND epoch = $3 FOR SHARE",
            &[&station, &fence.instance(), &epoch],
        )
        .map_err(err)?;
    if held.is_none() {
        fence.drop_station(station);
        return Err(fenced(station));
    }
    Ok(Some(epoch))
}

/// [`check_lease`] for the station of session `session`.
fn check_session_lease(
    tx: &mut impl GenericClient,
    fence: Option<&Fence>,
    session: i64,
) -> Result<Option<i64>, StoreError> {
    if fence.is_none() {
        return Ok(None);
    }
    let row = tx
        .query_opt("SELECT station FROM sessions WHERE id = $1", &[&session])
        .map_err(err)?
        .ok_or_else(|| StoreError(format!("no session {session}")))?;
    let station: String = col(&row, 0)?;
    check_lease(tx, fence, &station)
}

/// Appends an audit entry inside `tx`, linked into its station's chain (the clinic's chain
/// for an entry of no station).
fn insert_audit(tx: &mut impl GenericClient, a: &AuditEntry) -> Result<(), StoreError> {
    let at = now();
    let action = a.action.as_str();
    let content = super::chain::audit_content(at, &a.user, &a.station, &action, &a.old, &a.new);
    let (l, _) = chain::lock_head(tx, &a.station)?.append(&content);
    tx.execute(
        &format!(
            "{}INSERT INTO audit (at, actor, station, action, old, new, chain_seq, chain_prev, hash)
             VALUES ($4, $5, $1, $6, $7, $8, $2, $9, $3)",
            chain::MOVE_HEAD
        ),
        &[
            &a.station, &l.seq, &l.hash, &at, &a.user, &action, &a.old, &a.new, &l.prev,
        ],
    )
    .map(|_| ())
    .map_err(err)
}

fn insert_trajectory(
    tx: &mut impl GenericClient,
    session: i64,
    t: &TrajectoryMsg,
) -> Result<(), StoreError> {
    tx.execute(
        "INSERT INTO trajectories (session, cycle, at, payload) VALUES ($1, $2, $3, $4)
         ON CONFLICT (session, cycle) DO UPDATE SET at = EXCLUDED.at, payload = EXCLUDED.payload",
        &[&session, &(t.cycle as i64), &now(), &json(t)?],
    )
    .map(|_| ())
    .map_err(err)
}

/// The rows of an accepted cycle, the trajectory issued after it and its alarm events, under
/// the session's lease.
fn insert_cycle(
    tx: &mut impl GenericClient,
    fence: Option<&Fence>,
    session: i64,
    cycle: &AcceptedCycle,
    next: &TrajectoryMsg,
    alarms: &[AlarmEvent],
    json: &CycleJson,
) -> Result<(), StoreError> {
    let epoch = check_session_lease(tx, fence, session)?;
    let (at, number) = (now(), cycle.msg.cycle as i64);
    let content = json.chain_content(session, cycle, at);
    // the chain of the station the trajectory is for: the session's
    let (l, _) = chain::lock_head(tx, &next.station)?.append(&content);
    tx.execute(
        &format!(
            "{}INSERT INTO cycles
             (session, cycle, at, payload, learned, flag, metrics, instance, epoch,
              chain_seq, chain_prev, hash)
             VALUES ($4, $5, $6, $7, $8, $9, $10, $11, $12, $2, $13, $3)",
            chain::MOVE_HEAD
        ),
        &[
            &next.station,
            &l.seq,
            &l.hash,
            &session,
            &number,
            &at,
            &json.cycle,
            &cycle.learned,
            &cycle.flag,
            &json.metrics,
            &fence.map(Fence::instance),
            &epoch,
            &l.prev,
        ],
    )
    .map_err(err)?;
    tx.execute(
        "INSERT INTO trajectories (session, cycle, at, payload) VALUES ($1, $2, $3, $4)",
        &[&session, &(next.cycle as i64), &now(), &json.next],
    )
    .map_err(err)?;
    for e in alarms {
        insert_alarm(tx, e)?;
    }
    Ok(())
}

fn insert_alarm(tx: &mut impl GenericClient, e: &AlarmEvent) -> Result<(), StoreError> {
    let change = match e.change {
        AlarmChange::Raised { .. } => "raised",
        AlarmChange::Ended { .. } => "ended",
        AlarmChange::Acknowledged { .. } => "acknowledged",
    };
    tx.execute(
        "INSERT INTO alarm_log (station, alarm, at, change, payload) VALUES ($1, $2, $3, $4, $5)",
        &[
            &e.station,
            &(e.alarm as i64),
            &e.at,
            &change,
            &json(&e.change)?,
        ],
    )
    .map(|_| ())
    .map_err(err)
}

/// Ends the active session of `station`, if any.
fn end_sessions(tx: &mut impl GenericClient, station: &str) -> Result<(), StoreError> {
    tx.execute(
        "UPDATE sessions SET active = FALSE, ended_at = $2 WHERE station = $1 AND active",
        &[&station, &now()],
    )
    .map(|_| ())
    .map_err(err)
}

fn insert_session(
    tx: &mut impl GenericClient,
    station: &str,
    start: &NewSession<'_>,
) -> Result<i64, StoreError> {
    end_sessions(tx, station)?;
    let row = tx
        .query_one(
            "INSERT INTO sessions (station, patient, started_at, active, prescription, carried_from)
             VALUES ($1, $2, $3, TRUE, $4, $5) RETURNING id",
            &[
                &station,
                &start.patient,
                &now(),
                &start.prescription,
                &start.carried_from,
            ],
        )
        .map_err(err)?;
    let id: i64 = col(&row, 0)?;
    insert_trajectory(tx, id, start.first)?;
    Ok(id)
}

/// The accepted cycles of session `id`, in order.
fn session_cycles(tx: &mut impl GenericClient, id: i64) -> Result<Vec<AcceptedCycle>, StoreError> {
    let rows = tx
        .query(
            "SELECT payload, learned, flag, metrics FROM cycles WHERE session = $1 ORDER BY cycle",
            &[&id],
        )
        .map_err(err)?;
    rows.iter()
        .map(|r| {
            Ok(AcceptedCycle {
                msg: serde_json::from_str::<CycleMsg>(col(r, 0)?).map_err(err)?,
                learned: col(r, 1)?,
                flag: col(r, 2)?,
                metrics: serde_json::from_str::<CycleMetrics>(col(r, 3)?).map_err(err)?,
            })
        })
        .collect()
}

/// The trajectory issued in session `id` for cycle `cycle`, or the last one (`None`).
fn trajectory_of(
    tx: &mut impl GenericClient,
    id: i64,
    cycle: Option<u64>,
) -> Result<TrajectoryMsg, StoreError> {
    let row = match cycle {
        Some(c) => tx.query_one(
            "SELECT payload FROM trajectories WHERE session = $1 AND cycle = $2",
            &[&id, &(c as i64)],
        ),
        None => tx.query_one(
            "SELECT payload FROM trajectories WHERE session = $1 ORDER BY cycle DESC LIMIT 1",
            &[&id],
        ),
    }
    .map_err(err)?;
    serde_json::from_str(col(&row, 0)?).map_err(err)
}

/// The trajectories issued in session `id` for the aborted ones of `cycles`, in order.
fn issued_for_aborted(
    tx: &mut impl GenericClient,
    id: i64,
    cycles: &[AcceptedCycle],
) -> Result<Vec<TrajectoryMsg>, StoreError> {
    cycles
        .iter()
        .filter(|c| c.msg.aborted)
        .map(|c| trajectory_of(tx, id, Some(c.msg.cycle)))
        .collect()
}

/// Applies `effects` on `station`, made by `by`, inside `tx`; the id of a session started by
/// [`Effect::NewSession`].
fn apply_effects(
    tx: &mut impl GenericClient,
    station: &str,
    by: &str,
    effects: &[Effect<'_>],
) -> Result<Option<i64>, StoreError> {
    let mut session = None;
    for effect in effects {
        match *effect {
            Effect::State(state) => {
                tx.execute(
                    "INSERT INTO state_changes (station, at, by, state) VALUES ($1, $2, $3, $4)",
                    &[&station, &now(), &by, &wire_name(&state)],
                )
                .map_err(err)?;
            }
            Effect::Overrides(overrides) => {
                tx.execute(
                    "INSERT INTO overrides (station, at, overrides) VALUES ($1, $2, $3)",
                    &[&station, &now(), &overrides],
                )
                .map_err(err)?;
            }
            Effect::Reissue(id, t) => insert_trajectory(tx, id, t)?,
            Effect::Alarm(e) => insert_alarm(tx, e)?,
            Effect::Binding(robot) => {
                tx.execute(
                    "INSERT INTO robot_bindings (station, at, by, robot) VALUES ($1, $2, $3, $4)",
                    &[&station, &now(), &by, &robot],
                )
                .map_err(err)?;
            }
            Effect::Supersede(id, t) => {
                tx.execute(
                    "INSERT INTO superseded (session, cycle, at, payload) VALUES ($1, $2, $3, $4)
                     ON CONFLICT (session, cycle)
                     DO UPDATE SET at = EXCLUDED.at, payload = EXCLUDED.payload",
                    &[&id, &(t.cycle as i64), &now(), &json(t)?],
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

/// Applies `effects` and appends `audit` inside `tx` (fenced by the audit's station).
fn apply_action(
    tx: &mut impl GenericClient,
    fence: Option<&Fence>,
    audit: &AuditEntry,
    effects: &[Effect<'_>],
) -> Result<Option<i64>, StoreError> {
    check_lease(tx, fence, &audit.station)?;
    let session = apply_effects(tx, &audit.station, &audit.user, effects)?;
    insert_audit(tx, audit)?;
    Ok(session)
}

impl PgStore {
    /// Connects to the database of `settings`, creating or migrating its schema. With a
    /// `fence`, every write for a station checks that this instance holds its lease.
    pub fn open(settings: &PgSettings, fence: Option<Fence>) -> Result<Self, StoreError> {
        let mut connection = Connection::open(settings)?;
        connection.run(schema::migrate)?;
        Ok(Self { connection, fence })
    }

    /// Runs `f` on the connection (reopened first if it was lost).
    fn run<T>(
        &mut self,
        f: impl FnOnce(&mut Client, Option<&Fence>) -> Result<T, StoreError>,
    ) -> Result<T, StoreError> {
        let fence = self.fence.as_ref();
        self.connection.run(|client| f(client, fence))
    }

    /// Runs `f` in one transaction, committed when it succeeds.
    fn transaction<T>(
        &mut self,
        f: impl FnOnce(&mut postgres::Transaction<'_>, Option<&Fence>) -> Result<T, StoreError>,
    ) -> Result<T, StoreError> {
        self.run(|client, fence| {
            let mut tx = client.transaction().map_err(err)?;
            let value = f(&mut tx, fence)?;
            tx.commit().map_err(err)?;
            Ok(value)
        })
    }

    /// The newest row of `table` for `station` (its `column`), if any.
    fn latest(
        &mut self,
        table: &str,
        column: &str,
        station: &str,
    ) -> Result<Option<String>, StoreError> {
        let sql =
            format!("SELECT {column} FROM {table} WHERE station = $1 ORDER BY id DESC LIMIT 1");
        self.run(|c, _| {
            c.query_opt(&sql, &[&station])
                .map_err(err)?
                .map(|r| col::<Option<String>>(&r, 0))
                .transpose()
                .map(Option::flatten)
        })
    }
}

impl Store for PgStore {
    fn config(&mut self, station: &str) -> Result<Option<String>, StoreError> {
        self.latest("config_changes", "config", station)
    }

    fn record_config(&mut self, station: &str, config: &str, by: &str) -> Result<(), StoreError> {
        self.transaction(|tx, fence| {
            check_lease(tx, fence, station)?;
            tx.execute(
                "INSERT INTO config_changes (station, at, by, config) VALUES ($1, $2, $3, $4)",
                &[&station, &now(), &by, &config],
            )
            .map(|_| ())
            .map_err(err)
        })
    }

    fn state(&mut self, station: &str) -> Result<Option<LearningState>, StoreError> {
        self.latest("state_changes", "state", station)?
            .map(|s| named(&s))
            .transpose()
    }

    fn overrides(&mut self, station: &str) -> Result<Option<String>, StoreError> {
        self.latest("overrides", "overrides", station)
    }

    fn record_action(
        &mut self,
        audit: &AuditEntry,
        effects: &[Effect<'_>],
    ) -> Result<Option<i64>, StoreError> {
        self.transaction(|tx, fence| apply_action(tx, fence, audit, effects))
    }

    fn record_system(&mut self, station: &str, effects: &[Effect<'_>]) -> Result<(), StoreError> {
        self.transaction(|tx, fence| {
            check_lease(tx, fence, station)?;
            apply_effects(tx, station, "system", effects).map(|_| ())
        })
    }

    fn robot_binding(&mut self, station: &str) -> Result<Option<String>, StoreError> {
        self.latest("robot_bindings", "robot", station)
    }

    fn alarm_log(&mut self, station: &str) -> Result<Vec<AlarmEvent>, StoreError> {
        self.run(|c, _| {
            let rows = c
                .query(
                    "SELECT alarm, at, payload FROM alarm_log WHERE station = $1 ORDER BY id",
                    &[&station],
                )
                .map_err(err)?;
            rows.iter()
                .map(|r| {
                    Ok(AlarmEvent {
                        station: station.to_string(),
                        alarm: col::<i64>(r, 0)? as u64,
                        at: col(r, 1)?,
                        change: serde_json::from_str(col(r, 2)?).map_err(err)?,
                    })
                })
                .collect()
        })
    }

    fn audit_trail(&mut self, station: Option<&str>) -> Result<Vec<AuditEntry>, StoreError> {
        self.run(|c, _| {
            let rows = c
                .query(
                    "SELECT at, actor, station, action, old, new FROM audit
                     WHERE $1::TEXT IS NULL OR station = $1 ORDER BY id",
                    &[&station],
                )
                .map_err(err)?;
            rows.iter()
                .map(|r| {
                    Ok(AuditEntry {
                        at: col(r, 0)?,
                        user: col(r, 1)?,
                        station: col(r, 2)?,
                        action: named(col(r, 3)?)?,
                        old: col(r, 4)?,
                        new: col(r, 5)?,
                    })
                })
                .collect()
        })
    }

    fn chain_rows(
        &mut self,
        chain: Option<&str>,
    ) -> Result<(Vec<super::chain::ChainRow>, Vec<super::chain::ChainHead>), StoreError> {
        self.transaction(|tx, _| {
            tx.batch_execute("SET TRANSACTION ISOLATION LEVEL REPEATABLE READ")
                .map_err(err)?;
            chain::rows(tx, chain)
        })
    }

    fn active_session(&mut self, station: &str) -> Result<Option<StoredSession>, StoreError> {
        // one snapshot: a takeover reads the session as its last commit left it
        self.transaction(|tx, _| {
            let Some(row) = tx
                .query_opt(
                    "SELECT id, patient, prescription, carried_from FROM sessions
                     WHERE station = $1 AND active ORDER BY id DESC LIMIT 1",
                    &[&station],
                )
                .map_err(err)?
            else {
                return Ok(None);
            };
            let id: i64 = col(&row, 0)?;
            let carried_from: Option<i64> = col(&row, 3)?;
            let cycles = session_cycles(tx, id)?;
            let trajectory = trajectory_of(tx, id, None)?;
            let superseded = tx
                .query_opt(
                    "SELECT payload FROM superseded WHERE session = $1 AND cycle = $2",
                    &[&id, &(trajectory.cycle as i64)],
                )
                .map_err(err)?
                .map(|r| serde_json::from_str(col(&r, 0)?).map_err(err))
                .transpose()?;
            let issued_for_aborted = issued_for_aborted(tx, id, &cycles)?;
            let carried = match carried_from {
                // every learned cycle it carried over; the learner keeps what it needs
                Some(from) => patients::carryover_of(tx, from, usize::MAX)?,
                None => None,
            };
            Ok(Some(StoredSession {
                id,
                patient: col(&row, 1)?,
                cycles,
                trajectory,
                superseded,
                issued_for_aborted,
                prescription: col(&row, 2)?,
                carried,
            }))
        })
    }

    fn has_sessions(&mut self, station: &str) -> Result<bool, StoreError> {
        self.run(|c, _| {
            let row = c
                .query_one(
                    "SELECT EXISTS (SELECT 1 FROM sessions WHERE station = $1)",
                    &[&station],
                )
                .map_err(err)?;
            col(&row, 0)
        })
    }

    fn start_session(&mut self, station: &str, start: &NewSession<'_>) -> Result<i64, StoreError> {
        self.transaction(|tx, fence| {
            check_lease(tx, fence, station)?;
            insert_session(tx, station, start)
        })
    }

    fn reissue(&mut self, session: i64, trajectory: &TrajectoryMsg) -> Result<(), StoreError> {
        self.transaction(|tx, fence| {
            check_session_lease(tx, fence, session)?;
            insert_trajectory(tx, session, trajectory)
        })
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
        self.transaction(|tx, fence| {
            insert_cycle(tx, fence, session, cycle, next, alarms, &json)?;
            if let Some((audit, effects)) = action {
                apply_action(tx, fence, audit, effects)?;
            }
            Ok(())
        })
    }

    /// One transaction per cycle (no group commit here), with the JSON encoded when the
    /// cycle was queued.
    fn commit_cycles(&mut self, batch: &[&CycleCommit]) -> Vec<Result<(), StoreError>> {
        batch
            .iter()
            .map(|c| {
                self.transaction(|tx, fence| {
                    insert_cycle(
                        tx,
                        fence,
                        c.session(),
                        c.cycle(),
                        c.next(),
                        c.alarms(),
                        c.json(),
                    )
                })
            })
            .collect()
    }
}
