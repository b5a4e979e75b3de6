//! Simulated leg-press patients: geometry, calibration against the paper, learning on every
//! patient, reproducibility, and the `reproduce` and `simulate` commands.

use std::process::Command;

use rehab_ilc::law::{LawConfig, LawName};
use rehab_ilc::limits::InputLimits;
use rehab_ilc::plant::{KneeType, LegParameters, LegPressPatient, SimulationOptions};
use rehab_ilc::study::{identify_patient, reproduce, simulate, study_laws, ReproduceOptions};

#[test]
fn known_postures_give_the_hand_computed_angle_and_moment() {
    let p = LegParameters::of(KneeType::Normal);
    // 90 deg flexion: hip-ankle distance sqrt(2) * 0.368 m, plus the 0.14 m ankle height
    let d = 2f64.sqrt() * 0.368 + 0.14;
    let theta = p.theta(p.d0 - d).unwrap();
    assert!((theta + 90.0).abs() < 1e-9, "{theta}");
    // the reference's start: y = 0.8 m is 70 deg flexion
    assert!((p.theta(0.8).unwrap() + 70.0).abs() < 1e-9);
    // at 90 deg flexion only e0 remains: M = 1000 N * e0
    assert!((p.moment(-90.0, 0.0) - 1000.0 * p.e0).abs() < 1e-12);
    // one degree of tilt moves the force line by the lever (0.4727 m) * sin(1 deg) at the knee
    let slope = p.moment(-90.0, 1.0) - p.moment(-90.0, 0.0);
    assert!((slope + 1000.0 * 0.472_69 * 1f64.to_radians().sin()).abs() < 1e-4);
    // the moment is proportional to the force
    assert!((p.moment_with(-45.0, 1.0, 2500.0, 0.0) - 2.5 * p.moment(-45.0, 1.0)).abs() < 1e-9);
    // a leg cannot reach beyond full extension
    assert!(p.theta(p.d0 - 0.9).is_none());
}

#[test]
fn the_normal_knee_matches_the_opensim_figures() {
    // OpenSim gait14dof22musc, 1000 N toward the hip at mid-foot: baseline frontal moment and
    // dTheta/d(distance) at 20, 30, 50, 70 deg flexion; dM/dalpha -8.25 Nm/deg throughout
    let p = LegParameters::of(KneeType::Normal);
    for (flexion, baseline) in [(20.0, -3.7), (30.0, -3.4), (50.0, -2.7), (70.0, -1.5)] {
        let m = p.moment(-flexion, 0.0);
        assert!((m - baseline).abs() < 0.1, "{flexion} deg: {m} Nm");
        let gain = p.moment_gain(-flexion, 1000.0);
        assert!((gain + 8.25).abs() < 1e-9, "{flexion} deg: {gain} Nm/deg");
    }
}

#[test]
fn varus_and_valgus_moments_have_opposite_signs() {
    let varus = LegParameters::of(KneeType::Varus);
    let valgus = LegParameters::of(KneeType::Valgus);
    for theta in [-20.0, -45.0, -70.0] {
        assert!(varus.moment(theta, 0.0) > 0.0);
        assert!(valgus.moment(theta, 0.0) < 0.0);
    }
}

#[test]
fn identified_gains_at_the_normal_operating_point_match_opensim_not_the_model() {
    let f = identify_patient(KneeType::Normal, -30.0, SimulationOptions::exact());
    // the moment gain is OpenSim's -8.25 Nm/deg (0.72 x the paper's model: W_M > 0), the
    // flexion gain within 5 % of the paper's -600 deg/m
    assert!((f.moment.gain / -8.25 - 1.0).abs() < 1e-3, "{:?}", f.moment);
    assert!(
        (f.flexion.gain / -600.0 - 1.0).abs() < 0.05,
        "{:?}",
        f.flexion
    );
    assert!((f.moment.tau / 0.1 - 1.0).abs() < 0.01 && (f.flexion.tau / 0.01 - 1.0).abs() < 0.01);
    assert!(f.moment.r2 > 0.9999 && f.flexion.r2 > 0.9999);
    // along the path the knee-angle gain changes as a real leg does: threefold 20 -> 70 deg
    let extended = identify_patient(KneeType::Normal, -20.0, SimulationOptions::exact());
    let flexed = identify_patient(KneeType::Normal, -70.0, SimulationOptions::exact());
    let ratio = extended.flexion.gain / flexed.flexion.gain;
    assert!((2.8..3.5).contains(&ratio), "gain ratio {ratio}");
}

