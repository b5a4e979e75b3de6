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
    let fig4 = std::fs::read_to_string(dir.path().join("fig4.svg")).unwrap();
    let fig5 = std::fs::read_to_string(dir.path().join("fig5.svg")).unwrap();
    let laws: Vec<String> = LawName::ALL
        .iter()
        .map(|l| l.as_str().to_string())
        .collect();
    let cycles: Vec<String> = ["cycle 1", "cycle 3", "reference"].map(String::from).into();
    for (name, text, legend) in [("fig4", &fig4, &cycles), ("fig5", &fig5, &laws)] {
        let svg = figures::Svg::parse(text);
        svg.assert_legends_cover_no_line(name, legend);
        svg.assert_legend_samples_differ_without_colour(name, legend);
    }
    figures::Svg::parse(&fig5).assert_fig5_axes(&["varus knee", "normal knee", "valgus knee"]);
}

/// Checks of the study's SVG figures (issue #12 item 6): legends off the data, lines told apart
/// without colour, Fig. 5's integer cycle ticks and logarithmic RMSE axis.
mod figures {
    /// A text's anchor point `(x, y)` (upper left for left-anchored text), anchor and content.
    pub struct Label {
        x: f64,
        y: f64,
        anchor: String,
        text: String,
    }

    /// What a plotters SVG draws: its texts, its stroked segments and its marker shapes.
    pub struct Svg {
        labels: Vec<Label>,
        segments: Vec<((f64, f64), (f64, f64))>,
        polylines: Vec<Vec<(f64, f64)>>,
        circles: Vec<(f64, f64)>,
        polygons: Vec<(f64, f64)>,
        lines: Vec<(f64, f64)>,
    }

    fn num(n: &roxmltree::Node, a: &str) -> f64 {
        n.attribute(a)
            .and_then(|v| v.parse().ok())
            .unwrap_or(f64::NAN)
    }

    fn points(n: &roxmltree::Node) -> Vec<(f64, f64)> {
        let list = n.attribute("points").unwrap_or("");
        list.split_whitespace()
            .filter_map(|p| p.split_once(','))
            .map(|(x, y)| (x.parse().unwrap(), y.parse().unwrap()))
            .collect()
    }

    impl Svg {
        pub fn parse(text: &str) -> Self {
            let doc = roxmltree::Document::parse(text).unwrap();
            let mut svg = Svg {
                labels: Vec::new(),
                segments: Vec::new(),
                polylines: Vec::new(),
                circles: Vec::new(),
                polygons: Vec::new(),
                lines: Vec::new(),
            };
            for n in doc.descendants().filter(|n| n.is_element()) {
                match n.tag_name().name() {
                    "text" => svg.labels.push(Label {
                        x: num(&n, "x"),
                        y: num(&n, "y"),
                        anchor: n.attribute("text-anchor").unwrap_or("").into(),
                        text: n.text().unwrap_or("").trim().into(),
                    }),
                    "polyline" => {
                        let p = points(&n);
                        svg.segments.extend(p.windows(2).map(|w| (w[0], w[1])));
                        svg.polylines.push(p);
                    }
                    "line" => {
                        let (a, b) = (
                            (num(&n, "x1"), num(&n, "y1")),
                            (num(&n, "x2"), num(&n, "y2")),
                        );
                        svg.segments.push((a, b));
                        svg.lines.push(a);
                    }
                    "circle" => svg.circles.push((num(&n, "cx"), num(&n, "cy"))),
                    "polygon" => svg.polygons.extend(points(&n).first().copied()),
                    _ => {}
                }
            }
            svg
        }

        fn legend_labels<'a>(&'a self, legend: &'a [String]) -> impl Iterator<Item = &'a Label> {
            self.labels.iter().filter(|l| legend.contains(&l.text))
        }

        /// No drawn segment passes through a legend label's text box (13 px sans-serif,
        /// left-anchored at its upper left corner; 8 px per character is generous).
        pub fn assert_legends_cover_no_line(&self, name: &str, legend: &[String]) {
            let mut seen = 0;
            for l in self.legend_labels(legend) {
                seen += 1;
                let (x0, x1) = (l.x - 1.0, l.x + 8.0 * l.text.len() as f64);
                let (y0, y1) = (l.y - 1.0, l.y + 15.0);
                for &((ax, ay), (bx, by)) in &self.segments {
                    let steps = ((bx - ax).hypot(by - ay).ceil() as usize).max(1);
                    for s in 0..=steps {
                        let t = s as f64 / steps as f64;
                        let (x, y) = (ax + t * (bx - ax), ay + t * (by - ay));
                        assert!(
                            !(x0..=x1).contains(&x) || !(y0..=y1).contains(&y),
                            "{name}: the legend {:?} at ({}, {}) lies on a line through ({x}, {y})",
                            l.text,
                            l.x,
                            l.y
                        );
                    }
                }
            }
            assert!(
                seen >= legend.len(),
                "{name}: {seen} legend labels of {legend:?}"
            );
        }

