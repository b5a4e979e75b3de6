//! The files in `deploy/` are valid: the example configuration parses and validates, the
//! Zenoh configurations (routers, service, robot) are accepted by zenoh and the routers admit
//! a robot for every example station; the two routers of the highly available layout are
//! mirror images of each other.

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
        "zenohd-ha-1.json5",
        "zenohd-ha-2.json5",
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

/// The router configuration `router` (file `name`) has a subject and rules for the robot of
/// every station of `cfg`.
fn admits_every_station(cfg: &ServeConfig, router: &str, name: &str) {
    assert!(!cfg.stations.is_empty());
    for spec in &cfg.stations {
        let id = &spec.id;
        for needle in [
            format!("cert_common_names: [\"robot-{id}\"]"),
            format!("key_exprs: [\"rehab/{id}/**\"]"),
        ] {
            assert!(router.contains(&needle), "{name} lacks {needle}");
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
    admits_every_station(&cfg, &router, "deploy/zenohd.json5");
    // and its robot over ROS 2: the station's data keys (domain 0, namespace /rehab) and the
    // policy that gives them to the station's certificate
    for spec in &cfg.stations {
        let id = spec.id.as_str();
        let ros = rehab_ilc::ros2::names::station_ros_name(id).unwrap();
        for needle in [
            format!("key_exprs: [\"0/rehab/{ros}/**\", \"0/rehab/{ros}/**/@adv/**\"]"),
            format!(
                "{{ rules: [\"{id}-ros2-in\", \"{id}-ros2-out\"], subjects: [\"robot-{id}\"] }}"
            ),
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
    assert_eq!(cfg.storage.connections, 4);
    // out of range, or renewals too slow for the lease: refused, naming the setting
    let dir = tempfile::tempdir().unwrap();
    let password = dir.path().join("pg-password");
    std::fs::write(&password, "secret\n").unwrap();
    for (bad, named) in [
        ("connections = 4", "connections = 0"),
        ("connections = 4", "connections = 33"),
        ("renew_ms = 250", "renew_ms = 1000"),
    ] {
        let mut cfg = ServeConfig::from_toml(&text.replace(bad, named)).unwrap();
        cfg.storage.password_file = Some(password.clone());
        let err = cfg.storage.postgres().unwrap_err();
        let key = named.split(' ').next().unwrap();
        assert!(err.contains(key), "{named}: {err}");
    }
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

/// `text` with the names of the two HA routers exchanged: `zenohd-1` and `zenohd-2`,
/// `zenohd-ha-1` and `zenohd-ha-2`, `zenohd@1` and `zenohd@2`.
fn other_router(text: &str) -> String {
    let pairs = [
        ("zenohd-ha-1", "zenohd-ha-2"),
        ("zenohd@1", "zenohd@2"),
        ("zenohd-1", "zenohd-2"),
    ];
    let mut out = text.to_string();
    for (i, (a, b)) in pairs.iter().enumerate() {
        out = out
            .replace(a, &format!("\u{0}{i}a\u{0}"))
            .replace(b, &format!("\u{0}{i}b\u{0}"));
    }
    for (i, (a, b)) in pairs.iter().enumerate() {
        out = out
            .replace(&format!("\u{0}{i}a\u{0}"), b)
            .replace(&format!("\u{0}{i}b\u{0}"), a);
    }
    out
}

#[test]
fn the_two_ha_routers_are_mirror_images_and_admit_every_ha_station() {
    let read = |file: &str| {
        std::fs::read_to_string(format!("{}/deploy/{file}", env!("CARGO_MANIFEST_DIR"))).unwrap()
    };
    let (one, two) = (read("zenohd-ha-1.json5"), read("zenohd-ha-2.json5"));
    // exchanging the routers' names turns one file into the other, so they differ only in
    // what names a router (its certificate, the router it connects to, the other's subject)
    assert!(
        other_router(&one) == two,
        "deploy/zenohd-ha-2.json5 is not deploy/zenohd-ha-1.json5 with zenohd-1 and zenohd-2 \
         exchanged"
    );
    for (n, text) in [(1, &one), (2, &two)] {
        let other = 3 - n;
        for needle in [
            format!("endpoints: [\"tls/zenohd-{other}.example-clinic.org:7447\"]"),
            format!("{{ id: \"other-router\", cert_common_names: [\"zenohd-{other}\"] }}"),
            format!("listen_certificate: \"/etc/rehab-ilc/tls/zenohd-{n}.pem\""),
            format!("connect_certificate: \"/etc/rehab-ilc/tls/zenohd-{n}.pem\""),
            "{ rules: [\"other-router-all\"], subjects: [\"other-router\"] }".to_string(),
        ] {
            assert!(
                text.contains(&needle),
                "deploy/zenohd-ha-{n}.json5 lacks {needle}"
            );
        }
    }
    // every station of the HA instance config has its robot's subject and rules, and the
    // instances list both routers
    let cfg = ServeConfig::from_toml(&read("rehab-ilc-ha.toml")).unwrap();
    admits_every_station(&cfg, &one, "deploy/zenohd-ha-1.json5");
    assert_eq!(
        cfg.zenoh.connect,
        [
            "tls/zenohd-1.example-clinic.org:7447",
            "tls/zenohd-2.example-clinic.org:7447"
        ]
    );
    // the unit template runs router N's file
    let unit = read("zenohd@.service");
    assert!(
        unit.contains("ExecStart=/usr/local/bin/zenohd -c /etc/rehab-ilc/zenohd-ha-%i.json5"),
        "{unit}"
    );
}
