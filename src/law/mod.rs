//! The learning laws behind one interface: finished cycles in, next input trajectory out.
//!
//! Every law returns an input that satisfies the input bounds (9d) and per-sample rate bounds
//! (9e) of the limits it is given; laws without an optimiser project onto them. Every law's
//! input holds its last sample, `u_{j+1}(N) = u_{j+1}(N-1)` (the last-sample rule,
//! `docs/conventions.md` section 3): the optimisers have it as a constraint of their programs,
//! and [`finish_input`] makes it exact after the final feasibility repair.

mod adaptive;
mod calibration;
mod hoilc;
mod name;
mod noilc;
mod robust;
mod supervisor;

pub use adaptive::{identify_scale_model, AdaptiveWeight, MOMENT_CRITERION};
pub use calibration::{
    calibration_input, calibration_theta, scheduled_system, CalibrationError, ForceScheduled,
    MomentCalibration, PlatePath, CALIBRATION_EXTENSION_MARGIN, CALIBRATION_TILT,
    MAX_PATH_RESIDUAL, MAX_RMS_RESIDUAL, MIN_R_SQUARED, MODEL_FORCE,
};
pub use hoilc::{HigherOrderIlc, LEARNING_ERROR_UNITS};
pub use name::{LawName, UnknownLaw};
pub use noilc::NormOptimalIlc;
pub use robust::{RobustIlc, UncertaintySource};
pub use supervisor::{ChangeCause, LearningSupervisor, SupervisorReport, SupervisorSettings};

use nalgebra::DVector;
use thiserror::Error;

use crate::limits::{InputLimits, LimitError};
use crate::model::LiftedSystem;
use crate::solver::{SolverError, TrackingWeights, UncertaintyWeight};

/// One finished cycle: what the robot applied and what was measured, both lifted
/// (`input = [alpha(0), y(0), ...]` in deg and m, `output = [M(0), Theta(0), ...]` in Nm and deg).
#[derive(Debug, Clone, PartialEq)]
pub struct CycleRecord {
    /// Applied input u_j.
    pub input: DVector<f64>,
    /// Measured output y_j.
    pub output: DVector<f64>,
    /// `None` when the whole cycle ran; `Some(n)` when it was broken off after its first `n`
    /// samples (`1 <= n < N + 1`) and the rest was completed by [`CycleRecord::aborted`].
    pub samples_run: Option<usize>,
    /// The plate's measured normal force per sample [N] (N + 1 values; an aborted cycle's
    /// tail holds its last measured value), if the robot measured it: the moment's gain and
    /// the alignment moment scale with it (`docs/conventions.md`, "Force-scheduled model").
    pub force: Option<DVector<f64>>,
}

impl CycleRecord {
    /// A cycle that ran to its end.
    pub fn new(input: DVector<f64>, output: DVector<f64>) -> Self {
        Self {
            input,
            output,
            samples_run: None,
            force: None,
        }
    }

    /// This cycle with its measured plate force per sample [N] (shorter than the horizon for
    /// an aborted cycle: its last value is held to the end).
    pub fn with_force(mut self, force: &[f64]) -> Self {
        let n = self.input.len() / 2;
        let last = force.last().copied().unwrap_or(0.0);
        self.force = (!force.is_empty()).then(|| {
            DVector::from_iterator(n, (0..n).map(|k| force.get(k).copied().unwrap_or(last)))
        });
        self
    }

    /// Mean measured plate force over the samples that ran [N], if measured.
    pub fn mean_force(&self) -> Option<f64> {
        let f = self.force.as_ref()?;
        let n = self.observed(f.len()).max(1);
        Some(f.rows(0, n).sum() / n as f64)
    }

    /// A cycle broken off after its first `n` samples (trials of varying length), completed to
    /// the full horizon by the rule of the varying-trial-length ILC literature: the missing
    /// samples count as **zero tracking error**, the compensated error
    /// `e*_j(k) = gamma_j(k) e_j(k)` with `gamma_j(k) = 1` for `k < n` and 0 beyond (Li, Xu and
    /// Huang, "An iterative learning control approach for linear systems with randomly varying
    /// trial lengths", IEEE TAC 59(7), 2014; Shen and Li, "A survey on iterative learning
    /// control with randomly varying trial lengths", Annual Reviews in Control 48, 2019;
    /// Seel, Schauer and Raisch, "Monotonic convergence of iterative learning control systems
    /// with variable pass length", Int. J. Control 90(3), 2017).
    ///
    /// So the completed output is the reference `r(k)` for `k >= n`, and the completed input is
    /// the `issued` trajectory there (what the robot would have applied). `applied` and
    /// `measured` are the lifted samples that ran (`n` samples each); `issued` and `reference`
    /// cover the full horizon. Laws step on the completed record (a law whose step at sample
    /// k uses only errors at k' >= k leaves the unrun tail's input unchanged); the
    /// identifications (AOILC's W, the supervisor's gain and growth) look only at the samples
    /// both compared cycles ran ([`CycleRecord::common_samples`]).
    ///
    /// # Panics
    /// If the lengths disagree (the station validates them before).
    pub fn aborted(
        applied: &DVector<f64>,
        measured: &DVector<f64>,
        issued: &DVector<f64>,
        reference: &DVector<f64>,
        n: usize,
    ) -> Self {
        let mut input = issued.clone();
        let mut output = reference.clone();
        input.rows_mut(0, applied.len()).copy_from(applied);
        output.rows_mut(0, measured.len()).copy_from(measured);
        Self {
            input,
            output,
            samples_run: Some(n),
            force: None,
        }
    }

