//! A leg-press patient: seated, hip fixed, thigh and shank as rigid segments, the foot on the
//! plate held by the robot. Physically grounded (geometry and statics), not a copy of G; every
//! parameter, its value and its source is in `docs/reproduction.md`.
//!
//! Sagittal plane (knee flexion). The plate position y moves the plate along the press axis
//! toward the hip, so the hip-to-plate distance is `d = d0 - y`. The ankle sits `h` above the
//! plate, so the hip-to-ankle distance is `D = d - h`, and the law of cosines gives the knee
//! flexion `phi` from `D^2 = L1^2 + L2^2 + 2 L1 L2 cos(phi)`. Theta = -phi (flexion negative,
//! the paper's sign: the reference runs -70 -> -20 -> -70 deg).
//!
//! Frontal plane (adduction moment). The plate force F (an input of the model: the patient
//! pushes 500-3000 N, varying within a cycle and drifting over a session) acts orthogonally to
//! the plate at the centre of pressure, along the press axis when alpha = 0. The external knee
//! adduction moment (positive = adduction) is F times the frontal distance of the knee centre
//! from the force line, amplified by the knee's frontal laxity:
//!
//! ```text
//! M = F (e_align(phi) + e_foot - lever sin(alpha)) A(phi, F),
//! e_align(phi) = e0 + e1 cos(phi) + s_ft sin(delta),
//! A(phi, F)    = 1 / (1 - min(F laxity sin(phi), 1/2)),   tau_M(phi, F) = tau_m A(phi, F)
//! ```
//!
//! - `e0 + e1 cos(phi)`: the normal knee's baseline, fitted to the OpenSim figures (-3.7 Nm at
//!   20 deg to -1.5 Nm at 70 deg flexion at 1000 N; negative = abduction);
//! - `s_ft sin(delta)`: the femoral-tibial angulation `delta` (varus +10 deg, valgus -10 deg,
//!   paper Sect. 3.1) moves the load toward one condyle;
//! - `e_foot`: where the foot was put down (foot repositioning moves it in steps);
//! - `lever sin(alpha)`: tilting the plate turns the force line about the centre of pressure,
//!   moving it at the knee by the knee-to-plate distance times sin(alpha) (OpenSim: 0.47 m,
//!   -8.25 Nm/deg at 1000 N, at every flexion);
//! - `A`: a malaligned knee's collateral ligaments give way under the frontal moment, which
//!   adds to the moment arm; they are taut in extension and lax in flexion (`sin(phi)`), and the
//!   yielding tissue creeps, which slows the moment's lag. So alignment changes the lever's
//!   effect, its dependence on flexion and force, and the time constant, not only an offset.
//!
//! Tissue compliance and the measurement pipeline are first-order lags: `tau_M` on M, 0.01 s on
//! Theta (the paper's identified time constants for a normal knee).

use nalgebra::DVector;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::OperatingPoint;

/// Knee angle of the step-response operating point [deg].
pub const OPERATING_THETA: f64 = -30.0;

/// The plate force of the paper's set-up and of the OpenSim calibration [N].
pub const CALIBRATION_FORCE: f64 = 1000.0;

/// OpenSim's (gait14dof22musc) moment gain at 1000 N [Nm/deg], at every flexion.
pub const OPENSIM_MOMENT_GAIN: f64 = -8.25;

/// Largest loop gain `F laxity sin(phi)` of the laxity (amplification at most 2).
const MAX_LAXITY_LOOP: f64 = 0.5;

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
    /// Mean plate force orthogonal to the plate [N] (the session's level before drift).
    pub force: f64,
    /// Constant part of the normal knee's frontal offset [m] (negative = abduction).
    pub e0: f64,
    /// Flexion-dependent part of the frontal offset, times cos(flexion) [m].
    pub e1: f64,
    /// Condylar lever of the femoral-tibial angulation [m].
    pub s_ft: f64,
    /// Femoral-tibial angle deviation from normal [deg]: varus +10, normal 0, valgus -10.
    pub delta_deg: f64,
    /// Knee to the plate's tilt axis along the leg [m]: the frontal lever of the tilt.
    pub lever: f64,
    /// Frontal laxity [1/N]: the moment is amplified by `1 / (1 - F laxity sin(flexion))`.
    pub laxity: f64,
    /// Time constant of the moment (tissue and pipeline) of a knee without laxity [s].
    pub tau_m: f64,
    /// Time constant of the flexion measurement [s].
    pub tau_theta: f64,
}

