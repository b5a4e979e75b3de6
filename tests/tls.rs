//! Zenoh over mutual TLS with per-station access control, using the configurations in
//! `deploy/` and certificates generated at test time: a robot reaches its own station; it
//! cannot read or write another station; a peer without a valid certificate cannot connect.

mod common;

use std::path::Path;

use common::pki::{assert_plain_tcp_refused, clinic, deploy_config};
use common::service::{ask, config, start};
use rehab_ilc::protocol::{CycleMsg, TrajectoryMsg};
use rehab_ilc::service::ZenohSettings;

async fn robot_session(
    dir: &Path,
    tls: &Path,
    port: u16,
    robot: &str,
) -> zenoh::Result<zenoh::Session> {
    let file = dir.join(format!("{robot}.json5"));
    std::fs::write(
        &file,
        deploy_config("zenoh-robot-tls.json5", tls, port, robot),
    )
    .unwrap();
    let settings = ZenohSettings {
        mode: "client".into(),
        listen: Vec::new(),
        connect: vec![format!("tls/localhost:{port}")],
        config_file: Some(file),
        ..ZenohSettings::default()
    };
    zenoh::open(settings.to_zenoh().unwrap()).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn robots_reach_only_their_station_and_strangers_are_refused() {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .try_init();
    let dir = tempfile::tempdir().unwrap();
    let tls = clinic(
        dir.path(),
        &[
            ("service", "rehab-service"),
            ("robot-station-1", "robot-station-1"),
        ],
    );

    let (service, port) = start(|port| {
        let service_file = dir.path().join("service.json5");
        std::fs::write(
            &service_file,
            deploy_config("zenoh-service-tls.json5", &tls, port, ""),
        )
        .unwrap();
        let mut cfg = config(dir.path(), port, &["station-1", "station-2"]);
        cfg.zenoh = ZenohSettings {
            listen: vec![format!("tls/localhost:{port}")],
            config_file: Some(service_file),
            ..ZenohSettings::default()
        };
        cfg
    })
    .await;

    // the station-1 robot reaches station 1 over mutual TLS
    let robot = robot_session(dir.path(), &tls, port, "robot-station-1")
        .await
        .unwrap();
    let t: TrajectoryMsg = serde_json::from_str(
        &ask(&robot, "rehab/station-1/trajectory", None)
            .await
            .expect("own station answers"),
    )
    .unwrap();
    assert_eq!(t.station, "station-1");

    // ... but can neither read nor write station 2
    assert_eq!(ask(&robot, "rehab/station-2/trajectory", None).await, None);
    let other = service.station("station-2").unwrap().view();
    let n = other.trajectory.alpha.len();
    let forged = CycleMsg {
        cycle: 1,
        alpha: other.trajectory.alpha.clone(),
        y: other.trajectory.y.clone(),
        m: vec![1.0; n],
        theta: vec![-40.0; n],
        aborted: false,
        force: None,
    };
    let answer = ask(
        &robot,
        "rehab/station-2/cycle",
        Some(serde_json::to_string(&forged).unwrap()),
    )
    .await;
    assert_eq!(answer, None);
    assert_eq!(
        service.station("station-2").unwrap().view(),
        other,
        "station 2 unchanged"
    );
    robot.close().await.unwrap();

    // a certificate from another CA, or none at all: no connection
    assert!(robot_session(dir.path(), &tls, port, "rogue")
        .await
        .is_err());
    let plain = ZenohSettings {
        mode: "client".into(),
        listen: Vec::new(),
        connect: vec![format!("tls/localhost:{port}")],
        ..ZenohSettings::default()
    };
    let mut c = plain.to_zenoh().unwrap();
    c.insert_json5(
        "transport/link/tls/root_ca_certificate",
        &format!("{:?}", tls.join("ca.pem").display().to_string()),
    )
    .unwrap();
    assert!(zenoh::open(c).await.is_err(), "no client certificate");
    // and plain TCP to a TLS listener gets nowhere either
    assert_plain_tcp_refused(port).await;
    service.close().await;
}