    /// Samples of this cycle that ran, of a horizon of `samples`.
    pub fn observed(&self, samples: usize) -> usize {
        self.samples_run.map_or(samples, |n| n.min(samples))
    }

    /// Samples both `a` and `b` ran, of a horizon of `samples`: what a comparison of the two
    /// cycles may look at.
    pub fn common_samples(a: &Self, b: &Self, samples: usize) -> usize {
        a.observed(samples).min(b.observed(samples))
    }
}

/// Everything a law may look at to compute the next cycle's input.
#[derive(Debug, Clone, Copy)]
pub struct StepContext<'a> {
    /// Nominal lifted model G.
    pub system: &'a LiftedSystem,
    /// Limits the next input must satisfy.
    pub limits: &'a InputLimits,
    /// Lifted reference r.
    pub reference: &'a DVector<f64>,
    /// Finished cycles, oldest first; the last one is u_j, y_j.
    pub history: &'a [CycleRecord],
}

impl StepContext<'_> {
    /// The last finished cycle.
    pub fn last(&self) -> Result<&CycleRecord, LawError> {
        self.history.last().ok_or(LawError::EmptyHistory)
    }

    /// Tracking error `e_p = r - y_p` (eq. 5) of the cycle `back` cycles before the last.
    pub fn error(&self, back: usize) -> Option<DVector<f64>> {
        let n = self.history.len();
        (back < n).then(|| self.reference - &self.history[n - 1 - back].output)
    }

    /// Checks lengths, finiteness and that the last input respects the limits.
    pub fn validate(&self) -> Result<(), LawError> {
        let (li, lo) = (self.system.input_len(), self.system.output_len());
        if self.reference.len() != lo {
            return Err(LawError::Dimensions(format!(
                "reference has {} entries, expected {lo}",
                self.reference.len()
            )));
        }
        if self.limits.len() != self.system.inputs() {
            return Err(LawError::Dimensions(format!(
                "limits cover {} inputs, model has {}",
                self.limits.len(),
                self.system.inputs()
            )));
        }
        for (j, c) in self.history.iter().enumerate() {
            if c.input.len() != li || c.output.len() != lo {
                return Err(LawError::Dimensions(format!(
                    "cycle {j}: input {} / output {} entries, expected {li} / {lo}",
                    c.input.len(),
                    c.output.len()
                )));
            }
            if !all_finite(c.input.as_slice()) || !all_finite(c.output.as_slice()) {
                return Err(LawError::NotFinite(j));
            }
        }
        self.limits
            .check(&self.last()?.input)
            .map_err(LawError::BaseOutsideLimits)
    }
}

/// Whether every entry of `v` is finite; checked a block at a time without a branch per entry
/// (this runs over the whole history at every step).
fn all_finite(v: &[f64]) -> bool {
    v.chunks(16)
        .all(|block| block.iter().fold(true, |ok, x| ok & x.is_finite()))
}

/// How a step ended (stable snake_case names at interfaces).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum StepStatus {
    /// The optimiser reached its tolerances.
    Solved,
    /// The optimiser stopped at reduced tolerances; the input still passed the limit check.
    AlmostSolved,
    /// Robust step whose optimum is no change (`lambda -> infinity`, `du = 0`).
    Stalled,
    /// Law without optimiser; its update was already within the limits.
    Direct,
    /// Law without optimiser; its update was projected onto the limits.
    Projected,
}

impl StepStatus {
    /// Stable snake_case name used at interfaces.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Solved => "solved",
            Self::AlmostSolved => "almost_solved",
            Self::Stalled => "stalled",
            Self::Direct => "direct",
            Self::Projected => "projected",
        }
    }
}

