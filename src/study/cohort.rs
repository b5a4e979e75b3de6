//! A cohort study: every law on members of the population, each with a seeded alpha -> M gain
//! factor relative to the model, plain and wrapped in the [`LearningSupervisor`], and the
//! figures the supervisor is judged by (issue #12 item 4).
//!
//! "Driven by learning": a member's moment may rise 2.5-3x from force drift and foot
//! repositioning alone, under every law and with learning frozen. Such disturbances also change
//! the plant's gain (the moment scales with the force), so their share cannot be subtracted
//! from a run. The supervisor's goal is therefore judged on the same members with their
//! session disturbances off ([`CohortOptions::disturbances`] `false`: measurement noise and
//! trial-to-trial variation only), where any rise above cycle 1 is the law's doing.

use crate::plant::light_force;
use std::fmt::Write as _;
use std::ops::RangeInclusive;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::plot::{line_panel, Axes, Line, PlotResult};
use super::reproduce::study_laws;
use super::simulate::{simulate_new_patient, NewPatient, SimCycle};
use crate::law::{LawError, LawName, LearningSupervisor, SupervisorSettings};
use crate::limits::InputLimits;
use crate::model::FirstOrderChannel;
use crate::plant::{Population, SimulationOptions};

/// What `cohort` runs.
#[derive(Debug, Clone, PartialEq)]
pub struct CohortOptions {
    /// Members, drawn from the seeds `seed .. seed + patients`.
    pub patients: usize,
    /// First member seed.
    pub seed: u64,
    /// Cycles per run.
    pub cycles: usize,
    /// Range of the alpha -> M gain factor relative to the model's -11.45 Nm/deg, drawn
    /// log-uniformly per member from its seed.
    pub gain: RangeInclusive<f64>,
    /// With each member's session disturbances (force drift, fatigue, voluntary variation,
    /// foot repositioning); `false`: measurement noise and trial-to-trial variation only
    /// ([`SimulationOptions::default`] with the session's seed).
    pub disturbances: bool,
    /// The supervisor of the supervised runs.
    pub supervisor: SupervisorSettings,
    /// Only these laws (`None`: every law of the study).
    pub laws: Option<Vec<LawName>>,
    /// A new patient's first cycles: calibration before loading, measured force.
    pub new_patient: NewPatientOptions,
}

/// How the cohort's members start ([`super::NewPatient`] without the member's light push).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct NewPatientOptions {
    /// Each member runs the calibration cycle at their own light push first.
    pub calibrate: bool,
    /// The robot reports the measured plate force (the force-scheduled model).
    pub measured_force: bool,
}

impl Default for CohortOptions {
    /// 100 members from seed 0, 15 cycles, gain factors 0.5x-3x, with disturbances, the
    /// default supervisor.
    fn default() -> Self {
        Self {
            patients: 100,
            seed: 0,
            cycles: 15,
            gain: 0.5..=3.0,
            disturbances: true,
            supervisor: SupervisorSettings::default(),
            laws: None,
            new_patient: NewPatientOptions::default(),
        }
    }
}