impl LegParameters {
    /// The calibrated patient of a knee type (values in `docs/reproduction.md`): the OpenSim
    /// lower limb at 1000 N, with the angulation and laxity of its alignment.
    pub fn of(knee: KneeType) -> Self {
        let (delta_deg, laxity) = match knee {
            KneeType::Varus => (10.0, NAMED_LAXITY),
            KneeType::Normal => (0.0, 0.0),
            KneeType::Valgus => (-10.0, NAMED_LAXITY),
        };
        let mut p = Self {
            thigh: 0.368,
            shank: 0.368,
            ankle_height: 0.14,
            d0: 0.0,
            force: CALIBRATION_FORCE,
            e0: OPENSIM_E0,
            e1: OPENSIM_E1,
            s_ft: 0.08,
            delta_deg,
            lever: opensim_lever(),
            laxity,
            tau_m: 0.1,
            tau_theta: 0.01,
        };
        p.place_plate();
        p
    }

    /// Sets `d0` so that y = 0.8 m (the outer limit) puts the knee at 70 deg flexion, the
    /// reference's start (the therapist sets the plate up so for every patient).
    pub fn place_plate(&mut self) {
        self.d0 = 0.8 + self.distance_at(70.0);
    }

    /// Hip-to-plate distance [m] at a knee flexion [deg].
    pub fn distance_at(&self, flexion_deg: f64) -> f64 {
        let (l1, l2) = (self.thigh, self.shank);
        let c = flexion_deg.to_radians().cos();
        (l1 * l1 + l2 * l2 + 2.0 * l1 * l2 * c).sqrt() + self.ankle_height
    }

    /// The operating point of this patient's step-response experiments: 30 deg flexion
    /// (Theta = -30 deg), where the normal knee's flexion gain is close to the paper's -600 deg/m.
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

    /// Frontal offset of the knee from the untilted force line [m],
    /// `e0 + e1 cos(phi) + s_ft sin(delta)`.
    pub fn alignment_offset(&self, theta_deg: f64) -> f64 {
        let flexion = (-theta_deg).to_radians();
        self.e0 + self.e1 * flexion.cos() + self.s_ft * self.delta_deg.to_radians().sin()
    }

    /// Laxity amplification `A = 1 / (1 - min(F laxity sin(phi), 1/2))` at knee angle Theta
    /// [deg] and plate force F [N] (1 for a knee without laxity).
    pub fn amplification(&self, theta_deg: f64, force: f64) -> f64 {
        let flexion = (-theta_deg).to_radians();
        let loop_gain = (force * self.laxity * flexion.sin().max(0.0)).clamp(0.0, MAX_LAXITY_LOOP);
        1.0 / (1.0 - loop_gain)
    }

    /// Static external knee adduction moment [Nm] at knee angle Theta [deg], tilt alpha [deg]
    /// and plate force F [N], with the foot's frontal offset `e_foot` [m]:
    /// `F (e_align(phi) + e_foot - lever sin(alpha)) A(phi, F)`.
    pub fn moment_with(&self, theta_deg: f64, alpha_deg: f64, force: f64, e_foot: f64) -> f64 {
        let arm =
            self.alignment_offset(theta_deg) + e_foot - self.lever * alpha_deg.to_radians().sin();
        force * arm * self.amplification(theta_deg, force)
    }