/// What a law reports about its step.
#[derive(Debug, Clone, PartialEq)]
pub struct Diagnostics {
    /// How the step ended.
    pub status: StepStatus,
    /// The paper's multiplier lambda (robust laws; AOILC-N: the largest of the channels'
    /// multipliers); `None` where undefined or infinite.
    pub lambda: Option<f64>,
    /// Optimal objective of the law's program (optimising laws).
    pub objective: Option<f64>,
    /// Robust laws: the exact worst-case cost `max_Delta ||e_j - (G + Delta W) du*||^2_Qe +
    /// ||du*||^2_Qd` at the solver's step `du*`, over the uncertainty set the step was solved
    /// for ([`crate::solver::RobustProblem::worst_case_cost`]); `None` for the other laws.
    ///
    /// - ROILC, AOILC: the paper's single block `||Delta|| <= 1` (A.1), i.e.
    ///   `max_{||v|| <= ||W du*||} ||e_hat - v||^2_Qe + ||du*||^2_Qd`, `e_hat = e_j - G du*`.
    /// - AOILC-N (decoupled channels): the block-diagonal set `Delta = diag(Delta_c)`,
    ///   `||Delta_c|| <= 1` per output channel, i.e. `sum_c q_c (||e_hat_c|| + ||(W du*)_c||)^2 +
    ///   ||du*||^2_Qd`. This is the exact maximum over that set, not a bound (the blocks vary
    ///   independently, so it is the sum of the channels' own exact worst cases); it is at most
    ///   the single-block worst case at the same `du*`, whose set contains this one. On a model
    ///   that is not decoupled AOILC-N solves, and reports, the single block.
    ///
    /// Evaluated at `du*`, not at the applied change: when AOILC-N scales a settled step
    /// (`settled_gain` < 1) the input moves by `settled_gain * du*` and this value is not
    /// re-evaluated there.
    pub worst_case_objective: Option<f64>,
    /// Uncertainty weight factors used (robust laws), per channel.
    pub uncertainty: Option<Vec<f64>>,
    /// Solver iterations (0 for laws without optimiser).
    pub iterations: u32,
    /// Wall time of the step [s].
    pub solve_seconds: f64,
}

/// Next input and diagnostics.
#[derive(Debug, Clone, PartialEq)]
pub struct StepOutcome {
    /// Next input u_{j+1}, lifted, within the limits.
    pub input: DVector<f64>,
    /// How it was obtained.
    pub diagnostics: Diagnostics,
}

/// Why a law produced no next input.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum LawError {
    /// No finished cycle to learn from.
    #[error("history is empty: at least one finished cycle is needed")]
    EmptyHistory,
    /// Vector lengths do not match the model.
    #[error("dimensions: {0}")]
    Dimensions(String),
    /// A cycle holds NaN or infinity.
    #[error("history[{0}] holds a value that is not finite")]
    NotFinite(usize),
    /// The input the step builds on already violates the limits.
    #[error("the last applied input is outside the limits: {0}")]
    BaseOutsideLimits(LimitError),
    /// The optimiser failed.
    #[error(transparent)]
    Solver(#[from] SolverError),
}

/// The last step of every law: [`InputLimits::clamp_forward`] (removes solver tolerance residue
/// from an admissible input) and then the last-sample rule `u(N) = u(N-1)`
/// ([`crate::signal::hold_last_sample`]), which keeps the input admissible (a zero step from an
/// admissible u(N-1)) and changes no output (u(N) reaches none).
pub fn finish_input(limits: &InputLimits, mut input: DVector<f64>) -> DVector<f64> {
    limits.clamp_forward(&mut input);
    crate::signal::hold_last_sample(&mut input, limits.len());
    input
}

