//! A new patient's calibration before the first loaded cycle, and the force-scheduled model.
//!
//! To first order the knee adduction moment is the plate force times a lever: the alignment
//! offset of the knee from the force line, which changes with flexion, and the tilt's lever,
//! `M = F (m0(phi) + g alpha)` (the OpenSim figures of `docs/reproduction.md`: -8.25 Nm/deg at
//! 1000 N at every flexion, a baseline of -3.7 to -1.5 Nm at 1000 N over 20-70 deg flexion).
//! Both terms scale with the force, so the tilt that cancels the moment, `alpha* = -m0 / g`,
//! does not depend on it: what is learned at a light push carries over to full load, and what
//! a learning step needs the force for is the gain `g F` (`docs/conventions.md`,
//! "Force-scheduled model").
//!
//! **The calibration cycle** ([`calibration_input`]) is one repetition along the Theta
//! reference shortened at its extended end ([`calibration_theta`], the nominal model's plate
//! path for it) at a light push, with tilt steps of [`CALIBRATION_TILT`] = 0.5 deg at both
//! ends of the range of motion. Besides the moment it identifies the plate position that
//! gives each knee angle ([`PlatePath`]), so the first loaded cycle follows the whole
//! reference. **The fit**
//! ([`MomentCalibration::identify`]) is the least-squares solution of
//!
//! ```text
//! M(k) = b0 X0(k) + b1 X1(k) + g X2(k),   k = 1 .. n-1,
//! x(k) = F(k) [1, cos(phi(k)), alpha(k-1)],   X(k) = a X(k-1) + (1 - a) x(k),  X(0) = x(0)
//! ```
//!
//! (`phi = -Theta` the measured flexion, which follows the plate position of the sample
//! before within a tenth of a sample, `a = exp(-Ts/tau_M)` the nominal model's moment lag, the
//! tilt acting one sample later as in eq. (14)), with `m0(phi) = b0 + b1 cos(phi)` [Nm/N]
//! and `g` [Nm/(deg N)]. Its quality is the coefficient of determination `R^2` and the RMS
//! residual [Nm].

use nalgebra::{DMatrix, DVector};
use thiserror::Error;

use crate::limits::InputLimits;
use crate::model::{FirstOrderChannel, LiftedSystem};

use super::{
    finish_input, CycleRecord, LawError, LawName, LearningLaw, StepContext, StepOutcome,
    SupervisorReport,
};

/// Height of the calibration cycle's tilt steps [deg].
pub const CALIBRATION_TILT: f64 = 0.5;

/// Flexion [deg] by which the calibration cycle's knee path stops short of the reference's
/// most extended angle: how far a leg may differ from the nominal model before the nominal
/// plate path would stretch it to full extension (`theta_out_of_range`), found on the
/// population (members 1000-1099: the nominal path's 20 deg ranged 0-26 deg flexion).
pub const CALIBRATION_EXTENSION_MARGIN: f64 = 15.0;

/// Smallest range of flexion [deg] a calibration cycle must cover for its plate path to be
/// identified (the shortened paper path covers about 35 deg, less on a long leg; an aborted
/// calibration may cover too little).
pub const MIN_PATH_SPAN: f64 = 10.0;

/// Largest RMS residual of a usable plate-path fit [m].
pub const MAX_PATH_RESIDUAL: f64 = 0.002;

/// The force of the nominal model [N]: the paper's identified -11.45 Nm/deg is taken as the
/// gain at the paper's 1000 N (OpenSim's calibration force).
pub const MODEL_FORCE: f64 = 1000.0;

/// Smallest coefficient of determination of a usable calibration fit.
pub const MIN_R_SQUARED: f64 = 0.8;

/// Smallest mean force [N] the model is scheduled on; below it the nominal model is used (a
/// gain scheduled near zero would let a step run to the limits).
pub const MIN_SCHEDULED_FORCE: f64 = 100.0;

/// Largest RMS residual of a usable calibration fit [Nm] (five times the measurement noise of
/// 0.05 Nm): a foot put down elsewhere during the calibration cycle, or a push that changed
/// its direction, leaves more, and the therapist repeats the calibration.
pub const MAX_RMS_RESIDUAL: f64 = 0.25;

/// Why a calibration cycle identifies nothing.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CalibrationError {
    /// The cycle has no measured force.
    #[error("the calibration cycle has no measured force")]
    NoForce,
    /// Too few samples ran, or the regressors do not span the three parameters (no tilt
    /// step, no flexion change, no force).
    #[error("the calibration cycle does not determine the model ({0})")]
    Undetermined(String),
    /// The fitted gain has the wrong sign or an implausible size, or the fit is poor.
    #[error("the calibration fit is not plausible: {0}")]
    Implausible(String),
}