        /// The sample drawn left of each legend label (the 45 px before it, its line height)
        /// differs from every other sample of the same panel in dashes or marker, colour aside.
        pub fn assert_legend_samples_differ_without_colour(&self, name: &str, legend: &[String]) {
            let near = |p: &(f64, f64), l: &Label| {
                p.0 > l.x - 45.0 && p.0 < l.x && p.1 > l.y - 3.0 && p.1 < l.y + 17.0
            };
            let sample = |l: &Label| {
                let strokes = self
                    .polylines
                    .iter()
                    .filter(|p| p.iter().all(|q| near(q, l)))
                    .count();
                let circles = self.circles.iter().filter(|p| near(p, l)).count();
                let polygons = self.polygons.iter().filter(|p| near(p, l)).count();
                let lines = self.lines.iter().filter(|p| near(p, l)).count();
                (strokes, circles, polygons, lines)
            };
            // a panel's legend: labels in one column (same x)
            let mut columns: Vec<Vec<&Label>> = Vec::new();
            for l in self.legend_labels(legend) {
                match columns
                    .iter_mut()
                    .find(|c| (c[0].x - l.x).abs() < 0.5 && (c[0].y - l.y).abs() < 200.0)
                {
                    Some(c) => c.push(l),
                    None => columns.push(vec![l]),
                }
            }
            for column in columns {
                let looks: Vec<_> = column.iter().map(|l| (l.text.clone(), sample(l))).collect();
                for (i, a) in looks.iter().enumerate() {
                    assert!(a.1 .0 > 0, "{name}: no sample line left of {:?}", a.0);
                    for b in &looks[i + 1..] {
                        assert_ne!(
                            a.1, b.1,
                            "{name}: {:?} and {:?} look alike without colour",
                            a.0, b.0
                        );
                    }
                }
            }
        }

        /// Fig. 5: each panel's cycle ticks are distinct whole numbers, and its RMSE ticks sit
        /// at heights affine in log10 of their value (a logarithmic axis), not in the value.
        pub fn assert_fig5_axes(&self, captions: &[&str]) {
            let tops: Vec<f64> = captions
                .iter()
                .map(|c| {
                    self.labels
                        .iter()
                        .find(|l| l.text == *c)
                        .expect("caption")
                        .y
                })
                .collect();
            for (i, top) in tops.iter().enumerate() {
                let bottom = tops.get(i + 1).copied().unwrap_or(f64::INFINITY);
                let ticks = |anchor: &str| -> Vec<(f64, f64, &str)> {
                    self.labels
                        .iter()
                        .filter(|l| l.anchor == anchor && l.y > *top && l.y < bottom)
                        .filter_map(|l| {
                            l.text.parse::<f64>().ok().map(|v| {
                                (v, if anchor == "end" { l.y } else { l.x }, l.text.as_str())
                            })
                        })
                        .collect()
                };
                let x = ticks("middle");
                assert!(x.len() >= 2, "{}: x ticks {x:?}", captions[i]);
                for (j, t) in x.iter().enumerate() {
                    assert!(!t.2.contains('.'), "{}: cycle tick {:?}", captions[i], t.2);
                    assert!(
                        x[j + 1..].iter().all(|u| u.0 != t.0),
                        "{}: repeated tick {}",
                        captions[i],
                        t.2
                    );
                }
                let y = ticks("end");
                assert!(y.len() >= 3, "{}: RMSE ticks {y:?}", captions[i]);
                let (a, b) = (y[0], y[y.len() - 1]);
                let log_fit = |t: &(f64, f64, &str)| {
                    let f = (t.0.log10() - a.0.log10()) / (b.0.log10() - a.0.log10());
                    (a.1 + f * (b.1 - a.1) - t.1).abs()
                };
                let lin_fit = |t: &(f64, f64, &str)| {
                    let f = (t.0 - a.0) / (b.0 - a.0);
                    (a.1 + f * (b.1 - a.1) - t.1).abs()
                };
                let log_err = y.iter().map(log_fit).fold(0.0, f64::max);
                let lin_err = y.iter().map(lin_fit).fold(0.0, f64::max);
                assert!(
                    log_err < 2.0 && lin_err > 5.0,
                    "{}: RMSE ticks {y:?} off a log axis by {log_err} px (linear: {lin_err} px)",
                    captions[i]
                );
            }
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
