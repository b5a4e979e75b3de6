//! `rehab-ilc robot`: exit status for success, refusal and an unreachable service.

use std::net::TcpListener;
use std::process::{Command, Stdio};

fn port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn robot(port: u16, station: &str, patience: &str) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_rehab-ilc"))
        .args([
            "robot",
            "--station",
            station,
            "--patient",
            "varus",
            "--cycles",
            "3",
            "--speedup",
            "0",
        ])
        .args([
            "--patience",
            patience,
            "--connect",
            &format!("tcp/127.0.0.1:{port}"),
        ])
        .output()
        .unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn robot_exit_status_tells_what_happened() {
    let dir = tempfile::tempdir().unwrap();
    let p = port();
    // nobody listens: 3 after the patience runs out
    let (code, err) = robot(p, "station-1", "1");
    assert_eq!(code, 3, "{err}");

    let cfg = dir.path().join("c.toml");
    std::fs::write(
        &cfg,
        format!("data_dir = {:?}\n[zenoh]\nlisten = [\"tcp/127.0.0.1:{p}\"]\n[[station]]\nid = \"station-1\"\npatient = \"P-009\"\n", dir.path()),
    )
    .unwrap();
    let mut serve = Command::new(env!("CARGO_BIN_EXE_rehab-ilc"))
        .args(["serve", "--dashboard", "127.0.0.1:0", "--config"])
        .arg(&cfg)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let (ok, err) = robot(p, "station-1", "20");
    let (unknown, err2) = robot(p, "nobody", "20");
    serve.kill().unwrap();
    serve.wait().unwrap();
    assert_eq!(ok, 0, "{err}");
    assert!(err.contains("3 cycles accepted"), "{err}");
    assert_eq!(unknown, 2, "{err2}");
    assert!(err2.contains("unknown_station"), "{err2}");
}