/// One law on one member.
#[derive(Debug, Clone, PartialEq)]
pub struct CohortRun {
    /// Member seed.
    pub member: u64,
    /// The member's gain factor.
    pub gain_factor: f64,
    /// The law.
    pub law: LawName,
    /// Wrapped in the [`LearningSupervisor`].
    pub supervised: bool,
    /// Max abs M of cycle 1 [Nm].
    pub first_max_abs_m: f64,
    /// Largest max abs M over the cycles, relative to cycle 1's.
    pub worst_ratio: f64,
    /// First cycle (1-based) with max abs M < 1 Nm.
    pub cycles_to_moment: Option<usize>,
    /// Max abs M of the last cycle [Nm].
    pub last_max_abs_m: f64,
    /// The tilt sat at a limit (max |alpha| within 1e-6 deg of it) in three consecutive
    /// cycles with alternating signs (sign of alpha at its largest |alpha|).
    pub limit_oscillation: bool,
    /// Steady-state RMSE of M [Nm]: the mean over cycles 21-30 (over the last third of the
    /// cycles in a shorter run).
    pub steady_rmse_m: f64,
    /// Diverged: the last cycle's max abs M above cycle 1's (learning left the knee worse off
    /// than the first, unlearned cycle).
    pub diverged: bool,
    /// Supervisor interventions: back-offs in the run (0 for a plain run).
    pub interventions: usize,
    /// Cycles whose input broke the limits (9d), (9e) (must be 0).
    pub limit_violations: usize,
    /// The member's mean plate force [N].
    pub force: f64,
    /// Max abs M of every loaded cycle [Nm], from cycle 1.
    pub peaks: Vec<f64>,
    /// Loaded cycles whose max abs M exceeded the moment alarm ([`MOMENT_ALARM`]).
    pub cycles_above_alarm: usize,
    /// The calibration cycle's max abs M [Nm], if one ran.
    pub calibration_max_abs_m: Option<f64>,
    /// The calibration fit's `R^2` and RMS residual [Nm], if it identified a model.
    pub calibration_fit: Option<(f64, f64)>,
}

/// The station's default moment alarm threshold [Nm].
pub const MOMENT_ALARM: f64 = 40.0;

/// The cycles (0-based range) the steady state is judged over: 21-30 of a 30-cycle run, the
/// last third of a shorter one, the ten after cycle 20 of a longer one.
fn steady_window(cycles: usize) -> std::ops::Range<usize> {
    if cycles >= 30 {
        20..30
    } else {
        cycles - cycles.div_ceil(3)..cycles
    }
}

/// Whether alpha sits at a tilt limit with alternating sign in three consecutive cycles.
fn limit_oscillation(run: &[SimCycle], limits: &InputLimits) -> bool {
    let Some(alpha) = limits.channels().first() else {
        return false;
    };
    let side: Vec<Option<f64>> = run
        .iter()
        .map(|c| {
            let (mut peak, mut at) = (0.0_f64, 0.0_f64);
            for &a in c.input.iter().step_by(2) {
                if a.abs() > peak.abs() {
                    (peak, at) = (a, a);
                }
            }
            let at_limit = at >= alpha.max - 1e-6 || at <= alpha.min + 1e-6;
            (at_limit && peak != 0.0).then(|| peak.signum())
        })
        .collect();
    side.windows(3).any(|w| match (w[0], w[1], w[2]) {
        (Some(a), Some(b), Some(c)) => a != b && b != c,
        _ => false,
    })
}

/// The gain factor of member `seed`: log-uniform in `range`, from the seed alone.
pub fn gain_factor(seed: u64, range: &RangeInclusive<f64>) -> f64 {
    let (lo, hi) = (range.start().ln(), range.end().ln());
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15);
    if hi > lo {
        rng.random_range(lo..=hi).exp()
    } else {
        lo.exp()
    }
}

