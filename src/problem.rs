//! The offline problem format of `rehab-ilc step` (JSON Schema in `proto/`).
//!
//! Units: alpha in deg, y in m, M in Nm, Theta in deg, time in s. Arrays are per channel and
//! hold `samples` values each, sample k at time `k * ts`.

use nalgebra::DVector;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::law::{AdaptiveWeight, CycleRecord, LawConfig, StepContext, StepOutcome, AOILC_N_NOISE};
use crate::limits::{ChannelLimits, InputLimits, LimitError};
use crate::model::{FirstOrderChannel, LiftedSystem};
use crate::protocol::decode_strict;
use crate::reference::paper_theta;
use crate::signal::{deinterleave, interleave};
use crate::solver::{TrackingWeights, UncertaintyWeight};

/// Law names at the interface: the law registry's [`crate::law::LawName`].
pub use crate::law::LawName;

/// A learning step to compute from recorded cycles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StepProblem {
    /// Samples per cycle, N + 1 (the paper: 71).
    pub samples: usize,
    /// Sample time [s] (the paper: 0.1).
    pub ts: f64,
    /// Nominal first-order model per channel; default the paper's identified model.
    #[serde(default)]
    pub model: Option<ModelSpec>,
    /// Input limits; default the device's hard limits (Tab. B.1).
    #[serde(default)]
    pub limits: Option<LimitsSpec>,
    /// The learning law and its weights.
    pub law: LawSpec,
    /// Reference; default `r_M = 0`, `r_Theta` the paper's polynomial (eq. 7).
    #[serde(default)]
    pub reference: Option<ReferenceSpec>,
    /// Finished cycles, oldest first; at least one.
    pub history: Vec<CycleSpec>,
}

/// First-order model `K / (tau s + 1)` of one channel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ChannelSpec {
    /// Static gain K (Nm/deg for alpha -> M, deg/m for y -> Theta).
    pub gain: f64,
    /// Time constant [s].
    pub tau: f64,
}

/// The nominal model G of eq. (14).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ModelSpec {
    /// alpha [deg] -> M [Nm]; the paper: gain -11.45, tau 0.1.
    pub alpha_to_m: ChannelSpec,
    /// y [m] -> Theta [deg]; the paper: gain -600, tau 0.01.
    pub y_to_theta: ChannelSpec,
}

impl ModelSpec {
    /// The paper's identified model (Tab. B.1).
    pub fn paper() -> Self {
        let c = |ch: FirstOrderChannel| ChannelSpec {
            gain: ch.gain,
            tau: ch.tau,
        };
        Self {
            alpha_to_m: c(FirstOrderChannel::PAPER_MOMENT),
            y_to_theta: c(FirstOrderChannel::PAPER_FLEXION),
        }
    }

    /// Validated channels `[alpha -> M, y -> Theta]`; errors name the field under `model.`.
    pub fn to_channels(&self) -> Result<Vec<FirstOrderChannel>, ProblemError> {
        let mut channels = Vec::new();
        for (name, ch) in [
            ("model.alpha_to_m", self.alpha_to_m),
            ("model.y_to_theta", self.y_to_theta),
        ] {
            if !(ch.gain.is_finite() && ch.gain != 0.0) {
                return Err(ProblemError::new(
                    format!("{name}.gain"),
                    format!("must be finite and non-zero, got {}", ch.gain),
                ));
            }
            if !(ch.tau.is_finite() && ch.tau > 0.0) {
                return Err(ProblemError::new(
                    format!("{name}.tau"),
                    format!("must be a positive number of seconds, got {}", ch.tau),
                ));
            }
            channels.push(FirstOrderChannel {
                gain: ch.gain,
                tau: ch.tau,
            });
        }
        Ok(channels)
    }
}

/// Bounds (9d) and per-sample rate bounds (9e).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LimitsSpec {
    /// `[min, max]` of alpha [deg].
    pub alpha: [f64; 2],
    /// `[min, max]` of y [m].
    pub y: [f64; 2],
    /// Largest `|alpha(k) - alpha(k-1)|` [deg per sample].
    pub alpha_rate: f64,
    /// Largest `|y(k) - y(k-1)|` [m per sample].
    pub y_rate: f64,
}

