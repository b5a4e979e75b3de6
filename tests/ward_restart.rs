//! A ward's power cut: the service and all its robots are SIGKILLed together and started
//! again (new processes, new Zenoh sessions), ten times. Each robot keeps its stable id
//! (`rehab-ilc robot --robot-id`), so every station serves its robot again by itself: no
//! therapist releases anything, nothing acknowledged is lost, and a robot with another id is
//! still refused with `station_busy` and raises its alarm. The demo (`serve --demo`, whose
//! virtual robots run in the service's process) comes back the same way.

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::serve::{config_file, serve};
use common::service::client;
use rehab_ilc::protocol::{AlarmCode, StatusMsg};

const ARGS: &[&str] = &["--dashboard", "127.0.0.1:0"];
const STATIONS: [&str; 3] = ["ward-1", "ward-2", "ward-3"];
/// How long after the service and its robot are both up a station must serve it again.
const SERVED_WITHIN: Duration = Duration::from_secs(5);

fn robot_id(station: &str) -> String {
    format!("arm-{station}")
}

/// A `rehab-ilc robot` process; the cycles of the trajectories it received, as it printed
/// them (`--json`, one line per trajectory as it arrives).
struct RobotProcess {
    child: Child,
    received: Arc<Mutex<Vec<u64>>>,
}

impl RobotProcess {
    fn start(station: &str, id: &str, port: u16, cycles: u64) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_rehab-ilc"))
            .args(["robot", "--station", station, "--robot-id", id])
            .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
            .args(["--cycles", &cycles.to_string(), "--speedup", "70"])
            .args(["--patience", "120", "--json"])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let received: Arc<Mutex<Vec<u64>>> = Arc::default();
        let lines = BufReader::new(child.stdout.take().unwrap());
        let sink = received.clone();
        std::thread::spawn(move || {
            for line in lines.lines().map_while(Result::ok) {
                let v: serde_json::Value = serde_json::from_str(&line).unwrap();
                sink.lock().unwrap().push(v["cycle"].as_u64().unwrap());
            }
        });
        Self { child, received }
    }

    /// The cycle of the last trajectory received: every cycle before it was acknowledged.
    fn last_received(&self) -> Option<u64> {
        self.received.lock().unwrap().last().copied()
    }

    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for RobotProcess {
    fn drop(&mut self) {
        self.kill();
    }
}

async fn status(s: &zenoh::Session, station: &str) -> Option<StatusMsg> {
    let replies = s
        .get(format!("rehab/{station}/status"))
        .timeout(Duration::from_secs(1))
        .await
        .ok()?;
    let reply = replies.recv_async().await.ok()?;
    serde_json::from_slice(&reply.result().ok()?.payload().to_bytes()).ok()
}

