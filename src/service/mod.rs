//! The station service over Zenoh. A thin adapter over [`crate::host`]: queries are parsed,
//! routed to the station's thread and answered; all rules live in [`crate::station`]. A
//! query is answered from Zenoh's callback and, for a cycle, the station's thread (no task
//! in between).
//!
//! Key expressions (see `proto/README.md`): `<prefix>/<station>/trajectory` and
//! `<prefix>/<station>/cycle` (queryables), `<prefix>/<station>/status` (queryable and
//! published on every change), liveliness `<prefix>/<station>/robot/<robot>` (robots; a
//! robot names itself by the same id in the attachment of its queries) and
//! `<prefix>/service/<instance>` (this service).

mod config;
pub mod ros2;

pub use config::ZenohSettings;
pub use ros2::Ros2Settings;

use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;

use thiserror::Error;
use tokio::task::JoinHandle;
use zenoh::query::Query;
use zenoh::sample::SampleKind;
use zenoh::Wait;

use crate::host::ownership::Ownership;
use crate::host::{StationHandle, StationHost};
use crate::protocol::{decode_strict, CycleMsg, ErrorCode, ErrorMsg, LiveMsg, MAX_CYCLE_BYTES};

/// Why the service cannot start.
#[derive(Debug, Error)]
pub enum ServiceError {
    /// Invalid Zenoh settings.
    #[error("configuration: {0}")]
    Config(String),
    /// Zenoh failed.
    #[error("zenoh: {0}")]
    Zenoh(String),
}

fn zerr(e: impl std::fmt::Display) -> ServiceError {
    ServiceError::Zenoh(e.to_string())
}

/// A running Zenoh service over the hosted stations.
pub struct Service {
    session: zenoh::Session,
    tasks: Vec<JoinHandle<()>>,
}

