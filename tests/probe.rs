//! What a probe of the dashboard and the Zenoh keys found (issue #31, point 7), each against
//! the real service (Zenoh on TCP loopback, SQLite, the dashboard over HTTP): an array is no
//! object on any interface; a pseudonym names one patient whatever its case; CSV cells a
//! spreadsheet would run are neutralised and robot ids are bounded where a robot names
//! itself; the last admin keeps the role; a login form from another site is refused.

mod common;

use std::time::Duration;

use common::dashboard::{get_json, http, log_in, send, Login};
use common::service::{add_account, config, get, robot, session, trajectory, Running};
use rehab_ilc::accounts::Role;
use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::protocol::ErrorCode;
use rehab_ilc::robot::{run_cycle, run_robot};
use rehab_ilc::station::{register_patient, Prescription, PseudonymRule};
use rehab_ilc::storage::{PatientStore, SqliteStore};
use reqwest::{Method, StatusCode};
use serde_json::Value;

const PASSWORD: &str = "correct horse battery";

/// A service with station `s1` (patient `P-000`) and the idle station `s2`, a therapist
/// `anna` and an admin `ada`.
async fn clinic(dir: &std::path::Path) -> (Running, Login, Login) {
    add_account(dir, "anna", Role::Therapist, PASSWORD);
    add_account(dir, "ada", Role::Admin, PASSWORD);
    let run = Running::start(|port| {
        let mut c = config(dir, port, &["s1", "s2"]);
        c.stations[1].patient = None;
        c
    })
    .await;
    let anna = log_in(&run.base, "anna", PASSWORD).await.unwrap();
    let ada = log_in(&run.base, "ada", PASSWORD).await.unwrap();
    (run, anna, ada)
}

/// serde takes a struct's fields by position from an array, and an internally tagged enum's
/// tag from its first element: `PUT .../prescription` with `[]` reset a prescription to the
/// defaults, `["pause"]` paused a station. Every body and the Zenoh cycle refuse an array
/// where an object is expected, and nothing changes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_array_is_no_object_on_any_interface() {
    let dir = tempfile::tempdir().unwrap();
    let (run, anna, ada) = clinic(dir.path()).await;
    let base = run.base.clone();
    let (s, v) = send(
        Method::POST,
        &base,
        Some(&anna),
        "/api/patients",
        r#"{"pseudonym": "P-201", "prescription": {"sets": 2}}"#,
    )
    .await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    let refused = [
        (Method::PUT, &anna, "/api/patients/P-201/prescription", "[]"),
        (
            Method::PUT,
            &anna,
            "/api/patients/P-201/prescription",
            "[7, 3, 12]",
        ),
        (
            Method::POST,
            &anna,
            "/api/stations/s1/control",
            r#"["pause"]"#,
        ),
        (
            Method::POST,
            &anna,
            "/api/stations/s1/control",
            r#"["law", "noilc"]"#,
        ),
        (Method::POST, &anna, "/api/patients", r#"["P-202"]"#),
        (
            Method::POST,
            &anna,
            "/api/stations/s2/session",
            r#"["P-201"]"#,
        ),
        (
            Method::POST,
            &ada,
            "/api/users",
            r#"["bob", "admin", "a long enough password"]"#,
        ),
    ];
    for (method, login, path, body) in refused {
        let (s, v) = send(method.clone(), &base, Some(login), path, body).await;
        assert_eq!(s, StatusCode::BAD_REQUEST, "{method} {path} {body}: {v}");
        assert!(
            v["message"]
                .as_str()
                .unwrap_or_default()
                .contains("sequence"),
            "{path} {body}: {v}"
        );
    }
    // nothing changed
    let p = get_json(&base, &anna, "/api/patients/P-201").await;
    assert_eq!(p["prescription"]["sets"], 2, "{p}");
    let list = get_json(&base, &anna, "/api/patients").await;
    assert_eq!(list.as_array().unwrap().len(), 1, "{list}");
    let st = get_json(&base, &anna, "/api/stations/s1").await;
    assert_eq!(st["status"]["state"], "learning", "not paused: {st}");
    assert_eq!(
        get_json(&base, &anna, "/api/stations/s2").await["status"]["state"],
        "idle"
    );
    let users = get_json(&base, &ada, "/api/users").await;
    assert_eq!(users.as_array().unwrap().len(), 2, "{users}");

    // a cycle by position over Zenoh: malformed, the same trajectory pending
    let z = session(run.zenoh_port).await;
    let first = trajectory(&z, "s1").await;
    let mut patient =
        LegPressPatient::new(KneeType::Normal, first.ts, SimulationOptions::default());
    let cycle: Value = serde_json::to_value(run_cycle(&mut patient, &first)).unwrap();
    let by_position: Vec<Value> = cycle.as_object().unwrap().values().cloned().collect();
    let e = get(
        &z,
        "rehab/s1/cycle",
        Some(Value::Array(by_position).to_string()),
    )
    .await
    .expect_err("refused");
    assert_eq!(
        (e.code, e.expected_cycle),
        (ErrorCode::Malformed, Some(1)),
        "{e:?}"
    );
    assert_eq!(trajectory(&z, "s1").await, first);
    z.close().await.unwrap();
    run.stop().await;
}

