//! The tamper-evident record (`storage::chain`): every audit entry and stored cycle is a link
//! of its station's hash chain (accounts and patients: one chain of their own). Against a
//! real SQLite database written by a real station: `rehab-ilc verify` finds a changed value,
//! a deleted row, a reordered pair and a forged row written with SQL behind the service's
//! back, each named; a clean database of 10^4 cycles verifies; a database of the version
//! before the chain is chained by the migration; the dashboard shows the chain's state.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use common::dashboard::{get_json, log_in};
use common::service::{add_account, config, Running};
use rehab_ilc::accounts::{self, Role};
use rehab_ilc::app::DATABASE;
use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::robot::run_cycle;
use rehab_ilc::station::{register_patient, Control, Prescription, PseudonymRule};
use rehab_ilc::storage::chain::{verify, ChainBreak};
use rehab_ilc::storage::{CycleCommit, SqliteStore, Store};

const PASSWORD: &str = "correct horse battery";

/// A service database in `dir` written by a real station `s1`: `cycles` cycles of a
/// simulated patient with a pause and a resume between them (audit entries), an account and
/// a registered patient (the clinic's chain). Returns the path of its configuration file.
fn written(dir: &Path, cycles: usize) -> PathBuf {
    let db = dir.join(DATABASE);
    let mut store = SqliteStore::open(&db).unwrap();
    accounts::add_user(&mut store, "anna", Role::Therapist, PASSWORD, "test").unwrap();
    let any = PseudonymRule::default();
    register_patient(&mut store, "P-7", &Prescription::default(), "anna", &any).unwrap();
    let mut st = common::station::open_on(common::station::spec("s1", "P-001"), &mut store);
    let mut t = st.trajectory();
    let mut p = LegPressPatient::new(KneeType::Normal, t.ts, SimulationOptions::default());
    for k in 0..cycles {
        if k == 1 {
            st.control(&Control::Pause, "anna", &mut store).unwrap();
            st.control(&Control::Resume, "anna", &mut store).unwrap();
        }
        t = st.submit(&run_cycle(&mut p, &t), &mut store).unwrap();
    }
    drop(st);
    drop(store);
    let file = dir.join("rehab-ilc.toml");
    std::fs::write(&file, format!("data_dir = {:?}\n", dir)).unwrap();
    file
}

/// `rehab-ilc verify --config file`: exit code and output.
fn verify_cli(file: &Path) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_rehab-ilc"))
        .args(["verify", "--config"])
        .arg(file)
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    (out.status.code().unwrap_or(-1), text)
}

/// `sql` run behind the service's back on a copy of the database in `dir`, then verified.
fn tampered(dir: &Path, sql: &str) -> (i32, String) {
    let copy = tempfile::tempdir().unwrap();
    std::fs::copy(dir.join(DATABASE), copy.path().join(DATABASE)).unwrap();
    common::sql(&copy.path().join(DATABASE))
        .execute_batch(sql)
        .unwrap();
    let file = copy.path().join("rehab-ilc.toml");
    std::fs::write(&file, format!("data_dir = {:?}\n", copy.path())).unwrap();
    verify_cli(&file)
}

