//! A new patient's first cycles (issue #25): the calibration cycle at a light push identifies
//! the moment per newton of plate force, the first loaded cycle starts from its tilt, and the
//! laws step on the force-scheduled model. Property tests over seeded population members
//! (seeds the other tests do not use) and the cohort's goals on a reduced cohort.

use proptest::prelude::*;
use rehab_ilc::law::{
    calibration_input, scheduled_system, CycleRecord, MomentCalibration, CALIBRATION_TILT,
    MODEL_FORCE,
};
use rehab_ilc::limits::InputLimits;
use rehab_ilc::model::{FirstOrderChannel, LiftedSystem};
use rehab_ilc::plant::{Population, SimulationOptions};
use rehab_ilc::signal::deinterleave;
use rehab_ilc::study::{
    calibration_base, cohort, first_input, light_force, CohortOptions, CohortRun,
    NewPatientOptions, MOMENT_ALARM,
};

const SAMPLES: usize = 71;
const TS: f64 = 0.1;

/// Member `seed`'s calibration cycle at its light push, and the fit.
fn calibrate(seed: u64) -> (rehab_ilc::plant::Member, Result<MomentCalibration, String>) {
    let m = Population::default().member(seed);
    // the member's noise, trial-to-trial and voluntary force variation; no foot put down
    // elsewhere during the cycle (the residual check refuses such a fit, tested below)
    let session = SimulationOptions {
        repositioning: rehab_ilc::plant::Repositioning::NONE,
        ..m.session
    };
    let fit = calibration_fit(&m, seed, session).map_err(|e| e.to_string());
    (m, fit)
}

/// The calibration cycle of member `m` at the light push of `seed` in `session`, and its fit.
fn calibration_fit(
    m: &rehab_ilc::plant::Member,
    seed: u64,
    session: SimulationOptions,
) -> Result<MomentCalibration, rehab_ilc::law::CalibrationError> {
    let limits = InputLimits::paper();
    let input = calibration_input(&calibration_base(SAMPLES, TS, &limits), &limits);
    let mut patient = rehab_ilc::plant::LegPressPatient::with_parameters(
        m.params.clone(),
        TS,
        SimulationOptions {
            force: Some(light_force(seed)),
            ..session
        },
    );
    let output = patient.run(&input);
    let record = CycleRecord::new(input, output).with_force(patient.measured_force());
    MomentCalibration::identify(&record, FirstOrderChannel::PAPER_MOMENT, TS)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// The calibration cycle stays within the limits, steps the tilt by at most 0.5 deg and
    /// holds its last sample, for any limits tighter than the device's.
    #[test]
    fn the_calibration_cycle_respects_the_limits(shrink in 0.3f64..1.0, rate in 0.05f64..0.3) {
        let mut limits = InputLimits::paper();
        let paper = limits.clone();
        let alpha = limits.channels()[0];
        limits = InputLimits::new(vec![
            rehab_ilc::limits::ChannelLimits {
                min: alpha.min * shrink,
                max: alpha.max * shrink,
                rate,
            },
            paper.channels()[1],
        ])
        .unwrap();
        let u = calibration_input(&calibration_base(SAMPLES, TS, &limits), &limits);
        prop_assert!(limits.check(&u).is_ok());
        let a = &deinterleave(&u, 2)[0];
        prop_assert!(a.iter().all(|v| v.abs() <= CALIBRATION_TILT + 1e-12));
        prop_assert!(a.iter().any(|v| *v > 0.0) && a.iter().any(|v| *v < 0.0));
        prop_assert_eq!(a[SAMPLES - 1], a[SAMPLES - 2]);
    }
}