/// `P-100` and `p-100` were two patients, and a session could start for the wrong one. A
/// pseudonym has one canonical form (capitals): registering, reading, prescribing and
/// starting a session go by it whatever the case typed.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_pseudonym_names_one_patient_whatever_its_case() {
    let dir = tempfile::tempdir().unwrap();
    let (run, anna, _) = clinic(dir.path()).await;
    let base = run.base.clone();
    let post = |path: &'static str, body: &'static str| {
        let (base, anna) = (base.clone(), &anna);
        async move { send(Method::POST, &base, Some(anna), path, body).await }
    };
    let (s, v) = post("/api/patients", r#"{"pseudonym": "p-100"}"#).await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    assert_eq!(v["pseudonym"], "P-100");
    let (s, v) = post("/api/patients", r#"{"pseudonym": "P-100"}"#).await;
    assert_eq!(
        (s, v["field"].as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("pseudonym")),
        "{v}"
    );
    let list = get_json(&base, &anna, "/api/patients").await;
    assert_eq!(list.as_array().unwrap().len(), 1, "{list}");
    assert_eq!(list[0]["pseudonym"], "P-100");
    let p = get_json(&base, &anna, "/api/patients/p-100").await;
    assert_eq!(p["pseudonym"], "P-100");
    let (s, v) = send(
        Method::PUT,
        &base,
        Some(&anna),
        "/api/patients/p-100/prescription",
        r#"{"sets": 4}"#,
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert_eq!(
        get_json(&base, &anna, "/api/patients/P-100").await["prescription"]["sets"],
        4
    );
    let (s, v) = post("/api/stations/s2/session", r#"{"patient": "p-100"}"#).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert_eq!(v["status"]["patient"], "P-100", "{v}");
    let p = get_json(&base, &anna, "/api/patients/P-100").await;
    assert_eq!(p["sessions"].as_array().unwrap().len(), 1, "{p}");
    run.stop().await;
}

/// A database written before the canonical form (schema version 1) is brought to it: its
/// pseudonyms and its sessions' patients in capitals. Two patients whose pseudonyms differ
/// only by case stop the migration with a message saying so (which is whom is for the clinic
/// to say), and the database stays as it was.
#[test]
fn the_migration_brings_pseudonyms_to_their_canonical_form() {
    let dir = tempfile::tempdir().unwrap();
    let make = |name: &str, patients: &[&str]| {
        let db = dir.path().join(name);
        drop(SqliteStore::open(&db).unwrap());
        let c = common::sql(&db);
        for p in patients {
            c.execute(
                "INSERT INTO patients (pseudonym, created_at, prescription) VALUES (?1, 0, '{}')",
                [p],
            )
            .unwrap();
        }
        c.execute(
            "INSERT INTO sessions (station, patient, started_at, active) VALUES ('s1', ?1, 0, 0)",
            [patients[0]],
        )
        .unwrap();
        // back to schema version 1: without what versions 2 and 3 added
        c.execute_batch(
            "ALTER TABLE audit DROP COLUMN chain_seq; ALTER TABLE audit DROP COLUMN chain_prev;
             ALTER TABLE audit DROP COLUMN hash; ALTER TABLE cycles DROP COLUMN chain_seq;
             ALTER TABLE cycles DROP COLUMN chain_prev; ALTER TABLE cycles DROP COLUMN hash;
             DROP TABLE chain_heads; PRAGMA user_version = 1;",
        )
        .unwrap();
        db
    };
    let db = make("one.sqlite", &["p-7", "KH-8"]);
    let mut store = SqliteStore::open(&db).unwrap();
    let names: Vec<String> = store
        .patients()
        .unwrap()
        .into_iter()
        .map(|p| p.pseudonym)
        .collect();
    assert_eq!(names, ["KH-8", "P-7"]);
    assert_eq!(store.patient_sessions("P-7").unwrap().len(), 1);

    let db = make("two.sqlite", &["p-7", "P-7"]);
    let e = SqliteStore::open(&db).err().expect("refused");
    assert!(e.to_string().contains("differ only by case"), "{e}");
    let c = common::sql(&db);
    let version: i64 = c
        .query_row("PRAGMA user_version", [], |r| r.get(0))
        .unwrap();
    let lower: i64 = c
        .query_row(
            "SELECT COUNT(*) FROM patients WHERE pseudonym = 'p-7'",
            [],
            |r| r.get(0),
        )
        .unwrap();
    assert_eq!((version, lower), (1, 1));
}

/// A spreadsheet runs a CSV cell that starts with `= + - @` as a formula, quoted or not.
/// Every text cell of the exports that could is neutralised (a leading apostrophe): here a
/// configured patient `-A1`. A robot names itself with an id of the robot id's pattern and
/// length, or the query is refused (`malformed`) and the id is never bound, shown or
/// stored; its liveliness token is ignored.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn formulas_are_neutralised_and_robot_ids_are_bounded() {
    let dir = tempfile::tempdir().unwrap();
    add_account(dir.path(), "anna", Role::Therapist, PASSWORD);
    // a clinic whose pattern admits it (the base form: letters, digits, `-`, `_`)
    let mut store = SqliteStore::open(&dir.path().join(rehab_ilc::app::DATABASE)).unwrap();
    let any = PseudonymRule::new(".*", "the base form").unwrap();
    register_patient(&mut store, "-A1", &Prescription::default(), "test", &any).unwrap();
    drop(store);
    let run = Running::start(|port| {
        let mut c = config(dir.path(), port, &["s1"]);
        c.stations[0].patient = Some("-A1".into());
        c
    })
    .await;
    let base = run.base.clone();
    let anna = log_in(&base, "anna", PASSWORD).await.unwrap();
    let overview_before = get_json(&base, &anna, "/api/overview").await.to_string();

    let z = session(run.zenoh_port).await;
    let formula = r#"=HYPERLINK("http:evil","x")"#;
    let long = "r".repeat(60_000);
    for id in [formula, long.as_str(), "-lead", "caf\u{e9}"] {
        for key in ["rehab/s1/trajectory", "rehab/s1/status"] {
            let replies = z
                .get(key)
                .attachment(id.to_string())
                .timeout(Duration::from_secs(5))
                .await
                .unwrap();
            let reply = replies.recv_async().await.expect("an answer");
            let e = reply.result().expect_err("refused");
            let e: rehab_ilc::protocol::ErrorMsg =
                serde_json::from_slice(&e.payload().to_bytes()).unwrap();
            assert_eq!(e.code, ErrorCode::Malformed, "{key} {:.40}: {e:?}", id);
            assert!(e.message.contains("robot id"), "{e:?}");
        }
    }
    // a token under an id that is no id is ignored
    let token = z
        .liveliness()
        .declare_token(format!("rehab/s1/robot/{}", "t".repeat(70)))
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;
    let overview = get_json(&base, &anna, "/api/overview").await;
    assert!(
        overview.to_string().len() < overview_before.len() + 1000,
        "{} -> {} bytes",
        overview_before.len(),
        overview.to_string().len()
    );
    let st = get_json(&base, &anna, "/api/stations/s1").await;
    assert_eq!(st["status"]["robot"], Value::Null, "{st}");
    drop(token);

    // one cycle, then the exports
    run_robot(&robot("s1", KneeType::Normal, 1, 1, run.zenoh_port))
        .await
        .unwrap();
    let text = |path: &'static str| {
        let (base, cookie) = (base.clone(), anna.cookie.clone());
        async move {
            let r = http()
                .get(format!("{base}{path}"))
                .header("cookie", cookie)
                .send()
                .await
                .unwrap();
            assert_eq!(r.status(), StatusCode::OK, "{path}");
            r.text().await.unwrap()
        }
    };
    for path in [
        "/api/stations/s1/export.csv",
        "/api/patients/-A1/export.csv",
    ] {
        let csv = text(path).await;
        let row = csv.lines().nth(1).expect("a sample row");
        let cells: Vec<&str> = row.split(',').collect();
        assert_eq!(cells[2], "\"'-A1\"", "{path}: {row}");
        for cell in &cells {
            let bare = cell.trim_start_matches('"');
            let numeric = bare.parse::<f64>().is_ok() || bare.is_empty();
            assert!(
                numeric || !bare.starts_with(['=', '+', '-', '@']),
                "{path}: a cell a spreadsheet runs: {cell}"
            );
        }
    }
    let audit = text("/api/stations/s1/audit.csv").await;
    assert!(
        !audit.contains("HYPERLINK") && audit.len() < 10_000,
        "{audit}"
    );
    z.close().await.unwrap();
    run.stop().await;
}

/// An admin could demote themself through `POST /api/users` and leave the clinic with no
/// admin. The last admin keeps the role and the account (422 `role`); with a second admin
/// the first may step down.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_last_admin_keeps_the_role() {
    let dir = tempfile::tempdir().unwrap();
    let (run, _, ada) = clinic(dir.path()).await;
    let base = run.base.clone();
    let role_of = |users: &Value, name: &str| {
        users
            .as_array()
            .unwrap()
            .iter()
            .find(|u| u["name"] == name)
            .map(|u| u["role"].as_str().unwrap().to_string())
    };
    for role in ["therapist", "viewer"] {
        let body = format!(r#"{{"name": "ada", "role": "{role}", "password": "{PASSWORD}"}}"#);
        let (s, v) = send(Method::POST, &base, Some(&ada), "/api/users", &body).await;
        assert_eq!(
            (s, v["field"].as_str()),
            (StatusCode::UNPROCESSABLE_ENTITY, Some("role")),
            "{v}"
        );
        assert!(v["message"].as_str().unwrap().contains("last admin"), "{v}");
    }
    let users = get_json(&base, &ada, "/api/users").await;
    assert_eq!(role_of(&users, "ada").as_deref(), Some("admin"));
    let body = format!(r#"{{"name": "bob", "role": "admin", "password": "{PASSWORD}"}}"#);
    let (s, _) = send(Method::POST, &base, Some(&ada), "/api/users", &body).await;
    assert_eq!(s, StatusCode::CREATED);
    let body = format!(r#"{{"name": "ada", "role": "therapist", "password": "{PASSWORD}"}}"#);
    let (s, v) = send(Method::POST, &base, Some(&ada), "/api/users", &body).await;
    assert_eq!(s, StatusCode::CREATED, "{v}");
    let bob = log_in(&base, "bob", PASSWORD).await.unwrap();
    let users = get_json(&base, &bob, "/api/users").await;
    assert_eq!(role_of(&users, "ada").as_deref(), Some("therapist"));
    let body = format!(r#"{{"name": "bob", "role": "viewer", "password": "{PASSWORD}"}}"#);
    let (s, _) = send(Method::POST, &base, Some(&bob), "/api/users", &body).await;
    assert_eq!(
        s,
        StatusCode::UNPROCESSABLE_ENTITY,
        "bob is the last admin now"
    );
    run.stop().await;
}

/// Login CSRF: another site's page posting the login form would log the victim's browser
/// into the attacker's account (what the patient then enters lands there). `POST /login`
/// refuses a form whose `Origin` is not the dashboard (403, no cookie), an opaque origin,
/// and `Sec-Fetch-Site: cross-site`; the dashboard's own form and a script log in.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_login_form_from_another_site_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (run, _, _) = clinic(dir.path()).await;
    let base = run.base.clone();
    let host = base.trim_start_matches("http://").to_string();
    let attempt = |headers: Vec<(&'static str, String)>| {
        let base = base.clone();
        async move {
            let mut r = http()
                .post(format!("{base}/login"))
                .form(&[("name", "anna"), ("password", PASSWORD)]);
            for (k, v) in headers {
                r = r.header(k, v);
            }
            let r = r.send().await.unwrap();
            (r.status(), r.headers().contains_key("set-cookie"))
        }
    };
    for headers in [
        vec![("origin", "http://evil.example".to_string())],
        vec![("origin", format!("http://{host}.evil.example"))],
        vec![("origin", "null".to_string())],
        vec![
            ("origin", "null".to_string()),
            ("sec-fetch-site", "cross-site".to_string()),
        ],
        vec![("sec-fetch-site", "cross-site".to_string())],
    ] {
        assert_eq!(
            attempt(headers.clone()).await,
            (StatusCode::FORBIDDEN, false),
            "{headers:?}"
        );
    }
    for headers in [
        vec![("origin", format!("http://{host}"))],
        vec![("sec-fetch-site", "same-origin".to_string())],
        // what a browser sends for a page whose referrer policy hides the origin
        vec![
            ("origin", "null".to_string()),
            ("sec-fetch-site", "same-origin".to_string()),
        ],
        vec![],
    ] {
        assert_eq!(
            attempt(headers.clone()).await,
            (StatusCode::SEE_OTHER, true),
            "{headers:?}"
        );
    }
    run.stop().await;
}
