//! The stations as ROS 2 services over Zenoh (`[ros2]`, `docs/ros2.md`): a ROS 2 node on
//! rmw_zenoh against the clinic's router calls `/<namespace>/<station>/submit_cycle` and
//! `/<namespace>/<station>/get_trajectory` and subscribes to `/<namespace>/<station>/status`,
//! with no bridge in between. A thin adapter like the plain keys' ([`super`]): the payloads
//! are [`crate::ros2::interfaces`], every rule is the station's, the same handle answers.
//!
//! - Each hosted station gets two `complete` queryables on the services' data keys (a ROS
//!   client queries with target ALL_COMPLETE and consolidation NONE) and a latched status
//!   publisher (zenoh-ext's AdvancedPublisher with a cache of one sample, as rmw_zenoh
//!   publishes with durability transient_local), and the liveliness tokens that make them
//!   visible in the ROS graph (`ros2 service list`). In HA only the station's owner declares
//!   them, as with the plain keys.
//! - A refusal is a response with `accepted: false` and the error's code (a ROS client only
//!   logs an error reply and would wait for ever). The reply echoes the request's sequence
//!   number and GID.
//! - The robot names itself in the request's `robot` field with its node's name; the client
//!   tokens of the station's services are the robots' presence, by node name.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};
use tokio::task::JoinHandle;
use zenoh::query::Query;
use zenoh::sample::SampleKind;
use zenoh::Wait;
use zenoh_ext::{AdvancedPublisherBuilderExt, CacheConfig};

use super::{hold, hold_token, zerr, ServiceError};
use crate::host::{StationHandle, StationHost};
use crate::protocol::{ErrorCode, ErrorMsg, TrajectoryMsg, MAX_CYCLE_BYTES};
use crate::ros2::attachment::{gid_of, Attachment};
use crate::ros2::interfaces::{
    decode_submit_request, decode_trajectory_request, encode_reply, encode_status, Interfaces,
    RosType,
};
use crate::ros2::names::{
    self, check_namespace, check_node_name, data_key, qualified, station_ros_name, EntityKind,
    EntityToken, NodeToken, LATCHED_QOS, SERVICE_QOS,
};

/// `[ros2]`: the stations as ROS 2 services (off unless the section is present).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ros2Settings {
    /// ROS domain id (`ROS_DOMAIN_ID` of the robots' nodes; default 0; 0..=232).
    #[serde(default)]
    pub domain_id: u32,
    /// Namespace of the services and topics (default `/rehab`).
    #[serde(default = "default_namespace")]
    pub namespace: String,
    /// Name of the service's node in the ROS graph (default `rehab_ilc`).
    #[serde(default = "default_node")]
    pub node: String,
}

fn default_namespace() -> String {
    "/rehab".into()
}
fn default_node() -> String {
    "rehab_ilc".into()
}

impl Default for Ros2Settings {
    fn default() -> Self {
        Self {
            domain_id: 0,
            namespace: default_namespace(),
            node: default_node(),
        }
    }
}

impl Ros2Settings {
    /// Checks the settings and the ROS names of `stations`.
    pub fn check<'a>(&self, stations: impl IntoIterator<Item = &'a str>) -> Result<(), String> {
        if self.domain_id > 232 {
            return Err(format!(
                "ros2.domain_id {} must lie in 0..=232",
                self.domain_id
            ));
        }
        check_namespace(&self.namespace)?;
        check_node_name(&self.node)?;
        for s in stations {
            station_ros_name(s)?;
        }
        Ok(())
    }
}

/// The names of one station's services and topic.
#[derive(Debug, Clone)]
pub struct StationNames {
    /// `/<namespace>/<station>/submit_cycle`.
    pub submit_cycle: String,
    /// `/<namespace>/<station>/get_trajectory`.
    pub get_trajectory: String,
    /// `/<namespace>/<station>/status`.
    pub status: String,
}

