//! A leg-press patient: seated, hip fixed, thigh and shank as rigid segments, the foot on the
//! plate held by the robot. Physically grounded (geometry and statics), not a copy of G.
//!
//! Sagittal plane (knee flexion). The plate position y moves the plate along the press axis
//! toward the hip, so the hip-to-plate distance is `d = d0 - y`. The ankle sits `h` above the
//! plate, so the hip-to-ankle distance is `D = d - h`, and the law of cosines gives the knee
//! flexion `phi` from `D^2 = L1^2 + L2^2 + 2 L1 L2 cos(phi)`. Theta = -phi (flexion negative,
//! the paper's sign: the reference runs -70 -> -20 -> -70 deg).
//!
//! Frontal plane (adduction moment). The plate force F = 1000 N acts orthogonally to the plate
//! at the centre of pressure (fixed on the foot), along the press axis when alpha = 0. The
//! external knee adduction moment is F times the frontal-plane distance of the knee centre from
//! the force line:
//! - the knee's alignment offset `e_align(phi) = e0 + e1 cos(phi) + s_ft sin(delta)`: a small
//!   medial offset of the centre of pressure (toe-out; its lever at the knee grows as the knee
//!   extends) and the femoral-tibial angulation `delta` (varus +10 deg, normal 0, valgus
//!   -10 deg, paper Sect. 3.1), which moves the load toward one condyle by `s_ft sin(delta)`;
//! - tilting the plate by alpha turns the force line about the centre of pressure, moving it at
//!   the knee by `l_kc sin(alpha)` (`l_kc` = knee-to-centre-of-pressure distance along the leg,
//!   shank plus foot), and shifts the centre of pressure itself by `r_tilt sin(alpha)` because
//!   the robot turns the plate about its tilt axis `r_tilt` behind the plate surface.
//!
//! `M = F (e_align(phi) - (l_kc + r_tilt) sin(alpha))`, positive = adduction. Tissue compliance
//! and the measurement pipeline are first-order lags: 0.1 s on M, 0.01 s on Theta (the paper's
//! identified time constants).

use nalgebra::DVector;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::OperatingPoint;

/// Knee angle of the step-response operating point [deg].
pub const OPERATING_THETA: f64 = -30.0;

/// Parameters of a patient, each with its physical meaning.
#[derive(Debug, Clone, PartialEq)]
pub struct LegParameters {
    /// Thigh length, hip to knee centre [m].
    pub thigh: f64,
    /// Shank length, knee centre to ankle [m].
    pub shank: f64,
    /// Ankle height above the plate surface along the press axis [m].
    pub ankle_height: f64,
    /// Hip-to-plate distance at y = 0 [m]: `d = d0 - y`.
    pub d0: f64,
    /// Plate force orthogonal to the plate [N].
    pub force: f64,
    /// Constant part of the normal knee's frontal offset [m].
    pub e0: f64,
    /// Flexion-dependent part of the frontal offset, times cos(flexion) [m].
    pub e1: f64,
    /// Condylar lever of the femoral-tibial angulation [m] (half the tibial plateau width).
    pub s_ft: f64,
    /// Femoral-tibial angle deviation from normal [deg]: varus +10, normal 0, valgus -10.
    pub delta_deg: f64,
    /// Knee to centre-of-pressure distance along the leg (shank plus foot) [m].
    pub l_kc: f64,
    /// Distance of the robot's tilt axis behind the plate surface [m].
    pub r_tilt: f64,
    /// Time constant of the moment (tissue and pipeline) [s].
    pub tau_m: f64,
    /// Time constant of the flexion measurement [s].
    pub tau_theta: f64,
}

impl LegParameters {
    /// The calibrated patient of a knee type (values in `docs/reproduction.md`).
    pub fn of(knee: KneeType) -> Self {
        let delta_deg = match knee {
            KneeType::Varus => 10.0,
            KneeType::Normal => 0.0,
            KneeType::Valgus => -10.0,
        };
        let mut p = Self {
            thigh: 0.368,
            shank: 0.368,
            ankle_height: 0.14,
            d0: 0.0,
            force: 1000.0,
            e0: 0.00305,
            e1: 0.00569,
            s_ft: 0.10,
            delta_deg,
            l_kc: 0.508,
            r_tilt: 0.148,
            tau_m: 0.1,
            tau_theta: 0.01,
        };
        // y = 0.8 m (the outer limit) puts the knee at 70 deg flexion, the reference's start
        p.d0 = 0.8 + p.distance_at(70.0);
        p
    }

    /// Hip-to-plate distance [m] at a knee flexion [deg].
    pub fn distance_at(&self, flexion_deg: f64) -> f64 {
        let (l1, l2) = (self.thigh, self.shank);
        let c = flexion_deg.to_radians().cos();
        (l1 * l1 + l2 * l2 + 2.0 * l1 * l2 * c).sqrt() + self.ankle_height
    }

    /// The operating point of this patient's step-response experiments: 30 deg flexion
    /// (Theta = -30 deg), where the normal knee's flexion gain is the paper's -600 deg/m.
    pub fn operating_point(&self) -> OperatingPoint {
        OperatingPoint {
            y_op: self.y_for_theta(OPERATING_THETA),
            theta_op: OPERATING_THETA,
        }
    }

