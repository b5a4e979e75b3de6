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
        let health = http().get(format!("{base}/healthz")).send().await.unwrap();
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
