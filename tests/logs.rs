//! The service's log for a machine (issue #28, point 6): `serve --log-format json` writes one
//! JSON object per line to stderr, with the time, the level, the message and the event's
//! fields (the station among them) at the top level; text stays the default.

mod common;

use std::time::{Duration, Instant};

use common::serve::{config_file, serve, Served};
use serde_json::Value;

/// The lines of the service's log so far (its stderr, kept beside its configuration).
fn log_lines(dir: &std::path::Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("rehab-ilc.log"))
        .unwrap_or_default()
        .lines()
        .map(str::to_string)
        .collect()
}

/// Waits until a log line contains `needle`.
fn wait_for(dir: &std::path::Path, needle: &str) -> Vec<String> {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let lines = log_lines(dir);
        if lines.iter().any(|l| l.contains(needle)) {
            return lines;
        }
        assert!(
            Instant::now() < deadline,
            "no {needle:?} in the log: {lines:#?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A robot announces itself and a wrong cycle is refused: both events are logged, as JSON.
fn robot_and_refusal(served: &Served) {
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let s = zenoh::open(common::service::client(served.port).to_zenoh().unwrap())
            .await
            .unwrap();
        let wrong = r#"{"cycle": 99, "alpha": [0], "y": [0.7], "m": [0], "theta": [-30]}"#;
        let answer = common::service::ask(&s, "rehab/s1/cycle", Some(wrong.into())).await;
        assert!(answer.unwrap_or_default().contains("wrong_cycle"));
        // then the robot announces itself (a query without its id would now be refused)
        let _token = s
            .liveliness()
            .declare_token("rehab/s1/robot/r1")
            .await
            .unwrap();
        tokio::time::sleep(Duration::from_millis(300)).await;
        s.close().await.unwrap();
    });
}

#[test]
fn json_logs_are_one_object_per_line_with_the_station() {
    let dir = tempfile::tempdir().unwrap();
    let served = serve(&["--no-dashboard", "--log-format", "json"], |port| {
        config_file(dir.path(), port, &["s1"])
    });
    robot_and_refusal(&served);
    let lines = wait_for(dir.path(), "robot presence");
    let events: Vec<Value> = lines
        .iter()
        .filter(|l| !l.trim().is_empty())
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}")))
        .collect();
    for e in &events {
        assert!(e["timestamp"].is_string() && e["level"].is_string(), "{e}");
        assert!(e["message"].is_string(), "{e}");
    }
    let presence = events
        .iter()
        .find(|e| e["message"] == "robot presence")
        .expect("the robot's presence");
    assert_eq!(presence["station"], "s1", "{presence}");
    assert_eq!(presence["robot"], "r1");
    assert_eq!(presence["level"], "INFO");
    let refusal = events
        .iter()
        .find(|e| e.to_string().contains("wrong_cycle"))
        .unwrap_or_else(|| panic!("the refusal: {events:#?}"));
    assert_eq!(refusal["station"], "s1", "{refusal}");
    assert_eq!(refusal["level"], "WARN");
    drop(served);
}

#[test]
fn text_stays_the_default() {
    let dir = tempfile::tempdir().unwrap();
    let served = serve(&["--no-dashboard"], |port| {
        config_file(dir.path(), port, &["s1"])
    });
    robot_and_refusal(&served);
    let lines = wait_for(dir.path(), "robot presence");
    let line = lines.iter().find(|l| l.contains("robot presence")).unwrap();
    assert!(serde_json::from_str::<Value>(line).is_err(), "{line}");
    assert!(
        line.contains("INFO") && line.contains("station=\"s1\""),
        "{line}"
    );
    drop(served);
}