/// On 100 seeded members (2000-2099: no other test uses them), each at its own light push with
/// its own noise, trial-to-trial and voluntary force variation, the fit is good and finds the
/// tilt that cancels the moment at 20, 45 and 70 deg flexion (the member's true
/// `alpha* = asin((e_align(phi) + e_foot) / lever)`, independent of the force) to 0.2 deg, 0.05
/// deg on average (measured: 0.12 deg at most, 0.014 deg on average; the knee's laxity, which varies with flexion, and the member's own moment
/// lag are what the fit's form leaves out: the largest errors are at 70 deg), and the gain
/// per newton to 15 %.
#[test]
fn the_fit_finds_each_members_cancelling_tilt() {
    let (mut worst, mut sum, mut n, mut worst_y) = (0.0_f64, 0.0, 0, 0.0_f64);
    for seed in 2000u64..2100 {
        let (m, fit) = calibrate(seed);
        let cal = fit.unwrap_or_else(|e| panic!("member {seed}: {e}"));
        assert!(cal.r_squared > 0.9, "member {seed}: R^2 {}", cal.r_squared);
        assert!(
            cal.rms_residual < 0.15,
            "member {seed}: residual {} Nm",
            cal.rms_residual
        );
        for theta in [-20.0, -45.0, -70.0] {
            let truth = (m.params.alignment_offset(theta) / m.params.lever)
                .asin()
                .to_degrees();
            let error = (cal.tilt_for(theta) - truth).abs();
            assert!(error < 0.2, "member {seed}, {theta} deg: {error} deg");
            worst = worst.max(error);
            sum += error;
            n += 1;
        }
        // the plate path: the member's own plate position for each knee angle of the
        // reference, 20 deg flexion included (beyond the calibration's range)
        let path = cal
            .path
            .unwrap_or_else(|| panic!("member {seed}: no plate path"));
        for theta in [-20.0, -45.0, -70.0] {
            let error = (path.y_for(theta) - m.params.y_for_theta(theta)).abs();
            assert!(error < 0.004, "member {seed}, {theta} deg: {error} m");
            worst_y = worst_y.max(error);
        }
        let g = m.params.moment_gain(-45.0, cal.force) / cal.force;
        assert!(
            (cal.gain_per_newton / g - 1.0).abs() < 0.15,
            "member {seed}: {} vs {g}",
            cal.gain_per_newton
        );
    }
    println!(
        "cancelling tilt: largest error {worst:.3} deg, mean {:.3} deg; plate path: largest \
         error {:.2} mm",
        sum / n as f64,
        worst_y * 1000.0
    );
    assert!(sum / (n as f64) < 0.05);
}

/// The calibration's plate path keeps every member's knee flexed (members 2000-2099: at
/// least 5 deg from full extension, where the nominal plate path stretches some to 0 deg);
/// the flexion it reaches at its extended end is printed.
#[test]
fn the_calibration_path_stretches_no_leg_to_full_extension() {
    let limits = InputLimits::paper();
    let y = deinterleave(&calibration_base(SAMPLES, TS, &limits), 2).swap_remove(1);
    let nominal = deinterleave(&first_input(SAMPLES, TS, &limits), 2).swap_remove(1);
    let lowest = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    let (mut least, mut stretched) = (f64::INFINITY, 0);
    for seed in 2000u64..2100 {
        let m = Population::default().member(seed);
        // the static knee angle at the plate's most extended position (None: fully extended)
        let flexion = |y: f64| m.params.theta(y).map_or(0.0, |t| -t);
        least = least.min(flexion(lowest(&y)));
        stretched += usize::from(flexion(lowest(&nominal)) < 5.0);
    }
    println!(
        "calibration path: least flexion {least:.1} deg; the nominal path leaves {stretched} \
         of 100 members within 5 deg of full extension"
    );
    assert!(least >= 5.0, "{least} deg");
}

#[test]
fn a_cycle_without_force_or_tilt_identifies_nothing() {
    let limits = InputLimits::paper();
    let first = first_input(SAMPLES, TS, &limits);
    let out = nalgebra::DVector::from_element(2 * SAMPLES, -1.0);
    let no_force = CycleRecord::new(first.clone(), out.clone());
    assert!(MomentCalibration::identify(&no_force, FirstOrderChannel::PAPER_MOMENT, TS).is_err());
    // no tilt step: the gain is not determined
    let flat = CycleRecord::new(first, out).with_force(&[300.0; SAMPLES]);
    assert!(MomentCalibration::identify(&flat, FirstOrderChannel::PAPER_MOMENT, TS).is_err());
}

