//! Helpers of the tests that run the real service: free loopback ports, a service with
//! its dashboard on TCP loopback, Zenoh client sessions and queries, accounts.

use std::net::TcpListener;
use std::path::Path;
use std::time::Duration;

use rehab_ilc::accounts::{self, Role};
use rehab_ilc::app::{App, ServeConfig, DATABASE};
use rehab_ilc::dashboard::DashboardSettings;
use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::protocol::{ErrorMsg, TrajectoryMsg};
use rehab_ilc::robot::{run_cycle, RobotOptions};
use rehab_ilc::service::ZenohSettings;
use rehab_ilc::station::{Station, StationConfig};
use rehab_ilc::station::{StationId, StationSpec};
use rehab_ilc::storage::SqliteStore;

/// A port nobody listens on right now.
pub fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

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
        c.stations.push(StationSpec::new(
            StationId::parse(id).unwrap(),
            &format!("P-{i:03}"),
        ));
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
    RobotOptions {
        station: station.into(),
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

/// The trajectory a robot fetches now over Zenoh.
pub async fn trajectory(s: &zenoh::Session, station: &str) -> TrajectoryMsg {
    serde_json::from_str(
        &get(s, &format!("rehab/{station}/trajectory"), None)
            .await
            .unwrap(),
    )
    .unwrap()
}

/// Creates an account directly in the service database.
pub fn add_account(dir: &Path, name: &str, role: Role, password: &str) {
    let mut store = SqliteStore::open(&dir.join(DATABASE)).unwrap();
    accounts::add_user(&mut store, name, role, password, "test").unwrap();
}

/// A running service with its dashboard on a free loopback port.
pub struct Running {
    pub service: App,
    pub base: String,
    pub zenoh_port: u16,
    dashboard: tokio::task::JoinHandle<()>,
}

impl Running {
    /// Starts the service of `cfg` and its dashboard.
    pub async fn start(cfg: &ServeConfig) -> Self {
        let service = App::start(cfg).await.unwrap();
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let base = format!("http://{}", listener.local_addr().unwrap());
        let dashboard = service.dashboard(&DashboardSettings::default());
        let dashboard = tokio::spawn(async move {
            dashboard.serve(listener).await.unwrap();
        });
        let zenoh_port = cfg.zenoh.listen[0]
            .rsplit(':')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        Self {
            service,
            base,
            zenoh_port,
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
    let device = rehab_ilc::limits::InputLimits::paper();
    let spec = StationSpec::new(StationId::parse(station).unwrap(), patient);
    let cfg = StationConfig::new(spec, &device).unwrap();
    let mut store = SqliteStore::open(&dir.path().join("offline.sqlite")).unwrap();
    let mut st = Station::open(cfg, &device, &mut store).unwrap();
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
