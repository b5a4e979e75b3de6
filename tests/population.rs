//! The patient population (issue #12, item 1): seeded members, parameters in their documented
//! ranges (`docs/reproduction.md`), the moment gain scaling with the plate force, alignment
//! changing the dynamics, and the session's force, fatigue and foot repositioning.

use proptest::prelude::*;
use rehab_ilc::law::{LawConfig, LawName};
use rehab_ilc::model::FirstOrderChannel;
use rehab_ilc::plant::{
    KneeType, LegParameters, LegPressPatient, Population, Repositioning, SimulationOptions,
};
use rehab_ilc::study::{first_input, identify_leg, simulate_patient};

const MODEL_GAIN: f64 = FirstOrderChannel::PAPER_MOMENT.gain;

fn exact_with(force: Option<f64>) -> SimulationOptions {
    SimulationOptions {
        force,
        ..SimulationOptions::exact()
    }
}

/// The first knee angle [deg] and frontal arm [m] of `p` that the tilt limit of 2.5 deg cannot
/// compensate (`|e_align| >= lever sin 2.5 deg`), if any.
fn uncompensable_arm(p: &LegParameters) -> Option<(f64, f64)> {
    [-20.0, -45.0, -70.0]
        .into_iter()
        .map(|theta| (theta, p.alignment_offset(theta).abs()))
        .find(|&(_, arm)| arm >= p.lever * 2.5f64.to_radians().sin())
}

