//! Kill the service process with SIGKILL in the middle of a session and restart it: no accepted
//! cycle is lost, the station continues at the right cycle, and the trajectories equal those of
//! an uninterrupted run.

mod common;

use std::time::{Duration, Instant};

use common::serve::{config_file, serve};
use common::service::{client, robot};
use rehab_ilc::plant::KneeType;
use rehab_ilc::protocol::StatusMsg;
use rehab_ilc::robot::run_robot;

const ARGS: &[&str] = &["--dashboard", "127.0.0.1:0"];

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
    let mut service = serve(ARGS, |port| config_file(dir.path(), port, &["normal"]));
    let port = service.port;
    let mut opts = robot("normal", KneeType::Normal, 12, 5, port);
    opts.speedup = 70.0; // 0.1 s per cycle
    opts.patience = Duration::from_secs(60);
    let robot_task = tokio::spawn(async move { run_robot(&opts).await });

    // wait until the station is in the middle of the session, then kill -9
    let watcher = zenoh::open(client(port).to_zenoh().unwrap()).await.unwrap();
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
    service.kill(); // SIGKILL
    tokio::time::sleep(Duration::from_millis(300)).await;
    tokio::task::block_in_place(|| service.restart()); // waits until it serves

    let report = robot_task.await.unwrap().expect("robot run after restart");
    service.kill();
    watcher.close().await.unwrap();
    assert!(killed_at < 12, "killed after the session ended");
    assert_eq!(report.accepted, 12);
    assert!(report.retries > 0, "the robot never noticed the crash");

    // an uninterrupted run of the same patient and seed, in a fresh service
    let dir2 = tempfile::tempdir().unwrap();
    let mut service2 = serve(ARGS, |port| config_file(dir2.path(), port, &["normal"]));
    let mut opts = robot("normal", KneeType::Normal, 12, 5, service2.port);
    opts.patience = Duration::from_secs(30);
    let reference = run_robot(&opts).await.unwrap();
    service2.kill();
    assert_eq!(report.trajectories, reference.trajectories);

    // every accepted cycle is in the database exactly once
    let (n, max): (i64, i64) = common::service_db(dir.path())
        .query_row("SELECT COUNT(*), MAX(cycle) FROM cycles", [], |r| {
            Ok((r.get(0)?, r.get(1)?))
        })
        .unwrap();
    assert_eq!((n, max), (12, 12));
}