impl Service {
    /// Declares the queryables of the stations `host` hosts under `prefix` (and follows them
    /// as they change), the service's liveliness token `<prefix>/service/<instance>` and the
    /// robots' liveliness subscriber, and starts publishing status. With `ownership`, the
    /// other instances' liveliness reaches it.
    pub async fn start(
        zenoh: &ZenohSettings,
        prefix: &str,
        instance: &str,
        host: &StationHost,
        ownership: Option<Arc<Ownership>>,
    ) -> Result<Self, ServiceError> {
        let stations = host.clone();
        let mut zcfg = zenoh.to_zenoh().map_err(ServiceError::Config)?;
        // the session stamps what it publishes (its HLC), as rmw_zenoh's sessions do: the
        // latched ROS 2 status (zenoh-ext's cache) orders its samples by these stamps
        zcfg.insert_json5("timestamping/enabled", "true")
            .map_err(|e| ServiceError::Config(format!("zenoh timestamping: {e}")))?;
        let session = zenoh::open(zcfg).await.map_err(zerr)?;
        let prefix = prefix.to_string();
        let mut tasks = Vec::new();

        // every instance answers for stations nobody hosts: `unknown_station` for an id that
        // is not configured; silence for one between owners (the robot retries). Zenoh hands
        // a query to every matching queryable of a session, so this one stays silent for the
        // stations whose own queryables are declared here (they answer).
        let declared = Declared::default();
        let runtime = tokio::runtime::Handle::current();
        let shared_prefix: Arc<str> = Arc::from(prefix.as_str());
        for (suffix, kind) in KINDS {
            let (p, st, d, rt) = (
                Arc::clone(&shared_prefix),
                stations.clone(),
                declared.clone(),
                runtime.clone(),
            );
            let queryable = session
                .declare_queryable(format!("{prefix}/*/{suffix}"))
                .callback(move |query| catch_all(query, kind, &p, &st, &d, &rt))
                .await
                .map_err(zerr)?;
            tasks.push(hold(queryable));
        }
        // the stations hosted at the start have their own queryables before `start` returns,
        // so that no query of a client opened after it is answered by both queryables
        let (declared_first, first_pass) = tokio::sync::oneshot::channel();
        // each hosted station's own queryables, `complete` so that Zenoh routes its queries
        // to its one owner, and its status; while they are declared the catch-all stays
        // silent for it, and when it leaves the catch-all answers again first (two answers
        // are harmless, none is not)
        let (s, p, st, answered) = (
            session.clone(),
            prefix.clone(),
            stations.clone(),
            declared.clone(),
        );
        tasks.push(tokio::spawn(follow_hosted(
            stations.clone(),
            move |id: String| {
                let (s, p, st, answered) = (s.clone(), p.clone(), st.clone(), answered.clone());
                async move { declare_station(&s, &p, &id, &st, &answered).await }
            },
            move |id: &str| {
                if let Ok(mut a) = declared.write() {
                    a.remove(id);
                }
            },
            declared_first,
        )));
        let _ = first_pass.await;

        let robots = session
            .liveliness()
            .declare_subscriber(format!("{prefix}/*/robot/*"))
            .history(true)
            .await
            .map_err(zerr)?;
        {
            let stations = stations.clone();
            let prefix = prefix.clone();
            let session = session.clone();
            tasks.push(tokio::spawn(async move {
                while let Ok(sample) = robots.recv_async().await {
                    let key = sample.key_expr().as_str();
                    let (Some(id), Some(robot)) = (station_of(key, &prefix), robot_of(key)) else {
                        continue;
                    };
                    let mut present = sample.kind() == SampleKind::Put;
                    if !present && token_still_declared(&session, key).await {
                        // a robot restarted with its stable id: the old session's token went,
                        // the new one's is there
                        present = true;
                    }
                    if let Some(h) = stations.station(id) {
                        h.robot_presence(robot, present).await;
                    }
                }
            }));
        }
        // the robots' live samples of the running cycle (display only)
        let live = session
            .declare_subscriber(format!("{prefix}/*/live"))
            .await
            .map_err(zerr)?;
        {
            let stations = stations.clone();
            let prefix = prefix.clone();
            tasks.push(tokio::spawn(async move {
                while let Ok(sample) = live.recv_async().await {
                    let Some(h) = station_of(sample.key_expr().as_str(), &prefix)
                        .and_then(|id| stations.station(id))
                    else {
                        continue;
                    };
                    if sample.payload().len() > MAX_CYCLE_BYTES {
                        continue;
                    }
                    if let Ok(msg) = decode_strict::<LiveMsg>(&sample.payload().to_bytes()) {
                        h.live(&msg);
                    }
                }
            }));
        }
        if let Some(ownership) = ownership {
            let instances = session
                .liveliness()
                .declare_subscriber(format!("{prefix}/service/*"))
                .history(true)
                .await
                .map_err(zerr)?;
            let me = instance.to_string();
            tasks.push(tokio::spawn(async move {
                while let Ok(sample) = instances.recv_async().await {
                    let key = sample.key_expr().as_str();
                    let Some((_, name)) = key.rsplit_once('/') else {
                        continue;
                    };
                    if name != me {
                        ownership.instance_presence(name, sample.kind() == SampleKind::Put);
                    }
                }
            }));
        }
        tasks.push(hold_token(&session, format!("{prefix}/service/{instance}")).await?);
        Ok(Self { session, tasks })
    }

    /// Serves the stations over ROS 2 as well (`[ros2]`, [`ros2`]), on the same session:
    /// their services, status topics and liveliness tokens, following the stations hosted
    /// here as the plain keys do.
    pub async fn serve_ros2(
        &mut self,
        settings: &Ros2Settings,
        host: &StationHost,
    ) -> Result<(), ServiceError> {
        let tasks = ros2::start(&self.session, settings, host).await?;
        self.tasks.extend(tasks);
        Ok(())
    }

    /// Whether the service's Zenoh session is still open (for a readiness probe).
    pub fn session_probe(&self) -> impl Fn() -> bool + Send + Sync + 'static {
        let session = self.session.clone();
        move || !session.is_closed()
    }

    /// Stops the tasks and closes the Zenoh session.
    pub async fn close(self) {
        for t in &self.tasks {
            t.abort();
        }
        let _ = self.session.close().await;
    }
}

const KINDS: [(&str, Kind); 3] = [
    ("trajectory", Kind::Trajectory),
    ("cycle", Kind::Cycle),
    ("status", Kind::Status),
];

/// Keeps a callback queryable declared while the returned task lives: aborting the task (the
/// service closes, or the station left) undeclares it.
fn hold(queryable: zenoh::query::Queryable<()>) -> JoinHandle<()> {
    tokio::spawn(async move {
        let _declared = queryable;
        std::future::pending::<()>().await
    })
}