/// What a calibration cycle identified: the moment per newton of plate force.
#[derive(
    Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
#[serde(deny_unknown_fields)]
pub struct MomentCalibration {
    /// `m0(phi) = b0 + b1 cos(phi)`: the alignment moment per newton [Nm/N] at flexion phi.
    pub baseline: [f64; 2],
    /// `g`: the tilt's moment per degree and newton [Nm/(deg N)].
    pub gain_per_newton: f64,
    /// Mean plate force of the calibration cycle [N].
    pub force: f64,
    /// Coefficient of determination of the fit.
    pub r_squared: f64,
    /// RMS residual of the fit [Nm].
    pub rms_residual: f64,
    /// The plate position that gives each knee angle, if it was identified: `null` when its
    /// fit was refused (the first loaded cycle then runs the nominal plate path).
    #[serde(default)]
    pub path: Option<PlatePath>,
}

/// The plate position that gives a knee angle, identified from the calibration cycle: for a
/// leg of two equal segments `L` the hip-to-plate distance is `2 L cos(phi / 2)` plus the
/// ankle height, so `y(phi) = c0 + c1 cos(phi / 2)` (`c1 = -2 L`), fitted by least squares to
/// the plate position of each sample before the flexion it gave.
#[derive(
    Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
#[serde(deny_unknown_fields)]
pub struct PlatePath {
    /// `[c0, c1]` [m].
    pub coefficients: [f64; 2],
    /// RMS residual of the fit [m].
    pub rms_residual: f64,
}

impl PlatePath {
    /// Fits the path to the pairs (flexion [deg], plate position [m]); `None` when the
    /// flexion covered less than [`MIN_PATH_SPAN`], the segment length `-c1 / 2` lies outside 0.2-0.6 m or the
    /// residual exceeds [`MAX_PATH_RESIDUAL`].
    fn fit(pairs: &[(f64, f64)]) -> Option<Self> {
        let n = pairs.len();
        let flexion = pairs.iter().map(|p| p.0);
        let span = flexion.clone().fold(f64::NEG_INFINITY, f64::max)
            - flexion.fold(f64::INFINITY, f64::min);
        if n < 3 || span.is_nan() || span < MIN_PATH_SPAN {
            return None;
        }
        let rows = DMatrix::from_fn(n, 2, |i, j| {
            if j == 0 {
                1.0
            } else {
                (pairs[i].0.to_radians() / 2.0).cos()
            }
        });
        let y = DVector::from_iterator(n, pairs.iter().map(|p| p.1));
        let c = rows.clone().svd(true, true).solve(&y, 1e-12).ok()?;
        let rms = ((&y - &rows * &c).norm_squared() / n as f64).sqrt();
        let segment = -c[1] / 2.0;
        ((0.2..=0.6).contains(&segment) && rms <= MAX_PATH_RESIDUAL).then_some(Self {
            coefficients: [c[0], c[1]],
            rms_residual: rms,
        })
    }

    /// The plate position [m] that gives knee angle Theta [deg].
    pub fn y_for(&self, theta_deg: f64) -> f64 {
        self.coefficients[0] + self.coefficients[1] * ((-theta_deg).to_radians() / 2.0).cos()
    }
}

/// The calibration cycle's knee-angle path: the reference `theta` [deg] with its range of
/// motion shortened at the extended end by [`CALIBRATION_EXTENSION_MARGIN`] (scaled toward
/// its most flexed angle), so that a leg the nominal model misjudges is not stretched to full
/// extension before its path is known.
pub fn calibration_theta(theta: &[f64]) -> Vec<f64> {
    let flexed = theta.iter().copied().fold(f64::INFINITY, f64::min);
    let extended = theta.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let range = extended - flexed;
    if range.is_nan() || range <= 0.0 {
        return theta.to_vec();
    }
    let factor = (range - CALIBRATION_EXTENSION_MARGIN).max(0.0) / range;
    theta
        .iter()
        .map(|t| flexed + (t - flexed) * factor)
        .collect()
}

