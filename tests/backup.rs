//! Backups while the service runs (issue #28, point 5): `rehab-ilc backup` copies the SQLite
//! database under load into a file that opens, passes `integrity_check` and holds every cycle
//! acknowledged before the backup began; `rehab-ilc restore` checks and installs it, and the
//! restored service serves the same trajectory the robot was given.

mod common;

use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::serve::{config_file, serve};
use rehab_ilc::plant::KneeType;
use rehab_ilc::protocol::TrajectoryMsg;
use rehab_ilc::robot::{run_robot, TrajectoryObserver};

fn cli(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_rehab-ilc"))
        .args(args)
        .output()
        .unwrap()
}

/// The trajectory `station` serves to `robot` (its id in the query's attachment).
async fn served_trajectory(port: u16, station: &str, robot: &str) -> TrajectoryMsg {
    let s = zenoh::open(common::service::client(port).to_zenoh().unwrap())
        .await
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let replies = s
            .get(format!("rehab/{station}/trajectory"))
            .attachment(robot)
            .timeout(Duration::from_secs(2))
            .await
            .unwrap();
        if let Ok(reply) = replies.recv_async().await {
            let sample = reply.result().expect("the trajectory");
            let t = serde_json::from_slice(&sample.payload().to_bytes()).unwrap();
            s.close().await.unwrap();
            return t;
        }
        assert!(
            Instant::now() < deadline,
            "the restored service does not answer"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

#[test]
fn a_backup_under_load_holds_every_acknowledged_cycle_and_restores() {
    let dir = tempfile::tempdir().unwrap();
    let served = serve(&["--no-dashboard"], |port| {
        config_file(dir.path(), port, &["s1"])
    });
    let config = dir.path().join("rehab-ilc.toml");

    // a robot at full speed; every trajectory it receives acknowledges the cycle before it
    let acks: Arc<Mutex<Vec<(Instant, TrajectoryMsg)>>> = Arc::default();
    let mut opts = common::service::robot("s1", KneeType::Normal, 80, 1, served.port);
    let seen = Arc::clone(&acks);
    opts.on_trajectory = Some(TrajectoryObserver(Arc::new(move |t: &TrajectoryMsg| {
        seen.lock().unwrap().push((Instant::now(), t.clone()));
    })));
    let robot_id = opts.robot_id.clone();
    let rt = tokio::runtime::Runtime::new().unwrap();
    let robot = rt.spawn(async move { run_robot(&opts).await });
    let deadline = Instant::now() + Duration::from_secs(60);
    while acks.lock().unwrap().len() < 15 {
        assert!(Instant::now() < deadline, "the robot does not get going");
        std::thread::sleep(Duration::from_millis(10));
    }

    // the backup, while the robot goes on submitting
    let began = Instant::now();
    let file = dir.path().join("backup.sqlite");
    let out = cli(&[
        "backup",
        "--config",
        config.to_str().unwrap(),
        "--out",
        file.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(said.contains("integrity ok"), "{said}");
    let acknowledged: Vec<u64> = acks
        .lock()
        .unwrap()
        .iter()
        .filter(|(at, t)| *at < began && t.cycle > 1)
        .map(|(_, t)| t.cycle - 1)
        .collect();
    assert!(acknowledged.len() >= 14, "{acknowledged:?}");
    let report = rt.block_on(robot).unwrap().expect("the robot's run");
    assert_eq!(report.accepted, 80, "{report:?}");
    let during = acks
        .lock()
        .unwrap()
        .iter()
        .filter(|(at, _)| *at > began)
        .count();

    // it opens, is intact, and holds every cycle acknowledged before it began
    let db = common::sql(&file);
    let ok: String = db
        .query_row("PRAGMA integrity_check", [], |r| r.get(0))
        .unwrap();
    assert_eq!(ok, "ok");
    let stored: Vec<u64> = db
        .prepare("SELECT cycle FROM cycles ORDER BY cycle")
        .unwrap()
        .query_map([], |r| r.get(0))
        .unwrap()
        .map(Result::unwrap)
        .collect();
    for c in &acknowledged {
        assert!(
            stored.contains(c),
            "acknowledged cycle {c} is not in the backup {stored:?}"
        );
    }
    let last = *stored.last().unwrap();
    drop(db);
    drop(served);

    // restored into another data directory, the service serves the trajectory the robot was
    // given after the backup's last cycle
    let dir2 = tempfile::tempdir().unwrap();
    let config2 = config_file(dir2.path(), 0, &["s1"]);
    let restore = |extra: &[&str]| {
        let mut args = vec!["restore", "--config", config2.to_str().unwrap()];
        args.extend(["--from", file.to_str().unwrap()]);
        args.extend(extra);
        cli(&args)
    };
    let out = restore(&[]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // a second restore does not overwrite the database without --replace
    let again = restore(&[]);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("--replace"));
    assert!(restore(&["--replace"]).status.success());
    let restored = serve(&["--no-dashboard"], |port| {
        config_file(dir2.path(), port, &["s1"])
    });
    let t = rt.block_on(served_trajectory(restored.port, "s1", &robot_id));
    let given = acks
        .lock()
        .unwrap()
        .iter()
        .find(|(_, g)| g.cycle == last + 1)
        .map(|(_, g)| g.clone())
        .expect("the robot was given that trajectory");
    assert_eq!(t, given, "cycle {}", last + 1);
    eprintln!(
        "backup under load: {} cycles in it, {} acknowledged before it began, {during} \
         acknowledged while or after it ran; restored, it serves cycle {}",
        stored.len(),
        acknowledged.len(),
        last + 1
    );
    drop(restored);
}