impl StationNames {
    /// The names of `station` under `namespace` (checked by [`Ros2Settings::check`]).
    pub fn new(namespace: &str, station: &str) -> Result<Self, String> {
        let base = qualified(&check_namespace(namespace)?, &station_ros_name(station)?);
        Ok(Self {
            submit_cycle: format!("{base}/submit_cycle"),
            get_trajectory: format!("{base}/get_trajectory"),
            status: format!("{base}/status"),
        })
    }
}

/// What the adapter shares with its callbacks.
struct Ros2 {
    settings: Ros2Settings,
    namespace: String,
    interfaces: Interfaces,
    node: NodeToken,
    /// Entity numbers within this session (the node is 0).
    next_entity: AtomicU64,
}

impl Ros2 {
    fn entity(&self, kind: EntityKind, name: &str, ros: &RosType, qos: &str) -> EntityToken {
        EntityToken {
            node: self.node.clone(),
            entity_id: self.next_entity.fetch_add(1, Ordering::Relaxed),
            kind,
            name: name.to_string(),
            ros_type: ros.name.clone(),
            hash: ros.hash.clone(),
            qos: qos.to_string(),
        }
    }

    fn key(&self, name: &str, ros: &RosType) -> String {
        data_key(self.settings.domain_id, name, &ros.name, &ros.hash)
    }

    /// The station a service name of this adapter belongs to, if any.
    fn station_of_service(&self, service: &str) -> Option<String> {
        let rest = if self.namespace == "/" {
            service
        } else {
            service.strip_prefix(&self.namespace)?
        };
        let (station, which) = rest.strip_prefix('/')?.split_once('/')?;
        matches!(which, "submit_cycle" | "get_trajectory").then(|| station.replace('_', "-"))
    }
}

/// Starts the ROS 2 adapter on `session` over `stations`: the node's token, the robots'
/// presence from their client tokens, and the services and topic of every station hosted
/// here as it comes and goes. Returns the tasks that hold them.
pub(super) async fn start(
    session: &zenoh::Session,
    settings: &Ros2Settings,
    stations: &StationHost,
) -> Result<Vec<JoinHandle<()>>, ServiceError> {
    settings
        .check(stations.ids().iter().map(String::as_str))
        .map_err(ServiceError::Config)?;
    let interfaces = Interfaces::load().map_err(|e| ServiceError::Config(e.to_string()))?;
    let namespace = check_namespace(&settings.namespace).map_err(ServiceError::Config)?;
    let node = NodeToken {
        domain: settings.domain_id,
        zid: session.zid().to_string(),
        node_id: 0,
        namespace: namespace.clone(),
        name: settings.node.clone(),
    };
    let ros = Arc::new(Ros2 {
        settings: settings.clone(),
        namespace,
        interfaces,
        node,
        next_entity: AtomicU64::new(1),
    });
    let mut tasks = vec![hold_token(session, ros.node.key()).await?];
    tasks.push(follow_clients(session, Arc::clone(&ros), stations.clone()).await?);
    let (first, first_pass) = tokio::sync::oneshot::channel();
    let (session2, ros2, stations2) = (session.clone(), Arc::clone(&ros), stations.clone());
    tasks.push(tokio::spawn(super::follow_hosted(
        stations.clone(),
        move |id: String| {
            let (session, ros, stations) = (session2.clone(), Arc::clone(&ros2), stations2.clone());
            async move { declare_station(&session, &ros, &stations, &id).await }
        },
        |_id: &str| {},
        first,
    )));
    let _ = first_pass.await;
    Ok(tasks)
}