#[test]
fn first_cycles_stay_compensable() {
    let peak = |knee| {
        let run = simulate(
            &LawConfig::paper(LawName::Aoilc),
            knee,
            1,
            SimulationOptions::exact(),
        )
        .unwrap();
        (run[0].figures.max_abs_m, run[0].figures.max_abs_theta_error)
    };
    let (normal, theta_error) = peak(KneeType::Normal);
    // the OpenSim baseline at 1000 N (3.7 Nm at 20 deg), not the paper's 8.4 Nm
    assert!(
        (3.5..4.2).contains(&normal),
        "normal first-cycle peak {normal}"
    );
    assert!(
        (11.0..14.0).contains(&theta_error),
        "knee-angle error {theta_error} (paper 12.3 deg)"
    );
    // 2.5 deg of tilt compensates 2.5 x 8.25 Nm = 20.6 Nm at 1000 N (more with laxity)
    for knee in [KneeType::Varus, KneeType::Valgus] {
        let (m, _) = peak(knee);
        assert!(m > normal + 2.0 && m < 20.6, "{knee:?}: {m}");
    }
}

#[test]
fn every_law_learns_on_every_patient_within_the_limits() {
    let limits = InputLimits::paper();
    for knee in [KneeType::Varus, KneeType::Normal, KneeType::Valgus] {
        for (name, law) in study_laws() {
            let opts = SimulationOptions {
                seed: 3,
                ..SimulationOptions::default()
            };
            let run = simulate(&law, knee, 10, opts).unwrap();
            for c in &run {
                limits.check(&c.input).unwrap();
            }
            let (first, tenth) = (run[0].figures.rmse_m, run[9].figures.rmse_m);
            assert!(
                tenth < first / 10.0,
                "{knee:?} {name}: rmse_m {first} -> {tenth}"
            );
            let again = simulate(&law, knee, 10, opts).unwrap();
            assert_eq!(
                run.iter().map(|c| &c.output).collect::<Vec<_>>(),
                again.iter().map(|c| &c.output).collect::<Vec<_>>(),
                "{knee:?} {name} not reproducible"
            );
        }
    }
}

#[test]
fn different_seeds_give_different_measurements() {
    let law = LawConfig::paper(LawName::Noilc);
    let a = simulate(
        &law,
        KneeType::Normal,
        2,
        SimulationOptions {
            seed: 1,
            ..SimulationOptions::default()
        },
    )
    .unwrap();
    let b = simulate(
        &law,
        KneeType::Normal,
        2,
        SimulationOptions {
            seed: 2,
            ..SimulationOptions::default()
        },
    )
    .unwrap();
    assert_ne!(a[0].output, b[0].output);
}

#[test]
fn fatigue_drift_raises_the_moment_cycle_by_cycle() {
    let mut p = LegPressPatient::new(
        KneeType::Normal,
        0.1,
        SimulationOptions {
            drift: 0.001,
            ..SimulationOptions::exact()
        },
    );
    let input = rehab_ilc::study::first_input(71, 0.1, &InputLimits::paper());
    let m0 = p.run(&input)[0];
    let m1 = p.run(&input)[0];
    assert!(
        (m1 - m0 - 1.0).abs() < 1e-9,
        "1 mm of drift is 1 Nm: {m0} -> {m1}"
    );
}

#[test]
fn reproduce_writes_the_table_and_readable_svg() {
    let dir = tempfile::tempdir().unwrap();
    let opts = ReproduceOptions {
        cycles: 3,
        out: dir.path().to_path_buf(),
        seed: 0,
        seeds: 2,
    };
    let mut calls = 0;
    let result = reproduce(&opts, |_, _| calls += 1).unwrap();
    assert_eq!(calls, 18);
    let table = std::fs::read_to_string(dir.path().join("fig5.csv")).unwrap();
    assert_eq!(table.lines().count(), 4, "header + 3 cycles");
    assert!(table.starts_with("cycle,varus/ptype/rmse_m,"));
    let summary = std::fs::read_to_string(dir.path().join("summary.csv")).unwrap();
    assert_eq!(summary.lines().count(), 19);
    let steady = std::fs::read_to_string(dir.path().join("steady.csv")).unwrap();
    assert_eq!(steady.lines().count(), 19);
    assert!(steady.contains("normal,aoilc-n,"));
    assert_eq!(result.runs.len(), 18);
    for (name, labels) in [
        (
            "fig4.svg",
            vec![
                "M [Nm]",
                "alpha [deg]",
                "Theta [deg]",
                "y [m]",
                "t [s]",
                "cycle 1",
                "cycle 3",
                "reference",
            ],
        ),
        (
            "fig5.svg",
            vec![
                "RMSE of M [Nm]",
                "cycle",
                "varus knee",
                "valgus knee",
                "noilc",
                "aoilc",
                "aoilc-n",
            ],
        ),
    ] {
        let text = std::fs::read_to_string(dir.path().join(name)).unwrap();
        let doc = roxmltree::Document::parse(&text).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(doc.root_element().tag_name().name(), "svg");
        let texts: Vec<&str> = doc.descendants().filter_map(|n| n.text()).collect();
        for l in labels {
            assert!(texts.iter().any(|t| t.contains(l)), "{name} lacks {l:?}");
        }
    }
}