    /// Static moment [Nm] at the patient's mean force and the foot where it was put down.
    pub fn moment(&self, theta_deg: f64, alpha_deg: f64) -> f64 {
        self.moment_with(theta_deg, alpha_deg, self.force, 0.0)
    }

    /// Small-signal alpha -> M gain [Nm/deg] at knee angle Theta [deg] and force F [N]
    /// (at alpha = 0): `-F lever (pi/180) A(phi, F)`.
    pub fn moment_gain(&self, theta_deg: f64, force: f64) -> f64 {
        -force * self.lever * 1f64.to_radians() * self.amplification(theta_deg, force)
    }

    /// The plate force [N] at which the alpha -> M gain at the operating point (30 deg
    /// flexion) is `factor` times `model_gain` (both Nm/deg): solves
    /// `F l / (1 - F laxity sin(phi)) = G` (`l = lever pi/180`), i.e. `F = G / (l + G laxity
    /// sin(phi))`, where the laxity is below its cap; `None` when no force reaches the gain.
    pub fn force_for_gain(&self, factor: f64, model_gain: f64) -> Option<f64> {
        let g = (factor * model_gain).abs();
        let l = self.lever * 1f64.to_radians();
        let s = (-OPERATING_THETA).to_radians().sin();
        let f = g / (l + g * self.laxity * s);
        let capped = f * self.laxity * s > MAX_LAXITY_LOOP;
        let f = if capped {
            g * (1.0 - MAX_LAXITY_LOOP) / l
        } else {
            f
        };
        (f.is_finite() && f > 0.0).then_some(f)
    }
}

/// The OpenSim baseline -3.7 Nm at 20 deg and -1.5 Nm at 70 deg flexion at 1000 N, as
/// `F (e0 + e1 cos(phi))`: `e1 = (-3.7 + 1.5) mm / (cos 20 - cos 70)`, `e0 = -3.7 mm - e1 cos 20`.
const OPENSIM_E1: f64 = -0.002_2 / 0.597_672_477_5;
const OPENSIM_E0: f64 = -0.003_7 - OPENSIM_E1 * 0.939_692_620_8;

/// Frontal laxity of the named varus and valgus knees [1/N] (an assumption, see
/// `docs/reproduction.md`): moment amplified by 1.11 at 30 deg and 1.23 at 70 deg flexion at
/// 1000 N.
pub const NAMED_LAXITY: f64 = 2e-4;

/// The lever [m] that gives OpenSim's -8.25 Nm/deg at 1000 N: `8.25 / (1000 pi/180)`.
pub fn opensim_lever() -> f64 {
    -OPENSIM_MOMENT_GAIN / (CALIBRATION_FORCE * 1f64.to_radians())
}

/// Foot repositioning between or within cycles: the foot is put down elsewhere, a step in the
/// frontal offset that stays until the next repositioning.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Repositioning {
    /// Probability that the foot is repositioned during a cycle.
    pub probability: f64,
    /// Standard deviation of the frontal shift of the centre of pressure [m].
    pub shift: f64,
}

impl Repositioning {
    /// Never.
    pub const NONE: Self = Self {
        probability: 0.0,
        shift: 0.0,
    };
}

/// Options of a simulated session.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimulationOptions {
    /// Standard deviation of the measurement noise on M [Nm] and Theta [deg].
    pub noise: [f64; 2],
    /// Relative trial-to-trial variation of the frontal offset and the segment lengths
    /// (standard deviation, drawn once per cycle).
    pub variation: f64,
    /// Growth of the frontal offset per cycle [m/cycle] (e.g. a knee drifting as it tires).
    pub drift: f64,
    /// Mean plate force [N] in place of the patient's own (`None`: the patient's).
    pub force: Option<f64>,
    /// Session drift of the force level: standard deviation of the change of its logarithm
    /// per cycle (a random walk).
    pub force_walk: f64,
    /// Fatigue: fraction of the force level lost per cycle (floored at half the start).
    pub fatigue: f64,
    /// Voluntary force variation within a cycle: relative standard deviation of a smooth
    /// (first-order, 1 s correlation time) variation of the force.
    pub voluntary: f64,
    /// Foot repositioning (step disturbances of the frontal offset).
    pub repositioning: Repositioning,
    /// Standard deviation of the force plate's normal-force reading [N] (white, drawn from a
    /// generator of its own, so the other draws of a seed do not change with it).
    pub force_noise: f64,
    /// Seed of every random draw.
    pub seed: u64,
}