/// Declares the liveliness token `key` and keeps it while the returned task lives (aborting
/// the task undeclares it).
async fn hold_token(session: &zenoh::Session, key: String) -> Result<JoinHandle<()>, ServiceError> {
    let token = session
        .liveliness()
        .declare_token(key)
        .await
        .map_err(zerr)?;
    Ok(tokio::spawn(async move {
        let _token = token;
        std::future::pending::<()>().await
    }))
}

/// The stations whose own queryables this session has declared.
type Declared = Arc<std::sync::RwLock<BTreeSet<String>>>;

/// Answers a query of the catch-all queryable, from Zenoh's callback as a station's own
/// queryable does, unless it is for a station in `declared` (its own queryable has the same
/// query and answers it).
fn catch_all(
    query: Query,
    kind: Kind,
    prefix: &Arc<str>,
    stations: &StationHost,
    declared: &Declared,
    runtime: &tokio::runtime::Handle,
) {
    let id = station_of(query.key_expr().as_str(), prefix).unwrap_or_default();
    if declared.read().is_ok_and(|d| d.contains(id)) {
        return;
    }
    answer_in_place(query, kind, prefix, stations, runtime);
}

/// Keeps one declaration per hosted station in step with the stations hosted here:
/// `declare` when a station comes; when it leaves, `left`, then its tasks are aborted
/// (which undeclares what they hold). Sends `first_pass` once the stations hosted when it
/// starts are declared. Shared by the plain keys and ROS 2 ([`ros2`]).
async fn follow_hosted<D, F>(
    stations: StationHost,
    mut declare: D,
    left: impl Fn(&str),
    first_pass: tokio::sync::oneshot::Sender<()>,
) where
    D: FnMut(String) -> F,
    F: std::future::Future<Output = Result<Vec<JoinHandle<()>>, ServiceError>>,
{
    let mut first_pass = Some(first_pass);
    let mut hosted = stations.watch_hosted();
    let mut declared: BTreeMap<String, Vec<JoinHandle<()>>> = BTreeMap::new();
    loop {
        let now = hosted.borrow_and_update().clone();
        declared.retain(|id, tasks| {
            let keep = now.contains(id);
            if !keep {
                left(id);
                tasks.iter().for_each(JoinHandle::abort);
            }
            keep
        });
        for id in now {
            if declared.contains_key(&id) {
                continue;
            }
            match declare(id.clone()).await {
                Ok(tasks) => {
                    declared.insert(id, tasks);
                }
                Err(e) => {
                    left(&id);
                    tracing::error!(station = %id, error = %e, "station not declared");
                }
            }
        }
        if let Some(done) = first_pass.take() {
            let _ = done.send(());
        }
        if hosted.changed().await.is_err() {
            return;
        }
    }
}

async fn declare_station(
    session: &zenoh::Session,
    prefix: &str,
    id: &str,
    stations: &StationHost,
    answered: &Declared,
) -> Result<Vec<JoinHandle<()>>, ServiceError> {
    let Some(handle) = stations.hosted(id) else {
        return Ok(Vec::new());
    };
    let mut tasks = Vec::new();
    let shared_prefix: Arc<str> = Arc::from(prefix);
    let runtime = tokio::runtime::Handle::current();
    for (suffix, kind) in KINDS {
        let (prefix, stations, runtime) = (
            Arc::clone(&shared_prefix),
            stations.clone(),
            runtime.clone(),
        );
        let queryable = session
            .declare_queryable(format!("{prefix}/{id}/{suffix}"))
            .complete(true)
            .callback(move |query| answer_in_place(query, kind, &prefix, &stations, &runtime))
            .await
            .map_err(zerr)?;
        tasks.push(hold(queryable));
    }
    if let Ok(mut a) = answered.write() {
        a.insert(id.to_string());
    }
    // the robots present now (a station taken over from another instance learns them here)
    let present = session
        .liveliness()
        .get(format!("{prefix}/{id}/robot/*"))
        .await
        .map_err(zerr)?;
    while let Ok(reply) = present.recv_async().await {
        if let Some(robot) = reply
            .result()
            .ok()
            .and_then(|s| robot_of(s.key_expr().as_str()))
        {
            handle.robot_presence(robot, true).await;
        }
    }
    let mut rx = handle.watch();
    let session = session.clone();
    let key = format!("{prefix}/{id}/status");
    tasks.push(tokio::spawn(async move {
        loop {
            let status = rx.borrow_and_update().status.clone();
            if let Ok(json) = serde_json::to_string(&status) {
                if let Err(e) = session.put(&key, json).await {
                    tracing::debug!(key = %key, error = %e, "status not published");
                }
            }
            if rx.changed().await.is_err() {
                return;
            }
        }
    }));
    Ok(tasks)
}