/// The robots present, from the client tokens of the stations' services: a robot (a node,
/// by name) is present while any of its clients of a station's services is.
async fn follow_clients(
    session: &zenoh::Session,
    ros: Arc<Ros2>,
    stations: StationHost,
) -> Result<JoinHandle<()>, ServiceError> {
    let subscriber = session
        .liveliness()
        .declare_subscriber(format!(
            "{}/{}/*/*/*/SC/**",
            names::ADMIN_SPACE,
            ros.settings.domain_id
        ))
        .history(true)
        .await
        .map_err(zerr)?;
    Ok(tokio::spawn(async move {
        // (station, robot) -> the tokens of its clients
        let mut clients: BTreeMap<(String, String), BTreeSet<String>> = BTreeMap::new();
        while let Ok(sample) = subscriber.recv_async().await {
            let key = sample.key_expr().as_str();
            let Some(token) = EntityToken::parse(key) else {
                continue;
            };
            let Some(station) = ros.station_of_service(&token.name) else {
                continue;
            };
            let robot = token.node.name;
            if let Err(why) = crate::station::check_robot_id(&robot) {
                tracing::warn!(key, %why, "ROS 2 client ignored: its node name is no robot id");
                continue;
            }
            let Some(handle) = stations.station(&station) else {
                continue;
            };
            let entry = clients.entry((station, robot.clone())).or_default();
            let was = !entry.is_empty();
            if sample.kind() == SampleKind::Put {
                entry.insert(key.to_string());
            } else {
                entry.remove(key);
            }
            let now = !entry.is_empty();
            if was != now {
                handle.robot_presence(&robot, now).await;
            }
        }
    }))
}

/// Declares one station's services, status topic and their tokens (all of them or, on an
/// error, none).
async fn declare_station(
    session: &zenoh::Session,
    ros: &Arc<Ros2>,
    stations: &StationHost,
    id: &str,
) -> Result<Vec<JoinHandle<()>>, ServiceError> {
    let Some(handle) = stations.hosted(id) else {
        return Ok(Vec::new());
    };
    let mut tasks = Vec::new();
    match declare_into(&mut tasks, session, ros, &handle, id).await {
        Ok(()) => Ok(tasks),
        Err(e) => {
            tasks.iter().for_each(JoinHandle::abort);
            Err(e)
        }
    }
}

async fn declare_into(
    tasks: &mut Vec<JoinHandle<()>>,
    session: &zenoh::Session,
    ros: &Arc<Ros2>,
    handle: &StationHandle,
    id: &str,
) -> Result<(), ServiceError> {
    let names = StationNames::new(&ros.namespace, id).map_err(ServiceError::Config)?;
    let i = &ros.interfaces;
    for (name, ros_type, kind) in [
        (&names.submit_cycle, &i.submit_cycle, Call::Submit),
        (&names.get_trajectory, &i.get_trajectory, Call::Trajectory),
    ] {
        let h = handle.clone();
        let queryable = session
            .declare_queryable(ros.key(name, ros_type))
            .complete(true)
            .callback(move |query| answer(query, kind, &h))
            .await
            .map_err(zerr)?;
        tasks.push(hold(queryable));
        let token = ros.entity(EntityKind::Service, name, ros_type, SERVICE_QOS);
        tasks.push(hold_token(session, token.key()).await?);
    }
    // the status, latched: a late subscriber (durability transient_local) gets the last one
    let status = ros.entity(EntityKind::Publisher, &names.status, &i.status, LATCHED_QOS);
    let gid = gid_of(&status.key());
    tasks.push(hold_token(session, status.key()).await?);
    let publisher = session
        .declare_publisher(ros.key(&names.status, &i.status))
        .cache(CacheConfig::default().max_samples(1))
        .publisher_detection()
        .await
        .map_err(zerr)?;
    let mut rx = handle.watch();
    tasks.push(tokio::spawn(async move {
        let mut sequence = 0;
        loop {
            let payload = encode_status(&rx.borrow_and_update().status);
            sequence += 1;
            let attachment = Attachment {
                sequence,
                timestamp_ns: now_ns(),
                gid,
            };
            if let Err(e) = publisher
                .put(payload)
                .attachment(attachment.to_bytes())
                .await
            {
                tracing::debug!(error = %e, "ROS 2 status not published");
            }
            if rx.changed().await.is_err() {
                return;
            }
        }
    }));
    Ok(())
}

#[derive(Debug, Clone, Copy)]
enum Call {
    Submit,
    Trajectory,
}

/// Nanoseconds since the Unix epoch.
fn now_ns() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
}

