//! The first five minutes with `rehab-ilc serve --demo` (issue #16, "The first run"): what it
//! says to do, demo robots that go on after a halt and a resume, a compact console instead of a
//! line per cycle, and one line naming the flag when a port is taken.

mod common;

use std::process::Command;
use std::time::{Duration, Instant};

use common::dashboard::{get_json, http, log_in, Login};
use common::serve::{config_file, serve, Served};
use serde_json::Value;

/// The robots' former patience with a halted station: a halt longer than this ended them.
const FORMER_PATIENCE: Duration = Duration::from_secs(30);

/// Waits until `served` printed a line containing `text`; returns it.
fn line_with(served: &Served, text: &str) -> String {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        if let Some(l) = served.output().into_iter().find(|l| l.contains(text)) {
            return l;
        }
        assert!(
            Instant::now() < deadline,
            "no line with {text:?} in {:#?}",
            served.output()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

async fn status(base: &str, login: &Login, station: &str) -> Value {
    get_json(base, login, &format!("/api/stations/{station}")).await["status"].clone()
}

async fn control(base: &str, login: &Login, station: &str, body: &str) {
    let r = http()
        .post(format!("{base}/api/stations/{station}/control"))
        .header("cookie", &login.cookie)
        .header("x-csrf-token", &login.csrf)
        .header("content-type", "application/json")
        .body(body.to_string())
        .send()
        .await
        .unwrap();
    assert!(r.status().is_success(), "{body}: {}", r.status());
}

/// Waits until the station's cycle number exceeds `after`; returns it.
async fn cycle_beyond(base: &str, login: &Login, station: &str, after: u64) -> u64 {
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        let c = status(base, login, station).await["cycle"]
            .as_u64()
            .unwrap();
        if c > after {
            return c;
        }
        assert!(
            Instant::now() < deadline,
            "{station} stays at cycle {c} (waiting for more than {after})"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_demo_says_what_to_do_and_its_robots_survive_a_halt() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().to_path_buf();
    let served = serve(
        &["--demo", "--speedup", "70", "--dashboard", "127.0.0.1:0"],
        |port| config_file(&path, port, &["s1", "s2"]),
    );
    // what to open, which account, that the password is shown once, how to stop
    let open = line_with(&served, "dashboard on http://");
    let base = open
        .trim_start_matches("dashboard on ")
        .split_whitespace()
        .next()
        .unwrap()
        .trim_end_matches('/')
        .to_string();
    assert!(open.contains("open it in a browser"), "{open}");
    let account = line_with(&served, "demo account: user demo, password ");
    let password = account
        .split("password ")
        .nth(1)
        .unwrap()
        .split_whitespace()
        .next()
        .unwrap()
        .to_string();
    line_with(&served, "shown only this once");
    line_with(&served, "Ctrl-C stops");
    let login = log_in(&base, "demo", &password)
        .await
        .expect("the demo account logs in");

    // the robots run; a halt longer than the robots' former patience, then a resume
    let running = cycle_beyond(&base, &login, "s1", 3).await;
    control(&base, &login, "s1", r#"{"action":"halt"}"#).await;
    assert_eq!(status(&base, &login, "s1").await["state"], "halted");
    tokio::time::sleep(FORMER_PATIENCE + Duration::from_secs(5)).await;
    let halted_at = status(&base, &login, "s1").await["cycle"].as_u64().unwrap();
    assert!(halted_at >= running);
    control(&base, &login, "s1", r#"{"action":"resume"}"#).await;
    let after = cycle_beyond(&base, &login, "s1", halted_at + 2).await;
    println!("s1: cycle {running} at the halt, {halted_at} at the resume, {after} after it");
    // the other station learned on meanwhile
    let s2 = status(&base, &login, "s2").await["cycle"].as_u64().unwrap();
    assert!(s2 > halted_at, "s2 at cycle {s2}");

    // a compact console: a line per station when its state changes and at most every 10 s,
    // not one per cycle (s2 alone ran {s2} cycles)
    let lines = served.output();
    let summaries = lines.iter().filter(|l| l.contains(" cycle ")).count();
    println!("{summaries} summary lines for {} cycles", s2 + after);
    assert!(
        summaries < 40 && (summaries as u64) * 5 < s2 + after,
        "{summaries} lines for {} cycles:\n{}",
        s2 + after,
        lines.join("\n")
    );
    assert!(
        lines
            .iter()
            .any(|l| l.contains("s1") && l.contains("halted")),
        "the halt is shown: {lines:#?}"
    );
    // off a terminal (issue #26): no colour codes in the output nor in the log, the address
    // once, no "0 alarms" next to a signal, and one line on stopping
    let mut served = served;
    served.signal("INT");
    assert!(served.wait_exit(Duration::from_secs(20)).is_some());
    let lines = served.output();
    assert!(lines.iter().all(|l| !l.contains('\u{1b}')), "{lines:#?}");
    let log: String = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().extension().is_some_and(|x| x == "log"))
        .map(|e| std::fs::read_to_string(e.path()).unwrap_or_default())
        .collect();
    assert!(!log.is_empty() && !log.contains('\u{1b}'), "{log}");
    let urls = lines.iter().filter(|l| l.contains("http://")).count();
    assert_eq!(urls, 1, "{lines:#?}");
    assert!(
        lines
            .iter()
            .all(|l| !(l.contains("alarms: 0 present, 0") && l.contains("signal"))),
        "{lines:#?}"
    );
    assert_eq!(
        lines.last().map(String::as_str),
        Some("stopped; nothing acknowledged is lost"),
        "{lines:#?}"
    );
}

/// Runs `serve` until it exits; its status and stderr.
fn serve_fails(args: &[&str], config: &std::path::Path) -> (Option<i32>, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_rehab-ilc"))
        .arg("serve")
        .args(args)
        .arg("--config")
        .arg(config)
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn a_busy_port_gives_one_line_naming_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let free = common::ports::port();
    let config = config_file(dir.path(), free, &["s1"]);

    let endpoint = format!("tcp/127.0.0.1:{port}");
    let (code, err) = serve_fails(&["--no-dashboard", "--zenoh-listen", &endpoint], &config);
    let errors: Vec<&str> = err.lines().filter(|l| l.starts_with("error")).collect();
    assert_eq!(code, Some(1), "{err}");
    assert_eq!(errors.len(), 1, "{err}");
    assert!(
        errors[0].contains(&endpoint) && errors[0].contains("--zenoh-listen"),
        "{err}"
    );

    let address = format!("127.0.0.1:{port}");
    let (code, err) = serve_fails(&["--dashboard", &address], &config);
    let errors: Vec<&str> = err.lines().filter(|l| l.starts_with("error")).collect();
    assert_eq!(code, Some(1), "{err}");
    assert_eq!(errors.len(), 1, "{err}");
    assert!(
        errors[0].contains(&address) && errors[0].contains("--dashboard"),
        "{err}"
    );
}