/// The common interface of every law.
pub trait LearningLaw: Send {
    /// Which law this is.
    fn kind(&self) -> LawName;
    /// Computes `u_{j+1}` from the finished cycles.
    fn next_input(&mut self, ctx: &StepContext<'_>) -> Result<StepOutcome, LawError>;
    /// The learning supervisor's report on the last step, for a supervised law
    /// ([`LearningSupervisor`]); `None` for a law on its own.
    fn supervision(&self) -> Option<&SupervisorReport> {
        None
    }
}

/// AOILC-N's default measurement noise standard deviation `[M in Nm, Theta in deg]`: that of
/// the simulated patients ([`crate::plant::SimulationOptions::default`]).
pub const AOILC_N_NOISE: [f64; 2] = [0.05, 0.1];

/// A law and its parameters, as configured.
#[derive(Debug, Clone, PartialEq)]
pub enum LawConfig {
    /// P-type with one learning factor.
    Ptype {
        /// eta of eq. (4).
        learning_factor: f64,
    },
    /// HOILC with one learning factor per past cycle, newest first.
    Hoilc {
        /// eta_1, eta_2, ... of eq. (8).
        gains: Vec<f64>,
    },
    /// NOILC.
    Noilc {
        /// eta.
        learning_factor: f64,
        /// q_e, q_delta.
        weights: TrackingWeights,
    },
    /// ROILC with a constant W.
    Roilc {
        /// q_e, q_delta.
        weights: TrackingWeights,
        /// W.
        uncertainty: UncertaintyWeight,
    },
    /// AOILC.
    Aoilc {
        /// q_e, q_delta.
        weights: TrackingWeights,
        /// How W is re-identified; its prior is used until two cycles exist.
        adaptive: AdaptiveWeight,
    },
    /// AOILC-N: AOILC with noise-aware identification, one uncertainty block per channel and
    /// half steps once the moment criterion is met ([`AdaptiveWeight::noise_aware`]).
    AoilcN {
        /// q_e, q_delta.
        weights: TrackingWeights,
        /// How W is re-identified (noise-aware); its prior is used until two cycles exist.
        adaptive: AdaptiveWeight,
    },
}

impl LawConfig {
    /// The paper's parameters (Tab. B.1) for a law; ROILC and AOILC start from
    /// `W = 0.5 G`, a bound on a model whose gains are known to 50 %. AOILC-N is AOILC with
    /// the simulated patients' measurement noise ([`AOILC_N_NOISE`]).
    pub fn paper(kind: LawName) -> Self {
        let robust = TrackingWeights {
            q_e: vec![1.0, 1.0],
            q_delta: vec![1e-3, 1e-3],
        };
        match kind {
            LawName::Ptype => Self::Ptype {
                learning_factor: 0.08,
            },
            LawName::Hoilc => Self::Hoilc {
                gains: vec![0.08, 0.001, 0.0005],
            },
            LawName::Noilc => Self::Noilc {
                learning_factor: 0.7,
                weights: TrackingWeights {
                    q_e: vec![10.0, 10.0],
                    q_delta: vec![1000.0, 1000.0],
                },
            },
            LawName::Roilc => Self::Roilc {
                weights: robust,
                uncertainty: UncertaintyWeight::ScaleModel(vec![0.5, 0.5]),
            },
            LawName::Aoilc => Self::Aoilc {
                weights: robust,
                adaptive: AdaptiveWeight::new(UncertaintyWeight::ScaleModel(vec![0.5, 0.5])),
            },
            LawName::AoilcN => Self::AoilcN {
                weights: robust,
                adaptive: AdaptiveWeight::new(UncertaintyWeight::ScaleModel(vec![0.5, 0.5]))
                    .noise_aware(AOILC_N_NOISE.to_vec()),
            },
        }
    }

    /// Which law.
    pub fn kind(&self) -> LawName {
        match self {
            Self::Ptype { .. } => LawName::Ptype,
            Self::Hoilc { .. } => LawName::Hoilc,
            Self::Noilc { .. } => LawName::Noilc,
            Self::Roilc { .. } => LawName::Roilc,
            Self::Aoilc { .. } => LawName::Aoilc,
            Self::AoilcN { .. } => LawName::AoilcN,
        }
    }

    /// Instantiates the law wrapped in a [`LearningSupervisor`], as every station runs it
    /// ([`LawConfig::build`] gives the plain law).
    pub fn build_supervised(&self, settings: SupervisorSettings) -> LearningSupervisor {
        LearningSupervisor::new(self.build(), settings)
    }

    /// Instantiates the law.
    pub fn build(&self) -> Box<dyn LearningLaw> {
        match self {
            Self::Ptype { learning_factor } => {
                Box::new(HigherOrderIlc::new(LawName::Ptype, vec![*learning_factor]))
            }
            Self::Hoilc { gains } => Box::new(HigherOrderIlc::new(LawName::Hoilc, gains.clone())),
            Self::Noilc {
                learning_factor,
                weights,
            } => Box::new(NormOptimalIlc::new(*learning_factor, weights.clone())),
            Self::Roilc {
                weights,
                uncertainty,
            } => Box::new(RobustIlc::new(
                weights.clone(),
                UncertaintySource::Constant(uncertainty.clone()),
            )),
            Self::Aoilc { weights, adaptive } => Box::new(RobustIlc::new(
                weights.clone(),
                UncertaintySource::Adaptive(adaptive.clone()),
            )),
            Self::AoilcN { weights, adaptive } => {
                Box::new(RobustIlc::noise_aware(weights.clone(), adaptive.clone()))
            }
        }
    }
}