impl LimitsSpec {
    /// Validated limits; errors name the field under `limits.`.
    pub fn to_limits(&self) -> Result<InputLimits, ProblemError> {
        let l = self;
        InputLimits::new(vec![
            ChannelLimits {
                min: l.alpha[0],
                max: l.alpha[1],
                rate: l.alpha_rate,
            },
            ChannelLimits {
                min: l.y[0],
                max: l.y[1],
                rate: l.y_rate,
            },
        ])
        .map_err(|e| match e {
            LimitError::Infeasible { field, reason } => {
                ProblemError::new(format!("limits.{field}"), reason)
            }
            other => ProblemError::new("limits", other.to_string()),
        })
    }
}

impl From<&InputLimits> for LimitsSpec {
    fn from(l: &InputLimits) -> Self {
        let c = l.channels();
        Self {
            alpha: [c[0].min, c[0].max],
            y: [c[1].min, c[1].max],
            alpha_rate: c[0].rate,
            y_rate: c[1].rate,
        }
    }
}

/// A number for every channel, or one list with one number per channel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(untagged)]
pub enum PerChannel {
    /// Same value for every channel.
    All(f64),
    /// One value per channel, `[M or alpha, Theta or y]`.
    Each(Vec<f64>),
}

impl PerChannel {
    fn expand(&self, field: &str) -> Result<Vec<f64>, ProblemError> {
        let v = match self {
            Self::All(x) => vec![*x; 2],
            Self::Each(v) => v.clone(),
        };
        if v.len() != 2 {
            return Err(ProblemError::new(
                field,
                format!("expected 2 entries, got {}", v.len()),
            ));
        }
        Ok(v)
    }
}

/// The uncertainty weight W of (A.2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub enum UncertaintySpec {
    /// `W = w G` (per output channel when a list is given).
    ScaleModel(PerChannel),
    /// `W = w I` (per channel when a list is given).
    ScaleIdentity(PerChannel),
}

/// Which law, and its weights. Missing weights take the paper's values (Tab. B.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LawSpec {
    /// The law, by its registry name ([`LawName`]).
    pub kind: LawName,
    /// Error weight per output channel `[q_M, q_Theta]` (noilc: 10, roilc/aoilc: 1).
    #[serde(default)]
    pub q_e: Option<PerChannel>,
    /// Input-change weight per input channel `[q_alpha, q_y]` (noilc: 1000, roilc/aoilc: 1e-3).
    #[serde(default)]
    pub q_delta: Option<PerChannel>,
    /// eta: ptype 0.08, noilc 0.7; in (0, 1].
    #[serde(default)]
    pub learning_factor: Option<f64>,
    /// HOILC learning factors, last cycle first (the paper: [0.08, 0.001, 0.0005]).
    #[serde(default)]
    pub gains: Option<Vec<f64>>,
    /// W for roilc (constant) and aoilc, aoilc-n (prior until two cycles exist); default
    /// `scale_model` 0.5.
    #[serde(default)]
    pub uncertainty: Option<UncertaintySpec>,
    /// AOILC, AOILC-N: safety factor (>= 1) on the identified bound; default 1.2.
    #[serde(default)]
    pub safety_factor: Option<f64>,
    /// AOILC-N: measurement noise standard deviation `[M in Nm, Theta in deg]`, subtracted
    /// before W is identified (see `docs/reproduction.md`); default `[0.05, 0.1]`.
    #[serde(default)]
    pub noise: Option<PerChannel>,
}

impl LawSpec {
    /// A law with every weight at the paper's value.
    pub fn paper(kind: LawName) -> Self {
        Self {
            kind,
            q_e: None,
            q_delta: None,
            learning_factor: None,
            gains: None,
            uncertainty: None,
            safety_factor: None,
            noise: None,
        }
    }