/// The status of `station`, asked again while the service does not answer yet (10 s).
async fn answered_status(s: &zenoh::Session, station: &str) -> StatusMsg {
    let start = Instant::now();
    loop {
        if let Some(st) = status(s, station).await {
            return st;
        }
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "{station} silent"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Waits until `station` has accepted a cycle after `from` from its robot `robot` (online
/// and bound); how long that took.
async fn until_served(s: &zenoh::Session, station: &str, robot: &str, from: u64) -> Duration {
    let start = Instant::now();
    loop {
        if let Some(st) = status(s, station).await {
            if st.robot_online && st.robot.as_deref() == Some(robot) && st.cycle > from {
                return start.elapsed();
            }
            assert!(
                start.elapsed() < Duration::from_secs(30),
                "{station} not serving {robot} again: {st:?}"
            );
        } else {
            assert!(
                start.elapsed() < Duration::from_secs(30),
                "{station} silent"
            );
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_ward_killed_and_restarted_ten_times_serves_its_robots_by_itself() {
    let dir = tempfile::tempdir().unwrap();
    let mut service = serve(ARGS, |port| config_file(dir.path(), port, &STATIONS));
    let port = service.port;
    let watcher = zenoh::open(client(port).to_zenoh().unwrap()).await.unwrap();
    let mut robots: Vec<RobotProcess> = STATIONS
        .iter()
        .map(|s| RobotProcess::start(s, &robot_id(s), port, 1_000_000))
        .collect();
    let mut slowest = Duration::ZERO;
    let mut acknowledged = [0u64; 3];
    for round in 0..=10 {
        // both up (the service says it serves; the robots were started): each station
        // serves its robot again within the bound, with no therapist action
        let mut pending = [0u64; 3];
        for (i, station) in STATIONS.iter().enumerate() {
            pending[i] = answered_status(&watcher, station).await.cycle;
            assert!(
                pending[i] >= acknowledged[i],
                "round {round}: {station} pending cycle {} < {} acknowledged before the kill",
                pending[i],
                acknowledged[i]
            );
        }
        for (i, station) in STATIONS.iter().enumerate() {
            let took = until_served(&watcher, station, &robot_id(station), pending[i]).await;
            assert!(
                took <= SERVED_WITHIN,
                "round {round}: {station} served its robot again after {took:?}"
            );
            slowest = slowest.max(took);
        }
        if round == 10 {
            break;
        }
        // a few cycles, then the power cut: every process at once
        tokio::time::sleep(Duration::from_millis(300 + 97 * round)).await;
        for r in robots.iter_mut() {
            r.kill();
        }
        service.kill();
        for (i, r) in robots.iter().enumerate() {
            // the robot received the trajectory for cycle c: cycles before c were acknowledged
            acknowledged[i] = r.last_received().unwrap_or(1).saturating_sub(1);
        }
        tokio::task::block_in_place(|| service.restart());
        robots = STATIONS
            .iter()
            .map(|s| RobotProcess::start(s, &robot_id(s), port, 1_000_000))
            .collect();
    }
    println!("slowest return to service after a restart: {slowest:?}");

    // a robot with another id is still refused, and raises the station's high alarm
    let intruder = Command::new(env!("CARGO_BIN_EXE_rehab-ilc"))
        .args(["robot", "--station", STATIONS[0], "--robot-id", "spare-arm"])
        .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
        .args(["--cycles", "1", "--speedup", "0", "--patience", "10"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&intruder.stderr);
    assert_eq!(intruder.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("station_busy"), "{stderr}");
    let start = Instant::now();
    loop {
        let st = status(&watcher, STATIONS[0]).await.unwrap();
        if st.alarms.iter().any(|a| a.code == AlarmCode::StationBusy) {
            assert_eq!(st.robot.as_deref(), Some(robot_id(STATIONS[0]).as_str()));
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "no station_busy alarm: {st:?}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    for r in robots.iter_mut() {
        r.kill();
    }
    service.kill();
    watcher.close().await.unwrap();

    // nothing acknowledged was lost: each station's cycles are 1..n without a gap, and n
    // covers every cycle its robots were answered for; no therapist did anything
    let db = common::service_db(dir.path());
    for (i, station) in STATIONS.iter().enumerate() {
        let (count, distinct, max): (u64, u64, u64) = db
            .query_row(
                "SELECT COUNT(*), COUNT(DISTINCT c.cycle), MAX(c.cycle) FROM cycles c
                 JOIN sessions s ON s.id = c.session WHERE s.station = ?1",
                [station],
                |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
            )
            .unwrap();
        assert_eq!((count, distinct), (max, max), "{station}: gaps or doubles");
        assert!(
            max >= acknowledged[i],
            "{station}: {max} < {}",
            acknowledged[i]
        );
    }
    let actions: u64 = db
        .query_row(
            "SELECT COUNT(*) FROM audit WHERE user <> 'system'",
            [],
            |r| r.get(0),
        )
        .unwrap();
    assert_eq!(actions, 0, "a person had to act");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_demo_comes_back_by_itself_after_a_restart() {
    let dir = tempfile::tempdir().unwrap();
    let args = ["--demo", "--speedup", "70", "--dashboard", "127.0.0.1:0"];
    let mut service = serve(&args, |port| config_file(dir.path(), port, &STATIONS));
    let watcher = zenoh::open(client(service.port).to_zenoh().unwrap())
        .await
        .unwrap();
    for round in 0..3 {
        for station in STATIONS {
            let from = answered_status(&watcher, station).await.cycle;
            let took = until_served(&watcher, station, &format!("demo-{station}"), from).await;
            assert!(
                took <= SERVED_WITHIN,
                "round {round}: {station} after {took:?}"
            );
        }
        // Ctrl-C would do the same; SIGKILL is the power cut
        tokio::task::block_in_place(|| service.restart());
    }
    // the demo's patients are registered, with their station's prescription
    let db = common::service_db(dir.path());
    let patients: u64 = db
        .query_row("SELECT COUNT(*) FROM patients", [], |r| r.get(0))
        .unwrap();
    assert_eq!(patients, 3);
    service.kill();
    watcher.close().await.unwrap();
}