/// The calibration cycle's input: the plate path of `first` (lifted: the nominal model's
/// inverse of [`calibration_theta`], `plant::nominal_first_input`) with the tilt stepping `0 -> +0.5 -> -0.5 -> +0.5 -> -0.5
/// -> 0` deg in equal parts of the cycle, ramped at the rate limit, within the limits and
/// holding its last sample.
pub fn calibration_input(first: &DVector<f64>, limits: &InputLimits) -> DVector<f64> {
    let mut u = first.clone();
    let n = u.len() / 2;
    let pattern = [0.0, 1.0, -1.0, 1.0, -1.0, 0.0];
    for k in 0..n {
        let part = (k * pattern.len() / n.max(1)).min(pattern.len() - 1);
        u[2 * k] = CALIBRATION_TILT * pattern[part];
    }
    finish_input(limits, u)
}

impl MomentCalibration {
    /// Fits the model of the module's doc to a calibration cycle (the samples that ran), with
    /// the moment lag `a = exp(-Ts/tau_M)` of the nominal moment channel `moment` at `ts`.
    pub fn identify(
        record: &CycleRecord,
        moment: FirstOrderChannel,
        ts: f64,
    ) -> Result<Self, CalibrationError> {
        let force = record.force.as_ref().ok_or(CalibrationError::NoForce)?;
        let n = record.observed(record.input.len() / 2);
        if n < 10 {
            return Err(CalibrationError::Undetermined(format!("{n} samples ran")));
        }
        let a = (-ts / moment.tau).exp();
        // the regressors of sample k: its force and flexion (the flexion measured at k is the
        // posture the plate position of k - 1 gave: its lag is a tenth of a sample) on the
        // tilt of k - 1
        let raw = |k: usize, tilt_at: usize| {
            let flexion = (-record.output[2 * k + 1]).to_radians();
            let f = force[k];
            [f, f * flexion.cos(), f * record.input[2 * tilt_at]]
        };
        let mut filtered = raw(0, 0);
        let mut rows = DMatrix::zeros(n - 1, 3);
        let mut m = DVector::zeros(n - 1);
        for k in 1..n {
            let x = raw(k, k - 1);
            for (i, v) in filtered.iter_mut().enumerate() {
                *v = a * *v + (1.0 - a) * x[i];
                rows[(k - 1, i)] = *v;
            }
            m[k - 1] = record.output[2 * k];
        }
        let svd = rows.clone().svd(true, true);
        let smallest = svd.singular_values.min();
        let largest = svd.singular_values.max();
        if smallest.is_nan() || smallest <= 1e-9 * largest {
            return Err(CalibrationError::Undetermined(
                "the regressors are collinear".into(),
            ));
        }
        let b = svd
            .solve(&m, 1e-12)
            .map_err(|e| CalibrationError::Undetermined(e.to_string()))?;
        let residual = &m - &rows * &b;
        let mean = m.mean();
        let total: f64 = m.iter().map(|v| (v - mean).powi(2)).sum();
        let r_squared = if total > 0.0 {
            1.0 - residual.norm_squared() / total
        } else {
            0.0
        };
        let observed_force = force.rows(0, n).mean();
        // the flexion of sample k is the posture the plate position of k - 1 gave
        let pairs: Vec<(f64, f64)> = (1..n)
            .map(|k| (-record.output[2 * k + 1], record.input[2 * (k - 1) + 1]))
            .collect();
        let cal = Self {
            baseline: [b[0], b[1]],
            gain_per_newton: b[2],
            force: observed_force,
            r_squared,
            rms_residual: (residual.norm_squared() / (n - 1) as f64).sqrt(),
            path: PlatePath::fit(&pairs),
        };
        cal.check(moment)?;
        Ok(cal)
    }

    /// Refuses a fit whose gain has another sign than the model's, more than 5x or less than
    /// a fifth of the model's per newton, an `R^2` below [`MIN_R_SQUARED`] or an RMS residual
    /// above [`MAX_RMS_RESIDUAL`].
    fn check(&self, moment: FirstOrderChannel) -> Result<(), CalibrationError> {
        let model = moment.gain / MODEL_FORCE;
        let ratio = self.gain_per_newton / model;
        if !(0.2..=5.0).contains(&ratio) {
            return Err(CalibrationError::Implausible(format!(
                "gain {:.3} Nm/deg at 1000 N is {ratio:.2}x the model's",
                self.gain_per_newton * MODEL_FORCE
            )));
        }
        if self.r_squared.is_nan() || self.r_squared < MIN_R_SQUARED {
            return Err(CalibrationError::Implausible(format!(
                "R^2 {:.3} below {MIN_R_SQUARED}",
                self.r_squared
            )));
        }
        if self.rms_residual.is_nan() || self.rms_residual > MAX_RMS_RESIDUAL {
            return Err(CalibrationError::Implausible(format!(
                "RMS residual {:.3} Nm above {MAX_RMS_RESIDUAL} Nm",
                self.rms_residual
            )));
        }
        Ok(())
    }