impl Default for SimulationOptions {
    /// Noise 0.05 Nm and 0.1 deg, 0.1 % trial-to-trial variation (about 1.4 mm of leg length:
    /// near full extension that alone moves the knee by 1.3 deg), force-plate noise 2 N, the
    /// patient's own constant force, no drift, fatigue, voluntary variation or repositioning,
    /// seed 0.
    fn default() -> Self {
        Self {
            noise: [0.05, 0.1],
            variation: 0.001,
            force_noise: FORCE_NOISE,
            ..Self::exact()
        }
    }
}

impl SimulationOptions {
    /// No noise, variation, drift, force change or disturbance.
    pub fn exact() -> Self {
        Self {
            noise: [0.0, 0.0],
            variation: 0.0,
            drift: 0.0,
            force: None,
            force_walk: 0.0,
            fatigue: 0.0,
            voluntary: 0.0,
            repositioning: Repositioning::NONE,
            force_noise: 0.0,
            seed: 0,
        }
    }
}

/// Noise of the simulated force plate's normal-force reading [N] (standard deviation): a
/// laboratory force plate reads the normal force to about 1-2 N.
pub const FORCE_NOISE: f64 = 2.0;

/// Correlation time of the voluntary force variation [s].
const VOLUNTARY_CORRELATION: f64 = 1.0;
/// The force never falls below this [N] (the patient keeps the foot on the plate).
const MIN_FORCE: f64 = 100.0;

/// A patient on the leg press, cycle after cycle.
#[derive(Debug, Clone)]
pub struct LegPressPatient {
    /// Nominal parameters.
    pub params: LegParameters,
    options: SimulationOptions,
    rng: ChaCha8Rng,
    cycle: u64,
    ts: f64,
    /// Session force level (relative), after drift and fatigue.
    level: f64,
    /// Frontal offset of the foot where it was last put down [m].
    foot: f64,
    /// Plate force of the last cycle, per sample [N].
    last_force: Vec<f64>,
    /// The force plate's reading of it [N] (with its noise).
    measured_force: Vec<f64>,
    /// The force sensor's own generator.
    force_rng: ChaCha8Rng,
}

impl LegPressPatient {
    /// A patient of a knee type sampled every `ts` seconds.
    pub fn new(knee: KneeType, ts: f64, options: SimulationOptions) -> Self {
        Self::with_parameters(LegParameters::of(knee), ts, options)
    }

    /// A patient with the given parameters (e.g. a [`super::Population`] member).
    pub fn with_parameters(mut params: LegParameters, ts: f64, options: SimulationOptions) -> Self {
        if let Some(f) = options.force {
            params.force = f;
        }
        Self {
            params,
            rng: ChaCha8Rng::seed_from_u64(options.seed),
            options,
            cycle: 0,
            ts,
            level: 1.0,
            foot: 0.0,
            last_force: Vec::new(),
            measured_force: Vec::new(),
            force_rng: ChaCha8Rng::seed_from_u64(options.seed ^ 0x5eed_f0ce_0000_0001),
        }
    }

    fn draw(&mut self, sd: f64) -> f64 {
        if sd <= 0.0 {
            return 0.0;
        }
        Normal::new(0.0, sd).map_or(0.0, |n| n.sample(&mut self.rng))
    }

    /// The plate force of the last cycle, per sample [N].
    pub fn force(&self) -> &[f64] {
        &self.last_force
    }