    /// Plate position [m] that gives a knee angle Theta [deg] (Theta = -flexion).
    pub fn y_for_theta(&self, theta_deg: f64) -> f64 {
        self.d0 - self.distance_at(-theta_deg)
    }

    /// Static knee angle Theta [deg] at plate position y [m]; `None` outside the reachable
    /// range (leg fully extended or folded).
    pub fn theta(&self, y: f64) -> Option<f64> {
        let (l1, l2) = (self.thigh, self.shank);
        let big_d = self.d0 - y - self.ankle_height;
        let c = (big_d * big_d - l1 * l1 - l2 * l2) / (2.0 * l1 * l2);
        if !(-1.0..=1.0).contains(&c) {
            return None;
        }
        Some(-c.acos().to_degrees())
    }

    /// Static external knee adduction moment [Nm] at knee angle Theta [deg] and tilt alpha [deg].
    pub fn moment(&self, theta_deg: f64, alpha_deg: f64) -> f64 {
        let flexion = (-theta_deg).to_radians();
        let e_align =
            self.e0 + self.e1 * flexion.cos() + self.s_ft * self.delta_deg.to_radians().sin();
        self.force * (e_align - (self.l_kc + self.r_tilt) * alpha_deg.to_radians().sin())
    }
}

/// Options of a simulated session.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimulationOptions {
    /// Standard deviation of the measurement noise on M [Nm] and Theta [deg].
    pub noise: [f64; 2],
    /// Relative trial-to-trial variation of the frontal offset and the segment lengths
    /// (standard deviation, drawn once per cycle).
    pub variation: f64,
    /// Fatigue: growth of the frontal offset per cycle [m/cycle].
    pub drift: f64,
    /// Seed of every random draw.
    pub seed: u64,
}

impl Default for SimulationOptions {
    /// Noise 0.05 Nm and 0.1 deg, 0.1 % trial-to-trial variation (about 1.4 mm of leg length:
    /// near full extension that alone moves the knee by 1.3 deg), no drift, seed 0.
    fn default() -> Self {
        Self {
            noise: [0.05, 0.1],
            variation: 0.001,
            drift: 0.0,
            seed: 0,
        }
    }
}

impl SimulationOptions {
    /// No noise, variation or drift.
    pub fn exact() -> Self {
        Self {
            noise: [0.0, 0.0],
            variation: 0.0,
            drift: 0.0,
            seed: 0,
        }
    }
}

/// A patient on the leg press, cycle after cycle.
#[derive(Debug, Clone)]
pub struct LegPressPatient {
    /// Nominal parameters.
    pub params: LegParameters,
    options: SimulationOptions,
    rng: ChaCha8Rng,
    cycle: u64,
    ts: f64,
}

impl LegPressPatient {
    /// A patient of a knee type sampled every `ts` seconds.
    pub fn new(knee: KneeType, ts: f64, options: SimulationOptions) -> Self {
        Self {
            params: LegParameters::of(knee),
            rng: ChaCha8Rng::seed_from_u64(options.seed),
            options,
            cycle: 0,
            ts,
        }
    }

    fn draw(&mut self, sd: f64) -> f64 {
        if sd <= 0.0 {
            return 0.0;
        }
        Normal::new(0.0, sd).map_or(0.0, |n| n.sample(&mut self.rng))
    }

    /// Runs one cycle of lifted input `[alpha(0), y(0), ...]`; returns `[M(0), Theta(0), ...]`.
    /// The cycle starts settled at its first sample (the robot holds the plate there before).
    pub fn run(&mut self, input: &DVector<f64>) -> DVector<f64> {
        let mut p = self.params.clone();
        let v = self.options.variation;
        let scale = 1.0 + self.draw(v);
        p.e0 = p.e0 * scale + self.options.drift * self.cycle as f64;
        p.e1 *= scale;
        let s_len = 1.0 + self.draw(v);
        p.thigh *= s_len;
        p.shank *= s_len;
        self.cycle += 1;
        let n1 = input.len() / 2;
        let am = (-self.ts / p.tau_m).exp();
        let at = (-self.ts / p.tau_theta).exp();
        let static_of = |alpha: f64, y: f64| -> (f64, f64) {
            let theta = p.theta(y).unwrap_or(if y > 0.7 { -180.0 } else { 0.0 });
            (p.moment(theta, alpha), theta)
        };
        let (mut m, mut th) = static_of(input[0], input[1]);
        let mut out = DVector::zeros(2 * n1);
        for k in 0..n1 {
            if k > 0 {
                let (ms, ts) = static_of(input[2 * (k - 1)], input[2 * (k - 1) + 1]);
                m = am * m + (1.0 - am) * ms;
                th = at * th + (1.0 - at) * ts;
            }
            out[2 * k] = m + self.draw(self.options.noise[0]);
            out[2 * k + 1] = th + self.draw(self.options.noise[1]);
        }
        out
    }
}

/// Knee alignment of a simulated patient.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KneeType {
    /// Varus (bow-legged): larger adduction moment.
    Varus,
    /// Normal alignment.
    Normal,
    /// Valgus (knock-kneed): the moment changes sign.
    Valgus,
}

impl KneeType {
    /// Parses `varus`, `normal` or `valgus`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "varus" => Some(Self::Varus),
            "normal" => Some(Self::Normal),
            "valgus" => Some(Self::Valgus),
            _ => None,
        }
    }
}
