//! The dashboard's HTTP API against a real service (Zenoh on TCP loopback, SQLite, Argon2):
//! who may do what, what a refused request leaves behind, and that an override reaches the
//! robot's side.

mod common;

use std::io::Write;
use std::process::{Command, Output, Stdio};

use common::dashboard::{get_json, http, log_in, Login};
use common::service::{add_account, config, robot, session, trajectory, Running};
use rehab_ilc::accounts::{Role, MAX_FAILURES, MAX_PASSWORD};
use rehab_ilc::plant::{KneeType, LegPressPatient, SimulationOptions};
use rehab_ilc::protocol::{
    AlarmCode, CycleMsg, CycleStatus, ErrorCode, LearningState, TrajectoryMsg,
};
use rehab_ilc::robot::run_robot;
use reqwest::StatusCode;
use serde_json::{json, Value};

const PASSWORD: &str = "correct horse battery";

async fn control(
    base: &str,
    login: Option<&Login>,
    csrf: Option<&str>,
    station: &str,
    body: &str,
) -> (StatusCode, Value) {
    let mut req = http()
        .post(format!("{base}/api/stations/{station}/control"))
        .header("content-type", "application/json")
        .body(body.to_string());
    if let Some(l) = login {
        req = req.header("cookie", &l.cookie);
    }
    if let Some(c) = csrf {
        req = req.header("x-csrf-token", c);
    }
    let r = req.send().await.unwrap();
    let status = r.status();
    (status, r.json().await.unwrap_or(Value::Null))
}

/// A service with station `s1` and its dashboard, and `name` (an account of `role`) logged in.
async fn logged_in(dir: &std::path::Path, name: &str, role: Role) -> (Running, Login) {
    add_account(dir, name, role, PASSWORD);
    let run = Running::start(|port| config(dir, port, &["s1"])).await;
    let login = log_in(&run.base, name, PASSWORD).await.unwrap();
    (run, login)
}

/// Audit entries of stations that changed something (not the `refused` attempts).
fn audit_rows(dir: &std::path::Path) -> i64 {
    common::service_db(dir)
        .query_row(
            "SELECT COUNT(*) FROM audit WHERE station != '' AND action != 'refused'",
            [],
            |r| r.get(0),
        )
        .unwrap()
}