    /// The validated law; errors name the field under `law.`, parameters that the law does
    /// not use are refused.
    pub fn to_config(&self) -> Result<LawConfig, ProblemError> {
        let spec = self;
        let kind = spec.kind;
        let given = [
            ("learning_factor", spec.learning_factor.is_some()),
            ("gains", spec.gains.is_some()),
            ("q_e", spec.q_e.is_some()),
            ("q_delta", spec.q_delta.is_some()),
            ("uncertainty", spec.uncertainty.is_some()),
            ("safety_factor", spec.safety_factor.is_some()),
            ("noise", spec.noise.is_some()),
        ];
        let used = parameters(kind);
        if let Some((name, _)) = given.iter().find(|(n, g)| *g && !used.contains(n)) {
            let hint = match (kind, *name) {
                (LawName::Aoilc, "noise") => " (the noise-aware variant is the law aoilc-n)",
                _ => "",
            };
            return Err(ProblemError::new(
                format!("law.{name}"),
                format!(
                    "not a parameter of {kind}{hint}; its parameters: {}",
                    used.join(", ")
                ),
            ));
        }
        let mut config = LawConfig::paper(kind);
        let eta = |default: f64| -> Result<f64, ProblemError> {
            let v = spec.learning_factor.unwrap_or(default);
            if v.is_finite() && v > 0.0 && v <= 1.0 {
                Ok(v)
            } else {
                Err(ProblemError::new(
                    "law.learning_factor",
                    format!("must lie in (0, 1], got {v}"),
                ))
            }
        };
        let weights = |w: &TrackingWeights| -> Result<TrackingWeights, ProblemError> {
            let q_e = match &spec.q_e {
                Some(p) => p.expand("law.q_e")?,
                None => w.q_e.clone(),
            };
            let q_delta = match &spec.q_delta {
                Some(p) => p.expand("law.q_delta")?,
                None => w.q_delta.clone(),
            };
            positive_all("law.q_e", &q_e, false)?;
            positive_all("law.q_delta", &q_delta, true)?;
            Ok(TrackingWeights { q_e, q_delta })
        };
        let uncertainty = |default: &UncertaintyWeight| -> Result<UncertaintyWeight, ProblemError> {
            let w = match &spec.uncertainty {
                None => return Ok(default.clone()),
                Some(UncertaintySpec::ScaleModel(p)) => {
                    UncertaintyWeight::ScaleModel(p.expand("law.uncertainty.scale_model")?)
                }
                Some(UncertaintySpec::ScaleIdentity(p)) => {
                    UncertaintyWeight::ScaleIdentity(p.expand("law.uncertainty.scale_identity")?)
                }
            };
            positive_all("law.uncertainty", w.factors(), true)?;
            Ok(w)
        };
        // AOILC's W identification: the prior and the safety factor (AOILC-N adds the noise)
        let adaptive_weight = |paper: &AdaptiveWeight| -> Result<AdaptiveWeight, ProblemError> {
            let mut a = AdaptiveWeight::new(uncertainty(&paper.prior)?);
            if let Some(s) = spec.safety_factor {
                if !(s.is_finite() && s >= 1.0) {
                    return Err(ProblemError::new(
                        "law.safety_factor",
                        format!("must be a finite number >= 1, got {s}"),
                    ));
                }
                a.safety = s;
            }
            Ok(a)
        };
        match &mut config {
            LawConfig::Ptype { learning_factor } => *learning_factor = eta(*learning_factor)?,
            LawConfig::Hoilc { gains } => {
                if let Some(g) = &spec.gains {
                    if g.is_empty() {
                        return Err(ProblemError::new("law.gains", "need at least one gain"));
                    }
                    for (i, &x) in g.iter().enumerate() {
                        if !(x.is_finite() && (0.0..=1.0).contains(&x)) {
                            return Err(ProblemError::new(
                                format!("law.gains[{i}]"),
                                format!("must lie in [0, 1], got {x}"),
                            ));
                        }
                    }
                    *gains = g.clone();
                }
            }
            LawConfig::Noilc {
                learning_factor,
                weights: w,
            } => {
                *learning_factor = eta(*learning_factor)?;
                *w = weights(w)?;
            }
            LawConfig::Roilc {
                weights: w,
                uncertainty: u,
            } => {
                *w = weights(w)?;
                *u = uncertainty(u)?;
            }
            LawConfig::Aoilc {
                weights: w,
                adaptive,
            } => {
                *w = weights(w)?;
                *adaptive = adaptive_weight(adaptive)?;
            }
            LawConfig::AoilcN {
                weights: w,
                adaptive,
            } => {
                *w = weights(w)?;
                let noise = match &spec.noise {
                    Some(n) => n.expand("law.noise")?,
                    None => adaptive
                        .noise
                        .clone()
                        .unwrap_or_else(|| AOILC_N_NOISE.to_vec()),
                };
                positive_all("law.noise", &noise, true)?;
                *adaptive = adaptive_weight(adaptive)?.noise_aware(noise);
            }
        }
        Ok(config)
    }
}