#[test]
fn the_scheduled_model_scales_the_moment_gain_with_the_force() {
    let system = LiftedSystem::paper(SAMPLES, TS).unwrap();
    let du = nalgebra::DVector::from_fn(2 * SAMPLES, |i, _| if i % 2 == 0 { 1.0 } else { 0.0 });
    let nominal = system.apply(&du);
    let at = |f: f64, cal: Option<&MomentCalibration>| {
        scheduled_system(&system, f, cal).unwrap().apply(&du)
    };
    // at the model's force the nominal model; the moment response proportional to the force,
    // the flexion's unchanged
    let same = at(MODEL_FORCE, None);
    assert!((&same - &nominal).norm() < 1e-9 * nominal.norm());
    let double = at(2.0 * MODEL_FORCE, None);
    for k in 0..SAMPLES {
        assert!((double[2 * k] - 2.0 * nominal[2 * k]).abs() < 1e-9);
        assert!((double[2 * k + 1] - nominal[2 * k + 1]).abs() < 1e-12);
    }
    // with a calibration, K = g F
    let cal = MomentCalibration {
        baseline: [0.0, 0.0],
        gain_per_newton: -0.005,
        force: 300.0,
        r_squared: 1.0,
        rms_residual: 0.0,
        path: None,
    };
    let k = at(1500.0, Some(&cal))[2 * (SAMPLES - 1)];
    assert!((k - (-0.005 * 1500.0)).abs() < 1e-6, "{k}");
}

/// The cohort's figures of issue #25 on a reduced cohort of members the other tests do not
/// use, the station's default law (AOILC under the supervisor), disturbances on.
fn first_cycles(new_patient: NewPatientOptions, disturbances: bool) -> Vec<CohortRun> {
    let opts = CohortOptions {
        patients: 40,
        seed: 3000,
        cycles: 12,
        disturbances,
        laws: Some(vec![rehab_ilc::law::LawName::Aoilc]),
        new_patient,
        ..CohortOptions::default()
    };
    cohort(&opts, |_, _| {})
        .unwrap()
        .into_iter()
        .filter(|r| r.supervised)
        .collect()
}

fn share(runs: &[CohortRun], ok: impl Fn(&CohortRun) -> bool) -> f64 {
    runs.iter().filter(|r| ok(r)).count() as f64 / runs.len() as f64
}

#[test]
fn calibrated_members_start_below_the_alarm_and_meet_the_criterion_by_the_second_cycle() {
    let calibrated = NewPatientOptions {
        calibrate: true,
        measured_force: true,
    };
    let runs = first_cycles(calibrated, true);
    assert!(runs.len() >= 35);
    assert!(share(&runs, |r| r.calibration_fit.is_some()) >= 0.9);
    assert!(
        runs.iter().all(|r| r.cycles_above_alarm == 0),
        "a loaded cycle above the alarm"
    );
    assert!(runs.iter().all(|r| r.limit_violations == 0));
    let below = |c: usize| move |r: &CohortRun| r.peaks.iter().take(c).any(|&p| p < 1.0);
    assert!(share(&runs, |r| r.first_max_abs_m <= 3.0) >= 0.8);
    assert!(share(&runs, below(2)) >= 0.8);
    assert!(share(&runs, below(3)) >= 0.9);
    // and the same members today: the first cycle is where the knee is loaded most
    let today = first_cycles(NewPatientOptions::default(), true);
    let median = |rs: &[CohortRun]| {
        let mut v: Vec<f64> = rs.iter().map(|r| r.first_max_abs_m).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    assert!(median(&runs) < median(&today) / 5.0);
    let steady = |rs: &[CohortRun]| rs.iter().map(|r| r.steady_rmse_m).sum::<f64>();
    assert!(
        steady(&runs) <= steady(&today) * 1.05,
        "steady state no worse"
    );
}

#[test]
fn without_disturbances_no_calibrated_member_ends_above_the_criterion_and_its_first_cycle() {
    let calibrated = NewPatientOptions {
        calibrate: true,
        measured_force: true,
    };
    for r in first_cycles(calibrated, false) {
        assert!(
            r.last_max_abs_m <= r.first_max_abs_m.max(1.0),
            "member {}: {:?}",
            r.member,
            r.peaks
        );
        assert!(r.peaks.iter().all(|&p| p < MOMENT_ALARM));
    }
}

#[test]
fn a_foot_put_down_elsewhere_during_calibration_is_refused() {
    let m = Population::default().member(2808);
    let session = SimulationOptions {
        repositioning: rehab_ilc::plant::Repositioning {
            probability: 1.0,
            shift: 0.01,
        },
        ..SimulationOptions::default()
    };
    let fit = calibration_fit(&m, 2808, session);
    assert!(
        matches!(fit, Err(rehab_ilc::law::CalibrationError::Implausible(_))),
        "{fit:?}"
    );
}