    /// The tilt that cancels the moment at knee angle Theta [deg]: `alpha* = -m0(phi) / g`
    /// [deg], independent of the force.
    pub fn tilt_for(&self, theta_deg: f64) -> f64 {
        let phi = (-theta_deg).to_radians();
        -(self.baseline[0] + self.baseline[1] * phi.cos()) / self.gain_per_newton
    }

    /// The tilt -> moment gain at plate force `force` [N]: `g F` [Nm/deg].
    pub fn gain_at(&self, force: f64) -> f64 {
        self.gain_per_newton * force
    }

    /// The first loaded cycle's input along the knee-angle reference `theta` [deg per
    /// sample]: the plate position that gives it ([`PlatePath::y_for`], or `first`'s y when
    /// the path was not identified) and the tilt cancelling the moment there, both one sample
    /// ahead (the flexion and the tilt's moment follow the input of the sample before),
    /// `y(k) = y(Theta(k + 1))`, `alpha(k) = alpha*(Theta(k + 1))`, within the limits and
    /// holding its last sample.
    pub fn first_input(
        &self,
        first: &DVector<f64>,
        theta: &[f64],
        limits: &InputLimits,
    ) -> DVector<f64> {
        let mut u = first.clone();
        let n = (u.len() / 2).min(theta.len());
        for k in 0..n {
            let ahead = theta[(k + 1).min(n - 1)];
            u[2 * k] = self.tilt_for(ahead);
            if let Some(path) = &self.path {
                u[2 * k + 1] = path.y_for(ahead);
            }
        }
        finish_input(limits, u)
    }
}

/// The nominal model `system` (decoupled first-order channels) with its moment channel's
/// gain scheduled on the plate force measured in the last cycle (`force` [N], its mean over
/// the samples that ran): `K = g F` with the calibrated `g` when there is one, otherwise
/// `K = K_model F / MODEL_FORCE`. The other channels, the time constants and the initial state
/// stay; `None` below [`MIN_SCHEDULED_FORCE`]. A time-invariant gain per cycle, so the structure-exploiting solvers apply; the
/// voluntary variation of the force within a cycle (a few per cent) is left to the
/// supervisor's gain estimate. `None` for a model of another form.
pub fn scheduled_system(
    system: &LiftedSystem,
    force: f64,
    calibration: Option<&MomentCalibration>,
) -> Option<LiftedSystem> {
    let ts = system.ts();
    let mut channels: Vec<FirstOrderChannel> = system
        .decoupled_channels()?
        .into_iter()
        .map(|(a, b)| FirstOrderChannel {
            gain: b / (1.0 - a),
            tau: -ts / a.ln(),
        })
        .collect();
    let moment = channels.first_mut()?;
    moment.gain = match calibration {
        Some(c) => c.gain_at(force),
        None => moment.gain * force / MODEL_FORCE,
    };
    // a mean force this low is no loaded cycle (the foot barely on the plate): no schedule
    if !(moment.gain.is_finite() && moment.gain != 0.0 && force >= MIN_SCHEDULED_FORCE) {
        return None;
    }
    LiftedSystem::from_channels(&channels, system.samples(), ts)
        .ok()?
        .starting(system.initial_state())
        .ok()
}

/// Any law on the force-scheduled model ([`scheduled_system`]) of the last cycle's measured
/// force, with the patient's calibration if there is one; a cycle without a measured force
/// steps on the nominal model, as without this wrapper.
pub struct ForceScheduled {
    inner: Box<dyn LearningLaw>,
    calibration: Option<MomentCalibration>,
}

impl ForceScheduled {
    /// `inner` (e.g. a supervised law) on the scheduled model.
    pub fn new(inner: Box<dyn LearningLaw>, calibration: Option<MomentCalibration>) -> Self {
        Self { inner, calibration }
    }
}

impl LearningLaw for ForceScheduled {
    fn kind(&self) -> LawName {
        self.inner.kind()
    }

    fn next_input(&mut self, ctx: &StepContext<'_>) -> Result<StepOutcome, LawError> {
        let scheduled = ctx
            .last()?
            .mean_force()
            .and_then(|f| scheduled_system(ctx.system, f, self.calibration.as_ref()));
        match scheduled {
            Some(system) => self.inner.next_input(&StepContext {
                system: &system,
                ..*ctx
            }),
            None => self.inner.next_input(ctx),
        }
    }

    fn supervision(&self) -> Option<&SupervisorReport> {
        self.inner.supervision()
    }
}