/// The `law.` fields of the `step` format that a law takes (others are refused).
pub fn parameters(law: LawName) -> &'static [&'static str] {
    match law {
        LawName::Ptype => &["learning_factor"],
        LawName::Hoilc => &["gains"],
        LawName::Noilc => &["learning_factor", "q_e", "q_delta"],
        LawName::Roilc => &["q_e", "q_delta", "uncertainty"],
        LawName::Aoilc => &["q_e", "q_delta", "uncertainty", "safety_factor"],
        LawName::AoilcN => &["q_e", "q_delta", "uncertainty", "safety_factor", "noise"],
    }
}

/// Reference trajectories, `samples` values each.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ReferenceSpec {
    /// Knee adduction moment reference [Nm].
    pub m: Vec<f64>,
    /// Knee flexion reference [deg].
    pub theta: Vec<f64>,
}

/// One finished cycle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CycleSpec {
    /// Applied plate tilt [deg].
    pub alpha: Vec<f64>,
    /// Applied plate position [m].
    pub y: Vec<f64>,
    /// Measured knee adduction moment [Nm].
    pub m: Vec<f64>,
    /// Measured knee flexion [deg].
    pub theta: Vec<f64>,
    /// Measured plate normal force [N] (positive pushing against the plate), `samples` values,
    /// finite and >= 0; absent when it was not measured.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub force: Option<Vec<f64>>,
}

/// The answer of `rehab-ilc step`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StepReply {
    /// Next plate tilt [deg], `samples` values.
    pub alpha: Vec<f64>,
    /// Next plate position [m], `samples` values.
    pub y: Vec<f64>,
    /// How the step was obtained.
    pub diagnostics: DiagnosticsReply,
}

/// Diagnostics of one step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct DiagnosticsReply {
    /// Law that computed the step.
    pub law: LawName,
    /// `solved`, `almost_solved`, `stalled` (robust optimum is no change, lambda infinite),
    /// `direct` (ptype/hoilc update within limits) or `projected` (projected onto the limits).
    pub status: crate::law::StepStatus,
    /// The paper's lambda (robust laws); null where undefined or infinite (see `status`).
    pub lambda: Option<f64>,
    /// Optimal objective of the law's program; null for ptype/hoilc.
    pub objective: Option<f64>,
    /// Exact worst-case cost (A.1) at the returned input; null for non-robust laws.
    pub worst_case_objective: Option<f64>,
    /// Uncertainty factors w per output channel used by the robust laws.
    pub uncertainty: Option<Vec<f64>>,
    /// Solver iterations.
    pub iterations: u32,
    /// Wall time of the step [s].
    pub solve_seconds: f64,
}

/// A problem that cannot be solved as given, naming the offending field.
#[derive(Debug, Error, Clone, PartialEq)]
#[error("{field}: {message}")]
pub struct ProblemError {
    /// JSON path of the field, e.g. `history[0].alpha[3]`.
    pub field: String,
    /// What is wrong.
    pub message: String,
}