/// Runs every law of the study on every member, plain and supervised; a member whose gain
/// cannot be reached is skipped. `progress(done, total)` is called after each run.
pub fn cohort(
    opts: &CohortOptions,
    mut progress: impl FnMut(usize, usize),
) -> Result<Vec<CohortRun>, LawError> {
    let population = Population::default();
    let model = FirstOrderChannel::PAPER_MOMENT.gain;
    let limits = InputLimits::paper();
    let cycles = opts.cycles.max(1);
    let laws: Vec<_> = study_laws()
        .into_iter()
        .filter(|(name, _)| opts.laws.as_ref().map_or(true, |l| l.contains(name)))
        .collect();
    let total = opts.patients * laws.len() * 2;
    let mut out = Vec::new();
    for (i, member) in (opts.seed..opts.seed + opts.patients as u64).enumerate() {
        let factor = gain_factor(member, &opts.gain);
        let Some(m) = population.member_with_gain(member, factor, model) else {
            progress((i + 1) * laws.len() * 2, total);
            continue;
        };
        let session = if opts.disturbances {
            m.session
        } else {
            SimulationOptions {
                seed: m.session.seed,
                ..SimulationOptions::default()
            }
        };
        let new = NewPatient {
            calibrate: opts.new_patient.calibrate,
            measured_force: opts.new_patient.measured_force,
            light_force: light_force(member),
        };
        for (k, (name, law)) in laws.iter().enumerate() {
            for supervised in [false, true] {
                let law_impl: Box<dyn crate::law::LearningLaw> = if supervised {
                    let mut settings = opts.supervisor.clone();
                    if new.measured_force {
                        settings.prior_gain = SupervisorSettings::force_scheduled().prior_gain;
                    }
                    Box::new(LearningSupervisor::new(law.build(), settings))
                } else {
                    law.build()
                };
                let result = simulate_new_patient(law_impl, &m.params, cycles, session, new)?;
                let run = &result.cycles;
                let peaks: Vec<f64> = run.iter().map(|c| c.figures.max_abs_m).collect();
                let first = peaks[0];
                let steady = &run[steady_window(run.len())];
                let last = peaks[peaks.len() - 1];
                out.push(CohortRun {
                    member,
                    gain_factor: factor,
                    law: *name,
                    supervised,
                    first_max_abs_m: first,
                    worst_ratio: peaks.iter().fold(0.0_f64, |a, &p| a.max(p)) / first.max(1e-9),
                    cycles_to_moment: run
                        .iter()
                        .find(|c| c.figures.max_abs_m < 1.0)
                        .map(|c| c.cycle),
                    last_max_abs_m: last,
                    limit_oscillation: limit_oscillation(run, &limits),
                    steady_rmse_m: steady.iter().map(|c| c.figures.rmse_m).sum::<f64>()
                        / steady.len() as f64,
                    diverged: last > first,
                    interventions: result.backoffs,
                    limit_violations: run
                        .iter()
                        .chain(result.calibration_cycle.iter())
                        .filter(|c| limits.check(&c.input).is_err())
                        .count(),
                    force: m.params.force,
                    cycles_above_alarm: peaks.iter().filter(|&&p| p > MOMENT_ALARM).count(),
                    peaks,
                    calibration_max_abs_m: result
                        .calibration_cycle
                        .as_ref()
                        .map(|c| c.figures.max_abs_m),
                    calibration_fit: result
                        .calibration
                        .and_then(|f| f.ok())
                        .map(|c| (c.r_squared, c.rms_residual)),
                });
                progress(
                    i * laws.len() * 2 + 2 * k + usize::from(supervised) + 1,
                    total,
                );
            }
        }
    }
    Ok(out)
}

/// The runs of one law and variant.
fn runs_of(runs: &[CohortRun], law: LawName, supervised: bool) -> Vec<&CohortRun> {
    runs.iter()
        .filter(|r| r.law == law && r.supervised == supervised)
        .collect()
}

/// The median of a list of cycle numbers (`None` when empty; the lower middle of an even list).
fn median(mut v: Vec<usize>) -> Option<usize> {
    v.sort_unstable();
    v.get(v.len().saturating_sub(1) / 2).copied()
}

/// One row per run as CSV.
pub fn cohort_csv(runs: &[CohortRun]) -> String {
    let mut s = String::from(
        "member,gain_factor,law,supervised,first_max_abs_m,worst_ratio,cycles_to_moment_criterion,last_max_abs_m,limit_oscillation,steady_rmse_m,diverged,interventions,limit_violations\n",
    );
    for r in runs {
        let crit = r
            .cycles_to_moment
            .map_or("never".to_string(), |c| c.to_string());
        let _ = writeln!(
            s,
            "{},{:.3},{},{},{:.3},{:.3},{crit},{:.3},{},{:.4},{},{},{}",
            r.member,
            r.gain_factor,
            r.law,
            r.supervised,
            r.first_max_abs_m,
            r.worst_ratio,
            r.last_max_abs_m,
            r.limit_oscillation,
            r.steady_rmse_m,
            r.diverged,
            r.interventions,
            r.limit_violations
        );
    }
    s
}

