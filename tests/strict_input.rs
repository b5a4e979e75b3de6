//! Strict input on every JSON interface besides the dashboard's (whose bodies are tested in
//! `dashboard_api.rs`): a Zenoh cycle message and a `step` problem are one JSON value with no
//! trailing data and no unknown field, refused naming what is wrong; the moment alarm of a
//! station's configuration lies in its documented range; passwords have a maximum length.

mod common;

use common::service::{config, get, session, start, trajectory};
use rehab_ilc::accounts::{self, AccountError, Role, MAX_PASSWORD};
use rehab_ilc::limits::InputLimits;
use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::problem::parse_problem;
use rehab_ilc::protocol::{decode_strict, CycleMsg, ErrorCode};
use rehab_ilc::robot::run_cycle;
use rehab_ilc::station::{StationConfig, MOMENT_ALARM_RANGE};
use serde_json::Value;

const EXAMPLE: &str = include_str!("../proto/examples/step-aoilc.json");

fn cycles_in_db(dir: &std::path::Path) -> i64 {
    common::service_db(dir)
        .query_row("SELECT COUNT(*) FROM cycles", [], |r| r.get(0))
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cycle_with_trailing_data_or_an_unknown_field_is_refused_and_nothing_is_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let (service, port) = start(|port| config(dir.path(), port, &["s1"])).await;
    let s = session(port).await;
    let first = trajectory(&s, "s1").await;
    let mut patient =
        LegPressPatient::new(KneeType::Normal, first.ts, SimulationOptions::default());
    let valid = serde_json::to_string(&run_cycle(&mut patient, &first)).unwrap();
    let mut unknown: Value = serde_json::from_str(&valid).unwrap();
    unknown["force_accept"] = Value::Bool(true);
    let key = "rehab/s1/cycle";
    for (payload, says) in [
        (format!("{valid} trailing garbage !!!"), "trailing data"),
        (format!("{valid}{valid}"), "trailing data"),
        (format!("{valid}\n{valid}"), "trailing data"),
        (format!("{valid}]"), "trailing data"),
        (unknown.to_string(), "unknown field `force_accept`"),
    ] {
        let e = get(&s, key, Some(payload)).await.expect_err("refused");
        assert_eq!(e.code, ErrorCode::Malformed, "{e:?}");
        assert!(e.message.contains(says), "{e:?}");
        assert_eq!(e.expected_cycle, Some(1));
    }
    // nothing recorded: no cycle stored, the same trajectory pending
    assert_eq!(cycles_in_db(dir.path()), 0);
    assert_eq!(trajectory(&s, "s1").await, first);
    let view = service.station("s1").unwrap().view();
    assert_eq!((view.status.cycle, view.status.last.clone()), (1, None));
    // the same cycle alone (whitespace around it is no data) is accepted
    let next = get(&s, key, Some(format!(" {valid}\n"))).await.unwrap();
    assert_eq!(decode_strict::<Value>(next.as_bytes()).unwrap()["cycle"], 2);
    assert_eq!(cycles_in_db(dir.path()), 1);
    s.close().await.unwrap();
    service.close().await;
}

#[test]
fn the_strict_decoder_names_the_path_and_refuses_what_follows_the_value() {
    let e = decode_strict::<CycleMsg>(
        br#"{"cycle": 1, "alpha": [0, "x"], "y": [], "m": [], "theta": []}"#,
    )
    .unwrap_err();
    assert_eq!(e.path, "alpha[1]", "{e}");
    let e =
        decode_strict::<CycleMsg>(br#"{"cycle": 1, "alpha": [], "y": [], "m": [], "theta": []} 7"#)
            .unwrap_err();
    assert_eq!(e.path, "");
    assert!(e.message.contains("trailing data"), "{e}");
    assert!(decode_strict::<CycleMsg>(
        b"{\"cycle\": 1, \"alpha\": [], \"y\": [], \"m\": [], \"theta\": []}\r\n\t "
    )
    .is_ok());
}

#[test]
fn a_step_problem_with_trailing_data_or_an_unknown_field_is_refused() {
    parse_problem(EXAMPLE).unwrap();
    for text in [
        format!("{EXAMPLE} {{}}"),
        format!("{EXAMPLE}{EXAMPLE}"),
        format!("{EXAMPLE} trailing"),
    ] {
        let e = parse_problem(&text).unwrap_err();
        assert_eq!(e.field, "problem", "{e}");
        assert!(e.message.contains("trailing data"), "{e}");
    }
    let mut doc: Value = serde_json::from_str(EXAMPLE).unwrap();
    doc["law"]["learning_rate"] = Value::from(0.5);
    let e = parse_problem(&doc.to_string()).unwrap_err();
    assert!(e.field.starts_with("law"), "{e}");
    assert!(e.message.contains("unknown field `learning_rate`"), "{e}");
    // and `rehab-ilc step` says so
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_rehab-ilc"))
        .arg("step")
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .and_then(|mut child| {
            use std::io::Write;
            child
                .stdin
                .take()
                .unwrap()
                .write_all(format!("{EXAMPLE}{EXAMPLE}").as_bytes())?;
            child.wait_with_output()
        })
        .unwrap();
    assert!(!out.status.success());
    let said = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(said.contains("trailing data"), "{said}");
}

#[test]
fn a_configured_moment_alarm_outside_its_range_is_refused() {
    assert_eq!(MOMENT_ALARM_RANGE, (5.0, 150.0));
    let device = InputLimits::paper();
    for m in [
        1e-300,
        0.0,
        -1.0,
        4.99,
        150.5,
        1000.0,
        f64::INFINITY,
        f64::NAN,
    ] {
        let mut spec = common::station::spec("s1", "P-001");
        spec.moment_alarm = m;
        let e = StationConfig::new(spec, &device).unwrap_err().to_string();
        assert!(e.contains("moment_alarm"), "{m}: {e}");
    }
    for m in [5.0, 20.0, 150.0] {
        let mut spec = common::station::spec("s1", "P-001");
        spec.moment_alarm = m;
        StationConfig::new(spec, &device).unwrap();
    }
}

#[test]
fn over_long_passwords_are_refused_without_hashing() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = common::station::store(&dir.path().join("accounts.sqlite"));
    let longest = "é".repeat(MAX_PASSWORD); // characters, not bytes
    let too_long = "p".repeat(MAX_PASSWORD + 1);
    let e = accounts::add_user(&mut store, "kim", Role::Viewer, &too_long, "test").unwrap_err();
    assert!(matches!(e, AccountError::LongPassword), "{e}");
    assert!(
        e.to_string().contains(&format!("at most {MAX_PASSWORD}")),
        "{e}"
    );
    assert!(store_users(&mut store).is_empty());
    accounts::add_user(&mut store, "kim", Role::Viewer, &longest, "test").unwrap();
    // a megabyte password is refused before the account is looked up or anything hashed
    let start = std::time::Instant::now();
    for name in ["kim", "nobody"] {
        let e = accounts::log_in(&mut store, name, &"p".repeat(1 << 20)).unwrap_err();
        assert!(matches!(e, AccountError::LongPassword), "{e}");
    }
    assert!(start.elapsed() < std::time::Duration::from_secs(5));
    assert!(accounts::log_in(&mut store, "kim", &longest).is_ok());
}

fn store_users(store: &mut dyn rehab_ilc::storage::AccountStore) -> Vec<String> {
    store.users().unwrap().into_iter().map(|u| u.name).collect()
}