impl ProblemError {
    fn new(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            message: message.into(),
        }
    }
}

/// Most samples per cycle accepted anywhere (10 000: a 7 s cycle at 0.7 ms); a larger number
/// is refused before anything is allocated for it.
pub const MAX_SAMPLES: usize = 10_000;

/// Largest `step` problem accepted [bytes] (16 MiB; a 701-sample problem with three cycles of
/// history is about 0.2 MB). Larger input is refused before parsing.
pub const MAX_PROBLEM_BYTES: usize = 16 << 20;

/// Parses a problem strictly ([`decode_strict`]: one JSON value, no trailing data, no unknown
/// fields), reporting the JSON path of any field that does not fit the format.
pub fn parse_problem(json: &str) -> Result<StepProblem, ProblemError> {
    if json.len() > MAX_PROBLEM_BYTES {
        return Err(ProblemError::new(
            "problem",
            format!(
                "{} bytes exceed the limit of {MAX_PROBLEM_BYTES}",
                json.len()
            ),
        ));
    }
    decode_strict(json.as_bytes()).map_err(|e| {
        let field = if e.path.is_empty() {
            "problem".to_string()
        } else {
            e.path
        };
        ProblemError::new(field, e.message)
    })
}

/// A validated problem, ready to run.
#[derive(Debug, Clone)]
pub struct PreparedStep {
    /// Nominal lifted model.
    pub system: LiftedSystem,
    /// Limits.
    pub limits: InputLimits,
    /// Lifted reference.
    pub reference: DVector<f64>,
    /// Lifted history.
    pub history: Vec<CycleRecord>,
    /// Law.
    pub law: LawConfig,
}

impl PreparedStep {
    /// Runs the law once.
    pub fn run(&self) -> Result<StepOutcome, crate::law::LawError> {
        let ctx = StepContext {
            system: &self.system,
            limits: &self.limits,
            reference: &self.reference,
            history: &self.history,
        };
        self.law.build().next_input(&ctx)
    }
}

fn finite(field: &str, v: f64) -> Result<f64, ProblemError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(ProblemError::new(
            field,
            format!("not a finite number: {v}"),
        ))
    }
}

fn series(field: &str, v: &[f64], samples: usize) -> Result<Vec<f64>, ProblemError> {
    if v.len() != samples {
        return Err(ProblemError::new(
            field,
            format!("expected {samples} values (samples), got {}", v.len()),
        ));
    }
    for (k, &x) in v.iter().enumerate() {
        finite(&format!("{field}[{k}]"), x)?;
    }
    Ok(v.to_vec())
}

fn positive_all(field: &str, v: &[f64], allow_zero: bool) -> Result<(), ProblemError> {
    for (i, &x) in v.iter().enumerate() {
        let ok = x.is_finite() && (x > 0.0 || (allow_zero && x == 0.0));
        if !ok {
            let need = if allow_zero { ">= 0" } else { "> 0" };
            return Err(ProblemError::new(
                format!("{field}[{i}]"),
                format!("must be finite and {need}, got {x}"),
            ));
        }
    }
    Ok(())
}

impl StepProblem {
    /// Validates every field and builds the engine objects.
    pub fn prepare(&self) -> Result<PreparedStep, ProblemError> {
        if self.samples < 2 {
            return Err(ProblemError::new("samples", "need at least 2 samples"));
        }
        if self.samples > MAX_SAMPLES {
            return Err(ProblemError::new(
                "samples",
                format!(
                    "at most {MAX_SAMPLES} samples per cycle, got {}",
                    self.samples
                ),
            ));
        }
        if !(self.ts.is_finite() && self.ts > 0.0) {
            return Err(ProblemError::new(
                "ts",
                format!("must be a positive number of seconds, got {}", self.ts),
            ));
        }
        let channels = self.model.unwrap_or_else(ModelSpec::paper).to_channels()?;
        let system = LiftedSystem::from_channels(&channels, self.samples, self.ts)
            .map_err(|e| ProblemError::new("model", e.to_string()))?;
        let limits = self.limits()?;
        let reference = self.reference()?;
        let history = self.history()?;
        if let Some(last) = history.last() {
            let idx = history.len() - 1;
            limits.check(&last.input).map_err(|e| match e {
                LimitError::Violated {
                    channel,
                    sample,
                    value,
                    bound,
                } => ProblemError::new(
                    format!("history[{idx}].{channel}[{sample}]"),
                    format!(
                        "the last applied input must respect the limits: {value} violates {bound}"
                    ),
                ),
                other => ProblemError::new("limits", other.to_string()),
            })?;
        }
        let law = self.law.to_config()?;
        Ok(PreparedStep {
            system,
            limits,
            reference,
            history,
            law,
        })
    }

