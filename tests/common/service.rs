//! Helpers of the tests that run the real service: a service (with or without its
//! dashboard) on a loopback port from [`super::ports`], Zenoh client sessions and queries,
//! accounts, and the same station run offline.

use std::path::Path;
use std::time::{Duration, Instant};

use super::{ports, station};
use rehab_ilc::accounts::{self, Role};
use rehab_ilc::app::{App, ServeConfig, DATABASE};
use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::protocol::{ErrorCode, ErrorMsg, TrajectoryMsg};
use rehab_ilc::robot::{run_cycle, RobotOptions};
use rehab_ilc::service::ZenohSettings;

/// A service configuration on `port` with `stations` (patients P-000, P-001, ...).
pub fn config(dir: &Path, port: u16, stations: &[&str]) -> ServeConfig {
    let mut c = ServeConfig {
        data_dir: dir.to_path_buf(),
        zenoh: ZenohSettings {
            listen: vec![format!("tcp/127.0.0.1:{port}")],
            ..ZenohSettings::default()
        },
        stations: Vec::new(),
        ..ServeConfig::default()
    };
    for (i, id) in stations.iter().enumerate() {
        c.stations.push(station::spec(id, &format!("P-{i:03}")));
    }
    c
}

/// Client settings connecting to a service on `port`.
pub fn client(port: u16) -> ZenohSettings {
    ZenohSettings {
        listen: Vec::new(),
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        ..ZenohSettings::default()
    }
}

/// A virtual robot at full speed.
pub fn robot(station: &str, knee: KneeType, cycles: u64, seed: u64, port: u16) -> RobotOptions {
    // a new id per robot made here (tests that mean one robot restarting reuse its options)
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    RobotOptions {
        station: station.into(),
        robot_id: format!("test-robot-{}-{n}", std::process::id()),
        wait_while_busy: false,
        on_trajectory: None,
        knee,
        cycles,
        speedup: 0.0,
        seed,
        prefix: "rehab".into(),
        zenoh: client(port),
        patience: Duration::from_secs(20),
    }
}

/// A Zenoh client session.
pub async fn session(port: u16) -> zenoh::Session {
    zenoh::open(client(port).to_zenoh().unwrap()).await.unwrap()
}

/// One query; `Ok(payload)` or `Err(ErrorMsg)`; panics when nobody answers.
pub async fn get(
    s: &zenoh::Session,
    key: &str,
    payload: Option<String>,
) -> Result<String, ErrorMsg> {
    for _ in 0..50 {
        let mut g = s.get(key).timeout(Duration::from_secs(5));
        if let Some(p) = payload.clone() {
            g = g.payload(p);
        }
        let replies = g.await.unwrap();
        if let Ok(reply) = replies.recv_async().await {
            return match reply.result() {
                Ok(sample) => {
                    Ok(String::from_utf8(sample.payload().to_bytes().into_owned()).unwrap())
                }
                Err(e) => Err(serde_json::from_slice(&e.payload().to_bytes()).unwrap()),
            };
        }
        tokio::time::sleep(Duration::from_millis(100)).await; // not connected yet
    }
    panic!("no answer on {key}");
}

