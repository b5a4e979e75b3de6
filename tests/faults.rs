//! Communication faults over real Zenoh on TCP loopback: a robot that vanishes mid-session
//! and comes back, and an oversized payload.

mod common;

use std::time::{Duration, Instant};

use common::service::{config, get, robot, session, trajectory, Running};
use rehab_ilc::plant::KneeType;
use rehab_ilc::protocol::{AlarmCode, ErrorCode, StatusMsg, MAX_CYCLE_BYTES};
use rehab_ilc::robot::run_robot;

async fn status_until(
    s: &zenoh::Session,
    what: &str,
    ok: impl Fn(&StatusMsg) -> bool,
) -> StatusMsg {
    let start = Instant::now();
    loop {
        let st: StatusMsg =
            serde_json::from_str(&get(s, "rehab/s1/status", None).await.unwrap()).unwrap();
        if ok(&st) {
            return st;
        }
        assert!(start.elapsed() < Duration::from_secs(15), "{what}: {st:?}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_lost_mid_session_raises_an_alarm_and_continues_where_it_stopped() {
    let dir = tempfile::tempdir().unwrap();
    let run = Running::start(|port| config(dir.path(), port, &["s1"])).await;
    let port = run.zenoh_port;
    let s = session(port).await;
    // before any cycle, a robot coming and going is no alarm
    run_robot(&robot("s1", KneeType::Normal, 3, 5, port))
        .await
        .unwrap();
    // the robot's session ended mid-session (3 cycles done): offline, with an alarm
    // (offline alone is also what a station shows before the robot's token has reached it)
    let st = status_until(&s, "offline with an alarm", |st| {
        !st.robot_online && st.alarms.iter().any(|a| a.code == AlarmCode::RobotOffline)
    })
    .await;
    assert_eq!(st.cycle, 4);
    // it reconnects and continues at cycle 4; the alarm clears
    let before = trajectory(&s, "s1").await;
    let report = run_robot(&robot("s1", KneeType::Normal, 2, 5, port))
        .await
        .unwrap();
    assert_eq!(
        report.trajectories[0], before,
        "continues from the pending trajectory"
    );
    assert_eq!(report.trajectories.last().unwrap().cycle, 6);
    // the next robot is admitted once this one's token is gone and the station is unbound
    status_until(&s, "unbound", |st| st.robot.is_none()).await;
    let online = async {
        // while a robot is connected, the alarm is gone
        let mut opts = robot("s1", KneeType::Normal, 1, 5, port);
        opts.speedup = 7.0; // one second per cycle: time to look
        let task = tokio::spawn(async move { run_robot(&opts).await });
        let st = status_until(&s, "online", |st| st.robot_online).await;
        task.await.unwrap().unwrap();
        st
    }
    .await;
    assert!(
        !online
            .alarms
            .iter()
            .any(|a| a.code == AlarmCode::RobotOffline),
        "{online:?}"
    );
    s.close().await.unwrap();
    run.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_oversized_payload_is_refused_before_parsing() {
    let dir = tempfile::tempdir().unwrap();
    let run = Running::start(|port| config(dir.path(), port, &["s1"])).await;
    let s = session(run.zenoh_port).await;
    let before = trajectory(&s, "s1").await;
    let huge = format!(
        "{{\"cycle\": 1, \"alpha\": [{}0]}}",
        "0,".repeat(MAX_CYCLE_BYTES / 2)
    );
    let e = get(&s, "rehab/s1/cycle", Some(huge)).await.unwrap_err();
    assert_eq!(e.code, ErrorCode::TooLarge);
    assert_eq!(trajectory(&s, "s1").await, before);
    s.close().await.unwrap();
    run.stop().await;
}
