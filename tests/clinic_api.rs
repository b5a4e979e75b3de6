//! The clinic's workflow over the dashboard's HTTP API against a real service (Zenoh on TCP
//! loopback, SQLite, Argon2): patients and prescriptions (who may write, what is refused and
//! changes nothing, the audit), a session started on an idle station and run by a robot over
//! Zenoh, ended, and the next one on another station starting warm.

mod common;

use common::dashboard::{get_json, get_page, log_in, send};
use common::service::{add_account, config, robot, Running};
use rehab_ilc::accounts::Role;
use rehab_ilc::plant::KneeType;
use rehab_ilc::robot::run_robot;
use reqwest::{Method, StatusCode};
use serde_json::Value;

const PASSWORD: &str = "correct horse battery";

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn patients_prescriptions_and_sessions_over_http() {
    let dir = tempfile::tempdir().unwrap();
    add_account(dir.path(), "anna", Role::Therapist, PASSWORD);
    add_account(dir.path(), "vic", Role::Viewer, PASSWORD);
    let run = Running::start(|port| {
        let mut c = config(dir.path(), port, &["s1", "s2"]);
        for s in &mut c.stations {
            s.patient = None;
        }
        c
    })
    .await;
    let base = run.base.clone();
    let anna = log_in(&base, "anna", PASSWORD).await.unwrap();
    let vic = log_in(&base, "vic", PASSWORD).await.unwrap();
    let post = |login, path: &'static str, body: &'static str| {
        let base = base.clone();
        async move { send(Method::POST, &base, login, path, body).await }
    };
    // stations without a patient are idle
    let st = get_json(&base, &anna, "/api/stations/s1").await;
    assert_eq!(st["status"]["state"], "idle");
    assert_eq!(st["status"]["patient"], Value::Null);
    assert_eq!(st["trajectory"]["halt"], true);

    // who may register, and what is refused (nothing changes)
    let (s, _) = post(Some(&vic), "/api/patients", r#"{"pseudonym": "P-201"}"#).await;
    assert_eq!(s, StatusCode::FORBIDDEN);
    let (s, _) = post(None, "/api/patients", r#"{"pseudonym": "P-201"}"#).await;
    assert_eq!(s, StatusCode::UNAUTHORIZED);
    for (body, field) in [
        (r#"{"pseudonym": "Anna Smith"}"#, "pseudonym"),
        (
            r#"{"pseudonym": "P-201", "prescription": {"duration_s": 50}}"#,
            "prescription.duration_s",
        ),
        (
            r#"{"pseudonym": "P-201", "prescription": {"flexion_deg": [60, 20]}}"#,
            "prescription.flexion_deg",
        ),
    ] {
        let (s, v) = post(Some(&anna), "/api/patients", body).await;
        assert_eq!(
            (s, v["field"].as_str()),
            (StatusCode::UNPROCESSABLE_ENTITY, Some(field)),
            "{body}: {v}"
        );
    }
    let (s, _) = post(
        Some(&anna),
        "/api/patients",
        r#"{"pseudonym": "P-201", "extra": 1}"#,
    )
    .await;
    assert_eq!(s, StatusCode::BAD_REQUEST);
    assert_eq!(
        get_json(&base, &vic, "/api/patients").await,
        Value::Array(vec![])
    );

    let (s, v) = post(
        Some(&anna),
        "/api/patients",
        r#"{"pseudonym": "P-201", "prescription": {"sets": 2}}"#,
    )
    .await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    assert_eq!(v["prescription"]["duration_s"], 7.0);
    assert_eq!(v["prescription"]["sets"], 2);
    let (s, v) = post(Some(&anna), "/api/patients", r#"{"pseudonym": "P-201"}"#).await;
    assert_eq!(
        (s, v["field"].as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("pseudonym"))
    );
    let (s, _) = send(
        Method::PUT,
        &base,
        Some(&vic),
        "/api/patients/P-201/prescription",
        "{}",
    )
    .await;
    assert_eq!(s, StatusCode::FORBIDDEN);
    let (s, v) = send(
        Method::PUT,
        &base,
        Some(&anna),
        "/api/patients/P-201/prescription",
        r#"{"sets": 3, "repetitions": 12, "law": "noilc"}"#,
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{v}");
    let list = get_json(&base, &vic, "/api/patients").await;
    assert_eq!(list[0]["prescription"]["law"], "noilc");

    // a session: unknown patient refused, then P-201 on s1, run by a robot over Zenoh
    let (s, v) = post(
        Some(&anna),
        "/api/stations/s1/session",
        r#"{"patient": "P-999"}"#,
    )
    .await;
    assert_eq!(
        (s, v["field"].as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("patient"))
    );
    let (s, _) = post(
        Some(&vic),
        "/api/stations/s1/session",
        r#"{"patient": "P-201"}"#,
    )
    .await;
    assert_eq!(s, StatusCode::FORBIDDEN);
    // (this session skips the calibration a new patient starts with by default, to compare
    // the warm start below with a start from the nominal model; tests/calibration_station.rs
    // runs it)
    let (s, v) = post(
        Some(&anna),
        "/api/stations/s1/session",
        r#"{"patient": "P-201", "calibrate": false}"#,
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert_eq!(v["warm_start"]["from"], Value::Null);
    assert_eq!(v["status"]["calibrating"], false);
    assert_eq!(v["status"]["patient"], "P-201");
    assert_eq!(v["status"]["law"], "noilc", "the prescription's law");
    let (s, v) = post(
        Some(&anna),
        "/api/stations/s1/session",
        r#"{"patient": "P-201"}"#,
    )
    .await;
    assert_eq!(
        (s, v["field"].as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("station"))
    );
    let report = run_robot(&robot("s1", KneeType::Normal, 6, 1, run.zenoh_port))
        .await
        .unwrap();
    assert_eq!(report.accepted, 6);

    // live samples of the running cycle 7 reach the overview's card; others are ignored, and
    // none changes anything at the station
    let z = common::service::session(run.zenoh_port).await;
    for body in [
        r#"{"cycle": 3, "first": 0, "m": [9.0]}"#,
        r#"{"cycle": 7, "first": 69, "m": [1.0, 2.0, 3.0]}"#,
        r#"{"cycle": 7, "first": 0, "m": [1.5, 2.5]}"#,
        r#"{"cycle": 7, "first": 5, "m": [3.5]}"#,
    ] {
        z.put("rehab/s1/live", body).await.unwrap();
    }
    let card = |cards: Value| {
        cards
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["status"]["station"] == "s1")
            .cloned()
            .unwrap()
    };
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    let shown = loop {
        let c = card(get_json(&base, &vic, "/api/overview").await);
        let arrived = c["live"]["m"].as_array().is_some_and(|m| m.len() == 6);
        if arrived || std::time::Instant::now() > deadline {
            break c;
        }
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    };
    assert_eq!(shown["live"]["cycle"], 7, "{shown}");
    assert_eq!(
        shown["live"]["m"],
        serde_json::json!([1.5, 2.5, null, null, null, 3.5])
    );
    assert_eq!(shown["status"]["cycle"], 7);
    assert_eq!(
        shown["m"].as_array().unwrap().len(),
        71,
        "the last finished cycle"
    );
    z.close().await.unwrap();
    let (s, v) = post(Some(&anna), "/api/stations/s1/session/end", "").await;
    assert_eq!(
        (s, v["changed"].as_bool()),
        (StatusCode::OK, Some(true)),
        "{v}"
    );
    assert_eq!(v["status"]["state"], "idle");

    // the next session, on s2, starts from what s1's learned
    let (s, v) = post(
        Some(&anna),
        "/api/stations/s2/session",
        r#"{"patient": "P-201"}"#,
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{v}");
    let first = v["warm_start"]["from"].as_i64().expect("carried over");
    run_robot(&robot("s2", KneeType::Normal, 2, 2, run.zenoh_port))
        .await
        .unwrap();
    let p = get_json(&base, &vic, "/api/patients/P-201").await;
    let sessions = p["sessions"].as_array().unwrap();
    assert_eq!(sessions.len(), 2, "{p}");
    assert_eq!(sessions[0]["cycles"], 6);
    assert_eq!(sessions[1]["carried_from"], first);
    assert_eq!(sessions[1]["station"], "s2");
    let m0 = sessions[0]["first_max_abs_m_nm"].as_f64().unwrap();
    let m1 = sessions[1]["first_max_abs_m_nm"].as_f64().unwrap();
    assert!(m1 < 0.25 * m0, "warm start: {m1} vs {m0}");
    // per-patient export, units in the headers
    let r = common::dashboard::http()
        .get(format!("{base}/api/patients/P-201/export.csv"))
        .header("cookie", &vic.cookie)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    let csv = r.text().await.unwrap();
    let header = csv.lines().next().unwrap();
    assert!(
        header.contains("m_nm") && header.contains("theta_deg") && header.contains("alpha_deg"),
        "{header}"
    );
    assert_eq!(
        csv.lines().count(),
        1 + 8 * 71,
        "every sample of the 8 cycles"
    );
    let j = get_json(&base, &vic, "/api/patients/P-201/export.json").await;
    assert_eq!(j["units"]["m"], "Nm");
    assert_eq!(j["sessions"].as_array().unwrap().len(), 2);
    // the trail names who did what
    let trail = get_json(&base, &anna, "/api/stations/s1/audit").await;
    let actions: Vec<&str> = trail
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|a| a["action"].as_str())
        .collect();
    assert_eq!(actions, ["session_start", "refused", "session_end"]);
    run.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unregistered_pseudonym_says_so_and_offers_to_register_it() {
    let dir = tempfile::tempdir().unwrap();
    add_account(dir.path(), "anna", Role::Therapist, PASSWORD);
    add_account(dir.path(), "vic", Role::Viewer, PASSWORD);
    let run = Running::start(|port| config(dir.path(), port, &["s1"])).await;
    let base = run.base.clone();
    let anna = log_in(&base, "anna", PASSWORD).await.unwrap();
    let vic = log_in(&base, "vic", PASSWORD).await.unwrap();
    // the station's patient P-000 (the configuration names it) is not registered
    let html = get_page(&base, &anna, "/patients/P-000").await;
    assert!(html.contains("Patient P-000 is not registered"), "{html}");
    assert!(
        html.contains(r#"id="btn-register""#),
        "a therapist may register it"
    );
    assert!(
        !html.contains(r#"id="rx-form""#),
        "no empty prescription form"
    );
    let html = get_page(&base, &vic, "/patients/P-000").await;
    assert!(html.contains("is not registered") && !html.contains("btn-register"));
    // registered (what the button does), the page is the patient's
    let (s, v) = send(
        Method::POST,
        &base,
        Some(&anna),
        "/api/patients",
        r#"{"pseudonym": "P-000"}"#,
    )
    .await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    let html = get_page(&base, &anna, "/patients/P-000").await;
    assert!(html.contains(r#"id="rx-form""#) && !html.contains("is not registered"));
    run.stop().await;
}

/// A clinic's own pseudonym form (`[dashboard.pseudonym]`, issue #26): registrations follow
/// it, the refusal says it in words; a pattern that does not compile stops the configuration.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_clinic_configures_the_form_of_its_pseudonyms() {
    let toml = r#"
[dashboard.pseudonym]
pattern = "^RH[0-9]{5}$"
hint = "RH and five digits, e.g. RH00042"
"#;
    let parsed = rehab_ilc::app::ServeConfig::from_toml(toml).unwrap();
    let broken = toml.replace("^RH[0-9]{5}$", "(");
    let e = rehab_ilc::app::ServeConfig::from_toml(&broken).unwrap_err();
    assert!(e.contains("pseudonym pattern"), "{e}");
    let dir = tempfile::tempdir().unwrap();
    add_account(dir.path(), "anna", Role::Therapist, PASSWORD);
    let run = Running::start(|port| {
        let mut c = config(dir.path(), port, &["s1"]);
        c.stations[0].patient = None;
        c.dashboard.pseudonym = parsed.dashboard.pseudonym.clone();
        c
    })
    .await;
    let anna = log_in(&run.base, "anna", PASSWORD).await.unwrap();
    let (s, v) = send(
        Method::POST,
        &run.base,
        Some(&anna),
        "/api/patients",
        r#"{"pseudonym": "P-0042"}"#,
    )
    .await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY);
    assert!(
        v["message"]
            .as_str()
            .unwrap()
            .contains("RH and five digits"),
        "{v}"
    );
    let (s, v) = send(
        Method::POST,
        &run.base,
        Some(&anna),
        "/api/patients",
        r#"{"pseudonym": "RH00042"}"#,
    )
    .await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    let page = get_page(&run.base, &anna, "/patients").await;
    assert!(
        page.contains("RH and five digits"),
        "the form says the rule"
    );
    run.stop().await;
}