/// `Some(payload)` of the first reply, `None` when nothing answers within 2 s (3 tries).
pub async fn ask(s: &zenoh::Session, key: &str, payload: Option<String>) -> Option<String> {
    for _ in 0..3 {
        let mut g = s.get(key).timeout(Duration::from_secs(2));
        if let Some(p) = payload.clone() {
            g = g.payload(p);
        }
        let replies = g.await.ok()?;
        if let Ok(reply) = replies.recv_async().await {
            return Some(match reply.result() {
                Ok(sample) => String::from_utf8(sample.payload().to_bytes().into_owned()).unwrap(),
                Err(e) => String::from_utf8(e.payload().to_bytes().into_owned()).unwrap(),
            });
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    None
}

/// The trajectory a robot fetches now over Zenoh (a query naming no robot: served while the
/// station is bound to none). A robot that has just finished is still bound until its
/// liveliness token's removal reaches the service, so `station_busy` is asked again for up
/// to 10 s; any other refusal panics at once.
pub async fn trajectory(s: &zenoh::Session, station: &str) -> TrajectoryMsg {
    let key = format!("rehab/{station}/trajectory");
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        match get(s, &key, None).await {
            Ok(payload) => return serde_json::from_str(&payload).unwrap(),
            Err(e) if e.code == ErrorCode::StationBusy && Instant::now() < deadline => {
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
            Err(e) => panic!("{key} refused: {e:?}"),
        }
    }
}

/// Waits (up to 10 s) until `station` of `app` is bound to no robot: a robot that has just
/// finished stays bound until its liveliness token's removal reaches the station, and a
/// service closed before that keeps the binding (stored) across its restart.
pub async fn until_unbound(app: &App, station: &str) {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let status = app
            .station(station)
            .expect("a hosted station")
            .view()
            .status;
        if status.robot.is_none() {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "{station} stays bound: {status:?}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// The trajectory the robot `robot` (as it names itself) fetches now over Zenoh.
pub async fn trajectory_as(s: &zenoh::Session, station: &str, robot: &str) -> TrajectoryMsg {
    let replies = s
        .get(format!("rehab/{station}/trajectory"))
        .attachment(robot.to_string())
        .timeout(Duration::from_secs(5))
        .await
        .unwrap();
    let reply = replies.recv_async().await.expect("an answer");
    let sample = reply.result().expect("a trajectory");
    serde_json::from_slice(&sample.payload().to_bytes()).unwrap()
}

/// Creates an account directly in the service database.
pub fn add_account(dir: &Path, name: &str, role: Role, password: &str) {
    let mut store = station::store(&dir.join(DATABASE));
    accounts::add_user(&mut store, name, role, password, "test").unwrap();
}

/// Starts the service of `make(port)` on a fresh port from [`ports::port`]; a start refused
/// because the address is in use (taken since the port was checked) is retried on another
/// fresh port. Returns the service and its Zenoh port.
pub async fn start(mut make: impl FnMut(u16) -> ServeConfig) -> (App, u16) {
    let mut last = String::new();
    for _ in 0..ports::ATTEMPTS {
        let port = ports::port();
        match App::start(&make(port)).await {
            Ok(service) => return (service, port),
            Err(e) if ports::in_use(&e.to_string()) => last = e.to_string(),
            Err(e) => panic!("service did not start: {e}"),
        }
    }
    panic!("no free port in {} attempts: {last}", ports::ATTEMPTS);
}

/// Starts the service of `cfg` again on its own port (after a stop); retries for a while if
/// the port is still held.
pub async fn restart(cfg: &ServeConfig) -> App {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        match App::start(cfg).await {
            Ok(service) => return service,
            Err(e) if ports::in_use(&e.to_string()) && Instant::now() < deadline => {
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            Err(e) => panic!("service did not restart: {e}"),
        }
    }
}

/// The Zenoh port of a configuration made by [`config`].
pub fn zenoh_port(cfg: &ServeConfig) -> u16 {
    cfg.zenoh.listen[0]
        .rsplit(':')
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

/// A running service with its dashboard on a loopback port the dashboard's listener holds
/// from the start (bound to port 0, never let go).
pub struct Running {
    pub service: App,
    pub base: String,
    pub zenoh_port: u16,
    /// Its configuration, to restart it with.
    pub config: ServeConfig,
    dashboard: tokio::task::JoinHandle<()>,
}

impl Running {
    /// Starts the service of `make(port)` on a fresh port (see [`start`]) and its dashboard.
    pub async fn start(mut make: impl FnMut(u16) -> ServeConfig) -> Self {
        let mut config = None;
        let (service, _) = start(|port| {
            let c = make(port);
            config = Some(c.clone());
            c
        })
        .await;
        Self::with(service, config.unwrap()).await
    }

    /// Starts the service of `cfg` again on its own port (see [`restart`]) and its dashboard.
    pub async fn restart(cfg: &ServeConfig) -> Self {
        Self::with(restart(cfg).await, cfg.clone()).await
    }

    async fn with(service: App, config: ServeConfig) -> Self {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let base = format!("http://{}", listener.local_addr().unwrap());
        let dashboard = service.dashboard(&config.dashboard).await;
        let dashboard = tokio::spawn(async move {
            dashboard.serve(listener).await.unwrap();
        });
        Self {
            service,
            base,
            zenoh_port: zenoh_port(&config),
            config,
            dashboard,
        }
    }

    /// Stops both.
    pub async fn stop(self) {
        self.dashboard.abort();
        self.service.close().await;
    }
}

/// The same station run offline: station logic and patient in-process, no network.
pub fn offline(
    station: &str,
    patient: &str,
    knee: KneeType,
    cycles: u64,
    seed: u64,
) -> Vec<TrajectoryMsg> {
    let dir = tempfile::tempdir().unwrap();
    let (mut st, mut store) = super::station::open(
        super::station::spec(station, patient),
        &dir.path().join("offline.sqlite"),
    );
    let mut t = st.trajectory();
    let mut p = LegPressPatient::new(
        knee,
        t.ts,
        SimulationOptions {
            seed,
            ..SimulationOptions::default()
        },
    );
    let mut out = vec![t.clone()];
    for _ in 0..cycles {
        let msg = run_cycle(&mut p, &t);
        t = st.submit(&msg, &mut store).unwrap();
        out.push(t.clone());
    }
    out
}