/// Each kind of tampering, with SQL behind the service's back (lifting the audit trail's
/// append-only triggers where needed, as an intruder with the database file could), is
/// found, and the first entry concerned is named; the untouched database verifies.
#[test]
fn tampering_with_the_record_is_found_and_named() {
    let dir = tempfile::tempdir().unwrap();
    let file = written(dir.path(), 4);
    let (code, out) = verify_cli(&file);
    assert_eq!(code, 0, "{out}");
    assert!(out.contains("station s1: intact"), "{out}");
    assert!(out.contains("accounts and patients: intact"), "{out}");
    assert!(out.contains("every chain intact"), "{out}");

    let c = common::sql(&dir.path().join(DATABASE));
    let audit_id: i64 = c
        .query_row(
            "SELECT id FROM audit WHERE station = 's1' AND action = 'pause'",
            [],
            |r| r.get(0),
        )
        .unwrap();
    drop(c);
    let cases: Vec<(String, String)> = vec![
        (
            // a changed value: who paused
            format!(
                "DROP TRIGGER audit_no_update;
                 UPDATE audit SET user = 'tom' WHERE id = {audit_id};"
            ),
            format!("audit entry {audit_id} (link"),
        ),
        (
            // a changed value: the knee moment a cycle recorded
            "UPDATE cycles SET payload = replace(payload, '\"m\":[', '\"m\":[0.0,') WHERE cycle = 3;"
                .into(),
            "cycle 3 of session 1 (link".into(),
        ),
        (
            // a deleted row
            "DELETE FROM trajectories WHERE cycle = 3; DELETE FROM cycles WHERE cycle = 2;"
                .into(),
            "was deleted".into(),
        ),
        (
            // a deleted last row: the head tells
            "DELETE FROM trajectories WHERE cycle = 5; DELETE FROM cycles WHERE cycle = 4;"
                .into(),
            "was deleted (found the head".into(),
        ),
        (
            // a reordered pair: the pause after the resume (consecutive links)
            format!(
                "DROP TRIGGER audit_no_update;
                 UPDATE audit SET chain_seq = chain_seq + 1000000 WHERE id = {a};
                 UPDATE audit SET chain_seq = chain_seq - 1 WHERE id = {b};
                 UPDATE audit SET chain_seq = chain_seq - 1000000 + 1 WHERE id = {a};",
                a = audit_id,
                b = audit_id + 1
            ),
            "inserted or moved".into(),
        ),
        (
            // a forged row, as the service would write one but without its link
            "INSERT INTO audit (at, user, station, action, old, new)
             VALUES (1.0, 'anna', 's1', 'limits', '{}', '{\"moment_alarm\": 90}');"
                .into(),
            "inserted outside the chain".into(),
        ),
        (
            // a forged account entry in the clinic's chain
            "INSERT INTO audit (at, user, station, action, old, new)
             VALUES (1.0, 'anna', '', 'user_add', 'mallory: none', 'mallory: admin');"
                .into(),
            "accounts and patients: BROKEN".into(),
        ),
    ];
    for (sql, says) in cases {
        let (code, out) = tampered(dir.path(), &sql);
        assert_eq!(code, 1, "{sql}\n{out}");
        assert!(
            out.contains("BROKEN") && out.contains(&says),
            "{sql}\n{out}"
        );
    }
}

/// A clean database of 10^4 stored cycles (one real cycle, the rest written through the
/// store's batch commit) verifies as one intact chain; the time it takes is printed.
#[test]
fn a_clean_database_of_ten_thousand_cycles_verifies() {
    let dir = tempfile::tempdir().unwrap();
    let file = written(dir.path(), 1);
    let mut store = SqliteStore::open(&dir.path().join(DATABASE)).unwrap();
    let session = store.active_session("s1").unwrap().expect("a session").id;
    let first = store.active_session("s1").unwrap().unwrap().cycles[0].clone();
    let mut next = store.active_session("s1").unwrap().unwrap().trajectory;
    let t0 = Instant::now();
    let mut number = 2;
    while number <= 10_000 {
        let mut batch = Vec::new();
        for _ in 0..500.min(10_001 - number) {
            let mut c = first.clone();
            c.msg.cycle = number;
            next.cycle = number + 1;
            batch.push(CycleCommit::new(session, c, next.clone(), Vec::new()).unwrap());
            number += 1;
        }
        let refs: Vec<&CycleCommit> = batch.iter().collect();
        assert!(store.commit_cycles(&refs).iter().all(Result::is_ok));
    }
    let written = t0.elapsed();
    let t0 = Instant::now();
    let (rows, heads) = store.chain_rows(None).unwrap();
    let reports = verify(rows, &heads);
    let s1 = reports.iter().find(|r| r.chain == "s1").unwrap();
    println!(
        "chain: 10^4 cycles written in {:.1} s, {} entries of s1 verified in {:.2} s",
        written.as_secs_f64(),
        s1.entries,
        t0.elapsed().as_secs_f64()
    );
    assert!(reports.iter().all(|r| r.broken.is_none()), "{reports:?}");
    assert!(s1.entries >= 10_000, "{s1:?}");
    drop(store);
    let (code, out) = verify_cli(&file);
    assert_eq!(code, 0, "{out}");
}