    /// The force plate's reading of the last cycle's normal force, per sample [N]: the force
    /// with the sensor's noise ([`SimulationOptions::force_noise`]), never below 0.
    pub fn measured_force(&self) -> &[f64] {
        &self.measured_force
    }

    /// Runs a calibration cycle of lifted input `input` at the light push the therapist
    /// asks for: the patient's own [`super::light_force`] (drawn from its seed) in place of
    /// its force, with its voluntary variation within the cycle; the force is restored after.
    pub fn run_light(&mut self, input: &DVector<f64>) -> DVector<f64> {
        let full = self.params.force;
        self.params.force = super::light_force(self.options.seed);
        let output = self.run(input);
        self.params.force = full;
        output
    }

    /// Runs one cycle of lifted input `[alpha(0), y(0), ...]`; returns `[M(0), Theta(0), ...]`.
    /// The cycle starts settled at its first sample (the robot holds the plate there before).
    pub fn run(&mut self, input: &DVector<f64>) -> DVector<f64> {
        let mut p = self.params.clone();
        let o = self.options;
        let v = o.variation;
        let scale = 1.0 + self.draw(v);
        p.e0 = p.e0 * scale + o.drift * self.cycle as f64;
        p.e1 *= scale;
        let s_len = 1.0 + self.draw(v);
        p.thigh *= s_len;
        p.shank *= s_len;
        if self.cycle > 0 {
            self.level *= (self.draw(o.force_walk)).exp() * (1.0 - o.fatigue.clamp(0.0, 1.0));
            self.level = self.level.max(0.5);
        }
        self.cycle += 1;
        let n1 = input.len() / 2;
        // foot repositioning: a step at a random sample of this cycle
        let moved = (o.repositioning.probability > 0.0
            && self.rng.random::<f64>() < o.repositioning.probability)
            .then(|| {
                (
                    self.rng.random_range(0..n1.max(1)),
                    self.draw(o.repositioning.shift),
                )
            });
        // voluntary variation: first-order filtered noise of relative sd `voluntary`
        let rho = (-self.ts / VOLUNTARY_CORRELATION).exp();
        let mut wobble = self.draw(o.voluntary);
        let mut force = Vec::with_capacity(n1);
        for k in 0..n1 {
            if k > 0 {
                wobble = rho * wobble + (1.0 - rho * rho).sqrt() * self.draw(o.voluntary);
            }
            force.push((p.force * self.level * (1.0 + wobble)).max(MIN_FORCE));
        }
        let at = (-self.ts / p.tau_theta).exp();
        let theta_of = |y: f64| p.theta(y).unwrap_or(if y > 0.7 { -180.0 } else { 0.0 });
        let mut foot = self.foot;
        let mut th = theta_of(input[1]);
        let mut m = p.moment_with(th, input[0], force[0], foot);
        let mut out = DVector::zeros(2 * n1);
        for k in 0..n1 {
            if let Some((at_k, shift)) = moved {
                if k == at_k {
                    foot += shift;
                }
            }
            if k > 0 {
                let (alpha, y) = (input[2 * (k - 1)], input[2 * (k - 1) + 1]);
                let ts_static = theta_of(y);
                let ms = p.moment_with(ts_static, alpha, force[k], foot);
                let am = (-self.ts / (p.tau_m * p.amplification(ts_static, force[k]))).exp();
                m = am * m + (1.0 - am) * ms;
                th = at * th + (1.0 - at) * ts_static;
            }
            out[2 * k] = m + self.draw(o.noise[0]);
            out[2 * k + 1] = th + self.draw(o.noise[1]);
        }
        self.foot = foot;
        let sd = o.force_noise;
        let normal = (sd > 0.0).then(|| Normal::new(0.0, sd).ok()).flatten();
        self.measured_force = force
            .iter()
            .map(|f| (f + normal.map_or(0.0, |n| n.sample(&mut self.force_rng))).max(0.0))
            .collect();
        self.last_force = force;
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