/// Per law, plain and supervised: members, members meeting the moment criterion (max abs
/// M < 1 Nm), the median cycle of meeting it among those, members meeting it within 2 cycles,
/// members whose max abs M rose above 1.1x cycle 1's at some cycle, the largest ratio to cycle
/// 1, members with a limit oscillation, the mean steady-state RMSE of M, divergences (last
/// cycle above cycle 1), supervisor interventions (back-offs, summed) and limit violations
/// (cycles, summed).
pub fn cohort_summary(runs: &[CohortRun]) -> String {
    let mut s = String::from(
        "law        variant     members  met_criterion  median_cycles  within_2  above_1.1x_cycle1  worst_ratio  limit_oscillation  steady_rmse_m  diverged  interventions  limit_violations\n",
    );
    for name in LawName::ALL {
        for supervised in [false, true] {
            let rs = runs_of(runs, name, supervised);
            if rs.is_empty() {
                continue;
            }
            let met: Vec<usize> = rs.iter().filter_map(|r| r.cycles_to_moment).collect();
            let within_2 = met.iter().filter(|&&c| c <= 2).count();
            let above = rs.iter().filter(|r| r.worst_ratio > 1.1).count();
            let worst = rs.iter().fold(0.0_f64, |a, r| a.max(r.worst_ratio));
            let oscillating = rs.iter().filter(|r| r.limit_oscillation).count();
            let steady = rs.iter().map(|r| r.steady_rmse_m).sum::<f64>() / rs.len() as f64;
            let diverged = rs.iter().filter(|r| r.diverged).count();
            let interventions: usize = rs.iter().map(|r| r.interventions).sum();
            let violations: usize = rs.iter().map(|r| r.limit_violations).sum();
            let _ = writeln!(
                s,
                "{:<10} {:<10} {:>8} {:>14} {:>14} {:>9} {:>18} {:>12.2} {:>18} {:>14.4} {:>9} {:>14} {:>17}",
                name.as_str(),
                if supervised { "supervised" } else { "plain" },
                rs.len(),
                met.len(),
                median(met).map_or("-".to_string(), |m| m.to_string()),
                within_2,
                above,
                worst,
                oscillating,
                steady,
                diverged,
                interventions,
                violations
            );
        }
    }
    s
}

/// The force bands of [`first_cycles_summary`] [N].
pub const FORCE_BANDS: [(f64, f64); 3] = [(500.0, 1000.0), (1000.0, 2000.0), (2000.0, 3000.0)];

/// Share of `n` in `of` [%].
fn percent(n: usize, of: usize) -> f64 {
    100.0 * n as f64 / of.max(1) as f64
}