/// A database of the version before the chain (schema version 0, two stations with their
/// cycles) is chained by the migration: every row it held is a link, the chains verify, and
/// a change to one of those old rows is found like any other.
#[test]
fn the_migration_chains_what_was_written_before() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join(DATABASE);
    std::fs::copy(
        concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/fixtures/schema-v0.sqlite"
        ),
        &db,
    )
    .unwrap();
    let mut store = SqliteStore::open(&db).unwrap();
    let (rows, heads) = store.chain_rows(None).unwrap();
    let unchained = rows.iter().filter(|r| r.link.is_none()).count();
    let reports = verify(rows, &heads);
    assert_eq!(unchained, 0);
    let cycles: usize = reports.iter().map(|r| r.entries).sum();
    assert!(
        cycles >= 9,
        "the fixture's 9 cycles and its audit: {reports:?}"
    );
    assert!(reports.iter().all(|r| r.broken.is_none()), "{reports:?}");
    drop(store);
    common::sql(&db)
        .execute_batch("UPDATE cycles SET learned = 1 - learned WHERE cycle = 2")
        .unwrap();
    let mut store = SqliteStore::open(&db).unwrap();
    let (rows, heads) = store.chain_rows(None).unwrap();
    let broken: Vec<ChainBreak> = verify(rows, &heads)
        .into_iter()
        .filter_map(|r| r.broken)
        .collect();
    assert!(
        matches!(broken.first(), Some(ChainBreak::Altered { .. })),
        "{broken:?}"
    );
}

/// The dashboard shows the chain's state: a station's (`/api/stations/{id}/chain`, the
/// station page's `chain-state`) and every chain for admins (`/api/chains`); a row changed
/// behind the service's back shows as broken there, naming it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_shows_the_state_of_the_record() {
    let dir = tempfile::tempdir().unwrap();
    add_account(dir.path(), "ada", Role::Admin, PASSWORD);
    let run = Running::start(|port| config(dir.path(), port, &["s1"])).await;
    let base = run.base.clone();
    let ada = log_in(&base, "ada", PASSWORD).await.unwrap();
    let (s, _) = common::dashboard::send(
        reqwest::Method::POST,
        &base,
        Some(&ada),
        "/api/stations/s1/control",
        r#"{"action": "pause"}"#,
    )
    .await;
    assert_eq!(s, reqwest::StatusCode::OK);
    let c = get_json(&base, &ada, "/api/stations/s1/chain").await;
    assert_eq!(c["broken"], serde_json::Value::Null, "{c}");
    assert!(c["entries"].as_u64().unwrap() >= 1, "{c}");
    let page = common::dashboard::get_page(&base, &ada, "/stations/s1").await;
    assert!(page.contains("id=\"chain-state\""));
    let all = get_json(&base, &ada, "/api/chains").await;
    assert!(
        all.as_array().unwrap().iter().any(|c| c["chain"] == ""),
        "{all}"
    );

    common::sql(&dir.path().join(DATABASE))
        .execute_batch(
            "DROP TRIGGER audit_no_update;
             UPDATE audit SET user = 'tom' WHERE station = 's1' AND action = 'pause';",
        )
        .unwrap();
    let c = get_json(&base, &ada, "/api/stations/s1/chain").await;
    assert_eq!(c["broken"]["kind"], "altered", "{c}");
    assert!(
        c["broken"]["entry"]
            .as_str()
            .unwrap()
            .starts_with("audit entry"),
        "{c}"
    );
    run.stop().await;
}
