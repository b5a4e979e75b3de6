//! A client in another language (issue #11): `examples/python/robot.py`, a Zenoh peer written
//! with the `eclipse-zenoh` package from PyPI, runs a session with one aborted cycle against
//! `rehab-ilc serve`, sending the plate force with every cycle. `.ci/run` installs the package (pinned to the zenoh crate's version).

mod common;

use std::process::Command;

use common::serve::{config_file, serve};
use rehab_ilc::protocol::CycleMsg;
use serde_json::Value;

#[test]
fn the_python_robot_runs_a_session_with_an_aborted_cycle() {
    let probe = Command::new("python3")
        .args(["-c", "import zenoh"])
        .output()
        .expect("python3 on PATH");
    assert!(
        probe.status.success(),
        "the Python client needs `pip install eclipse-zenoh==1.10.2` (.ci/run installs it): {}",
        String::from_utf8_lossy(&probe.stderr)
    );
    let dir = tempfile::tempdir().unwrap();
    let served = serve(&[], |port| config_file(dir.path(), port, &["s1"]));
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/examples/python/robot.py");
    let out = Command::new("python3")
        .arg(script)
        .args(["--connect", &format!("tcp/127.0.0.1:{}", served.port)])
        .args(["--station", "s1", "--cycles", "5"])
        .args(["--abort-cycle", "3", "--abort-after", "30"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "robot.py failed: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<Value> = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 5, "{stdout}");
    for (k, l) in lines.iter().enumerate() {
        let cycle = k as u64 + 1;
        assert_eq!(l["cycle"], cycle);
        assert_eq!(
            l["next"],
            cycle + 1,
            "acknowledged with the next trajectory"
        );
        assert_eq!(l["aborted"], cycle == 3);
        assert_eq!(l["samples"], if cycle == 3 { 30 } else { 71 });
    }
    // stored as submitted, learned from, and every cycle of the session is there
    let db = common::sql(&dir.path().join("rehab-ilc.sqlite"));
    let mut stmt = db
        .prepare("SELECT payload, learned FROM cycles ORDER BY cycle")
        .unwrap();
    let rows: Vec<(CycleMsg, bool)> = stmt
        .query_map([], |r| Ok((r.get::<_, String>(0)?, r.get::<_, bool>(1)?)))
        .unwrap()
        .map(|r| {
            let (payload, learned) = r.unwrap();
            (serde_json::from_str(&payload).unwrap(), learned)
        })
        .collect();
    assert_eq!(rows.len(), 5);
    let (aborted, learned) = &rows[2];
    assert!(aborted.aborted && *learned);
    assert_eq!(aborted.m.len(), 30);
    assert!(rows
        .iter()
        .all(|(c, learned)| *learned && (c.cycle == 3) == c.aborted));
    // the plate force (1000 N read with 2 N noise) is stored with every cycle, one value per
    // sample, cut with the others when the cycle was broken off
    for (c, _) in &rows {
        let force = c
            .force
            .as_ref()
            .expect("the Python robot sends the plate force");
        assert_eq!(force.len(), c.m.len(), "cycle {}", c.cycle);
        assert!(
            force.iter().all(|f| (f - 1000.0).abs() < 20.0),
            "cycle {}: {force:?}",
            c.cycle
        );
    }
    drop(served);
}
