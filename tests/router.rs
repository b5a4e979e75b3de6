//! The clinic layout with the real router: a `zenohd` process runs `deploy/zenohd.json5`
//! (mutual TLS, per-station access control by certificate common name), the service connects
//! to it with `deploy/zenoh-service-router.json5` and the robots with
//! `deploy/zenoh-robot-tls.json5`, all with certificates made at test time.
//!
//! The router binary: `$ZENOHD`, else `zenohd` on `PATH`, else `$CARGO_HOME/bin/zenohd`
//! (`~/.cargo/bin/zenohd`). Without one the test fails, saying how to install it
//! (`cargo install zenohd --version 1.10.2 --locked`, the Zenoh version of Cargo.lock).
//! `ZENOHD_LOG=1` prints the router's log at the end (it is printed anyway on failure).

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::pki::{assert_plain_tcp_refused, clinic, deploy_config};
use common::service::ask;
use common::{ports, station};
use rehab_ilc::app::{App, ServeConfig};
use rehab_ilc::plant::KneeType;
use rehab_ilc::protocol::{CycleMsg, StatusMsg, TrajectoryMsg};
use rehab_ilc::robot::{run_robot, RobotOptions};
use rehab_ilc::service::ZenohSettings;

const INSTALL: &str = "install it with `cargo install zenohd --version 1.10.2 --locked` \
     (the zenoh version of Cargo.lock; .ci/run does this) or point ZENOHD at the binary";

/// A running zenohd, killed when dropped.
struct Zenohd {
    child: Child,
    port: u16,
    log: PathBuf,
}

impl Zenohd {
    /// Starts zenohd with `deploy/zenohd.json5` (certificates from `tls`) on a fresh
    /// loopback port and waits until it accepts connections; a port taken in between is
    /// retried on another.
    async fn start(dir: &Path, tls: &Path) -> Self {
        let binary = common::zenohd::binary();
        let version = Command::new(&binary).arg("--version").output();
        eprintln!(
            "{}: {}",
            binary.display(),
            version.map_or_else(
                |e| e.to_string(),
                |o| String::from_utf8_lossy(&o.stdout).trim().to_string()
            )
        );
        let mut last = String::new();
        for _ in 0..ports::ATTEMPTS {
            let port = ports::port();
            let config = dir.join(format!("zenohd-{port}.json5"));
            std::fs::write(&config, deploy_config("zenohd.json5", tls, port, "")).unwrap();
            let log = dir.join(format!("zenohd-{port}.log"));
            let out = std::fs::File::create(&log).unwrap();
            let child = Command::new(&binary)
                .arg("-c")
                .arg(&config)
                .env("RUST_LOG", "info")
                .stdin(Stdio::null())
                .stdout(out.try_clone().unwrap())
                .stderr(out)
                .spawn()
                .unwrap_or_else(|e| panic!("{} did not start: {e}; {INSTALL}", binary.display()));
            let mut router = Self { child, port, log };
            match router.listening().await {
                Ok(()) => return router,
                Err(text) if ports::in_use(&text) => last = text,
                Err(text) => panic!("zenohd did not come up on port {port}:\n{text}"),
            }
        }
        panic!(
            "zenohd: no free port in {} attempts:\n{last}",
            ports::ATTEMPTS
        );
    }

