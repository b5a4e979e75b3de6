//! `rehab-ilc step` as a researcher uses it: the binary, a checked-in problem, bad inputs.

use std::io::Write;
use std::process::{Command, Stdio};

use rehab_ilc::law::LawName;
use rehab_ilc::limits::InputLimits;
use rehab_ilc::problem::{solve_json, StepReply};
use rehab_ilc::signal::interleave;
use serde_json::Value;

const EXAMPLE: &str = include_str!("../proto/examples/step-aoilc.json");

/// Runs the binary with `input` on stdin; returns (exit code, stdout, stderr).
fn step(input: &str) -> (i32, String, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_rehab-ilc"))
        .arg("step")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child
        .stdin
        .take()
        .unwrap()
        .write_all(input.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8(out.stdout).unwrap(),
        String::from_utf8(out.stderr).unwrap(),
    )
}

fn example() -> Value {
    serde_json::from_str(EXAMPLE).unwrap()
}

#[test]
fn example_problem_round_trips_for_every_law() {
    for kind in LawName::NAMES {
        let mut p = example();
        p["law"]["kind"] = Value::from(kind);
        match kind {
            "noilc" => {
                p["law"] = serde_json::json!({"kind": kind, "q_e": 10.0, "q_delta": 1000.0});
            }
            "roilc" | "aoilc" | "aoilc-n" => {}
            _ => p["law"] = serde_json::json!({"kind": kind}),
        }
        let (code, out, err) = step(&p.to_string());
        assert_eq!(code, 0, "{kind}: {err}");
        let reply: StepReply = serde_json::from_str(&out).unwrap();
        assert_eq!(reply.alpha.len(), 71);
        assert_eq!(reply.y.len(), 71);
        assert_eq!(reply.diagnostics.law, kind.parse::<LawName>().unwrap());
        assert_eq!(
            serde_json::from_str::<Value>(&out).unwrap()["diagnostics"]["law"],
            kind
        );
        InputLimits::paper()
            .check(&interleave(&[reply.alpha.clone(), reply.y.clone()]))
            .unwrap();
        // the binary answers exactly what the library computes (up to the solve time)
        let lib = solve_json(&p.to_string()).unwrap();
        assert_eq!(lib.alpha, reply.alpha, "{kind}");
        assert_eq!(lib.y, reply.y, "{kind}");
        let robust = matches!(kind, "roilc" | "aoilc" | "aoilc-n");
        assert_eq!(reply.diagnostics.worst_case_objective.is_some(), robust);
        assert_eq!(reply.diagnostics.lambda.is_some(), robust);
        if robust {
            let (obj, wc) = (
                reply.diagnostics.objective.unwrap(),
                reply.diagnostics.worst_case_objective.unwrap(),
            );
            assert!(
                (obj - wc).abs() < 1e-6 * wc,
                "{kind}: objective {obj} vs worst case {wc}"
            );
        }
        // the reply, applied, becomes the next history entry: the format closes the loop
        let mut next = p.clone();
        let last = next["history"].as_array().unwrap().last().unwrap().clone();
        let mut cycle = last.clone();
        cycle["alpha"] = Value::from(reply.alpha.clone());
        cycle["y"] = Value::from(reply.y.clone());
        next["history"].as_array_mut().unwrap().push(cycle);
        let (code, _, err) = step(&next.to_string());
        assert_eq!(code, 0, "{kind} second step: {err}");
    }
}

#[test]
fn aoilc_example_identifies_w_from_the_two_cycles() {
    let (code, out, err) = step(EXAMPLE);
    assert_eq!(code, 0, "{err}");
    let v: Value = serde_json::from_str(&out).unwrap();
    let w = v["diagnostics"]["uncertainty"].as_array().unwrap();
    // the example plant has gain errors of 30 %: with the 1.2 safety factor w >= 0.36
    for wc in w {
        let wc = wc.as_f64().unwrap();
        assert!((0.36 - 1e-4..0.45).contains(&wc), "{w:?}");
    }
    assert_eq!(v["diagnostics"]["status"], "solved");
}

