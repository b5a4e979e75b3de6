//! The files in `deploy/` are valid: the example configuration parses and validates, the
//! Zenoh configurations (router, service, robot) are accepted by zenoh and the router admits
//! a robot for every example station.

use rehab_ilc::app::ServeConfig;
use rehab_ilc::station::StationConfig;

#[test]
fn example_service_config_is_valid() {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/deploy/rehab-ilc.toml"
    ))
    .unwrap();
    let cfg = ServeConfig::from_toml(&text).unwrap();
    let device = cfg.device_limits().unwrap();
    assert_eq!(cfg.stations.len(), 2);
    for spec in cfg.stations {
        StationConfig::new(spec, &device).unwrap();
    }
    cfg.zenoh.to_zenoh().unwrap();
    // the TLS proxy forwards to where the dashboard listens, and the cookie is Secure behind it
    let nginx = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/deploy/nginx-rehab-ilc.conf"
    ))
    .unwrap();
    assert!(cfg.dashboard.secure_cookie && cfg.dashboard.trust_forwarded_for);
    let upstream = format!("proxy_pass http://{};", cfg.dashboard.listen);
    assert_eq!(nginx.matches(upstream.as_str()).count(), 2, "{upstream}");
    assert!(
        nginx.contains("proxy_buffering off;"),
        "SSE must not be buffered"
    );
}

#[test]
fn limits_beyond_the_device_are_refused() {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/deploy/rehab-ilc.toml"
    ))
    .unwrap()
    .replace("alpha = [-2.0, 2.0]", "alpha = [-3.0, 2.0]");
    let cfg = ServeConfig::from_toml(&text).unwrap();
    let device = cfg.device_limits().unwrap();
    let err = StationConfig::new(cfg.stations[0].clone(), &device).unwrap_err();
    assert!(err.to_string().contains("limits.alpha"), "{err}");
}

#[test]
fn a_name_is_not_a_pseudonym() {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/deploy/rehab-ilc.toml"
    ))
    .unwrap()
    .replace("P-017", "Anna");
    let cfg = ServeConfig::from_toml(&text).unwrap();
    let err =
        StationConfig::new(cfg.stations[0].clone(), &cfg.device_limits().unwrap()).unwrap_err();
    assert!(err.to_string().contains("patient"), "{err}");
}

#[test]
fn zenoh_configs_are_accepted_by_zenoh() {
    for file in [
        "zenohd.json5",
        "zenoh-service-router.json5",
        "zenoh-service-tls.json5",
        "zenoh-robot-tls.json5",
    ] {
        let path = format!("{}/deploy/{file}", env!("CARGO_MANIFEST_DIR"));
        if let Err(e) = zenoh::Config::from_file(&path) {
            panic!("{file}: {e}");
        }
    }
}

#[test]
fn the_router_admits_a_robot_for_every_example_station() {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/deploy/rehab-ilc.toml"
    ))
    .unwrap();
    let router =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/deploy/zenohd.json5"))
            .unwrap();
    let cfg = ServeConfig::from_toml(&text).unwrap();
    assert!(!cfg.stations.is_empty());
    for spec in &cfg.stations {
        let id = &spec.id;
        for needle in [
            format!("cert_common_names: [\"robot-{id}\"]"),
            format!("key_exprs: [\"rehab/{id}/**\"]"),
        ] {
            assert!(
                router.contains(&needle),
                "deploy/zenohd.json5 lacks {needle}"
            );
        }
    }
}

#[test]
fn example_ha_instance_config_is_valid_and_holds_no_password() {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/deploy/rehab-ilc-ha.toml"
    ))
    .unwrap();
    let cfg = ServeConfig::from_toml(&text).unwrap();
    let device = cfg.device_limits().unwrap();
    assert_eq!(cfg.stations.len(), 4);
    for spec in cfg.stations.clone() {
        StationConfig::new(spec, &device).unwrap();
    }
    let conninfo = cfg.storage.postgres.clone().unwrap();
    assert!(!conninfo.contains("password"), "{conninfo}");
    assert!(cfg.storage.password_file.is_some());
    assert_eq!((cfg.storage.lease_ms, cfg.storage.renew_ms), (1500, 250));
    // the unit hands the password over as a credential, at the config's path
    let unit = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/deploy/rehab-ilc-ha@.service"
    ))
    .unwrap();
    assert!(unit.contains("LoadCredential=pg-password:"));
    let file = cfg.storage.password_file.clone().unwrap();
    assert!(
        file.to_string_lossy()
            .starts_with("/run/credentials/rehab-ilc-ha@"),
        "{file:?}"
    );
    // a password in the connection string is refused
    let mut bad = cfg.storage.clone();
    bad.postgres = Some(format!("{conninfo} password=secret"));
    bad.password_file = None;
    let e = bad.postgres().unwrap_err();
    assert!(e.contains("never in the configuration"), "{e}");
}
