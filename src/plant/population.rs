//! A seeded population of leg-press patients around the OpenSim-calibrated leg.
//!
//! A member is drawn from its seed alone ([`Population::member`]), or with a prescribed
//! alpha -> M gain relative to a model ([`Population::member_with_gain`]: the plate force is set
//! to reach it), so a study can cover e.g. 0.5x-3x the model's gain. Every range and its source
//! is in `docs/reproduction.md`; the paper's three knees are members too
//! ([`Population::named`]).

use std::ops::RangeInclusive;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::leg::{opensim_lever, NAMED_LAXITY};
use super::{KneeType, LegParameters, Repositioning, SimulationOptions};

/// One simulated patient: parameters and the behaviour of their session.
#[derive(Debug, Clone, PartialEq)]
pub struct Member {
    /// The seed the member was drawn from (`None` for a named knee).
    pub seed: Option<u64>,
    /// Body and knee.
    pub params: LegParameters,
    /// Noise, force drift, fatigue, voluntary variation and foot repositioning of the session,
    /// with the session's own seed.
    pub session: SimulationOptions,
}

/// The ranges members are drawn from (uniform unless stated).
#[derive(Debug, Clone, PartialEq)]
pub struct Population {
    /// Body size factor on thigh, shank, ankle height, tilt lever and the condylar lever `s_ft`
    /// (every length of the leg scales with the body).
    pub size: RangeInclusive<f64>,
    /// Mean plate force [N], drawn log-uniformly.
    pub force: RangeInclusive<f64>,
    /// Standard deviation of the femoral-tibial deviation [deg] (normal, mean 0) ...
    pub alignment_sd: f64,
    /// ... clipped to +-this [deg].
    pub alignment_max: f64,
    /// Factor on the OpenSim baseline offsets e0, e1 (foot placement, toe-out).
    pub baseline: RangeInclusive<f64>,
    /// Factor on the laxity a knee of its alignment has (`NAMED_LAXITY` per 10 deg).
    pub laxity: RangeInclusive<f64>,
    /// Factor on the moment's time constant 0.1 s.
    pub tau: RangeInclusive<f64>,
    /// Session: force random walk (sd of the log per cycle).
    pub force_walk: RangeInclusive<f64>,
    /// Session: fatigue, fraction of force lost per cycle.
    pub fatigue: RangeInclusive<f64>,
    /// Session: voluntary force variation within a cycle (relative sd).
    pub voluntary: RangeInclusive<f64>,
    /// Session: probability of a foot repositioning per cycle.
    pub repositioning: RangeInclusive<f64>,
    /// Session: sd of the centre-of-pressure shift of a repositioning [m].
    pub repositioning_shift: f64,
}

impl Default for Population {
    /// The project's population (sources in `docs/reproduction.md`).
    fn default() -> Self {
        Self {
            size: 0.9..=1.1,
            force: 500.0..=3000.0,
            alignment_sd: 5.0,
            alignment_max: 10.0,
            baseline: 0.5..=1.5,
            laxity: 0.5..=1.5,
            tau: 0.8..=1.2,
            force_walk: 0.0..=0.03,
            fatigue: 0.0..=0.01,
            voluntary: 0.02..=0.08,
            repositioning: 0.0..=0.1,
            repositioning_shift: 0.003,
        }
    }
}

fn uniform(rng: &mut ChaCha8Rng, r: &RangeInclusive<f64>) -> f64 {
    let (lo, hi) = (*r.start(), *r.end());
    if hi > lo {
        rng.random_range(lo..=hi)
    } else {
        lo
    }
}

impl Population {
    /// A named knee of the paper at 1000 N with the default session options (noise and
    /// trial-to-trial variation only), seed `seed`.
    pub fn named(knee: KneeType, seed: u64) -> Member {
        Member {
            seed: None,
            params: LegParameters::of(knee),
            session: SimulationOptions {
                seed,
                ..SimulationOptions::default()
            },
        }
    }

    /// The member drawn from `seed`: the same seed always gives the same member.
    pub fn member(&self, seed: u64) -> Member {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let size = uniform(&mut rng, &self.size);
        let (flo, fhi) = (self.force.start().ln(), self.force.end().ln());
        let force = if fhi > flo {
            rng.random_range(flo..=fhi).exp()
        } else {
            flo.exp()
        };
        let delta = Normal::new(0.0, self.alignment_sd.max(0.0))
            .map_or(0.0, |n| n.sample(&mut rng))
            .clamp(-self.alignment_max, self.alignment_max);
        let baseline = uniform(&mut rng, &self.baseline);
        let laxity = uniform(&mut rng, &self.laxity);
        let tau = uniform(&mut rng, &self.tau);
        let mut params = LegParameters::of(KneeType::Normal);
        params.thigh *= size;
        params.shank *= size;
        params.ankle_height *= size;
        params.lever = opensim_lever() * size;
        params.s_ft *= size;
        params.force = force;
        params.e0 *= baseline;
        params.e1 *= baseline;
        params.delta_deg = delta;
        params.laxity = NAMED_LAXITY * delta.abs() / 10.0 * laxity;
        params.tau_m *= tau;
        params.place_plate();
        let session = SimulationOptions {
            force_walk: uniform(&mut rng, &self.force_walk),
            fatigue: uniform(&mut rng, &self.fatigue),
            voluntary: uniform(&mut rng, &self.voluntary),
            repositioning: Repositioning {
                probability: uniform(&mut rng, &self.repositioning),
                shift: self.repositioning_shift,
            },
            seed: rng.random(),
            ..SimulationOptions::default()
        };
        Member {
            seed: Some(seed),
            params,
            session,
        }
    }

    /// The member of `seed` pushing the force at which its alpha -> M gain at the operating
    /// point (30 deg flexion) is `factor` times `model_gain` [Nm/deg]
    /// ([`LegParameters::force_for_gain`]); `None` when no force reaches it.
    pub fn member_with_gain(&self, seed: u64, factor: f64, model_gain: f64) -> Option<Member> {
        let mut m = self.member(seed);
        m.params.force = m.params.force_for_gain(factor, model_gain)?;
        Some(m)
    }
}

/// The light push of member `seed` during calibration [N]: a therapist asks for about
/// 300 N; members push `300 exp(N(0, 0.3^2))` N, clamped to 150-600 N (drawn from the seed
/// alone; within the cycle their own voluntary variation applies).
pub fn light_force(seed: u64) -> f64 {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x11a7_f0ce_0000_0002);
    let z: f64 = rand_distr::Distribution::sample(&rand_distr::StandardNormal, &mut rng);
    (300.0 * (0.3 * z).exp()).clamp(150.0, 600.0)
}
