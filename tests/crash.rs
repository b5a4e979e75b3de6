//! Kill the service process with SIGKILL in the middle of a session and restart it: no accepted
//! cycle is lost, the station continues at the right cycle, and the trajectories equal those of
//! an uninterrupted run.

use std::net::TcpListener;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use rehab_ilc::app::DATABASE;
use rehab_ilc::plant::KneeType;
use rehab_ilc::protocol::StatusMsg;
use rehab_ilc::robot::{run_robot, RobotOptions};
use rehab_ilc::service::ZenohSettings;

fn serve(config: &std::path::Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_rehab-ilc"))
        .args(["serve", "--dashboard", "127.0.0.1:0", "--config"])
        .arg(config)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

async fn status(s: &zenoh::Session) -> Option<StatusMsg> {
    let replies = s
        .get("rehab/normal/status")
        .timeout(Duration::from_secs(1))
        .await
        .ok()?;
    let reply = replies.recv_async().await.ok()?;
    serde_json::from_slice(&reply.result().ok()?.payload().to_bytes()).ok()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_mid_session_loses_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let port = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let config = dir.path().join("rehab-ilc.toml");
    std::fs::write(
        &config,
        format!(
            "data_dir = {:?}\n[zenoh]\nlisten = [\"tcp/127.0.0.1:{port}\"]\n[[station]]\nid = \"normal\"\npatient = \"P-000\"\n",
            dir.path()
        ),
    )
    .unwrap();
    let mut child = serve(&config);
    let client = ZenohSettings {
        listen: Vec::new(),
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        ..ZenohSettings::default()
    };
    let opts = RobotOptions {
        station: "normal".into(),
        knee: KneeType::Normal,
        cycles: 12,
        speedup: 70.0, // 0.1 s per cycle
        seed: 5,
        prefix: "rehab".into(),
        zenoh: client.clone(),
        patience: Duration::from_secs(60),
    };
    let robot = tokio::spawn(async move { run_robot(&opts).await });

    // wait until the station is in the middle of the session, then kill -9
    let watcher = zenoh::open(client.to_zenoh().unwrap()).await.unwrap();
    let start = Instant::now();
    let killed_at = loop {
        if let Some(s) = status(&watcher).await {
            if s.cycle >= 5 {
                break s.cycle;
            }
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "session never reached cycle 5"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    };
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut child = serve(&config);

    let report = robot.await.unwrap().expect("robot run after restart");
    child.kill().unwrap();
    child.wait().unwrap();
    watcher.close().await.unwrap();
    assert!(killed_at < 12, "killed after the session ended");
    assert_eq!(report.accepted, 12);
    assert!(report.retries > 0, "the robot never noticed the crash");

    // an uninterrupted run of the same patient and seed, in a fresh service
    let dir2 = tempfile::tempdir().unwrap();
    let port2 = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let config2 = dir2.path().join("rehab-ilc.toml");
    std::fs::write(
        &config2,
        std::fs::read_to_string(&config)
            .unwrap()
            .replace(&format!("{port}"), &format!("{port2}"))
            .replace(&format!("{:?}", dir.path()), &format!("{:?}", dir2.path())),
    )
    .unwrap();
    let mut child2 = serve(&config2);
    let reference = run_robot(&RobotOptions {
        station: "normal".into(),
        knee: KneeType::Normal,
        cycles: 12,
        speedup: 0.0,
        seed: 5,
        prefix: "rehab".into(),
        zenoh: ZenohSettings {
            listen: Vec::new(),
            connect: vec![format!("tcp/127.0.0.1:{port2}")],
            ..ZenohSettings::default()
        },
        patience: Duration::from_secs(30),
    })
    .await
    .unwrap();
    child2.kill().unwrap();
    child2.wait().unwrap();
    assert_eq!(report.trajectories, reference.trajectories);

    // every accepted cycle is in the database exactly once
    let conn = rusqlite::Connection::open(dir.path().join(DATABASE)).unwrap();
    let (n, max): (i64, i64) = conn
        .query_row("SELECT COUNT(*), MAX(cycle) FROM cycles", [], |r| {
            Ok((r.get(0)?, r.get(1)?))
        })
        .unwrap();
    assert_eq!((n, max), (12, 12));
}