    /// Waits until the TLS listener accepts TCP connections; `Err(log)` if zenohd exits or
    /// does not listen within 30 s.
    async fn listening(&mut self) -> Result<(), String> {
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return Err(format!("exited ({status}):\n{}", self.log_text()));
            }
            if tokio::net::TcpStream::connect(("localhost", self.port))
                .await
                .is_ok()
            {
                return Ok(());
            }
            if Instant::now() > deadline {
                return Err(format!("not listening after 30 s:\n{}", self.log_text()));
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    /// Whether the router's log shows `needle` within 5 s.
    async fn logged(&self, needle: &str) -> bool {
        let deadline = Instant::now() + Duration::from_secs(5);
        while Instant::now() < deadline {
            if self.log_text().contains(needle) {
                return true;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        false
    }

    fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Zenohd {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        if std::thread::panicking() || std::env::var_os("ZENOHD_LOG").is_some() {
            eprintln!("zenohd log:\n{}", self.log_text());
        }
    }
}

/// Zenoh settings of a robot with certificate `<tls>/<robot>.pem` connecting to the router
/// (`deploy/zenoh-robot-tls.json5`).
fn robot_settings(dir: &Path, tls: &Path, port: u16, robot: &str) -> ZenohSettings {
    let file = dir.join(format!("{robot}.json5"));
    std::fs::write(
        &file,
        deploy_config("zenoh-robot-tls.json5", tls, port, robot),
    )
    .unwrap();
    ZenohSettings {
        mode: "client".into(),
        listen: Vec::new(),
        connect: vec![format!("tls/localhost:{port}")],
        multicast_scouting: false,
        config_file: Some(file),
    }
}

async fn robot_session(
    dir: &Path,
    tls: &Path,
    port: u16,
    robot: &str,
) -> zenoh::Result<zenoh::Session> {
    zenoh::open(robot_settings(dir, tls, port, robot).to_zenoh().unwrap()).await
}

fn online(service: &App, station: &str) -> bool {
    service.station(station).unwrap().view().status.robot_online
}

/// Waits up to 10 s for the service to see `station`'s robot as `online`.
async fn wait_online(service: &App, station: &str, want: bool) -> bool {
    let deadline = Instant::now() + Duration::from_secs(10);
    while Instant::now() < deadline {
        if online(service, station) == want {
            return true;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    false
}

/// Waits up to 10 s for a status publication saying `station`'s robot is online.
async fn status_shows_online(
    station: &str,
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
) -> bool {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    while let Ok(Ok(sample)) = tokio::time::timeout_at(deadline, sub.recv_async()).await {
        let status: StatusMsg = serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
        if status.station == station && status.robot_online {
            return true;
        }
    }
    false
}

/// The service of stations 1 and 2 as a client of the router on `port`
/// (`deploy/zenoh-service-router.json5` with the certificate `rehab-service`).
fn service_config(dir: &Path, tls: &Path, port: u16) -> ServeConfig {
    let file = dir.join("service.json5");
    std::fs::write(
        &file,
        deploy_config("zenoh-service-router.json5", tls, port, ""),
    )
    .unwrap();
    let mut cfg = ServeConfig {
        data_dir: dir.to_path_buf(),
        zenoh: ZenohSettings {
            mode: "client".into(),
            listen: Vec::new(),
            connect: vec![format!("tls/localhost:{port}")],
            multicast_scouting: false,
            config_file: Some(file),
        },
        stations: Vec::new(),
        ..ServeConfig::default()
    };
    cfg.stations.push(station::spec("station-1", "P-000"));
    cfg.stations.push(station::spec("station-2", "P-001"));
    cfg
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_router_confines_each_robot_certificate_to_its_station() {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .try_init();
    let dir = tempfile::tempdir().unwrap();
    let tls = clinic(
        dir.path(),
        &[
            ("router", "zenohd"),
            ("service", "rehab-service"),
            ("robot-station-1", "robot-station-1"),
            ("robot-station-2", "robot-station-2"),
        ],
    );

    let router = Zenohd::start(dir.path(), &tls).await;
    let port = router.port;
    let service = App::start(&service_config(dir.path(), &tls, port))
        .await
        .expect("the service connects to the router with its certificate");
    assert!(!online(&service, "station-1") && !online(&service, "station-2"));

    // the station-1 robot reaches station 1 through the router ...
    let robot = robot_session(dir.path(), &tls, port, "robot-station-1")
        .await
        .expect("robot-station-1 connects");
    let t: TrajectoryMsg = serde_json::from_str(
        &ask(&robot, "rehab/station-1/trajectory", None)
            .await
            .expect("own station answers through the router"),
    )
    .unwrap();
    assert_eq!(t.station, "station-1");
    // ... and the virtual robot runs cycles there (token, fetch, submit), as a peer like
    // `rehab-ilc robot` (whose settings override the file's client mode; no listener)
    let report = run_robot(&RobotOptions {
        station: "station-1".into(),
        knee: KneeType::Normal,
        cycles: 2,
        speedup: 0.0,
        seed: 1,
        prefix: "rehab".into(),
        zenoh: ZenohSettings {
            mode: "peer".into(),
            ..robot_settings(dir.path(), &tls, port, "robot-station-1")
        },
        patience: Duration::from_secs(20),
    })
    .await
    .expect("the virtual robot runs through the router");
    assert_eq!(report.accepted, 2);
    assert_eq!(
        service
            .station("station-1")
            .unwrap()
            .view()
            .trajectory
            .cycle,
        3
    );

    // it cannot read station 2, nor both stations by a wildcard
    assert_eq!(ask(&robot, "rehab/station-2/trajectory", None).await, None);
    assert_eq!(ask(&robot, "rehab/*/trajectory", None).await, None);
    // nor the router's admin space (`@/**` would also match the robot session's own admin
    // space, which answers locally)
    assert_eq!(ask(&robot, "@/*/router", None).await, None);
    // nor submit a cycle to station 2: no answer, station 2 unchanged
    let other = service.station("station-2").unwrap().view();
    let n = other.trajectory.alpha.len();
    let forged = CycleMsg {
        cycle: other.trajectory.cycle,
        alpha: other.trajectory.alpha.clone(),
        y: other.trajectory.y.clone(),
        m: vec![1.0; n],
        theta: vec![-40.0; n],
        aborted: false,
    };
    let forged = serde_json::to_string(&forged).unwrap();
    assert_eq!(
        ask(&robot, "rehab/station-2/cycle", Some(forged.clone())).await,
        None
    );

    // its live samples reach station 1 through the router, never station 2
    let live = |station: &str| {
        let v = service.station(station).unwrap().view();
        serde_json::json!({"cycle": v.trajectory.cycle, "first": 0, "m": [0.25, 0.5]}).to_string()
    };
    robot
        .put("rehab/station-2/live", live("station-2"))
        .await
        .unwrap();
    robot
        .put("rehab/station-1/live", live("station-1"))
        .await
        .unwrap();
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    while service.station("station-1").unwrap().live_trace().m != [0.25, 0.5] {
        assert!(
            std::time::Instant::now() < deadline,
            "live samples of station 1 did not arrive"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(
        service
            .station("station-2")
            .unwrap()
            .live_trace()
            .m
            .is_empty(),
        "station 1's certificate published to station 2"
    );

    // it may follow station 1's status, not station 2's
    let own_status = robot
        .declare_subscriber("rehab/station-1/status")
        .await
        .unwrap();
    let other_status = robot
        .declare_subscriber("rehab/station-2/status")
        .await
        .unwrap();

    // station 2's robot token declared with station 1's certificate never reaches the
    // service, while station 1's own token, declared after it on the same session, does
    let forged_token = robot
        .liveliness()
        .declare_token(format!("rehab/station-2/robot/{}", robot.zid()))
        .await
        .unwrap();
    let own_token = robot
        .liveliness()
        .declare_token(format!("rehab/station-1/robot/{}", robot.zid()))
        .await
        .unwrap();
    assert!(
        wait_online(&service, "station-1", true).await,
        "station 1's robot is seen online"
    );
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert!(
        !online(&service, "station-2"),
        "a station-1 certificate made station 2's robot online"
    );
    assert!(
        status_shows_online("station-1", &own_status).await,
        "station 1's status publication reaches its robot"
    );
    // the robot may see whether the service is up
    let service_tokens = robot
        .liveliness()
        .get("rehab/service/**")
        .timeout(Duration::from_secs(2))
        .await
        .unwrap();
    let seen = service_tokens
        .recv_async()
        .await
        .expect("the service's token");
    assert!(seen
        .result()
        .unwrap()
        .key_expr()
        .as_str()
        .starts_with("rehab/service/"));
    assert_eq!(
        service.station("station-2").unwrap().view(),
        other,
        "station 2 unchanged"
    );

    // station 2's own certificate does all of that: the refusals above were the router's
    let robot2 = robot_session(dir.path(), &tls, port, "robot-station-2")
        .await
        .expect("robot-station-2 connects");
    let status2 = robot2
        .declare_subscriber("rehab/station-2/status")
        .await
        .unwrap();
    let t2: TrajectoryMsg = serde_json::from_str(
        &ask(&robot2, "rehab/station-2/trajectory", None)
            .await
            .expect("station 2 answers its own robot"),
    )
    .unwrap();
    assert_eq!(t2.station, "station-2");
    let answer = ask(&robot2, "rehab/station-2/cycle", Some(forged))
        .await
        .expect("station 2 answers a cycle from its own robot");
    let next: TrajectoryMsg = serde_json::from_str(&answer).unwrap();
    assert_eq!(next.cycle, other.trajectory.cycle + 1);
    let token2 = robot2
        .liveliness()
        .declare_token(format!("rehab/station-2/robot/{}", robot2.zid()))
        .await
        .unwrap();
    assert!(
        wait_online(&service, "station-2", true).await,
        "station 2's robot is seen online with its own certificate"
    );
    assert!(
        status_shows_online("station-2", &status2).await,
        "station 2's status publication reaches its robot"
    );
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(
        other_status.try_recv().unwrap().is_none(),
        "station 2's status reached the station-1 robot"
    );
    token2.undeclare().await.unwrap();
    assert!(wait_online(&service, "station-2", false).await);
    // station 1's token goes with its robot
    drop(forged_token);
    own_token.undeclare().await.unwrap();
    assert!(wait_online(&service, "station-1", false).await);
    robot2.close().await.unwrap();
    robot.close().await.unwrap();

    // a certificate from another CA, none at all, or plain TCP: no session with the router
    assert!(
        robot_session(dir.path(), &tls, port, "rogue")
            .await
            .is_err(),
        "a foreign CA's certificate connected"
    );
    // (refused by the router's TLS: zenoh 1.10's words in its log)
    assert!(
        router
            .logged("invalid peer certificate: UnknownIssuer")
            .await
    );
    let mut bare = robot_settings(dir.path(), &tls, port, "robot-station-1");
    bare.config_file = None;
    let mut c = bare.to_zenoh().unwrap();
    c.insert_json5(
        "transport/link/tls/root_ca_certificate",
        &format!("{:?}", tls.join("ca.pem").display().to_string()),
    )
    .unwrap();
    assert!(zenoh::open(c).await.is_err(), "no client certificate");
    assert!(router.logged("peer sent no certificates").await);
    assert_plain_tcp_refused(port).await;

    service.close().await;
    drop(router);
}