/// Audit entries of refused commands: (user, what was tried, why refused).
fn refused_rows(dir: &std::path::Path) -> Vec<(String, String, String)> {
    let db = common::service_db(dir);
    let mut stmt = db
        .prepare("SELECT user, old, new FROM audit WHERE action = 'refused' ORDER BY id")
        .unwrap();
    let rows = stmt
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)))
        .unwrap();
    rows.map(|r| r.unwrap()).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn anonymous_viewer_and_forged_requests_are_refused_and_change_nothing() {
    let dir = tempfile::tempdir().unwrap();
    add_account(dir.path(), "vera", Role::Viewer, PASSWORD);
    add_account(dir.path(), "tom", Role::Therapist, PASSWORD);
    let run = Running::start(|port| config(dir.path(), port, &["s1"])).await;
    let base = run.base.clone();
    let before = run.service.station("s1").unwrap().view();

    // no login: 401 on the API, pages redirect to the login page
    let r = http()
        .get(format!("{base}/api/stations"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
    let r = http()
        .get(format!("{base}/stations/s1"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::SEE_OTHER);
    assert_eq!(r.headers()["location"], "/login");
    for body in [
        r#"{"action":"halt"}"#,
        r#"{"action":"limits","alpha":[-1,1]}"#,
    ] {
        let (s, v) = control(&base, None, None, "s1", body).await;
        assert_eq!(s, StatusCode::UNAUTHORIZED, "{v}");
        assert_eq!(v["error"], "unauthenticated");
    }

    // the cookie is HttpOnly and SameSite=Strict
    let vera = log_in(&base, "vera", PASSWORD).await.unwrap();
    assert!(vera.set_cookie.contains("HttpOnly"), "{}", vera.set_cookie);
    assert!(
        vera.set_cookie.contains("SameSite=Strict"),
        "{}",
        vera.set_cookie
    );

    // a viewer sees but cannot act, even with the right CSRF token
    let all = get_json(&base, &vera, "/api/stations").await;
    assert_eq!(all[0]["station"], "s1");
    for body in [
        r#"{"action":"halt"}"#,
        r#"{"action":"pause"}"#,
        r#"{"action":"reset"}"#,
        r#"{"action":"law","law":"noilc"}"#,
        r#"{"action":"limits","alpha":[-1,1]}"#,
    ] {
        let (s, v) = control(&base, Some(&vera), Some(&vera.csrf), "s1", body).await;
        assert_eq!(s, StatusCode::FORBIDDEN, "{body}: {v}");
        assert_eq!(v["error"], "forbidden");
    }
    let r = http()
        .post(format!("{base}/api/users"))
        .header("cookie", &vera.cookie)
        .header("x-csrf-token", &vera.csrf)
        .body(r#"{"name":"eve","role":"admin","password":"0123456789ab"}"#)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::FORBIDDEN);

    // a therapist without, or with another login's, CSRF token: refused
    let tom = log_in(&base, "tom", PASSWORD).await.unwrap();
    let (s, v) = control(&base, Some(&tom), None, "s1", r#"{"action":"halt"}"#).await;
    assert_eq!(
        (s, v["error"].as_str()),
        (StatusCode::FORBIDDEN, Some("csrf"))
    );
    let (s, _) = control(
        &base,
        Some(&tom),
        Some(&vera.csrf),
        "s1",
        r#"{"action":"halt"}"#,
    )
    .await;
    assert_eq!(s, StatusCode::FORBIDDEN);
    // a therapist may not manage accounts
    let r = http()
        .post(format!("{base}/api/users"))
        .header("cookie", &tom.cookie)
        .header("x-csrf-token", &tom.csrf)
        .body(r#"{"name":"eve","role":"admin","password":"0123456789ab"}"#)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::FORBIDDEN);
    // unknown station and malformed body: typed errors
    let (s, v) = control(
        &base,
        Some(&tom),
        Some(&tom.csrf),
        "nope",
        r#"{"action":"halt"}"#,
    )
    .await;
    assert_eq!(
        (s, v["error"].as_str()),
        (StatusCode::NOT_FOUND, Some("not_found"))
    );
    let (s, v) = control(
        &base,
        Some(&tom),
        Some(&tom.csrf),
        "s1",
        r#"{"action":"explode"}"#,
    )
    .await;
    assert_eq!(
        (s, v["error"].as_str()),
        (StatusCode::BAD_REQUEST, Some("malformed"))
    );

    // nothing changed anywhere
    assert_eq!(run.service.station("s1").unwrap().view(), before);
    assert_eq!(audit_rows(dir.path()), 0);
    let s = session(run.zenoh_port).await;
    assert_eq!(trajectory(&s, "s1").await, before.trajectory);
    s.close().await.unwrap();

    // after logging out the cookie is worthless
    let r = http()
        .post(format!("{base}/api/logout"))
        .header("cookie", &tom.cookie)
        .header("x-csrf-token", &tom.csrf)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::NO_CONTENT);
    let r = http()
        .get(format!("{base}/api/me"))
        .header("cookie", &tom.cookie)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
    run.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_override_is_checked_against_the_hard_limits_audited_and_reaches_the_robot() {
    let dir = tempfile::tempdir().unwrap();
    add_account(dir.path(), "tom", Role::Therapist, PASSWORD);
    let run = Running::start(|port| config(dir.path(), port, &["s1"])).await;
    let base = run.base.clone();
    let port = run.zenoh_port;
    // learn a few cycles so that alpha moves away from zero
    run_robot(&robot("s1", KneeType::Varus, 3, 1, port))
        .await
        .unwrap();
    let s = session(port).await;
    let pending = trajectory(&s, "s1").await;
    let reach = pending.alpha.iter().fold(0.0_f64, |a, v| a.max(v.abs()));
    assert!(reach > 0.5, "alpha reaches only {reach} deg");
    let tom = log_in(&base, "tom", PASSWORD).await.unwrap();

    // outside the device's hard limits [-2.5, 2.5] deg, 0.3 deg/sample: refused, nothing changes
    for (body, field) in [
        (
            json!({"action": "limits", "alpha": [-3.0, 1.0]}),
            "limits.alpha",
        ),
        (
            json!({"action": "limits", "alpha_rate": 0.5}),
            "limits.alpha_rate",
        ),
        (json!({"action": "limits", "y": [0.6, 0.7]}), "limits.y"),
        (
            json!({"action": "limits", "alpha": [1.0, -1.0]}),
            "limits.alpha",
        ),
        (
            json!({"action": "limits", "moment_alarm": 500.0}),
            "moment_alarm",
        ),
        (
            json!({"action": "limits", "moment_alarm": -1.0}),
            "moment_alarm",
        ),
    ] {
        let (st, v) = control(&base, Some(&tom), Some(&tom.csrf), "s1", &body.to_string()).await;
        assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{body}: {v}");
        assert_eq!(v["field"], field, "{body}: {v}");
    }
    assert_eq!(trajectory(&s, "s1").await, pending);
    assert_eq!(audit_rows(dir.path()), 0);
    // each refused override is in the trail: who tried what, and why it was refused
    let refused = refused_rows(dir.path());
    assert!(!refused.is_empty());
    for (user, tried, why) in &refused {
        assert_eq!(user, "tom");
        assert!(tried.contains("\"action\":\"limits\""), "{tried}");
        assert!(why.starts_with("limits: "), "{why}");
    }
    assert!(
        refused
            .iter()
            .any(|(_, t, w)| t.contains("500") && w.contains("moment_alarm")),
        "{refused:?}"
    );

    // a valid override: half the current reach
    let bound = (reach / 2.0 * 100.0).round() / 100.0;
    let body = json!({"action": "limits", "alpha": [-bound, bound], "moment_alarm": 20.0});
    let (st, v) = control(&base, Some(&tom), Some(&tom.csrf), "s1", &body.to_string()).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["changed"], true);
    assert_eq!(v["snapshot"]["limits"]["alpha"], json!([-bound, bound]));

    // audited: who, what, old and new value
    let audit = get_json(&base, &tom, "/api/stations/s1/audit").await;
    let entry = audit.as_array().unwrap().last().unwrap().clone();
    assert_eq!(entry["user"], "tom");
    assert_eq!(entry["action"], "limits");
    let old: Value = serde_json::from_str(entry["old"].as_str().unwrap()).unwrap();
    let new: Value = serde_json::from_str(entry["new"].as_str().unwrap()).unwrap();
    assert_eq!(old["limits"]["alpha"], json!([-2.5, 2.5]));
    assert_eq!(new["limits"]["alpha"], json!([-bound, bound]));
    assert_eq!(new["moment_alarm"], json!(20.0));
    assert!(entry["at"].as_f64().unwrap() > 1.7e9);

    // the very next trajectory over Zenoh respects it (same cycle, recomputed) ...
    let within = |t: &TrajectoryMsg| {
        t.alpha.iter().all(|a| a.abs() <= bound + 1e-9)
            && t.alpha
                .windows(2)
                .all(|w| (w[1] - w[0]).abs() <= 0.3 + 1e-9)
    };
    let next = trajectory(&s, "s1").await;
    assert_eq!(next.cycle, pending.cycle);
    assert!(within(&next), "{:?}", next.alpha);
    // ... a robot that was still running the superseded trajectory: its cycle is accepted,
    // not flagged as deviating, and learned from (rebased into the new limits) ...
    let mut patient =
        LegPressPatient::new(KneeType::Varus, pending.ts, SimulationOptions::default());
    let ran_old = rehab_ilc::robot::run_cycle(&mut patient, &pending);
    let reply = common::service::get(
        &s,
        "rehab/s1/cycle",
        Some(serde_json::to_string(&ran_old).unwrap()),
    )
    .await
    .unwrap();
    let learned: TrajectoryMsg = serde_json::from_str(&reply).unwrap();
    assert!(within(&learned), "{:?}", learned.alpha);
    let m = run
        .service
        .station("s1")
        .unwrap()
        .view()
        .status
        .last
        .unwrap();
    assert_eq!((m.cycle, m.learned), (pending.cycle, true), "{m:?}");
    assert_ne!(m.status, CycleStatus::LawFailed);
    // ... and everything learned afterwards respects it too
    let report = run_robot(&robot("s1", KneeType::Varus, 3, 1, port))
        .await
        .unwrap();
    assert!(report.trajectories.iter().all(within));
    let status = &run.service.station("s1").unwrap().view().status;
    assert!(
        !status
            .alarms
            .iter()
            .any(|a| a.code == AlarmCode::InputDeviation || a.code == AlarmCode::LawFailed),
        "{:?}",
        status.alarms
    );
    // the cycle that ran the superseded trajectory is learned from, rebased into the limits
    let snap = run.service.station("s1").unwrap().view().snapshot;
    let after: Vec<_> = snap.metrics.iter().filter(|m| m.cycle > 3).collect();
    assert_eq!(after.len(), 4);
    assert!(after.iter().all(|m| m.learned), "{after:?}");
    assert!(
        after.iter().all(|m| m.status != CycleStatus::LawFailed),
        "{after:?}"
    );

    // the override survives a restart of the service
    s.close().await.unwrap();
    let cfg = run.config.clone();
    run.stop().await;
    let run = Running::restart(&cfg).await;
    let view = run.service.station("s1").unwrap().view();
    assert_eq!(view.snapshot.limits.alpha, [-bound, bound]);
    assert_eq!(view.snapshot.moment_alarm, 20.0);
    run.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pause_halt_resume_law_reset_and_export() {
    let dir = tempfile::tempdir().unwrap();
    add_account(dir.path(), "tom", Role::Therapist, PASSWORD);
    let run = Running::start(|port| config(dir.path(), port, &["s1"])).await;
    let (base, port) = (run.base.clone(), run.zenoh_port);
    let tom = log_in(&base, "tom", PASSWORD).await.unwrap();
    let act = |body: &'static str| {
        let (base, tom) = (base.clone(), &tom);
        async move {
            let (st, v) = control(&base, Some(tom), Some(&tom.csrf), "s1", body).await;
            assert_eq!(st, StatusCode::OK, "{body}: {v}");
            v
        }
    };
    run_robot(&robot("s1", KneeType::Normal, 2, 3, port))
        .await
        .unwrap();
    let s = session(port).await;

    // pause: the robot gets the same inputs again
    assert_eq!(
        act(r#"{"action":"pause"}"#).await["status"]["state"],
        "paused"
    );
    assert_eq!(act(r#"{"action":"pause"}"#).await["changed"], false);
    let before = trajectory(&s, "s1").await;
    let r = run_robot(&robot("s1", KneeType::Normal, 1, 3, port))
        .await
        .unwrap();
    let after = r.trajectories.last().unwrap();
    assert_eq!(
        (after.alpha.clone(), after.cycle),
        (before.alpha.clone(), before.cycle + 1)
    );

    // halt: the next trajectory says halt; submissions are refused
    assert_eq!(
        act(r#"{"action":"halt"}"#).await["status"]["state"],
        "halted"
    );
    let h = trajectory(&s, "s1").await;
    assert!(h.halt);
    let refused = common::service::get(
        &s,
        "rehab/s1/cycle",
        Some(
            serde_json::to_string(&CycleMsg {
                cycle: h.cycle,
                alpha: h.alpha.clone(),
                y: h.y.clone(),
                m: vec![0.0; h.alpha.len()],
                theta: vec![-30.0; h.alpha.len()],
                aborted: false,
                force: None,
            })
            .unwrap(),
        ),
    )
    .await
    .unwrap_err();
    assert_eq!(refused.code, ErrorCode::Halted);

    // resume, switch law
    assert_eq!(
        act(r#"{"action":"resume"}"#).await["status"]["state"],
        "learning"
    );
    assert!(!trajectory(&s, "s1").await.halt);
    assert_eq!(
        act(r#"{"action":"law","law":"noilc"}"#).await["status"]["law"],
        "noilc"
    );
    run_robot(&robot("s1", KneeType::Normal, 1, 3, port))
        .await
        .unwrap();

    // export: every accepted cycle (4), one CSV row per sample
    let r = http()
        .get(format!("{base}/api/stations/s1/export.csv"))
        .header("cookie", &tom.cookie)
        .send()
        .await
        .unwrap();
    assert!(r.headers()["content-disposition"]
        .to_str()
        .unwrap()
        .contains("attachment"));
    let csv = r.text().await.unwrap();
    let mut lines = csv.lines();
    assert!(lines
        .next()
        .unwrap()
        .starts_with("station,session,patient,cycle,sample,t_s,alpha_deg"));
    assert_eq!(lines.count(), 4 * 71);
    let j = get_json(&base, &tom, "/api/stations/s1/export.json").await;
    let cycles = j["cycles"].as_array().unwrap();
    assert_eq!(cycles.len(), 4);
    assert_eq!(
        cycles[2]["learned"], false,
        "the paused cycle is not learned"
    );
    assert_eq!(cycles[0]["m"].as_array().unwrap().len(), 71);
    let audit_csv = http()
        .get(format!("{base}/api/stations/s1/audit.csv"))
        .header("cookie", &tom.cookie)
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    assert_eq!(audit_csv.lines().count(), 1 + 4, "{audit_csv}"); // pause, halt, resume, law

    // reset: a new session from cycle 1
    let v = act(r#"{"action":"reset"}"#).await;
    assert_eq!(v["status"]["cycle"], 1);
    assert_eq!(v["snapshot"]["metrics"].as_array().unwrap().len(), 0);
    assert_eq!(trajectory(&s, "s1").await.cycle, 1);
    let actions: Vec<String> = get_json(&base, &tom, "/api/stations/s1/audit")
        .await
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["action"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(actions, ["pause", "halt", "resume", "law", "reset"]);

    // the trail cannot be rewritten
    let conn = common::service_db(dir.path());
    assert!(conn.execute("UPDATE audit SET user = 'x'", []).is_err());
    assert!(conn.execute("DELETE FROM audit", []).is_err());
    s.close().await.unwrap();
    run.stop().await;
}

/// `rehab-ilc user add NAME --role ROLE` on the database in `dir`, the password on stdin.
fn cli_user_add(dir: &std::path::Path, name: &str, role: &str, password: &str) -> Output {
    let cfg_file = dir.join("serve.toml");
    std::fs::write(&cfg_file, format!("data_dir = {dir:?}\n")).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_rehab-ilc"))
        .args(["user", "add", name, "--role", role, "--config"])
        .arg(&cfg_file)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    writeln!(child.stdin.take().unwrap(), "{password}").unwrap();
    child.wait_with_output().unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn failed_logins_are_rate_limited_and_cli_accounts_log_in() {
    let dir = tempfile::tempdir().unwrap();
    // the account is made by the command line, password on stdin
    let out = cli_user_add(dir.path(), "anna", "therapist", PASSWORD);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // too short a password is refused
    assert!(!cli_user_add(dir.path(), "ben", "viewer", "short")
        .status
        .success());

    let run = Running::start(|port| config(dir.path(), port, &["s1"])).await;
    let base = run.base.clone();
    assert!(log_in(&base, "anna", PASSWORD).await.is_ok());
    for _ in 0..MAX_FAILURES {
        assert_eq!(
            log_in(&base, "anna", "wrong password").await.err(),
            Some(StatusCode::UNAUTHORIZED)
        );
    }
    // now even the right password waits
    assert_eq!(
        log_in(&base, "anna", PASSWORD).await.err(),
        Some(StatusCode::TOO_MANY_REQUESTS)
    );
    // the client address is locked too: another account from it waits, and a forged
    // X-Forwarded-For does not help (the service trusts it only behind a configured proxy)
    add_account(dir.path(), "bob", Role::Viewer, PASSWORD);
    let r = http()
        .post(format!("{base}/login"))
        .header("x-forwarded-for", "10.9.9.9")
        .form(&[("name", "bob"), ("password", PASSWORD)])
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::TOO_MANY_REQUESTS);
    assert!(r.headers().contains_key("retry-after"));
    // the page says how long to wait
    let page = r.text().await.unwrap();
    assert!(
        page.contains("try again in ") && (page.contains(" min.") || page.contains(" s.")),
        "{page}"
    );
    // the hash is Argon2id, never the password
    let conn = common::service_db(dir.path());
    let hash: String = conn
        .query_row(
            "SELECT password_hash FROM users WHERE name = 'anna'",
            [],
            |r| r.get(0),
        )
        .unwrap();
    assert!(hash.starts_with("$argon2id$"), "{hash}");
    assert!(!hash.contains(PASSWORD));
    // the count is stored: a restart of the service does not unlock the account
    let cfg = run.config.clone();
    run.stop().await;
    let run = Running::restart(&cfg).await;
    assert_eq!(
        log_in(&run.base, "anna", PASSWORD).await.err(),
        Some(StatusCode::TOO_MANY_REQUESTS),
        "the lock survives a restart"
    );
    run.stop().await;
}

/// `n` logins sent at once (`attempts[i]` = (account, password)), from one address; the
/// status of each.
async fn concurrent_logins(base: &str, attempts: &[(&str, &str)]) -> Vec<StatusCode> {
    let client = http();
    let sends = attempts.iter().map(|(name, password)| {
        client
            .post(format!("{base}/login"))
            .form(&[("name", *name), ("password", *password)])
            .send()
    });
    futures_util::future::join_all(sends)
        .await
        .into_iter()
        .map(|r| r.unwrap().status())
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_logins_check_no_more_passwords_than_the_limit() {
    let dir = tempfile::tempdir().unwrap();
    add_account(dir.path(), "ada", Role::Admin, PASSWORD);
    let run = Running::start(|port| config(dir.path(), port, &["s1"])).await;
    let base = run.base.clone();

    // 40 at once for one account from one address, the right password the 31st
    let attempts: Vec<(&str, &str)> = (0..40)
        .map(|i| ("ada", if i == 30 { PASSWORD } else { "wrong password" }))
        .collect();
    let answers = concurrent_logins(&base, &attempts).await;
    // a checked password answers 401 (wrong) or 303 (logged in); the rest were locked out
    // before any hash: 429
    let checked = answers
        .iter()
        .filter(|s| matches!(**s, StatusCode::UNAUTHORIZED | StatusCode::SEE_OTHER))
        .count();
    let locked = answers
        .iter()
        .filter(|s| **s == StatusCode::TOO_MANY_REQUESTS)
        .count();
    assert!(
        checked <= MAX_FAILURES,
        "{checked} passwords checked: {answers:?}"
    );
    assert_eq!(checked + locked, 40, "{answers:?}");
    if answers[30] != StatusCode::SEE_OTHER {
        // no session was won by the burst: the account is locked now
        assert!(!answers.contains(&StatusCode::SEE_OTHER), "{answers:?}");
        assert_eq!(
            log_in(&base, "ada", PASSWORD).await.err(),
            Some(StatusCode::TOO_MANY_REQUESTS)
        );
    }
    run.stop().await;

    // 25 at once from one address across 5 accounts: the address's limit bounds them all
    let dir = tempfile::tempdir().unwrap();
    let names = ["a1", "a2", "a3", "a4", "a5"];
    for n in names {
        add_account(dir.path(), n, Role::Viewer, PASSWORD);
    }
    let run = Running::start(|port| config(dir.path(), port, &["s1"])).await;
    let attempts: Vec<(&str, &str)> = (0..25).map(|i| (names[i % 5], "wrong password")).collect();
    let answers = concurrent_logins(&run.base, &attempts).await;
    let checked = answers
        .iter()
        .filter(|s| **s == StatusCode::UNAUTHORIZED)
        .count();
    assert!(
        checked <= MAX_FAILURES,
        "{checked} passwords checked: {answers:?}"
    );
    assert!(answers
        .iter()
        .all(|s| matches!(*s, StatusCode::UNAUTHORIZED | StatusCode::TOO_MANY_REQUESTS)));
    run.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn admins_manage_accounts_and_a_deleted_account_is_logged_out() {
    let dir = tempfile::tempdir().unwrap();
    let (run, ada) = logged_in(dir.path(), "ada", Role::Admin).await;
    let base = run.base.clone();
    let users = |body: Value| {
        let (base, ada) = (base.clone(), &ada);
        async move {
            http()
                .post(format!("{base}/api/users"))
                .header("cookie", &ada.cookie)
                .header("x-csrf-token", &ada.csrf)
                .body(body.to_string())
                .send()
                .await
                .unwrap()
        }
    };
    let r = users(json!({"name": "tom", "role": "therapist", "password": PASSWORD})).await;
    assert_eq!(r.status(), StatusCode::CREATED);
    let r = users(json!({"name": "Tom Smith", "role": "viewer", "password": PASSWORD})).await;
    assert_eq!(r.status(), StatusCode::UNPROCESSABLE_ENTITY);
    let r = users(json!({"name": "kim", "role": "viewer", "password": "short"})).await;
    assert_eq!(r.status(), StatusCode::UNPROCESSABLE_ENTITY);
    let list = get_json(&base, &ada, "/api/users").await;
    assert_eq!(
        list,
        json!([{"name": "ada", "role": "admin"}, {"name": "tom", "role": "therapist"}])
    );

    let tom = log_in(&base, "tom", PASSWORD).await.unwrap();
    let (s, _) = control(
        &base,
        Some(&tom),
        Some(&tom.csrf),
        "s1",
        r#"{"action":"pause"}"#,
    )
    .await;
    assert_eq!(s, StatusCode::OK);
    let delete = |name: &'static str| {
        let (base, ada) = (base.clone(), &ada);
        async move {
            http()
                .delete(format!("{base}/api/users/{name}"))
                .header("cookie", &ada.cookie)
                .header("x-csrf-token", &ada.csrf)
                .send()
                .await
                .unwrap()
                .status()
        }
    };
    assert_eq!(delete("ada").await, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(delete("tom").await, StatusCode::NO_CONTENT);
    assert_eq!(delete("tom").await, StatusCode::NOT_FOUND);
    // tom's login ended with the account
    let (s, _) = control(
        &base,
        Some(&tom),
        Some(&tom.csrf),
        "s1",
        r#"{"action":"resume"}"#,
    )
    .await;
    assert_eq!(s, StatusCode::UNAUTHORIZED);
    // the whole trail: account changes and the station action, attributed
    let trail: Vec<(String, String)> = get_json(&base, &ada, "/api/audit")
        .await
        .as_array()
        .unwrap()
        .iter()
        .map(|a| {
            (
                a["user"].as_str().unwrap().to_string(),
                a["action"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    let expected = [
        ("test", "user_add"),
        ("ada", "user_add"),
        ("tom", "pause"),
        ("ada", "user_delete"),
    ];
    let expected: Vec<(String, String)> = expected
        .iter()
        .map(|(u, a)| (u.to_string(), a.to_string()))
        .collect();
    assert_eq!(trail, expected);
    run.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_law_selector_lists_the_registry_and_an_unknown_law_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (run, tom) = logged_in(dir.path(), "tom", Role::Therapist).await;
    let base = run.base.clone();

    // the selector offers every law of the registry, by name and label
    let page = http()
        .get(format!("{base}/stations/s1"))
        .header("cookie", &tom.cookie)
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap();
    for law in rehab_ilc::law::LawName::ALL {
        let option = format!(
            r#"<option value="{}">{}</option>"#,
            law.as_str(),
            law.label()
        );
        assert!(page.contains(&option), "{option} missing");
    }

    // an unknown name is refused, naming the valid ones, and changes nothing
    for body in [
        r#"{"action":"law","law":"aoilc_n"}"#,
        r#"{"action":"law","law":"AOILC"}"#,
        r#"{"action":"law"}"#,
    ] {
        let (s, v) = control(&base, Some(&tom), Some(&tom.csrf), "s1", body).await;
        assert_eq!(s, StatusCode::BAD_REQUEST, "{body}: {v}");
        assert_eq!(v["error"], "malformed", "{v}");
    }
    let (_, v) = control(
        &base,
        Some(&tom),
        Some(&tom.csrf),
        "s1",
        r#"{"action":"law","law":"pid"}"#,
    )
    .await;
    let message = v["message"].as_str().unwrap_or_default();
    assert!(
        message.contains("expected one of: ptype, hoilc, noilc, roilc, aoilc, aoilc-n"),
        "{v}"
    );
    assert_eq!(audit_rows(dir.path()), 0);
    let all = get_json(&base, &tom, "/api/stations").await;
    assert_eq!(all[0]["law"], "aoilc");

    // aoilc-n is a law of its own: switched to, shown in the status, audited by name
    let (s, v) = control(
        &base,
        Some(&tom),
        Some(&tom.csrf),
        "s1",
        r#"{"action":"law","law":"aoilc-n"}"#,
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert_eq!(v["changed"], true);
    assert_eq!(v["status"]["law"], "aoilc-n");
    let audit = get_json(&base, &tom, "/api/stations/s1/audit").await;
    let entry = audit.as_array().unwrap().last().unwrap().clone();
    assert_eq!(
        (&entry["old"], &entry["new"]),
        (&json!("aoilc"), &json!("aoilc-n"))
    );
    let all = get_json(&base, &tom, "/api/stations").await;
    assert_eq!(all[0]["law"], "aoilc-n");
}

/// POST `body` to `/api/users` as `admin`: status and JSON answer.
async fn post_user(base: &str, admin: &Login, body: &str) -> (StatusCode, Value) {
    let r = http()
        .post(format!("{base}/api/users"))
        .header("cookie", &admin.cookie)
        .header("x-csrf-token", &admin.csrf)
        .body(body.to_string())
        .send()
        .await
        .unwrap();
    let status = r.status();
    (status, r.json().await.unwrap_or(Value::Null))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn trailing_data_concatenated_controls_and_unknown_fields_are_refused_and_change_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let (run, tom) = logged_in(dir.path(), "tom", Role::Therapist).await;
    let base = run.base.clone();
    let send = |body: &'static str| {
        let (base, tom) = (base.clone(), &tom);
        async move { control(&base, Some(tom), Some(&tom.csrf), "s1", body).await }
    };
    let (s, v) = send(r#"{"action": "halt"}"#).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    let halted = run.service.station("s1").unwrap().view();
    assert_eq!(halted.status.state, LearningState::Halted);
    assert_eq!(audit_rows(dir.path()), 1);

    // anything after the first value: refused, the first value does not run either
    for body in [
        r#"{"action": "resume"} trailing garbage !!!"#,
        r#"{"action": "resume"}{"action": "pause"}"#,
        r#"{"action": "resume"} {"action": "pause"}"#,
        r#"{"action": "resume"}}"#,
        r#"{"action": "reset"} 1"#,
    ] {
        let (s, v) = send(body).await;
        assert_eq!(s, StatusCode::BAD_REQUEST, "{body}: {v}");
        assert_eq!(v["error"], "malformed", "{body}: {v}");
        let message = v["message"].as_str().unwrap_or_default();
        assert!(message.contains("trailing data"), "{body}: {v}");
    }
    // whitespace after the value is not data (a pause of the halted station is refused:
    // only a resume ends a halt, and the refusal is audited)
    let (s, v) = send("{\"action\": \"pause\"}  \n").await;
    assert_eq!(
        (s, v["field"].as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("action")),
        "{v}"
    );
    assert_eq!(audit_rows(dir.path()), 1, "a refusal is no change");
    let (s, v) = send("{\"action\": \"resume\"}  \n").await;
    assert_eq!(s, StatusCode::OK, "{v}");
    let paused = run.service.station("s1").unwrap().view();
    assert_eq!(paused.status.state, LearningState::Learning);
    assert_eq!(audit_rows(dir.path()), 2);

    // a field the action does not have: refused, naming it (unit actions included)
    for (body, field) in [
        (r#"{"action": "resume", "force": true}"#, "force"),
        (r#"{"force": true, "action": "resume"}"#, "force"),
        (r#"{"action": "halt", "reason": "x"}"#, "reason"),
        (
            r#"{"action": "reset", "keep_history": true}"#,
            "keep_history",
        ),
        (
            r#"{"action": "law", "law": "noilc", "weights": 1}"#,
            "weights",
        ),
        (
            r#"{"action": "limits", "alpha": [-1, 1], "moment_alrm": 20}"#,
            "moment_alrm",
        ),
    ] {
        let (s, v) = send(body).await;
        assert_eq!(s, StatusCode::BAD_REQUEST, "{body}: {v}");
        assert_eq!(v["error"], "malformed", "{body}: {v}");
        let message = v["message"].as_str().unwrap_or_default();
        assert!(
            message.contains(&format!("unknown field `{field}`")),
            "{body}: {v}"
        );
    }

    // nothing changed: state, trajectory, audit trail
    assert_eq!(run.service.station("s1").unwrap().view(), paused);
    assert_eq!(audit_rows(dir.path()), 2);
    run.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn moment_thresholds_and_rates_outside_their_ranges_are_refused_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let (run, tom) = logged_in(dir.path(), "tom", Role::Therapist).await;
    let base = run.base.clone();
    let before = run.service.station("s1").unwrap().view();
    for (body, field) in [
        (
            json!({"action": "limits", "moment_alarm": 1e-300}),
            "moment_alarm",
        ),
        (
            json!({"action": "limits", "moment_alarm": 4.99}),
            "moment_alarm",
        ),
        (
            json!({"action": "limits", "moment_alarm": 0.0}),
            "moment_alarm",
        ),
        (
            json!({"action": "limits", "moment_alarm": 1000.0}),
            "moment_alarm",
        ),
        (
            json!({"action": "limits", "moment_alarm": 150.01}),
            "moment_alarm",
        ),
        (
            json!({"action": "limits", "alpha_rate": 0.0}),
            "limits.alpha_rate",
        ),
        (
            json!({"action": "limits", "alpha_rate": -0.1}),
            "limits.alpha_rate",
        ),
        (json!({"action": "limits", "y_rate": 0.0}), "limits.y_rate"),
        (
            json!({"action": "limits", "y_rate": -0.001}),
            "limits.y_rate",
        ),
        (json!({"action": "limits", "y": [0.7, 0.7]}), "limits.y"),
    ] {
        let (st, v) = control(&base, Some(&tom), Some(&tom.csrf), "s1", &body.to_string()).await;
        assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{body}: {v}");
        assert_eq!(
            (v["error"].as_str(), v["field"].as_str()),
            (Some("refused"), Some(field)),
            "{body}: {v}"
        );
    }
    // numbers JSON cannot hold as finite doubles are malformed, naming the field
    for body in [
        r#"{"action": "limits", "moment_alarm": 1e999}"#,
        r#"{"action": "limits", "alpha_rate": NaN}"#,
        r#"{"action": "limits", "alpha_rate": "0.1"}"#,
    ] {
        let (st, v) = control(&base, Some(&tom), Some(&tom.csrf), "s1", body).await;
        assert_eq!(st, StatusCode::BAD_REQUEST, "{body}: {v}");
        assert_eq!(v["error"], "malformed", "{body}: {v}");
    }
    assert_eq!(run.service.station("s1").unwrap().view(), before);
    assert_eq!(audit_rows(dir.path()), 0);

    // the ends of the range and a value within it are accepted
    for m in [5.0, 150.0, 20.0] {
        let body = json!({"action": "limits", "moment_alarm": m}).to_string();
        let (st, v) = control(&base, Some(&tom), Some(&tom.csrf), "s1", &body).await;
        assert_eq!(st, StatusCode::OK, "{body}: {v}");
        assert_eq!(v["snapshot"]["moment_alarm"], json!(m));
    }
    assert_eq!(
        run.service
            .station("s1")
            .unwrap()
            .view()
            .snapshot
            .moment_alarm,
        20.0
    );
    assert_eq!(audit_rows(dir.path()), 3);
    run.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn over_long_passwords_and_unknown_fields_are_refused_at_user_creation_and_login() {
    let dir = tempfile::tempdir().unwrap();
    let (run, ada) = logged_in(dir.path(), "ada", Role::Admin).await;
    let base = run.base.clone();
    let longest = "p".repeat(MAX_PASSWORD);
    let too_long = "p".repeat(MAX_PASSWORD + 1);
    let huge = "p".repeat(60_000);

    // creation: over-long refused naming the password, the longest accepted
    for password in [&too_long, &huge] {
        let body = json!({"name": "kim", "role": "viewer", "password": password}).to_string();
        let (s, v) = post_user(&base, &ada, &body).await;
        assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
        assert_eq!(v["field"], "password", "{v}");
        let message = v["message"].as_str().unwrap_or_default();
        assert!(message.contains(&format!("at most {MAX_PASSWORD}")), "{v}");
    }
    // unknown fields and trailing data: malformed, no account
    let valid = json!({"name": "kim", "role": "viewer", "password": PASSWORD}).to_string();
    for body in [
        json!({"name": "kim", "role": "viewer", "password": PASSWORD, "admin": true}).to_string(),
        format!("{valid} {valid}"),
        format!("{valid}x"),
    ] {
        let (s, v) = post_user(&base, &ada, &body).await;
        assert_eq!(s, StatusCode::BAD_REQUEST, "{body}: {v}");
        assert_eq!(v["error"], "malformed", "{body}: {v}");
    }
    let list = get_json(&base, &ada, "/api/users").await;
    assert_eq!(list, json!([{"name": "ada", "role": "admin"}]));
    let body = json!({"name": "kim", "role": "viewer", "password": longest}).to_string();
    assert_eq!(post_user(&base, &ada, &body).await.0, StatusCode::CREATED);
    assert!(log_in(&base, "kim", &longest).await.is_ok());

    // login: over-long refused (422) before anything is checked, and not counted as a failure
    for _ in 0..MAX_FAILURES + 1 {
        assert_eq!(
            log_in(&base, "kim", &too_long).await.err(),
            Some(StatusCode::UNPROCESSABLE_ENTITY)
        );
    }
    assert_eq!(
        log_in(&base, "nobody", &huge).await.err(),
        Some(StatusCode::UNPROCESSABLE_ENTITY)
    );
    assert!(log_in(&base, "kim", &longest).await.is_ok());
    // a login form with a field it does not have is refused, even with the right password
    let r = http()
        .post(format!("{base}/login"))
        .form(&[
            ("name", "kim"),
            ("password", longest.as_str()),
            ("role", "admin"),
        ])
        .send()
        .await
        .unwrap();
    assert!(r.status().is_client_error(), "{}", r.status());
    assert!(r.headers().get("set-cookie").is_none());

    // the command line says so too
    let out = cli_user_add(dir.path(), "lou", "viewer", &too_long);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains(&format!("at most {MAX_PASSWORD} characters")),
        "{stderr}"
    );
    run.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_high_alarm_survives_restarts_until_a_therapist_acknowledges_it_over_http() {
    let dir = tempfile::tempdir().unwrap();
    add_account(dir.path(), "tom", Role::Therapist, PASSWORD);
    add_account(dir.path(), "vic", Role::Viewer, PASSWORD);
    let run = Running::start(|port| config(dir.path(), port, &["s1"])).await;
    let cfg = run.config.clone();
    let s = session(run.zenoh_port).await;
    // a 45 Nm reading halts the station with a latched high alarm
    let t = trajectory(&s, "s1").await;
    let mut p = LegPressPatient::new(KneeType::Normal, t.ts, SimulationOptions::default());
    let mut c = rehab_ilc::robot::run_cycle(&mut p, &t);
    c.m[30] = 45.0;
    common::service::get(
        &s,
        "rehab/s1/cycle",
        Some(serde_json::to_string(&c).unwrap()),
    )
    .await
    .unwrap();
    s.close().await.unwrap();
    let alarm_of = |status: &Value| -> Option<Value> {
        status["alarms"]
            .as_array()
            .unwrap()
            .iter()
            .find(|a| a["code"] == "moment_above_threshold")
            .cloned()
    };
    let status = run.service.station("s1").unwrap().view().status;
    let id = status.alarms[0].id;
    // a restart of the service shows it again, signal on
    run.stop().await;
    let run = Running::restart(&cfg).await;
    let tom = log_in(&run.base, "tom", PASSWORD).await.unwrap();
    let vic = log_in(&run.base, "vic", PASSWORD).await.unwrap();
    let st = get_json(&run.base, &tom, "/api/stations/s1").await;
    let a = alarm_of(&st["status"]).expect("shown after the restart");
    assert_eq!(
        (a["id"].as_u64(), a["active"].as_bool()),
        (Some(id), Some(true))
    );
    assert_eq!(st["status"]["alarm_signal"], "high");
    // a viewer may not acknowledge; a wrong number is refused naming the field
    let body = format!(r#"{{"action":"acknowledge","alarm":{id}}}"#);
    let (code, _) = control(&run.base, Some(&vic), Some(&vic.csrf), "s1", &body).await;
    assert_eq!(code, StatusCode::FORBIDDEN);
    let (code, v) = control(
        &run.base,
        Some(&tom),
        Some(&tom.csrf),
        "s1",
        r#"{"action":"acknowledge","alarm":99}"#,
    )
    .await;
    assert_eq!(
        (code, v["field"].as_str()),
        (StatusCode::UNPROCESSABLE_ENTITY, Some("alarm")),
        "{v}"
    );
    // the therapist acknowledges: silenced, attributed, still shown while halted (present)
    let (code, v) = control(&run.base, Some(&tom), Some(&tom.csrf), "s1", &body).await;
    assert_eq!(code, StatusCode::OK, "{v}");
    let a = alarm_of(&v["status"]).expect("present: still shown");
    assert_eq!(a["acknowledged_by"], "tom");
    assert_eq!(v["status"]["alarm_signal"], Value::Null);
    // and after another restart it is the same
    run.stop().await;
    let run = Running::restart(&cfg).await;
    let tom = log_in(&run.base, "tom", PASSWORD).await.unwrap();
    let st = get_json(&run.base, &tom, "/api/stations/s1").await;
    assert_eq!(alarm_of(&st["status"]).unwrap()["acknowledged_by"], "tom");
    let audit = get_json(&run.base, &tom, "/api/stations/s1/audit").await;
    assert!(
        audit
            .as_array()
            .unwrap()
            .iter()
            .any(|e| e["user"] == "tom" && e["action"] == "acknowledge"),
        "{audit}"
    );
    run.stop().await;
}