#[test]
fn simulate_json_has_one_object_per_cycle_with_the_documented_fields() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_rehab-ilc"))
        .args([
            "simulate",
            "--patient",
            "valgus",
            "--law",
            "roilc",
            "--cycles",
            "4",
            "--seed",
            "9",
            "--json",
            "--out",
        ])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text.lines().count(), 4);
    for (i, line) in text.lines().enumerate() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        assert_eq!(v["cycle"], i + 1);
        for f in [
            "rmse_m",
            "rmse_theta",
            "max_abs_m",
            "max_abs_theta_error",
            "rms_alpha_change",
            "lambda",
            "solve_seconds",
        ] {
            assert!(v.get(f).is_some(), "missing {f}");
        }
    }
    let csv = std::fs::read_to_string(dir.path().join("cycle_004.csv")).unwrap();
    assert_eq!(csv.lines().count(), 72);
    assert!(csv.starts_with("t_s,alpha_deg,y_m,m_nm,theta_deg"));
    let bad = Command::new(env!("CARGO_BIN_EXE_rehab-ilc"))
        .args(["simulate", "--patient", "flat", "--law", "roilc"])
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
}

#[test]
fn aoilc_n_keeps_the_fast_start_and_ends_at_the_noise_floor() {
    let dir = tempfile::tempdir().unwrap();
    let opts = ReproduceOptions {
        cycles: 30,
        out: dir.path().to_path_buf(),
        seed: 0,
        seeds: 3,
    };
    let r = reproduce(&opts, |_, _| {}).unwrap();
    let steady = |p: &str, l: &str| r.steady.iter().find(|s| s.0 == p && s.1 == l).unwrap().4;
    for patient in ["varus", "normal", "valgus"] {
        let run = |l: &str| {
            &r.runs
                .iter()
                .find(|x| x.0 == patient && x.1 == l)
                .unwrap()
                .2
        };
        let crit = |l: &str| rehab_ilc::study::StudyResult::cycles_to_moment(run(l)).unwrap();
        // the fast start: within a cycle of AOILC, far ahead of NOILC
        assert!(
            crit("aoilc-n") <= crit("aoilc") + 1 && crit("aoilc-n") < crit("noilc"),
            "{patient}"
        );
        // the end: AOILC's steady-state excess is gone, NOILC's floor reached (within 10 %)
        let (n, a, v) = (
            steady(patient, "noilc"),
            steady(patient, "aoilc"),
            steady(patient, "aoilc-n"),
        );
        assert!(v < a * 0.9, "{patient}: aoilc-n {v} vs aoilc {a}");
        assert!(v < n * 1.1, "{patient}: aoilc-n {v} vs noilc {n}");
    }
}

#[test]
fn the_constant_w_bounds_every_patient_along_the_path() {
    use rehab_ilc::model::FirstOrderChannel;
    use rehab_ilc::study::uncertainty_bound;
    let mut fits = Vec::new();
    for knee in [KneeType::Varus, KneeType::Normal, KneeType::Valgus] {
        for theta in [-20.0, -45.0, -70.0] {
            fits.push(identify_patient(knee, theta, SimulationOptions::exact()));
        }
    }
    let nominal = [
        FirstOrderChannel::PAPER_MOMENT,
        FirstOrderChannel::PAPER_FLEXION,
    ];
    let w = uncertainty_bound(nominal, &fits, 0.1);
    for f in &fits {
        // at low frequency the bound covers the static gain error of every fit
        assert!(
            (f.flexion.gain / -600.0 - 1.0).abs() <= w[1] + 1e-9,
            "{w:?} {f:?}"
        );
        assert!((f.moment.gain / -11.45 - 1.0).abs() <= w[0] + 1e-9);
    }
    // the flexion gain varies from -815 to -269 deg/m: W must reach about 0.55
    assert!((0.5..0.6).contains(&w[1]), "{w:?}");
}

#[test]
fn identify_fits_a_recorded_step_response() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("step.csv");
    // a 0.5 deg step through -8 Nm/deg with tau 0.2 s, sampled every 10 ms
    let mut csv = String::from("time,input,output\n");
    for k in 0..300 {
        let t = k as f64 * 0.01;
        csv.push_str(&format!(
            "{t},{},{}\n",
            0.5,
            3.0 + 0.5 * -8.0 * (1.0 - (-t / 0.2).exp())
        ));
    }
    std::fs::write(&path, csv).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_rehab-ilc"))
        .arg("identify")
        .arg("--data")
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("gain -8.000") && text.contains("tau 0.2000"),
        "{text}"
    );
}
