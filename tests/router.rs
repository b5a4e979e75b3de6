//! The clinic layout with the real router: a `zenohd` process runs `deploy/zenohd.json5`
//! (mutual TLS, per-station access control by certificate common name), the service connects
//! to it with `deploy/zenoh-service-router.json5` and the robots with
//! `deploy/zenoh-robot-tls.json5`, all with certificates made at test time.
//!
//! The two-router layout of the highly available service (`deploy/ha.md`, "Layout"): two
//! `zenohd` run `deploy/zenohd-ha-1.json5` and `deploy/zenohd-ha-2.json5`, linked to each
//! other; a robot on one router reaches the service on the other under the same access
//! control, and clients listing both routers move to the other when theirs is killed.
//!
//! The router binary: `$ZENOHD`, else `zenohd` on `PATH`, else `$CARGO_HOME/bin/zenohd`
//! (`~/.cargo/bin/zenohd`). Without one the test fails, saying how to install it
//! (`cargo install zenohd --version 1.10.2 --locked`, the Zenoh version of Cargo.lock).
//! `ZENOHD_LOG=1` prints the router's log at the end (it is printed anyway on failure).

mod common;

use std::collections::BTreeSet;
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
use zenoh::sample::SampleKind;

const INSTALL: &str = "install it with `cargo install zenohd --version 1.10.2 --locked` \
     (the zenoh version of Cargo.lock; .ci/run does this) or point ZENOHD at the binary";

/// A running zenohd, killed when dropped.
struct Zenohd {
    child: Child,
    port: u16,
    config: PathBuf,
    log: PathBuf,
}

/// Prints which zenohd binary the test runs, and its version.
fn print_version() {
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
}

/// `deploy/zenohd-ha-<n>.json5` (router `n` of the two-router layout) listening on `port` and
/// connecting to the other router on `other_port`, certificates from `tls`.
fn ha_router_config(n: u8, tls: &Path, port: u16, other_port: u16) -> String {
    let other = 3 - n;
    let text = deploy_config(&format!("zenohd-ha-{n}.json5"), tls, port, "").replace(
        &format!("zenohd-{other}.example-clinic.org:7447"),
        &format!("localhost:{other_port}"),
    );
    assert!(
        text.contains(&format!("endpoints: [\"tls/localhost:{other_port}\"]")),
        "deploy/zenohd-ha-{n}.json5 does not connect to zenohd-{other}:\n{text}"
    );
    text
}

