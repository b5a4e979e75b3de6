//! ROS 2 robots talk to a station natively (issue #27, `docs/ros2.md`): the stations answer
//! ROS 2 service calls over Zenoh as rmw_zenoh makes them, with no bridge.
//!
//! - Golden vectors: the type hashes of the interface package against rosidl's own generator
//!   (PyPI) and cydr's; the CDR bytes against two independent serialisers (rosbags, cydr);
//!   the attachment against zenoh-ext's serialiser.
//! - End to end: `rehab-ilc serve` with `[ros2]`, and a robot written with zenoh-ros2-sdk
//!   (PyPI), which computes the hashes from the package's files itself and queries with
//!   target ALL_COMPLETE and consolidation NONE: the services in the ROS graph, a session of
//!   10 cycles, a wrong cycle, a second robot, the status topic live and latched, a hazard;
//!   and the same robot with its certificate through a real `zenohd` running
//!   `deploy/zenohd.json5`, confined to its station by the access control.
//!
//! The Python packages are those of `tests/requirements.txt` (`.ci/run` installs them).

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use rehab_ilc::protocol::{CycleMsg, ErrorCode, ErrorMsg, StatusMsg, TrajectoryMsg};
use rehab_ilc::ros2::attachment::Attachment;
use rehab_ilc::ros2::interfaces::{
    encode_reply, encode_status, encode_submit_request, Interfaces, PACKAGE,
};
use serde_json::{json, Value};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Runs `python3 tests/ros2/<script> args` with `stdin`; its stdout as JSON.
fn python(script: &str, args: &[&str], stdin: &str) -> Value {
    use std::io::Write;
    let mut child = Command::new("python3")
        .arg(root().join("tests/ros2").join(script))
        .args(args)
        .env("CYDR_CACHE_DIR", cydr_cache())
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("python3 on PATH (.ci/run installs the packages of tests/requirements.txt)");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(stdin.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{script} failed (are the packages of tests/requirements.txt installed?):\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// Where cydr keeps the codecs it compiles (by default `./.cydr_cache`, in the checkout).
fn cydr_cache() -> &'static str {
    concat!(env!("CARGO_TARGET_TMPDIR"), "/cydr")
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Every type of the package (the services' requests, responses and event messages
/// included) hashes as rosidl's generator hashes it when colcon builds the package.
#[test]
fn type_hashes_match_rosidls_generator() {
    let official = python(
        "type_hashes.py",
        &[root().join("ros2").join(PACKAGE).to_str().unwrap()],
        "",
    );
    let official = official.as_object().unwrap();
    let ours = Interfaces::type_set().unwrap();
    let mut compared = 0;
    for (name, hash) in official {
        assert_eq!(ours.hash(name).unwrap(), hash.as_str().unwrap(), "{name}");
        compared += 1;
    }
    // 2 messages, 2 services x (service, request, response, event), Time, ServiceEventInfo
    assert_eq!(compared, 12, "{official:?}");
    let i = Interfaces::load().unwrap();
    let docs = std::fs::read_to_string(root().join("docs/ros2.md")).unwrap();
    for t in [&i.submit_cycle, &i.get_trajectory, &i.status] {
        assert_eq!(Some(&Value::from(t.hash.clone())), official.get(&t.name));
        // the integrator's guide lists them
        assert!(
            docs.contains(&format!("| `{}` | `{}` |", t.name, t.hash)),
            "docs/ros2.md: {}",
            t.name
        );
    }
}

fn status() -> StatusMsg {
    serde_json::from_value(json!({
        "station": "station-1", "patient": "P-001", "cycle": 12, "law": "aoilc",
        "state": "learning", "robot_online": true, "robot": "kuka_1", "last": null,
        "alarms": [
            {"id": 3, "priority": "high", "code": "station_busy", "message": "kuka_2 is here",
             "cycle": 11, "raised_at": 1.7e9, "active": true, "latched": true,
             "acknowledged_by": null},
            {"id": 1, "priority": "low", "code": "robot_offline", "message": "gone",
             "cycle": 2, "raised_at": 1.6e9, "active": false, "latched": true,
             "acknowledged_by": null}
        ],
        "alarm_signal": "high", "aborted_cycles": 2, "progress": null,
        "calibrating": false, "calibration": null,
        "hold": {"reason": "rest", "until": 1766580000.5}
    }))
    .unwrap()
}

fn trajectory() -> TrajectoryMsg {
    TrajectoryMsg {
        station: "station-1".into(),
        cycle: 13,
        ts: 0.1,
        alpha: vec![0.0, 1.25, -2.5],
        y: vec![0.692, 0.7, 0.705],
        halt: false,
        calibration: true,
    }
}

fn trajectory_fields(t: &TrajectoryMsg) -> Value {
    json!({"station": t.station, "cycle": t.cycle, "ts": t.ts, "alpha": t.alpha, "y": t.y,
           "halt": t.halt, "calibration": t.calibration})
}

/// The CDR bytes of every message the station writes or reads equal those of two
/// serialisers independent of it and of each other; cydr's RIHS01 agrees too.
#[test]
fn cdr_bytes_match_two_independent_serialisers() {
    let cycle = CycleMsg {
        cycle: 13,
        alpha: vec![0.0, 1.25, -2.5],
        y: vec![0.692, 0.7, 0.705],
        m: vec![1.5, -0.25, 3.0],
        theta: vec![-30.0, -31.5, -33.0],
        aborted: true,
        force: Some(vec![1000.5, 999.0, 1001.25]),
    };
    let refusal = ErrorMsg {
        code: ErrorCode::WrongCycle,
        message: "expected cycle 13, got 18".into(),
        expected_cycle: Some(13),
    };
    let t = trajectory();
    let s = status();
    let empty = trajectory_fields(&TrajectoryMsg {
        station: String::new(),
        cycle: 0,
        ts: 0.0,
        alpha: vec![],
        y: vec![],
        halt: false,
        calibration: false,
    });
    let cases: Vec<(Value, Vec<u8>)> = vec![
        (
            json!({"type": format!("{PACKAGE}/srv/SubmitCycle_Request"), "fields": {
                "robot": "kuka_1", "cycle": 13, "alpha": cycle.alpha, "y": cycle.y,
                "m": cycle.m, "theta": cycle.theta, "aborted": true, "force": cycle.force}}),
            encode_submit_request("kuka_1", &cycle),
        ),
        (
            json!({"type": format!("{PACKAGE}/srv/SubmitCycle_Request"), "fields": {
                "robot": "", "cycle": 1, "alpha": [0.5], "y": [0.7], "m": [1.0],
                "theta": [-30.0], "aborted": false, "force": []}}),
            encode_submit_request(
                "",
                &CycleMsg {
                    cycle: 1,
                    alpha: vec![0.5],
                    y: vec![0.7],
                    m: vec![1.0],
                    theta: vec![-30.0],
                    aborted: false,
                    force: None,
                },
            ),
        ),
        (
            json!({"type": format!("{PACKAGE}/srv/SubmitCycle_Response"), "fields": {
                "accepted": true, "error_code": "", "error_message": "", "expected_cycle": 0,
                "trajectory": trajectory_fields(&t)}}),
            encode_reply(&Ok(t.clone())),
        ),
        (
            json!({"type": format!("{PACKAGE}/srv/SubmitCycle_Response"), "fields": {
                "accepted": false, "error_code": "wrong_cycle",
                "error_message": refusal.message, "expected_cycle": 13,
                "trajectory": empty}}),
            encode_reply(&Err(refusal.clone())),
        ),
        (
            json!({"type": format!("{PACKAGE}/msg/StationStatus"), "fields": {
                "station": "station-1", "patient": "P-001", "cycle": 12, "law": "aoilc",
                "state": "learning", "robot_online": true, "robot": "kuka_1",
                "alarm_signal": "high", "alarms": ["station_busy", "robot_offline"],
                "aborted_cycles": 2, "calibrating": false, "hold": "rest",
                "rest_until": 1766580000.5, "json": serde_json::to_string(&s).unwrap()}}),
            encode_status(&s),
        ),
    ];
    let input = Value::from(cases.iter().map(|(v, _)| v.clone()).collect::<Vec<_>>());
    let out = python("cdr_vectors.py", &[], &input.to_string());
    for (k, (case, ours)) in cases.iter().enumerate() {
        let theirs = &out["vectors"][k];
        assert_eq!(theirs["rosbags"], hex(ours), "rosbags, {}", case["type"]);
        assert_eq!(theirs["cydr"], hex(ours), "cydr, {}", case["type"]);
    }
    let set = Interfaces::type_set().unwrap();
    let hashes = out["hashes"].as_object().unwrap();
    assert!(hashes.len() >= 3, "{hashes:?}");
    for (name, hash) in hashes {
        assert_eq!(
            set.hash(name).unwrap(),
            hash.as_str().unwrap(),
            "cydr's hash of {name}"
        );
    }
}

/// The 33-byte attachment is zenoh-ext's serialisation of (i64, i64, a 16-byte sequence), as
/// rmw_zenoh writes it.
#[test]
fn the_attachment_is_zenoh_exts_serialisation() {
    let gid: [u8; 16] = std::array::from_fn(|i| i as u8 * 7);
    let a = Attachment {
        sequence: 42,
        timestamp_ns: 1_766_580_000_123_456_789,
        gid,
    };
    let theirs = zenoh_ext::z_serialize(&(42_i64, 1_766_580_000_123_456_789_i64, gid.to_vec()));
    assert_eq!(a.to_bytes(), theirs.to_bytes().to_vec());
    assert_eq!(Attachment::parse(&theirs.to_bytes()), Ok(a));
}

/// Waits for `child` at most `limit` (it is killed after that), and returns its output.
fn within(mut child: std::process::Child, limit: std::time::Duration) -> std::process::Output {
    let deadline = std::time::Instant::now() + limit;
    while child.try_wait().unwrap().is_none() {
        if std::time::Instant::now() > deadline {
            let _ = child.kill();
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    child.wait_with_output().unwrap()
}

fn ros2_config(dir: &Path, port: u16) -> PathBuf {
    let text = format!(
        "data_dir = {dir:?}\n[zenoh]\nlisten = [\"tcp/127.0.0.1:{port}\"]\n\
         [ros2]\ndomain_id = 0\nnamespace = \"/rehab\"\n\
         [[station]]\nid = \"station-1\"\npatient = \"P-001\"\n"
    );
    let path = dir.join("rehab-ilc.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// A robot written with zenoh-ros2-sdk runs a session through the station's ROS 2 services;
/// every rule of the plain keys holds.
#[test]
fn a_ros2_robot_runs_a_session_through_the_services() {
    let dir = tempfile::tempdir().unwrap();
    let served = common::serve::serve(&["--no-dashboard"], |port| ros2_config(dir.path(), port));
    let child = Command::new("python3")
        .arg(root().join("tests/ros2/sdk_robot.py"))
        .env("CYDR_CACHE_DIR", cydr_cache())
        .current_dir(dir.path())
        .args(["--port", &served.port.to_string(), "--cycles", "10"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("python3 on PATH");
    let out = within(child, std::time::Duration::from_secs(180));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "sdk_robot.py failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let steps: Vec<Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let step = |name: &str| -> Vec<&Value> { steps.iter().filter(|s| s["step"] == name).collect() };
    let one = |name: &str| -> &Value {
        let s = step(name);
        assert_eq!(s.len(), 1, "{name}: {stdout}");
        s[0]
    };

    // the services are in the ROS graph with the package's types
    let graph = &one("graph")["services"];
    assert_eq!(
        graph["/rehab/station_1/submit_cycle"],
        json!(["rehab_ilc_interfaces/srv/SubmitCycle"]),
        "{graph}"
    );
    assert_eq!(
        graph["/rehab/station_1/get_trajectory"],
        json!(["rehab_ilc_interfaces/srv/GetTrajectory"])
    );

    // a session of 10 cycles, each acknowledged with the next trajectory
    let first = one("first");
    assert_eq!(first["accepted"], true, "{first}");
    assert_eq!(first["trajectory"]["cycle"], 1);
    let cycles = step("cycle");
    assert_eq!(cycles.len(), 10, "{stdout}");
    for (k, c) in cycles.iter().enumerate() {
        let n = k as u64 + 1;
        assert_eq!(c["cycle"], n, "{c}");
        assert_eq!(c["accepted"], true, "{c}");
        assert_eq!(c["next"], n + 1, "{c}");
        assert_eq!(c["halt"], false, "{c}");
        assert_eq!(c["samples"], 71);
    }

    // a wrong cycle: refused inside the response, named, and nothing changed
    let wrong = one("wrong_cycle");
    assert_eq!(wrong["accepted"], false);
    assert_eq!(wrong["error_code"], "wrong_cycle");
    assert_eq!(wrong["expected_cycle"], 11);
    assert_eq!(one("after_wrong")["cycle"], 11);

    // a second robot is refused while the first is served
    let second = one("second_robot");
    assert_eq!(second["accepted"], false, "{second}");
    assert_eq!(second["error_code"], "station_busy");

    // the status topic: received live, and latched for a late subscriber
    let live = one("status_live");
    assert!(live["count"].as_u64().unwrap() >= 1, "{live}");
    assert_eq!(live["station"], "station-1");
    assert_eq!(live["robot"], "kuka_1");
    let latched = one("status_latched");
    assert_eq!(latched["count"], 1, "{latched}");
    assert_eq!(latched["cycle"], 11, "{latched}");
    assert_eq!(latched["json_cycle"], 11);

    // a hazard halts the station: the reply and every fetch after it is the halt pose
    let hazard = one("hazard");
    assert_eq!(
        (&hazard["accepted"], &hazard["halt"]),
        (&json!(true), &json!(true)),
        "{hazard}"
    );
    assert_eq!(one("after_hazard")["halt"], true);

    // committed before each reply: the 10 cycles and the hazard's evidence, nothing of the
    // wrong cycle; the hazard raised its alarm
    let db = common::service_db(dir.path());
    let stored: Vec<(u64, bool)> = db
        .prepare("SELECT cycle, learned FROM cycles ORDER BY cycle")
        .unwrap()
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
        .unwrap()
        .map(Result::unwrap)
        .collect();
    let expected: Vec<(u64, bool)> = (1..=11).map(|c| (c, c <= 10)).collect();
    assert_eq!(
        stored, expected,
        "the hazard's cycle is evidence, not learned from"
    );
    let alarms: Vec<String> = db
        .prepare("SELECT payload FROM alarm_log")
        .unwrap()
        .query_map([], |r| r.get(0))
        .unwrap()
        .map(Result::unwrap)
        .collect();
    for code in ["implausible_measurement", "station_busy"] {
        assert!(
            alarms.iter().any(|a| a.contains(&format!("\"{code}\""))),
            "{code}: {alarms:?}"
        );
    }
    drop(served);
}

/// The clinic layout: the service and a ROS 2 robot (zenoh-ros2-sdk with the robot's
/// certificate) connect to a real `zenohd` running `deploy/zenohd.json5` over mutual TLS. The
/// robot of station-1 runs its cycles over ROS 2; its call of station-2's service is dropped
/// by the router's access control.
#[test]
fn the_router_gives_a_ros2_robot_its_own_station_only() {
    use common::pki::{clinic, deploy_config};
    let dir = tempfile::tempdir().unwrap();
    let tls = clinic(
        dir.path(),
        &[
            ("router", "zenohd"),
            ("service", "rehab-service"),
            ("robot-station-1", "robot-station-1"),
        ],
    );
    let port = common::ports::port();
    let router_cfg = dir.path().join("zenohd.json5");
    std::fs::write(&router_cfg, deploy_config("zenohd.json5", &tls, port, "")).unwrap();
    let router_log = dir.path().join("zenohd.log");
    let log_file = std::fs::File::create(&router_log).unwrap();
    let mut router = Command::new(common::zenohd::binary())
        .arg("-c")
        .arg(&router_cfg)
        .env(
            "RUST_LOG",
            std::env::var("ZENOHD_LOG").unwrap_or_else(|_| "info".into()),
        )
        .stdout(log_file.try_clone().unwrap())
        .stderr(log_file)
        .spawn()
        .unwrap();
    let up = std::time::Instant::now() + std::time::Duration::from_secs(30);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            std::time::Instant::now() < up,
            "zenohd did not listen on {port}"
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    let service_zenoh = dir.path().join("service.json5");
    std::fs::write(
        &service_zenoh,
        deploy_config("zenoh-service-router.json5", &tls, port, ""),
    )
    .unwrap();
    let served = common::serve::serve(&["--no-dashboard"], |_| {
        let text = format!(
            "data_dir = {:?}\n[zenoh]\nmode = \"client\"\nlisten = []\n\
             connect = [\"tls/localhost:{port}\"]\nconfig_file = {service_zenoh:?}\n\
             [ros2]\n\
             [[station]]\nid = \"station-1\"\npatient = \"P-001\"\n\
             [[station]]\nid = \"station-2\"\npatient = \"P-002\"\n",
            dir.path()
        );
        let path = dir.path().join("rehab-ilc.toml");
        std::fs::write(&path, text).unwrap();
        path
    });
    // the robot's session: deploy/zenoh-robot-tls.json5 with its certificate (the SDK reads
    // the file, then its own connect endpoint, then the override)
    let robot_zenoh = dir.path().join("robot.json5");
    std::fs::write(
        &robot_zenoh,
        deploy_config("zenoh-robot-tls.json5", &tls, port, "robot-station-1"),
    )
    .unwrap();
    let child = Command::new("python3")
        .arg(root().join("tests/ros2/sdk_robot.py"))
        .args(["--port", &port.to_string(), "--cycles", "2"])
        .args(["--robot", "robot_station_1", "--station", "station_1"])
        .args(["--confined", "station_2"])
        .env("ZENOH_SESSION_CONFIG_URI", &robot_zenoh)
        .env(
            "ZENOH_CONFIG_OVERRIDE",
            format!("connect/endpoints=[\"tls/localhost:{port}\"]"),
        )
        .env("CYDR_CACHE_DIR", cydr_cache())
        .current_dir(dir.path())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("python3 on PATH");
    let out = within(child, std::time::Duration::from_secs(120));
    let _ = router.kill();
    let _ = router.wait();
    drop(served);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let service_log = std::fs::read_to_string(dir.path().join("rehab-ilc.log")).unwrap_or_default();
    let log = std::fs::read_to_string(&router_log).unwrap_or_default();
    // all of it when ZENOHD_LOG asks for more than the default
    let keep = if std::env::var_os("ZENOHD_LOG").is_some() {
        usize::MAX
    } else {
        40
    };
    let tail: String = log.lines().rev().take(keep).collect::<Vec<_>>().join("\n");
    assert!(
        out.status.success(),
        "sdk_robot.py failed:\n{stdout}\n{}\nzenohd (last lines, newest first):\n{tail}\n\
         rehab-ilc serve:\n{service_log}",
        String::from_utf8_lossy(&out.stderr)
    );
    let steps: Vec<Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let cycles: Vec<&Value> = steps.iter().filter(|s| s["step"] == "cycle").collect();
    assert_eq!(cycles.len(), 2, "{stdout}");
    for (k, c) in cycles.iter().enumerate() {
        assert_eq!(
            (c["accepted"].clone(), c["next"].clone()),
            (json!(true), json!(k + 2)),
            "{c}"
        );
    }
    let other = steps.iter().find(|s| s["step"] == "other_station").unwrap();
    assert_eq!(
        other["answered"], false,
        "station-2's service answered station-1's robot"
    );
}