/// Applies `edit` to the example and expects exit code 2 and a one-line error naming `field`.
fn refused(edit: impl Fn(&mut Value), field: &str) {
    let mut p = example();
    edit(&mut p);
    let (code, out, err) = step(&p.to_string());
    assert_eq!(
        code, 2,
        "expected refusal for {field}, got {code}: {out}{err}"
    );
    assert!(out.is_empty());
    assert_eq!(err.trim_end().lines().count(), 1, "not one line: {err}");
    assert!(err.contains(field), "error does not name {field}: {err}");
}

#[test]
fn bad_problems_are_refused_with_the_field_named() {
    refused(
        |p| {
            p["history"][0]["alpha"].as_array_mut().unwrap().pop();
        },
        "history[0].alpha",
    );
    refused(
        |p| p["history"][1]["theta"][4] = Value::from("NaN"),
        "history[1].theta[4]",
    );
    refused(|p| p["law"]["kind"] = Value::from("pid"), "law.kind");
    refused(
        |p| p["limits"]["alpha"] = serde_json::json!([1.0, -1.0]),
        "limits.alpha",
    );
    refused(
        |p| p["limits"]["y_rate"] = Value::from(0.0),
        "limits.y_rate",
    );
    // initial trajectory outside the limits: the last applied alpha exceeds a tightened bound
    refused(
        |p| p["limits"]["alpha"] = serde_json::json!([-0.5, 0.5]),
        "history[1].alpha[0]",
    );
    refused(
        |p| p["law"]["q_e"] = serde_json::json!([1.0, 2.0, 3.0]),
        "law.q_e",
    );
    refused(
        |p| p["law"]["learning_factor"] = Value::from(0.5),
        "law.learning_factor",
    ); // unused by aoilc
    refused(
        |p| {
            p["law"] = serde_json::json!({"kind": "noilc", "learning_factor": 1.5});
        },
        "law.learning_factor",
    );
    refused(
        |p| p["model"]["y_to_theta"]["tau"] = Value::from(-0.01),
        "model.y_to_theta.tau",
    );
    refused(|p| p["history"] = serde_json::json!([]), "history");
    refused(|p| p["samples"] = Value::from(70), "history[0].alpha");
    refused(|p| p["law"]["extra"] = Value::from(1), "law");
    refused(
        |p| p["reference"] = serde_json::json!({"m": [0.0], "theta": [0.0]}),
        "reference.m",
    );
}

#[test]
fn an_unknown_law_is_refused_with_the_valid_names() {
    for name in ["pid", "AOILC", "aoilc_n", ""] {
        let mut p = example();
        p["law"]["kind"] = Value::from(name);
        let (code, out, err) = step(&p.to_string());
        assert_eq!(code, 2, "{name:?}: {out}{err}");
        assert!(err.contains("law.kind"), "{err}");
        assert!(
            err.contains("expected one of: ptype, hoilc, noilc, roilc, aoilc, aoilc-n"),
            "{err}"
        );
    }
    // the noise is AOILC-N's parameter, not a hidden switch on AOILC
    let mut p = example();
    p["law"]["noise"] = serde_json::json!([0.05, 0.1]);
    let (code, _, err) = step(&p.to_string());
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("law.noise") && err.contains("aoilc-n"),
        "{err}"
    );
}

#[test]
fn aoilc_n_is_a_named_law_with_the_paper_noise_by_default() {
    let mut p = example();
    p["law"]["kind"] = Value::from("aoilc-n");
    let by_default = solve_json(&p.to_string()).unwrap();
    assert_eq!(by_default.diagnostics.law, LawName::AoilcN);
    p["law"]["noise"] = serde_json::json!([0.05, 0.1]);
    let given = solve_json(&p.to_string()).unwrap();
    assert_eq!((given.alpha, given.y), (by_default.alpha, by_default.y));
    p["law"]["noise"] = serde_json::json!(-1.0);
    let (code, _, err) = step(&p.to_string());
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("law.noise[0]"), "{err}");
    // aoilc-n is not aoilc: it identifies W without the noise and steps per channel
    let mut plain = example();
    plain["law"]["kind"] = Value::from("aoilc");
    let aoilc = solve_json(&plain.to_string()).unwrap();
    assert_eq!(aoilc.diagnostics.law, LawName::Aoilc);
    assert_ne!(
        aoilc.diagnostics.uncertainty,
        by_default.diagnostics.uncertainty
    );
}