impl Zenohd {
    /// Starts zenohd with `deploy/zenohd.json5` (certificates from `tls`) on a fresh
    /// loopback port and waits until it accepts connections; a port taken in between is
    /// retried on another.
    async fn start(dir: &Path, tls: &Path) -> Self {
        print_version();
        let mut last = String::new();
        for _ in 0..ports::ATTEMPTS {
            let port = ports::port();
            let config = deploy_config("zenohd.json5", tls, port, "");
            let mut router = Self::spawn(dir, "zenohd", port, &config);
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

    /// Starts routers 1 and 2 of the two-router layout (`deploy/zenohd-ha-1.json5` and
    /// `-2.json5`, certificates `zenohd-1` and `zenohd-2` from `tls`), each on a fresh
    /// loopback port and connecting to the other, and waits until both accept connections
    /// (not until they are linked: that happens in the background). A port taken in between
    /// is retried on another pair.
    async fn start_pair(dir: &Path, tls: &Path) -> (Self, Self) {
        print_version();
        let mut last = String::new();
        for _ in 0..ports::ATTEMPTS {
            let (p1, p2) = (ports::port(), ports::port());
            let mut r1 = Self::spawn(dir, "zenohd-ha-1", p1, &ha_router_config(1, tls, p1, p2));
            let mut r2 = Self::spawn(dir, "zenohd-ha-2", p2, &ha_router_config(2, tls, p2, p1));
            match (r1.listening().await, r2.listening().await) {
                (Ok(()), Ok(())) => return (r1, r2),
                (Err(text), _) | (_, Err(text)) if ports::in_use(&text) => last = text,
                (Err(text), _) | (_, Err(text)) => {
                    panic!("the two zenohd did not come up on ports {p1}, {p2}:\n{text}")
                }
            }
        }
        panic!(
            "zenohd pair: no free ports in {} attempts:\n{last}",
            ports::ATTEMPTS
        );
    }

    /// Writes `config` to `<dir>/<name>-<port>.json5` and runs zenohd on it.
    fn spawn(dir: &Path, name: &str, port: u16, config: &str) -> Self {
        let path = dir.join(format!("{name}-{port}.json5"));
        std::fs::write(&path, config).unwrap();
        let log = dir.join(format!("{name}-{port}.log"));
        Self {
            child: Self::run(&path, &log),
            port,
            config: path,
            log,
        }
    }

    /// A zenohd process on `config`, its output appended to `log`.
    fn run(config: &Path, log: &Path) -> Child {
        let binary = common::zenohd::binary();
        let out = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(log)
            .unwrap();
        Command::new(&binary)
            .arg("-c")
            .arg(config)
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(out.try_clone().unwrap())
            .stderr(out)
            .spawn()
            .unwrap_or_else(|e| panic!("{} did not start: {e}; {INSTALL}", binary.display()))
    }

    /// Kills the router with SIGKILL, as a crash would: its sessions end at once.
    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// Starts the killed router again, same configuration and port, and waits until it
    /// accepts connections (its log goes on in the same file).
    async fn restart(&mut self) {
        self.kill();
        self.child = Self::run(&self.config, &self.log);
        if let Err(text) = self.listening().await {
            panic!("zenohd did not come back on port {}:\n{text}", self.port);
        }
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
            eprintln!("zenohd log ({}):\n{}", self.log.display(), self.log_text());
        }
    }
}

/// Zenoh settings of a robot with certificate `<tls>/<robot>.pem` connecting to the router on
/// `port` (`deploy/zenoh-robot-tls.json5`).
fn robot_settings(dir: &Path, tls: &Path, port: u16, robot: &str) -> ZenohSettings {
    robot_settings_via(dir, tls, &[port], robot)
}

/// Zenoh settings of a robot with certificate `<tls>/<robot>.pem` listing the routers on
/// `ports`, in that order (`deploy/zenoh-robot-tls.json5`).
fn robot_settings_via(dir: &Path, tls: &Path, ports: &[u16], robot: &str) -> ZenohSettings {
    let file = dir.join(format!("{robot}.json5"));
    std::fs::write(
        &file,
        deploy_config("zenoh-robot-tls.json5", tls, ports[0], robot),
    )
    .unwrap();
    ZenohSettings {
        mode: "client".into(),
        listen: Vec::new(),
        connect: endpoints(ports),
        multicast_scouting: false,
        config_file: Some(file),
    }
}

/// The TLS endpoints of the routers on `ports`.
fn endpoints(ports: &[u16]) -> Vec<String> {
    ports.iter().map(|p| format!("tls/localhost:{p}")).collect()
}

async fn robot_session(
    dir: &Path,
    tls: &Path,
    port: u16,
    robot: &str,
) -> zenoh::Result<zenoh::Session> {
    robot_session_via(dir, tls, &[port], robot).await
}

async fn robot_session_via(
    dir: &Path,
    tls: &Path,
    ports: &[u16],
    robot: &str,
) -> zenoh::Result<zenoh::Session> {
    zenoh::open(
        robot_settings_via(dir, tls, ports, robot)
            .to_zenoh()
            .unwrap(),
    )
    .await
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

/// The virtual robot of station 1 (its certificate, the router on `port`) runs two cycles
/// there (token, fetch, submit), as a peer like `rehab-ilc robot` (whose settings override
/// the file's client mode; no listener).
async fn runs_two_cycles_on_station_1(dir: &Path, tls: &Path, port: u16, service: &App) {
    let report = run_robot(&RobotOptions {
        station: "station-1".into(),
        // under mutual TLS a robot's id is its certificate's common name (proto/README.md)
        robot_id: "robot-station-1".into(),
        wait_while_busy: false,
        on_trajectory: None,
        knee: KneeType::Normal,
        cycles: 2,
        speedup: 0.0,
        seed: 1,
        prefix: "rehab".into(),
        zenoh: ZenohSettings {
            mode: "peer".into(),
            ..robot_settings(dir, tls, port, "robot-station-1")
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
}

/// With station 1's certificate, `robot` declares station 2's robot token, then station 1's
/// own on the same session: the service sees station 1's robot online, never station 2's,
/// and station 1's status (online) reaches the robot on `own_status`. Returns both tokens
/// (forged, own), still declared.
async fn tokens_of_station_1(
    robot: &zenoh::Session,
    service: &App,
    own_status: &zenoh::pubsub::Subscriber<
        zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>,
    >,
) -> (
    zenoh::liveliness::LivelinessToken,
    zenoh::liveliness::LivelinessToken,
) {
    let forged = robot
        .liveliness()
        .declare_token(format!("rehab/station-2/robot/{}", robot.zid()))
        .await
        .unwrap();
    let own = robot
        .liveliness()
        .declare_token(format!("rehab/station-1/robot/{}", robot.zid()))
        .await
        .unwrap();
    assert!(
        wait_online(service, "station-1", true).await,
        "station 1's robot is seen online"
    );
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert!(
        !online(service, "station-2"),
        "a station-1 certificate made station 2's robot online"
    );
    assert!(
        status_shows_online("station-1", own_status).await,
        "station 1's status publication reaches its robot"
    );
    (forged, own)
}

/// A well-formed cycle for `station`'s pending trajectory, as JSON (what a robot of another
/// station might try to submit).
fn forged_cycle(service: &App, station: &str) -> String {
    let other = service.station(station).unwrap().view();
    let n = other.trajectory.alpha.len();
    serde_json::to_string(&CycleMsg {
        cycle: other.trajectory.cycle,
        alpha: other.trajectory.alpha.clone(),
        y: other.trajectory.y.clone(),
        m: vec![1.0; n],
        theta: vec![-40.0; n],
        aborted: false,
        force: None,
    })
    .unwrap()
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
    // ... and the virtual robot runs cycles there
    runs_two_cycles_on_station_1(dir.path(), &tls, port, &service).await;

    // it cannot read station 2, nor both stations by a wildcard
    assert_eq!(ask(&robot, "rehab/station-2/trajectory", None).await, None);
    assert_eq!(ask(&robot, "rehab/*/trajectory", None).await, None);
    // nor the router's admin space (`@/**` would also match the robot session's own admin
    // space, which answers locally)
    assert_eq!(ask(&robot, "@/*/router", None).await, None);
    // nor submit a cycle to station 2: no answer, station 2 unchanged
    let other = service.station("station-2").unwrap().view();
    let forged = forged_cycle(&service, "station-2");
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
    // service, while station 1's own token does
    let (forged_token, own_token) = tokens_of_station_1(&robot, &service, &own_status).await;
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

// --- the two-router layout of the highly available service (deploy/ha.md, "Layout") --------

/// How long a test waits for a route across the routers (they link in the background) or for
/// a client to move to the other router.
const ROUTES: Duration = Duration::from_secs(20);

/// The certificates of the two-router layout: both routers (common names `zenohd-1`,
/// `zenohd-2`), the service and the robots of stations 1 and 2.
fn ha_clinic(dir: &Path) -> PathBuf {
    clinic(
        dir,
        &[
            ("zenohd-1", "zenohd-1"),
            ("zenohd-2", "zenohd-2"),
            ("service", "rehab-service"),
            ("robot-station-1", "robot-station-1"),
            ("robot-station-2", "robot-station-2"),
        ],
    )
}

/// Instance `instance` of the service of stations 1 and 2, a client listing the routers on
/// `ports` in that order (`deploy/zenoh-service-router.json5`, certificate `rehab-service`).
fn ha_service_config(dir: &Path, tls: &Path, ports: &[u16], instance: &str) -> ServeConfig {
    let mut cfg = service_config(dir, tls, ports[0]);
    cfg.zenoh.connect = endpoints(ports);
    cfg.instance = instance.into();
    cfg
}

/// A bare Zenoh session with the service's certificate listing the routers on `ports` (what
/// another instance's session is, to the routers).
async fn service_session_via(dir: &Path, tls: &Path, ports: &[u16]) -> zenoh::Session {
    let file = dir.join(format!("service-{}.json5", ports[0]));
    std::fs::write(
        &file,
        deploy_config("zenoh-service-router.json5", tls, ports[0], ""),
    )
    .unwrap();
    let settings = ZenohSettings {
        mode: "client".into(),
        listen: Vec::new(),
        connect: endpoints(ports),
        multicast_scouting: false,
        config_file: Some(file),
    };
    zenoh::open(settings.to_zenoh().unwrap())
        .await
        .expect("a session with the service's certificate")
}

/// The payload of the first successful reply to `key` (naming `robot` in the attachment when
/// given), asking again every 200 ms for up to `within`; `Err` says what the last attempt got.
async fn answered(
    s: &zenoh::Session,
    key: &str,
    robot: Option<&str>,
    within: Duration,
) -> Result<String, String> {
    let deadline = Instant::now() + within;
    let mut last = String::from("nothing");
    while Instant::now() < deadline {
        let mut get = s.get(key).timeout(Duration::from_secs(2));
        if let Some(robot) = robot {
            get = get.attachment(robot.to_string());
        }
        match get.await {
            Ok(replies) => match replies.recv_async().await {
                Ok(reply) => match reply.result() {
                    Ok(sample) => {
                        return Ok(
                            String::from_utf8(sample.payload().to_bytes().into_owned()).unwrap()
                        )
                    }
                    Err(e) => {
                        last = format!(
                            "an error reply: {}",
                            String::from_utf8_lossy(&e.payload().to_bytes())
                        )
                    }
                },
                Err(_) => last = String::from("no reply"),
            },
            Err(e) => last = format!("the query failed: {e}"),
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    Err(format!("{key}: {last} within {within:?}"))
}

/// The trajectory in `answer`; panics saying `what` did not happen otherwise.
fn trajectory_of(answer: Result<String, String>, what: &str) -> TrajectoryMsg {
    let text = answer.unwrap_or_else(|e| panic!("{what}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{what}: {e}: {text}"))
}

type Liveliness =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// The tokens alive for the liveliness subscriber `sub`: it follows them until all of `want`
/// are alive (at most 10 s), then 500 ms longer.
async fn alive(sub: &Liveliness, want: &[&str]) -> BTreeSet<String> {
    let mut alive = BTreeSet::new();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    let mut settle: Option<tokio::time::Instant> = None;
    loop {
        if settle.is_none() && want.iter().all(|k| alive.contains(*k)) {
            settle = Some(tokio::time::Instant::now() + Duration::from_millis(500));
        }
        let until = settle.unwrap_or(deadline).min(deadline);
        match tokio::time::timeout_at(until, sub.recv_async()).await {
            Ok(Ok(sample)) => {
                let key = sample.key_expr().as_str().to_string();
                if sample.kind() == SampleKind::Put {
                    alive.insert(key);
                } else {
                    alive.remove(&key);
                }
            }
            _ => return alive,
        }
    }
}

/// Whether a liveliness get of `key` on `s` finds the token alive.
async fn token_alive(s: &zenoh::Session, key: &str) -> bool {
    let replies = s
        .liveliness()
        .get(key)
        .timeout(Duration::from_secs(2))
        .await
        .unwrap();
    while let Ok(reply) = replies.recv_async().await {
        if reply
            .result()
            .is_ok_and(|sample| sample.key_expr().as_str() == key)
        {
            return true;
        }
    }
    false
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_linked_routers_carry_a_station_across_and_keep_its_access_control() {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .try_init();
    let dir = tempfile::tempdir().unwrap();
    let tls = ha_clinic(dir.path());
    let (r1, r2) = Zenohd::start_pair(dir.path(), &tls).await;

    // instance ilc-a is a client of router 2 only, the robots of router 1 only: everything
    // between them crosses the router-to-router link
    let service = App::start(&ha_service_config(dir.path(), &tls, &[r2.port], "ilc-a"))
        .await
        .expect("the service connects to router 2 with its certificate");
    let robot = robot_session(dir.path(), &tls, r1.port, "robot-station-1")
        .await
        .expect("robot-station-1 connects to router 1");
    let t = trajectory_of(
        answered(&robot, "rehab/station-1/trajectory", None, ROUTES).await,
        "station 1 answers its robot across the two routers",
    );
    assert_eq!(t.station, "station-1");
    // the virtual robot runs cycles there, as in the single-router test
    runs_two_cycles_on_station_1(dir.path(), &tls, r1.port, &service).await;

    // station 2 is reachable from router 1 (its own robot, also on router 1, is answered) ...
    let robot2 = robot_session(dir.path(), &tls, r1.port, "robot-station-2")
        .await
        .expect("robot-station-2 connects to router 1");
    let t2 = trajectory_of(
        answered(&robot2, "rehab/station-2/trajectory", None, ROUTES).await,
        "station 2 answers its robot across the two routers",
    );
    assert_eq!(t2.station, "station-2");
    // ... but not with station 1's certificate: no read, no wildcard, no cycle
    assert_eq!(ask(&robot, "rehab/station-2/trajectory", None).await, None);
    assert_eq!(ask(&robot, "rehab/*/trajectory", None).await, None);
    let other = service.station("station-2").unwrap().view();
    let forged = forged_cycle(&service, "station-2");
    assert_eq!(
        ask(&robot, "rehab/station-2/cycle", Some(forged.clone())).await,
        None
    );

    // robots' liveliness crosses the link for their own station only, status crosses back
    let own_status = robot
        .declare_subscriber("rehab/station-1/status")
        .await
        .unwrap();
    let (forged_token, own_token) = tokens_of_station_1(&robot, &service, &own_status).await;

    // the instances see each other's tokens across the link (what the high availability
    // needs: rehab/service/<instance>), robots see them, and no robot can pose as one
    let forged_instance = robot
        .liveliness()
        .declare_token("rehab/service/forged")
        .await
        .unwrap();
    let instance_b = service_session_via(dir.path(), &tls, &[r1.port]).await;
    let b_sees = instance_b
        .liveliness()
        .declare_subscriber("rehab/service/*")
        .history(true)
        .await
        .unwrap();
    let b_token = instance_b
        .liveliness()
        .declare_token("rehab/service/ilc-b")
        .await
        .unwrap();
    let instance_c = service_session_via(dir.path(), &tls, &[r2.port]).await;
    let c_sees = instance_c
        .liveliness()
        .declare_subscriber("rehab/service/*")
        .history(true)
        .await
        .unwrap();
    let on_1 = alive(&b_sees, &["rehab/service/ilc-a", "rehab/service/ilc-b"]).await;
    assert!(
        on_1.contains("rehab/service/ilc-a"),
        "an instance on router 1 does not see ilc-a on router 2: {on_1:?}"
    );
    let on_2 = alive(&c_sees, &["rehab/service/ilc-a", "rehab/service/ilc-b"]).await;
    assert!(
        on_2.contains("rehab/service/ilc-b"),
        "an instance on router 2 does not see ilc-b on router 1: {on_2:?}"
    );
    for seen in [&on_1, &on_2] {
        assert!(
            !seen.contains("rehab/service/forged"),
            "a robot's certificate declared an instance: {seen:?}"
        );
    }
    let tokens = robot
        .liveliness()
        .get("rehab/service/**")
        .timeout(Duration::from_secs(2))
        .await
        .unwrap();
    let mut instances = BTreeSet::new();
    while let Ok(reply) = tokens.recv_async().await {
        if let Ok(sample) = reply.result() {
            instances.insert(sample.key_expr().as_str().to_string());
        }
    }
    assert!(
        instances.contains("rehab/service/ilc-a") && instances.contains("rehab/service/ilc-b"),
        "the robot on router 1 sees the instances: {instances:?}"
    );
    assert_eq!(
        service.station("station-2").unwrap().view(),
        other,
        "station 2 unchanged"
    );

    // station 2's own certificate submits that very cycle: the refusals were the routers'
    let answer = ask(&robot2, "rehab/station-2/cycle", Some(forged))
        .await
        .expect("station 2 answers a cycle from its own robot across the link");
    let next: TrajectoryMsg = serde_json::from_str(&answer).unwrap();
    assert_eq!(next.cycle, other.trajectory.cycle + 1);

    forged_instance.undeclare().await.unwrap();
    b_token.undeclare().await.unwrap();
    drop(forged_token);
    own_token.undeclare().await.unwrap();
    assert!(wait_online(&service, "station-1", false).await);
    for s in [instance_c, instance_b, robot2, robot] {
        s.close().await.unwrap();
    }
    service.close().await;
    drop((r1, r2));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clients_listing_both_routers_move_to_the_other_when_theirs_is_killed() {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .try_init();
    let dir = tempfile::tempdir().unwrap();
    let tls = ha_clinic(dir.path());
    let (mut r1, mut r2) = Zenohd::start_pair(dir.path(), &tls).await;

    // a client connects to the first router of its list that answers: the instance lists
    // router 2 first, the robot router 1
    let service = App::start(&ha_service_config(
        dir.path(),
        &tls,
        &[r2.port, r1.port],
        "ilc-a",
    ))
    .await
    .expect("the service connects with its certificate");
    let robot = robot_session_via(dir.path(), &tls, &[r1.port, r2.port], "robot-station-1")
        .await
        .expect("robot-station-1 connects");
    // a watcher with the service's certificate on router 2 only
    let watcher = service_session_via(dir.path(), &tls, &[r2.port]).await;
    let robots_seen = watcher
        .liveliness()
        .declare_subscriber("rehab/station-1/robot/*")
        .history(true)
        .await
        .unwrap();
    let key = "rehab/station-1/robot/ha-robot";
    let _token = robot.liveliness().declare_token(key).await.unwrap();
    assert!(alive(&robots_seen, &[key]).await.contains(key));
    assert!(wait_online(&service, "station-1", true).await);
    let before = trajectory_of(
        answered(
            &robot,
            "rehab/station-1/trajectory",
            Some("ha-robot"),
            ROUTES,
        )
        .await,
        "station 1 answers its robot across the link",
    );

    // router 1 dies: the robot reconnects to router 2 and declares its token there again
    let killed = Instant::now();
    r1.kill();
    let after = trajectory_of(
        answered(
            &robot,
            "rehab/station-1/trajectory",
            Some("ha-robot"),
            ROUTES,
        )
        .await,
        "the robot is answered through router 2 after router 1 died",
    );
    eprintln!(
        "router 1 killed -> the robot answered through router 2 after {:?}",
        killed.elapsed()
    );
    assert_eq!(
        (after.station.as_str(), after.cycle),
        ("station-1", before.cycle)
    );
    tokio::time::sleep(Duration::from_secs(1)).await;
    assert!(
        token_alive(&watcher, key).await,
        "the robot's token is not alive on router 2 with router 1 dead"
    );
    assert!(wait_online(&service, "station-1", true).await);
    let mut seen = Vec::new();
    while let Ok(Some(sample)) = robots_seen.try_recv() {
        seen.push(sample.kind());
    }
    eprintln!("router 2 saw the robot's token: {seen:?} after router 1 died");

    // router 1 comes back and the routers link again: a robot connected to router 1 only
    // reaches the service on router 2
    r1.restart().await;
    let robot2 = robot_session(dir.path(), &tls, r1.port, "robot-station-2")
        .await
        .expect("robot-station-2 connects to the restarted router 1");
    let t2 = trajectory_of(
        answered(&robot2, "rehab/station-2/trajectory", None, ROUTES).await,
        "a robot on the restarted router 1 reaches the service on router 2",
    );
    assert_eq!(t2.station, "station-2");

    // router 2 dies: the service and the robot both move to router 1
    let killed = Instant::now();
    r2.kill();
    let last = trajectory_of(
        answered(
            &robot,
            "rehab/station-1/trajectory",
            Some("ha-robot"),
            ROUTES,
        )
        .await,
        "the robot is answered after the service and the robot moved to router 1",
    );
    eprintln!(
        "router 2 killed -> the robot answered through router 1 after {:?}",
        killed.elapsed()
    );
    assert_eq!(
        (last.station.as_str(), last.cycle),
        ("station-1", before.cycle)
    );
    let t2 = trajectory_of(
        answered(&robot2, "rehab/station-2/trajectory", None, ROUTES).await,
        "the service answers on router 1 after router 2 died",
    );
    assert_eq!(t2.station, "station-2");
    assert!(
        wait_online(&service, "station-1", true).await,
        "the service on router 1 sees the robot on router 1"
    );

    for s in [robot2, robot, watcher] {
        s.close().await.unwrap();
    }
    service.close().await;
    drop((r1, r2));
}