/// Answers a service call from Zenoh's callback: at once (a trajectory, a refusal), or a
/// cycle once the station has committed it.
fn answer(query: Query, call: Call, handle: &StationHandle) {
    let attachment = match query.attachment().map(|a| Attachment::parse(&a.to_bytes())) {
        Some(Ok(a)) => Some(a),
        other => {
            // no client can pair a reply without it; answered all the same
            let why = match other {
                Some(Err(e)) => e.to_string(),
                _ => "none".into(),
            };
            tracing::warn!(key = %query.key_expr(), attachment = %why, "ROS 2 request without a valid attachment");
            None
        }
    };
    let expected = || Some(handle.view().trajectory.cycle);
    let malformed = |message: String| ErrorMsg {
        code: ErrorCode::Malformed,
        message,
        expected_cycle: expected(),
    };
    let size = query.payload().map_or(0, |p| p.len());
    if size > MAX_CYCLE_BYTES {
        let refusal = ErrorMsg {
            code: ErrorCode::TooLarge,
            message: format!(
                "{size} bytes exceed the limit of {MAX_CYCLE_BYTES}; nothing was parsed"
            ),
            expected_cycle: expected(),
        };
        return reply(&query, attachment, &Err(refusal));
    }
    let bytes = query.payload().map(|p| p.to_bytes()).unwrap_or_default();
    match call {
        Call::Trajectory => {
            let result = decode_trajectory_request(&bytes)
                .map_err(|e| malformed(format!("not a GetTrajectory request: {e}")))
                .and_then(|robot| robot_id(robot).map_err(malformed))
                .and_then(|robot| handle.trajectory_for(robot.as_deref()));
            reply(&query, attachment, &result);
        }
        Call::Submit => {
            let decoded = decode_submit_request(&bytes)
                .map_err(|e| malformed(format!("not a SubmitCycle request: {e}")))
                .and_then(|(robot, msg)| Ok((robot_id(robot).map_err(malformed)?, msg)));
            match decoded {
                Err(refusal) => reply(&query, attachment, &Err(refusal)),
                Ok((robot, msg)) => handle.submit_then(msg, robot, move |result| {
                    reply(&query, attachment, &result);
                }),
            }
        }
    }
}

/// The request's `robot`: empty is a robot that does not name itself.
fn robot_id(robot: String) -> Result<Option<String>, String> {
    if robot.is_empty() {
        return Ok(None);
    }
    crate::station::check_robot_id(&robot).map_err(|why| format!("robot: {why}"))?;
    Ok(Some(robot))
}

/// Sends the response, with the request's sequence number and GID.
fn reply(query: &Query, attachment: Option<Attachment>, result: &Result<TrajectoryMsg, ErrorMsg>) {
    if let Err(e) = result {
        if matches!(e.code, ErrorCode::Malformed | ErrorCode::TooLarge) {
            tracing::warn!(key = %query.key_expr(), code = %crate::protocol::wire_name(&e.code), message = %e.message, "ROS 2 request refused");
        }
    }
    let mut builder = query.reply(query.key_expr().clone(), encode_reply(result));
    if let Some(a) = attachment {
        builder = builder.attachment(a.reply(now_ns()).to_bytes());
    }
    if let Err(e) = builder.wait() {
        tracing::warn!(key = %query.key_expr(), error = %e, "ROS 2 reply not sent");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stations_get_ros_names_under_the_namespace() {
        let n = StationNames::new("/rehab", "station-1").unwrap();
        assert_eq!(n.submit_cycle, "/rehab/station_1/submit_cycle");
        assert_eq!(n.status, "/rehab/station_1/status");
        let root = StationNames::new("/", "bay-2").unwrap();
        assert_eq!(root.get_trajectory, "/bay_2/get_trajectory");
        let s = Ros2Settings::default();
        assert!(s.check(["station-1"]).is_ok());
        assert!(s.check(["1st"]).is_err());
        let far = Ros2Settings {
            domain_id: 233,
            ..Ros2Settings::default()
        };
        assert!(far.check([]).is_err());
    }
}