#[test]
fn simulate_takes_every_registered_law_and_refuses_others_with_the_list() {
    let simulate = |law: &str| {
        Command::new(env!("CARGO_BIN_EXE_rehab-ilc"))
            .args(["simulate", "--patient", "normal", "--cycles", "2", "--json"])
            .args(["--law", law])
            .output()
            .unwrap()
    };
    let out = simulate("aoilc-n");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(String::from_utf8(out.stdout).unwrap().lines().count(), 2);
    for bad in ["aoilc_n", "pid", "AOILC"] {
        let out = simulate(bad);
        assert_eq!(out.status.code(), Some(2), "{bad}");
        let err = String::from_utf8(out.stderr).unwrap();
        assert!(err.contains(&format!("'{bad}'")), "{err}");
        for name in LawName::NAMES {
            assert!(err.contains(name), "{bad}: {name} not listed in {err}");
        }
    }
    let help = Command::new(env!("CARGO_BIN_EXE_rehab-ilc"))
        .args(["simulate", "--help"])
        .output()
        .unwrap();
    let help = String::from_utf8(help.stdout).unwrap();
    assert!(
        help.contains("aoilc-n") && help.contains("AOILC-N"),
        "{help}"
    );
}

#[test]
fn malformed_json_and_non_finite_numbers_never_panic() {
    for text in [
        "",
        "{",
        "[]",
        "null",
        "{\"samples\": -1}",
        &EXAMPLE.replace("\"ts\": 0.1", "\"ts\": 1e999"),
    ] {
        let (code, _, err) = step(text);
        assert_eq!(code, 2, "input {text:.40}: {err}");
        assert!(err.starts_with("error: invalid problem:"), "{err}");
    }
}

/// The example with the plate force [N] of `samples` values on every history cycle.
fn with_force(force: f64) -> Value {
    let mut p = example();
    let n = p["samples"].as_u64().unwrap() as usize;
    for c in p["history"].as_array_mut().unwrap() {
        c["force"] = serde_json::json!(vec![force; n]);
    }
    p
}

#[test]
fn a_history_with_the_plate_force_steps_and_a_bad_force_is_refused_naming_it() {
    // the binary takes it and steps
    let (code, out, err) = step(&with_force(1000.0).to_string());
    assert_eq!(code, 0, "{out}{err}");
    let reply: StepReply = serde_json::from_str(&out).unwrap();
    assert!(reply.alpha.iter().chain(&reply.y).all(|v| v.is_finite()));
    // ... and hands it to the law's records, one value per sample
    let prepared = rehab_ilc::problem::parse_problem(&with_force(1234.5).to_string())
        .unwrap()
        .prepare()
        .unwrap();
    for r in &prepared.history {
        let f = r
            .force
            .as_ref()
            .expect("the history's force reaches the record");
        assert_eq!(f.len(), r.input.len() / 2);
        assert!(f.iter().all(|v| *v == 1234.5));
        assert_eq!(r.mean_force(), Some(1234.5));
    }
    // without it, as before: no force in the records
    let plain = rehab_ilc::problem::parse_problem(EXAMPLE)
        .unwrap()
        .prepare()
        .unwrap();
    assert!(plain.history.iter().all(|r| r.force.is_none()));

    let refused_force = |edit: &dyn Fn(&mut Value), field: &str| {
        let mut p = with_force(1000.0);
        edit(&mut p);
        let (code, out, err) = step(&p.to_string());
        assert_eq!(code, 2, "expected refusal for {field}: {out}{err}");
        assert!(err.contains(field), "error does not name {field}: {err}");
    };
    refused_force(
        &|p| {
            p["history"][0]["force"].as_array_mut().unwrap().pop();
        },
        "history[0].force",
    );
    refused_force(
        &|p| p["history"][1]["force"][3] = Value::from(-5.0),
        "history[1].force[3]",
    );
    refused_force(
        &|p| p["history"][0]["force"][2] = Value::from("NaN"),
        "history[0].force[2]",
    );
    refused_force(
        &|p| p["history"][1]["force"] = serde_json::json!([]),
        "history[1].force",
    );
}
