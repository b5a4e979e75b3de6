//! Health endpoints for a load balancer or a supervisor (issue #28, point 4): `/healthz` (the
//! process answers) and `/readyz` (database, Zenoh session, stations hosted) on the
//! dashboard's listener, without a login and without patient data.

mod common;

use common::dashboard::http;
use common::serve::{config_file, serve};
use serde_json::Value;

#[test]
fn healthz_and_readyz_answer_without_a_login() {
    let dir = tempfile::tempdir().unwrap();
    let web = common::ports::port();
    let addr = format!("127.0.0.1:{web}");
    let served = serve(&["--dashboard", &addr], |port| {
        config_file(dir.path(), port, &["s1", "s2"])
    });
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let base = format!("http://{addr}");
        // the dashboard binds just after the service says it serves
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
        let health = loop {
            match http().get(format!("{base}/healthz")).send().await {
                Ok(r) => break r,
                Err(e) if std::time::Instant::now() < deadline => {
                    let _ = e;
                    tokio::time::sleep(std::time::Duration::from_millis(50)).await;
                }
                Err(e) => panic!("no dashboard on {addr}: {e}"),
            }
        };
        assert_eq!(health.status(), 200);
        assert_eq!(health.json::<Value>().await.unwrap()["status"], "ok");
        let ready = http().get(format!("{base}/readyz")).send().await.unwrap();
        assert_eq!(ready.status(), 200);
        let body: Value = ready.json().await.unwrap();
        assert_eq!(body["ready"], true, "{body}");
        assert_eq!(body["database"], true);
        assert_eq!(body["zenoh"], true);
        assert_eq!(body["stations_hosted"], 2);
        // nothing about patients or stations' names
        let text = body.to_string();
        assert!(!text.contains("P-0") && !text.contains("s1"), "{text}");
        // the rest of the dashboard still wants a login
        let api = http()
            .get(format!("{base}/api/stations"))
            .send()
            .await
            .unwrap();
        assert_eq!(api.status(), 401);
    });
    drop(served);
}

/// systemd's protocol (`Type=notify`, `WatchdogSec`; `deploy/rehab-ilc.service`): the service
/// sends `READY=1` once it serves, `WATCHDOG=1` at half the watchdog interval while it is
/// well, and `STOPPING=1` on SIGTERM, to the datagram socket named by `NOTIFY_SOCKET`.
#[test]
fn systemd_hears_ready_watchdog_and_stopping() {
    use std::os::unix::net::UnixDatagram;
    use std::time::{Duration, Instant};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("notify.sock");
    let socket = UnixDatagram::bind(&path).unwrap();
    socket
        .set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let notify = path.to_str().unwrap().to_string();
    let mut served = common::serve::serve_with_env(
        &["--no-dashboard"],
        // a 0.4 s watchdog: a keep-alive every 0.2 s
        &[("NOTIFY_SOCKET", &notify), ("WATCHDOG_USEC", "400000")],
        |port| config_file(dir.path(), port, &["s1"]),
    );
    let mut heard: Vec<String> = Vec::new();
    let mut buf = [0u8; 256];
    let deadline = Instant::now() + Duration::from_secs(10);
    while heard.iter().filter(|m| m.contains("WATCHDOG=1")).count() < 3 {
        assert!(Instant::now() < deadline, "heard only {heard:?}");
        if let Ok(n) = socket.recv(&mut buf) {
            heard.push(String::from_utf8_lossy(&buf[..n]).to_string());
        }
    }
    assert!(heard[0].contains("READY=1"), "{heard:?}");
    served.signal("TERM");
    let deadline = Instant::now() + Duration::from_secs(10);
    while !heard.iter().any(|m| m.contains("STOPPING=1")) {
        assert!(
            Instant::now() < deadline,
            "no STOPPING=1 after SIGTERM: {heard:?}"
        );
        if let Ok(n) = socket.recv(&mut buf) {
            heard.push(String::from_utf8_lossy(&buf[..n]).to_string());
        }
    }
    assert!(served
        .wait_exit(Duration::from_secs(10))
        .is_some_and(|s| s.success()));
}
