//! A cohort study: every law on members of the population, each with a seeded alpha -> M gain
//! factor relative to the model, and the figures a learning supervisor is judged by.

use std::fmt::Write as _;
use std::ops::RangeInclusive;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::reproduce::study_laws;
use super::simulate::simulate_patient;
use crate::law::{LawError, LawName};
use crate::model::FirstOrderChannel;
use crate::plant::Population;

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
}

impl Default for CohortOptions {
    /// 100 members from seed 0, 15 cycles, gain factors 0.5x-3x.
    fn default() -> Self {
        Self {
            patients: 100,
            seed: 0,
            cycles: 15,
            gain: 0.5..=3.0,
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
    /// Max abs M of cycle 1 [Nm].
    pub first_max_abs_m: f64,
    /// Largest max abs M over the cycles, relative to cycle 1's.
    pub worst_ratio: f64,
    /// First cycle (1-based) with max abs M < 1 Nm.
    pub cycles_to_moment: Option<usize>,
    /// Max abs M of the last cycle [Nm].
    pub last_max_abs_m: f64,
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

/// Runs every law of the study on every member (with its session's disturbances); a member
/// whose gain cannot be reached is skipped.
pub fn cohort(opts: &CohortOptions) -> Result<Vec<CohortRun>, LawError> {
    let population = Population::default();
    let model = FirstOrderChannel::PAPER_MOMENT.gain;
    let mut out = Vec::new();
    for member in opts.seed..opts.seed + opts.patients as u64 {
        let factor = gain_factor(member, &opts.gain);
        let Some(m) = population.member_with_gain(member, factor, model) else {
            continue;
        };
        for (name, law) in study_laws() {
            let run = simulate_patient(&law, &m.params, opts.cycles.max(1), m.session)?;
            let peaks: Vec<f64> = run.iter().map(|c| c.figures.max_abs_m).collect();
            let first = peaks[0];
            out.push(CohortRun {
                member,
                gain_factor: factor,
                law: name,
                first_max_abs_m: first,
                worst_ratio: peaks.iter().fold(0.0_f64, |a, &p| a.max(p)) / first.max(1e-9),
                cycles_to_moment: run
                    .iter()
                    .find(|c| c.figures.max_abs_m < 1.0)
                    .map(|c| c.cycle),
                last_max_abs_m: peaks[peaks.len() - 1],
            });
        }
    }
    Ok(out)
}

/// One row per run as CSV.
pub fn cohort_csv(runs: &[CohortRun]) -> String {
    let mut s = String::from(
        "member,gain_factor,law,first_max_abs_m,worst_ratio,cycles_to_moment_criterion,last_max_abs_m\n",
    );
    for r in runs {
        let crit = r
            .cycles_to_moment
            .map_or("never".to_string(), |c| c.to_string());
        let _ = writeln!(
            s,
            "{},{:.3},{},{:.3},{:.3},{crit},{:.3}",
            r.member, r.gain_factor, r.law, r.first_max_abs_m, r.worst_ratio, r.last_max_abs_m
        );
    }
    s
}

/// Per law: members, members meeting the moment criterion, members whose max abs M rose above
/// 1.1x cycle 1's at some cycle, the largest such ratio, and members whose last cycle is above
/// cycle 1's.
pub fn cohort_summary(runs: &[CohortRun]) -> String {
    let mut s = String::from(
        "law        members  met_criterion  above_1.1x_cycle1  worst_ratio  last_above_first\n",
    );
    for name in LawName::ALL {
        let rs: Vec<&CohortRun> = runs.iter().filter(|r| r.law == name).collect();
        let met = rs.iter().filter(|r| r.cycles_to_moment.is_some()).count();
        let above = rs.iter().filter(|r| r.worst_ratio > 1.1).count();
        let worst = rs.iter().fold(0.0_f64, |a, r| a.max(r.worst_ratio));
        let last = rs
            .iter()
            .filter(|r| r.last_max_abs_m > r.first_max_abs_m)
            .count();
        let _ = writeln!(
            s,
            "{:<10} {:>7} {:>14} {:>18} {:>12.2} {:>17}",
            name.as_str(),
            rs.len(),
            met,
            above,
            worst,
            last
        );
    }
    s
}