#[derive(Debug, Clone, Copy)]
enum Kind {
    Trajectory,
    Cycle,
    Status,
}

/// `<prefix>/<station>/...` -> `<station>`.
fn station_of<'a>(key: &'a str, prefix: &str) -> Option<&'a str> {
    key.strip_prefix(prefix)?
        .strip_prefix('/')?
        .split('/')
        .next()
}

/// `<prefix>/<station>/robot/<robot>` -> `<robot>`, if it is a valid robot id
/// ([`crate::station::check_robot_id`]; a token with any other id is ignored).
fn robot_of(key: &str) -> Option<&str> {
    let robot = key.rsplit_once("/robot/").map(|(_, r)| r)?;
    match crate::station::check_robot_id(robot) {
        Ok(()) => Some(robot),
        Err(why) => {
            tracing::warn!(key, %why, "robot token ignored");
            None
        }
    }
}

/// Whether a liveliness token on `key` is declared by some session still: the same robot id
/// may be declared by a robot's new session while its old one's removal arrives.
async fn token_still_declared(session: &zenoh::Session, key: &str) -> bool {
    let Ok(replies) = session
        .liveliness()
        .get(key)
        .timeout(std::time::Duration::from_secs(1))
        .await
    else {
        return false;
    };
    while let Ok(reply) = replies.recv_async().await {
        if reply.result().is_ok() {
            return true;
        }
    }
    false
}

/// The robot a query names (its attachment), if any: a robot id
/// ([`crate::station::check_robot_id`]), else the query is refused as `malformed` before the
/// station sees it (an id that is no id is never bound, shown or audited).
fn robot_named(query: &Query) -> Result<Option<String>, ErrorMsg> {
    let Some(a) = query.attachment() else {
        return Ok(None);
    };
    let bytes = a.to_bytes();
    let text = std::str::from_utf8(&bytes).map_err(|_| ErrorMsg {
        code: ErrorCode::Malformed,
        message: "the query's attachment (the robot id) is not UTF-8".into(),
        expected_cycle: None,
    })?;
    crate::station::check_robot_id(text).map_err(|why| ErrorMsg {
        code: ErrorCode::Malformed,
        message: format!("the query's attachment: {why}"),
        expected_cycle: None,
    })?;
    Ok(Some(text.to_string()))
}

/// What a query asks for, decided without waiting.
enum Asked {
    /// No answer: the station is configured but hosted by no instance right now (or by
    /// another one); the robot retries and reaches the owner.
    Silence,
    /// Answered at once (a read, or a refusal before the station sees anything).
    Now(Result<String, ErrorMsg>),
    /// A decoded cycle for the station.
    Submit(StationHandle, CycleMsg, Option<String>),
}

fn ask(query: &Query, kind: Kind, prefix: &str, stations: &StationHost) -> Asked {
    let id = station_of(query.key_expr().as_str(), prefix).unwrap_or_default();
    let Some(h) = stations.station(id) else {
        if stations.is_configured(id) {
            return Asked::Silence;
        }
        return Asked::Now(Err(ErrorMsg {
            code: ErrorCode::UnknownStation,
            message: format!("no station {id:?} is hosted here"),
            expected_cycle: None,
        }));
    };
    let robot = match robot_named(query) {
        Ok(robot) => robot,
        Err(e) => return Asked::Now(Err(e)),
    };
    match kind {
        Kind::Trajectory => Asked::Now(h.trajectory_for(robot.as_deref()).and_then(|t| json(&t))),
        Kind::Status => Asked::Now(json(&h.view().status)),
        Kind::Cycle => {
            let size = query.payload().map_or(0, |p| p.len());
            if size > MAX_CYCLE_BYTES {
                return Asked::Now(Err(ErrorMsg {
                    code: ErrorCode::TooLarge,
                    message: format!(
                        "{size} bytes exceed the limit of {MAX_CYCLE_BYTES}; nothing was parsed"
                    ),
                    expected_cycle: Some(h.view().trajectory.cycle),
                }));
            }
            let bytes = query.payload().map(|p| p.to_bytes()).unwrap_or_default();
            match decode_strict::<CycleMsg>(&bytes) {
                Err(e) => Asked::Now(Err(ErrorMsg {
                    code: ErrorCode::Malformed,
                    message: format!("not a cycle message: {e}"),
                    expected_cycle: Some(h.view().trajectory.cycle),
                })),
                Ok(msg) => Asked::Submit(h, msg, robot),
            }
        }
    }
}

