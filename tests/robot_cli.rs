//! `rehab-ilc robot`: exit status for success, refusal and an unreachable service.

mod common;

use std::process::Command;

use common::serve::{config_file, serve};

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
    // nobody listens: 3 after the patience runs out
    let (code, err) = robot(common::ports::port(), "station-1", "1");
    assert_eq!(code, 3, "{err}");

    let dir = tempfile::tempdir().unwrap();
    let mut service = serve(&["--dashboard", "127.0.0.1:0"], |port| {
        config_file(dir.path(), port, &["station-1"])
    });
    let (ok, err) = robot(service.port, "station-1", "20");
    let (unknown, err2) = robot(service.port, "nobody", "20");
    service.kill();
    assert_eq!(ok, 0, "{err}");
    assert!(err.contains("3 cycles accepted"), "{err}");
    assert_eq!(unknown, 2, "{err2}");
    assert!(err2.contains("unknown_station"), "{err2}");
}