/// The corners of the ranges: the smallest and largest body, the narrowest and widest baseline,
/// the full +-10 deg alignment (a huge spread clipped to the extremes). A small valgus knee with
/// the widest baseline is the hardest to compensate; it must still be within the tilt limit
/// (the random draws of the property test below found it was not while the condylar lever kept
/// its size).
#[test]
fn the_corners_of_the_population_stay_compensable() {
    for size in [0.9, 1.1] {
        for baseline in [0.5, 1.5] {
            let pop = Population {
                size: size..=size,
                baseline: baseline..=baseline,
                alignment_sd: 1e6,
                ..Population::default()
            };
            let mut seen = [false; 2];
            for seed in 0..16 {
                let p = pop.member(seed).params;
                seen[usize::from(p.delta_deg > 0.0)] = true;
                assert_eq!(p.delta_deg.abs(), 10.0);
                assert!(
                    uncompensable_arm(&p).is_none(),
                    "size {size}, baseline {baseline}, delta {}: {:?}",
                    p.delta_deg,
                    uncompensable_arm(&p)
                );
            }
            assert_eq!(seen, [true, true], "both varus and valgus corners drawn");
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// The same seed gives the same member and the same session; the ranges of
    /// `docs/reproduction.md` hold.
    #[test]
    fn members_are_seeded_and_within_their_documented_ranges(seed in any::<u64>()) {
        let pop = Population::default();
        let m = pop.member(seed);
        prop_assert_eq!(&m, &pop.member(seed));
        prop_assert_ne!(&m, &pop.member(seed ^ 1));
        let p = &m.params;
        prop_assert!((500.0..=3000.0).contains(&p.force), "force {}", p.force);
        prop_assert!(p.delta_deg.abs() <= 10.0);
        let size = p.thigh / 0.368;
        prop_assert!((0.9..=1.1).contains(&size));
        prop_assert!((p.shank / 0.368 - size).abs() < 1e-12);
        prop_assert!((p.lever / rehab_ilc::plant::opensim_lever() - size).abs() < 1e-12);
        prop_assert!((p.s_ft / LegParameters::of(KneeType::Normal).s_ft - size).abs() < 1e-12);
        prop_assert!((0.08..=0.12).contains(&p.tau_m));
        prop_assert!(p.laxity >= 0.0 && p.laxity <= 1.5 * 2e-4 * p.delta_deg.abs() / 10.0 + 1e-18);
        // the plate is set up so that y = 0.8 m is 70 deg flexion, as for the named knees
        prop_assert!((p.theta(0.8).unwrap() + 70.0).abs() < 1e-9);
        let s = &m.session;
        prop_assert!((0.0..=0.03).contains(&s.force_walk));
        prop_assert!((0.0..=0.01).contains(&s.fatigue));
        prop_assert!((0.02..=0.08).contains(&s.voluntary));
        prop_assert!((0.0..=0.1).contains(&s.repositioning.probability));
        prop_assert_eq!(s.noise, [0.05, 0.1]);
        // every member's baseline can be compensated within the tilt limit of 2.5 deg
        prop_assert!(uncompensable_arm(p).is_none(), "{:?}", uncompensable_arm(p));
    }

    /// A member drawn with a gain factor has that alpha -> M gain at the operating point
    /// (identified from its step response), for any factor 0.5x-3x the model's.
    #[test]
    fn a_member_can_be_drawn_with_a_given_gain_factor(seed in any::<u64>(), factor in 0.5f64..3.0) {
        let m = Population::default().member_with_gain(seed, factor, MODEL_GAIN).unwrap();
        let fit = identify_leg(&m.params, -30.0, SimulationOptions::exact());
        prop_assert!((fit.moment.gain / (factor * MODEL_GAIN) - 1.0).abs() < 2e-3,
            "{factor}: {} Nm/deg at {} N", fit.moment.gain, m.params.force);
        prop_assert_eq!(&m.params.delta_deg, &Population::default().member(seed).params.delta_deg);
    }

    /// The moment gain is proportional to the plate force for a knee without laxity, and grows
    /// faster than the force for a lax (malaligned) knee.
    #[test]
    fn the_moment_gain_scales_with_the_force(force in 500.0f64..1500.0) {
        for knee in [KneeType::Normal, KneeType::Varus] {
            let p = LegParameters::of(knee);
            let gain = |f: f64| identify_leg(&p, -30.0, exact_with(Some(f))).moment.gain;
            let ratio = gain(2.0 * force) / gain(force);
            match knee {
                KneeType::Normal => prop_assert!((ratio - 2.0).abs() < 2e-3, "{ratio}"),
                _ => prop_assert!(ratio > 2.02, "{knee:?}: {ratio}"),
            }
        }
    }
}

#[test]
fn alignment_changes_the_dynamics_not_only_an_offset() {
    let fit =
        |knee, theta| identify_leg(&LegParameters::of(knee), theta, SimulationOptions::exact());
    let (normal, varus, valgus) = (
        fit(KneeType::Normal, -30.0),
        fit(KneeType::Varus, -30.0),
        fit(KneeType::Valgus, -30.0),
    );
    // the lax malaligned knees: larger gain and a slower moment at the same force
    for k in [varus, valgus] {
        assert!(k.moment.gain < normal.moment.gain * 1.05, "{k:?}");
        assert!(k.moment.tau > normal.moment.tau * 1.05, "{k:?}");
    }
    // and a moment gain that depends on flexion (taut ligaments in extension, lax in flexion);
    // the normal knee's is OpenSim's -8.25 Nm/deg at every flexion
    let spread = |knee| fit(knee, -70.0).moment.gain / fit(knee, -20.0).moment.gain;
    assert!((spread(KneeType::Normal) - 1.0).abs() < 1e-3);
    assert!(spread(KneeType::Varus) > 1.1, "{}", spread(KneeType::Varus));
}

#[test]
fn the_session_varies_the_force_and_fatigue_lowers_it() {
    let input = first_input(71, 0.1, &rehab_ilc::limits::InputLimits::paper());
    let mean = |f: &[f64]| f.iter().sum::<f64>() / f.len() as f64;
    // voluntary variation: a smooth variation of the force within a cycle
    let mut p = LegPressPatient::new(
        KneeType::Normal,
        0.1,
        SimulationOptions {
            voluntary: 0.05,
            seed: 4,
            ..SimulationOptions::exact()
        },
    );
    let mut sd = 0.0;
    for _ in 0..20 {
        p.run(&input);
        let f = p.force();
        let m = mean(f);
        sd += (f.iter().map(|v| (v - m).powi(2)).sum::<f64>() / f.len() as f64).sqrt() / m;
        assert_eq!(f.len(), 71);
    }
    let sd = sd / 20.0;
    assert!(
        (0.01..0.08).contains(&sd),
        "relative sd within a cycle {sd}"
    );
    // fatigue: 1 % of the force per cycle
    let mut p = LegPressPatient::new(
        KneeType::Normal,
        0.1,
        SimulationOptions {
            fatigue: 0.01,
            ..SimulationOptions::exact()
        },
    );
    let levels: Vec<f64> = (0..5)
        .map(|_| {
            p.run(&input);
            mean(p.force())
        })
        .collect();
    for w in levels.windows(2) {
        assert!((w[1] / w[0] - 0.99).abs() < 1e-12, "{levels:?}");
    }
    // and the moment scales with it
    let mut exact = LegPressPatient::new(KneeType::Normal, 0.1, SimulationOptions::exact());
    let m0 = exact.run(&input)[0];
    let mut tired = LegPressPatient::new(
        KneeType::Normal,
        0.1,
        SimulationOptions {
            fatigue: 0.5,
            ..SimulationOptions::exact()
        },
    );
    tired.run(&input);
    assert!((tired.run(&input)[0] / m0 - 0.5).abs() < 1e-9);
}

#[test]
fn foot_repositioning_is_a_step_in_the_moment() {
    let input = first_input(71, 0.1, &rehab_ilc::limits::InputLimits::paper());
    let mut still = LegPressPatient::new(KneeType::Normal, 0.1, SimulationOptions::exact());
    let mut moved = LegPressPatient::new(
        KneeType::Normal,
        0.1,
        SimulationOptions {
            repositioning: Repositioning {
                probability: 1.0,
                shift: 0.003,
            },
            seed: 11,
            ..SimulationOptions::exact()
        },
    );
    let (a, b) = (still.run(&input), moved.run(&input));
    let diff: Vec<f64> = (0..71).map(|k| b[2 * k] - a[2 * k]).collect();
    // zero before the step, then a settled offset of F times the shift (a few Nm at 1000 N)
    let first = diff
        .iter()
        .position(|d| d.abs() > 1e-9)
        .expect("the foot moved");
    assert!(diff[..first].iter().all(|d| *d == 0.0));
    let settled = diff[70];
    assert!(settled.abs() > 0.01 && settled.abs() < 15.0, "{settled}");
    if first + 10 < 70 {
        assert!((diff[first + 10] - settled).abs() < 1e-3 * settled.abs().max(1.0));
    }
    // it stays where it was put down: the next cycle starts with the offset
    let (a, b) = (still.run(&input), moved.run(&input));
    assert!((b[0] - a[0]).abs() > 0.01, "{} vs {}", b[0], a[0]);
}

#[test]
fn a_member_session_is_reproducible_and_its_seed_matters() {
    let m = Population::default().member(42);
    let law = LawConfig::paper(LawName::Noilc);
    let a = simulate_patient(&law, &m.params, 3, m.session).unwrap();
    let b = simulate_patient(&law, &m.params, 3, m.session).unwrap();
    assert_eq!(
        a.iter().map(|c| (&c.output, &c.force)).collect::<Vec<_>>(),
        b.iter().map(|c| (&c.output, &c.force)).collect::<Vec<_>>()
    );
    let other = SimulationOptions {
        seed: m.session.seed ^ 1,
        ..m.session
    };
    let c = simulate_patient(&law, &m.params, 3, other).unwrap();
    assert_ne!(a[0].output, c[0].output);
    // the mean force of the first cycle is the member's
    let f = &a[0].force;
    let mean = f.iter().sum::<f64>() / f.len() as f64;
    assert!(
        (mean / m.params.force - 1.0).abs() < 0.2,
        "{mean} vs {}",
        m.params.force
    );
}

#[test]
fn the_named_knees_are_members() {
    for knee in [KneeType::Varus, KneeType::Normal, KneeType::Valgus] {
        let m = Population::named(knee, 3);
        assert_eq!(m.params, LegParameters::of(knee));
        assert_eq!(m.params.force, 1000.0);
        assert_eq!(m.session.seed, 3);
        assert_eq!(m.seed, None);
    }
}

#[test]
fn the_cohort_runs_every_law_on_seeded_members_with_their_gain_factors() {
    use rehab_ilc::study::{cohort, cohort_csv, gain_factor, CohortOptions};
    let opts = CohortOptions {
        patients: 2,
        seed: 5,
        cycles: 3,
        ..CohortOptions::default()
    };
    let runs = cohort(&opts, |_, _| {}).unwrap();
    // every law, plain and supervised
    assert_eq!(runs.len(), 2 * 2 * LawName::ALL.len());
    assert_eq!(
        runs.iter().filter(|r| r.supervised).count(),
        2 * LawName::ALL.len()
    );
    assert_eq!(runs, cohort(&opts, |_, _| {}).unwrap(), "seeded");
    let mut calls = Vec::new();
    cohort(&opts, |done, total| calls.push((done, total))).unwrap();
    assert_eq!(
        calls.last(),
        Some(&(runs.len(), runs.len())),
        "progress to the end"
    );
    assert!(
        calls.windows(2).all(|w| w[0].0 < w[1].0),
        "progress only forward"
    );
    for r in &runs {
        assert!((0.5..=3.0).contains(&r.gain_factor));
        assert_eq!(r.gain_factor, gain_factor(r.member, &opts.gain));
        assert!(r.worst_ratio >= 1.0 && r.first_max_abs_m > 0.0);
        assert_eq!(r.limit_violations, 0, "{r:?}");
        assert_eq!(r.diverged, r.last_max_abs_m > r.first_max_abs_m);
        assert!(
            r.steady_rmse_m > 0.0 && r.steady_rmse_m < r.first_max_abs_m,
            "{r:?}"
        );
        if !r.supervised {
            assert_eq!(r.interventions, 0);
        }
    }
    assert_ne!(
        runs[0].gain_factor,
        runs[2 * LawName::ALL.len()].gain_factor
    );
    assert_eq!(cohort_csv(&runs).lines().count(), 1 + runs.len());
    // and on the command line
    let dir = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_rehab-ilc"))
        .args([
            "cohort",
            "--patients",
            "2",
            "--seed",
            "5",
            "--cycles",
            "3",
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
    assert!(
        text.contains("aoilc-n")
            && text.contains("above_1.1x_cycle1")
            && text.contains("supervised"),
        "{text}"
    );
    let csv = std::fs::read_to_string(dir.path().join("cohort.csv")).unwrap();
    assert_eq!(csv, cohort_csv(&runs));
    for column in [
        "within_2",
        "steady_rmse_m",
        "diverged",
        "interventions",
        "limit_violations",
    ] {
        assert!(text.contains(column), "summary lacks {column}: {text}");
    }
    let svg = std::fs::read_to_string(dir.path().join("cohort.svg")).unwrap();
    let doc = roxmltree::Document::parse(&svg).unwrap();
    let texts: Vec<&str> = doc.descendants().filter_map(|n| n.text()).collect();
    for label in
        LawName::ALL
            .map(|l| l.label())
            .iter()
            .chain(&["plain", "supervised", "members met [%]"])
    {
        assert!(
            texts.iter().any(|t| t.contains(label)),
            "cohort.svg lacks {label:?}"
        );
    }
}

/// A member the supervisor must intervene on (3x the model's gain, a law stepping nearly to
/// the model's inverse) counts its back-offs; the plain run of the same law counts none.
#[test]
fn the_cohort_counts_the_supervisor_interventions() {
    use rehab_ilc::law::SupervisorSettings;
    use rehab_ilc::study::{cohort, CohortOptions};
    // a supervisor without the prior's shortening: its first step on a 3x member overshoots
    let eager = SupervisorSettings {
        prior_gain: vec![1.0, 1.0],
        ..SupervisorSettings::default()
    };
    let opts = CohortOptions {
        patients: 1,
        seed: 4,
        cycles: 6,
        gain: 3.0..=3.0,
        disturbances: false,
        supervisor: eager,
        ..CohortOptions::default()
    };
    let runs = cohort(&opts, |_, _| {}).unwrap();
    let sup = runs
        .iter()
        .find(|r| r.law == LawName::Aoilc && r.supervised)
        .unwrap();
    let plain = runs
        .iter()
        .find(|r| r.law == LawName::Aoilc && !r.supervised)
        .unwrap();
    assert!(sup.interventions > 0, "{sup:?}");
    assert_eq!(plain.interventions, 0);
}