    fn limits(&self) -> Result<InputLimits, ProblemError> {
        match self.limits {
            None => Ok(InputLimits::paper()),
            Some(l) => l.to_limits(),
        }
    }

    fn reference(&self) -> Result<DVector<f64>, ProblemError> {
        let (m, theta) = match &self.reference {
            None => (vec![0.0; self.samples], paper_theta(self.samples, self.ts)),
            Some(r) => (
                series("reference.m", &r.m, self.samples)?,
                series("reference.theta", &r.theta, self.samples)?,
            ),
        };
        Ok(interleave(&[m, theta]))
    }

    fn history(&self) -> Result<Vec<CycleRecord>, ProblemError> {
        if self.history.is_empty() {
            return Err(ProblemError::new(
                "history",
                "at least one finished cycle is needed",
            ));
        }
        self.history
            .iter()
            .enumerate()
            .map(|(j, c)| {
                let f = |name: &str, v: &[f64]| {
                    series(&format!("history[{j}].{name}"), v, self.samples)
                };
                let record = CycleRecord::new(
                    interleave(&[f("alpha", &c.alpha)?, f("y", &c.y)?]),
                    interleave(&[f("m", &c.m)?, f("theta", &c.theta)?]),
                );
                Ok(match &c.force {
                    None => record,
                    Some(force) => {
                        let name = format!("history[{j}].force");
                        series(&name, force, self.samples)?;
                        if let Some(k) = force.iter().position(|x| *x < 0.0) {
                            return Err(ProblemError::new(
                                format!("{name}[{k}]"),
                                format!(
                                    "a plate force is >= 0 N (pushing against the plate), got {}",
                                    force[k]
                                ),
                            ));
                        }
                        record.with_force(force)
                    }
                })
            })
            .collect()
    }
}

/// Converts an outcome to the reply format.
pub fn reply(kind: LawName, outcome: &StepOutcome) -> StepReply {
    let mut ch = deinterleave(&outcome.input, 2).into_iter();
    let alpha = ch.next().unwrap_or_default();
    let y = ch.next().unwrap_or_default();
    let d = &outcome.diagnostics;
    StepReply {
        alpha,
        y,
        diagnostics: DiagnosticsReply {
            law: kind,
            status: d.status,
            lambda: d.lambda,
            objective: d.objective,
            worst_case_objective: d.worst_case_objective,
            uncertainty: d.uncertainty.clone(),
            iterations: d.iterations,
            solve_seconds: d.solve_seconds,
        },
    }
}

/// Parses, validates and runs a problem: the whole of `rehab-ilc step`.
pub fn solve_json(json: &str) -> Result<StepReply, StepError> {
    let problem = parse_problem(json)?;
    let prepared = problem.prepare()?;
    let outcome = prepared.run()?;
    Ok(reply(prepared.law.kind(), &outcome))
}

/// Why `rehab-ilc step` produced no trajectory.
#[derive(Debug, Error)]
pub enum StepError {
    /// The input does not describe a valid problem.
    #[error("invalid problem: {0}")]
    Problem(#[from] ProblemError),
    /// The law failed on a valid problem.
    #[error("step failed: {0}")]
    Law(#[from] crate::law::LawError),
}