/// A new patient's first loaded cycles, per law and variant, and for the supervised runs per
/// force band: members, members with a loaded cycle above the moment alarm, the first loaded
/// cycle's median max abs M and the share at most 3 Nm, the shares below 1 Nm by the second
/// and by the third loaded cycle, divergences (last cycle above the first), those whose last
/// cycle is also above the 1 Nm criterion, the median last cycle, the mean steady-state RMSE
/// of M, and how many
/// calibrations identified a model (of those run) with their median `R^2`.
pub fn first_cycles_summary(runs: &[CohortRun]) -> String {
    let mut s = String::from(
        "law        variant     force_band_n  members  above_alarm  first_median_nm  first<=3nm_%  below_1nm_by_2_%  below_1nm_by_3_%  diverged  diverged_above_1nm  last_median_nm  steady_rmse_m  calibrated  median_r2\n",
    );
    let by = |rs: &[&CohortRun], c: usize| {
        rs.iter()
            .filter(|r| r.peaks.iter().take(c).any(|&p| p < 1.0))
            .count()
    };
    let mut row = |name: LawName, supervised: bool, band: &str, rs: &[&CohortRun]| {
        if rs.is_empty() {
            return;
        }
        let n = rs.len();
        let mut firsts: Vec<f64> = rs.iter().map(|r| r.first_max_abs_m).collect();
        firsts.sort_by(f64::total_cmp);
        let mut lasts: Vec<f64> = rs.iter().map(|r| r.last_max_abs_m).collect();
        lasts.sort_by(f64::total_cmp);
        let mut r2: Vec<f64> = rs
            .iter()
            .filter_map(|r| r.calibration_fit.map(|f| f.0))
            .collect();
        r2.sort_by(f64::total_cmp);
        let ran = rs
            .iter()
            .filter(|r| r.calibration_max_abs_m.is_some())
            .count();
        let _ = writeln!(
            s,
            "{:<10} {:<10} {:>13} {:>8} {:>12} {:>16.2} {:>13.0} {:>17.0} {:>17.0} {:>9} {:>19} {:>15.2} {:>14.4} {:>11} {:>10}",
            name.as_str(),
            if supervised { "supervised" } else { "plain" },
            band,
            n,
            rs.iter().filter(|r| r.cycles_above_alarm > 0).count(),
            firsts[(n - 1) / 2],
            percent(rs.iter().filter(|r| r.first_max_abs_m <= 3.0).count(), n),
            percent(by(rs, 2), n),
            percent(by(rs, 3), n),
            rs.iter().filter(|r| r.diverged).count(),
            rs.iter()
                .filter(|r| r.last_max_abs_m > r.first_max_abs_m.max(1.0))
                .count(),
            lasts[(n - 1) / 2],
            rs.iter().map(|r| r.steady_rmse_m).sum::<f64>() / n as f64,
            format!("{}/{ran}", r2.len()),
            if r2.is_empty() { "-".to_string() } else { format!("{:.3}", r2[(r2.len() - 1) / 2]) },
        );
    };
    for name in LawName::ALL {
        for supervised in [false, true] {
            let rs = runs_of(runs, name, supervised);
            row(name, supervised, "all", &rs);
            if supervised {
                for (lo, hi) in FORCE_BANDS {
                    let band: Vec<&CohortRun> = rs
                        .iter()
                        .copied()
                        .filter(|r| r.force >= lo && (r.force < hi || hi >= 3000.0))
                        .collect();
                    row(name, supervised, &format!("{lo:.0}-{hi:.0}"), &band);
                }
            }
        }
    }
    s
}

/// `cohort.svg`: per law, the share of members [%] that met the moment criterion (max abs
/// M < 1 Nm) by each cycle (the distribution of cycles to the criterion, as a cumulative
/// curve), plain and supervised.
pub fn cohort_svg(runs: &[CohortRun], cycles: usize, path: &std::path::Path) -> PlotResult {
    use plotters::prelude::*;
    let root = SVGBackend::new(path, (1100, 900)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(
        "Cohort: members meeting max |M| < 1 Nm by cycle",
        ("sans-serif", 22),
    )?;
    let cycles = cycles.max(2);
    for (panel, name) in root.split_evenly((3, 2)).iter().zip(LawName::ALL) {
        let lines: Vec<Line> = [false, true]
            .into_iter()
            .enumerate()
            .map(|(i, supervised)| {
                let rs: Vec<&CohortRun> = runs
                    .iter()
                    .filter(|r| r.law == name && r.supervised == supervised)
                    .collect();
                let share = |k: usize| {
                    let met = rs
                        .iter()
                        .filter(|r| r.cycles_to_moment.is_some_and(|c| c <= k));
                    100.0 * met.count() as f64 / rs.len().max(1) as f64
                };
                let label = if supervised { "supervised" } else { "plain" };
                Line::nth(
                    i,
                    label.into(),
                    (1..=cycles).map(|k| (k as f64, share(k))).collect(),
                )
            })
            .collect();
        let axes = Axes {
            x_desc: "cycle",
            y_desc: "members met [%]",
            x: 1.0..cycles as f64,
            integer_x: true,
        };
        line_panel(panel, name.label(), axes, 0.0..105.0, lines)?;
    }
    root.present()?;
    Ok(())
}