/// Cycles up to this size [bytes] are decoded on Zenoh's receiving thread (a 71-sample
/// cycle is about 7 kB with the plate force; decoding it takes tens of microseconds); larger
/// ones on the blocking pool, so that one large cycle does not hold up every other query.
const DECODE_IN_PLACE_BYTES: usize = 64 << 10;

/// Answers `query` from a queryable's callback, with no task: a read at once, a cycle from
/// the station's thread once it is committed (one thread hand-over each way instead of three).
fn answer_in_place(
    query: Query,
    kind: Kind,
    prefix: &Arc<str>,
    stations: &StationHost,
    runtime: &tokio::runtime::Handle,
) {
    let arrived = std::time::Instant::now();
    if query.payload().map_or(0, |p| p.len()) > DECODE_IN_PLACE_BYTES {
        let (prefix, stations) = (Arc::clone(prefix), stations.clone());
        runtime.spawn_blocking(move || respond(query, kind, &prefix, &stations, arrived));
        return;
    }
    respond(query, kind, prefix, stations, arrived);
}

/// Decides what `query` asks for and answers it: at once, or once the station has taken it.
/// The round trip of a cycle a station took (from `arrived` to the answer) and the
/// refusals no station saw are counted in the host's meters.
fn respond(
    query: Query,
    kind: Kind,
    prefix: &str,
    stations: &StationHost,
    arrived: std::time::Instant,
) {
    match ask(&query, kind, prefix, stations) {
        Asked::Silence => {}
        Asked::Now(result) => {
            if let (Kind::Cycle, Err(e)) = (kind, &result) {
                let telemetry = stations.telemetry();
                let id = station_of(query.key_expr().as_str(), prefix).unwrap_or_default();
                let station = if stations.is_configured(id) {
                    id
                } else {
                    crate::telemetry::UNKNOWN_STATION
                };
                telemetry.refused(station, &crate::protocol::wire_name(&e.code));
            }
            reply(&query, result);
        }
        Asked::Submit(h, msg, robot) => {
            let telemetry = stations.telemetry().clone();
            h.submit_then(msg, robot, move |result| {
                reply(&query, result.and_then(|t| json(&t)));
                telemetry.round_trip(arrived.elapsed());
            });
        }
    }
}

/// Sends the answer (queued for Zenoh's sender; waits only while that queue is full).
fn reply(query: &Query, result: Result<String, ErrorMsg>) {
    let key = query.key_expr();
    let sent = match result {
        Ok(payload) => query.reply(key.clone(), payload).wait(),
        Err(e) => {
            if matches!(
                e.code,
                ErrorCode::Malformed | ErrorCode::TooLarge | ErrorCode::UnknownStation
            ) {
                // refusals by the station are logged by its host; these never reach one
                tracing::warn!(key = %key, code = %crate::protocol::wire_name(&e.code), message = %e.message, "query refused");
            }
            query
                .reply_err(serde_json::to_string(&e).unwrap_or_default())
                .wait()
        }
    };
    if let Err(e) = sent {
        // the robot's retry rule covers a lost reply: a resent cycle gets the same answer
        tracing::warn!(key = %key, error = %e, "reply not sent");
    }
}

fn json<T: serde::Serialize>(v: &T) -> Result<String, ErrorMsg> {
    serde_json::to_string(v).map_err(|e| ErrorMsg {
        code: ErrorCode::Internal,
        message: e.to_string(),
        expected_cycle: None,
    })
}
