//! A closed-loop learning run on a simulated patient, without network or storage.

use std::time::Instant;

use nalgebra::DVector;

use crate::law::{CycleRecord, LawConfig, LawError, LearningLaw, StepContext};
use crate::limits::InputLimits;
use crate::metrics::{rms_change, tracking, TrackingFigures};
use crate::model::{FirstOrderChannel, LiftedSystem};
use crate::plant::{
    nominal_first_input, KneeType, LegParameters, LegPressPatient, OperatingPoint,
    SimulationOptions,
};
use crate::reference::{paper_reference, paper_theta};
use crate::signal::deinterleave;

/// One simulated cycle.
#[derive(Debug, Clone, PartialEq)]
pub struct SimCycle {
    /// Cycle number, from 1.
    pub cycle: usize,
    /// Applied input (lifted).
    pub input: DVector<f64>,
    /// Measured output (lifted).
    pub output: DVector<f64>,
    /// Tracking figures of the cycle.
    pub figures: TrackingFigures,
    /// RMS change of alpha to the next cycle's input [deg].
    pub rms_alpha_change: f64,
    /// The paper's lambda of the step after this cycle (robust laws).
    pub lambda: Option<f64>,
    /// Step status.
    pub status: crate::law::StepStatus,
    /// Time of the step after this cycle [s].
    pub solve_seconds: f64,
    /// Plate force of the cycle, per sample [N].
    pub force: Vec<f64>,
}

/// The documented first input: alpha = 0, y the nominal model's inverse of the reference around
/// the operating point, clamped into the limits.
pub fn first_input(samples: usize, ts: f64, limits: &InputLimits) -> DVector<f64> {
    nominal_first_input(
        &paper_theta(samples, ts),
        FirstOrderChannel::PAPER_FLEXION,
        OperatingPoint::leg_press(),
        limits,
    )
}

/// Runs `cycles` cycles of `law` on a named knee with the paper's model, limits and reference
/// (N + 1 = 71, Ts = 0.1 s).
pub fn simulate(
    law: &LawConfig,
    knee: KneeType,
    cycles: usize,
    options: SimulationOptions,
) -> Result<Vec<SimCycle>, LawError> {
    simulate_patient(law, &LegParameters::of(knee), cycles, options)
}

/// Runs `cycles` cycles of `law` on a patient with the given parameters (e.g. a
/// [`crate::plant::Population`] member with its session options), with the paper's model,
/// limits and reference (N + 1 = 71, Ts = 0.1 s).
pub fn simulate_patient(
    law: &LawConfig,
    params: &LegParameters,
    cycles: usize,
    options: SimulationOptions,
) -> Result<Vec<SimCycle>, LawError> {
    simulate_patient_with(law.build().as_mut(), params, cycles, options)
}

/// [`simulate_patient`] with an instantiated law (e.g. a [`crate::law::LearningSupervisor`]).
pub fn simulate_patient_with(
    law_impl: &mut dyn LearningLaw,
    params: &LegParameters,
    cycles: usize,
    options: SimulationOptions,
) -> Result<Vec<SimCycle>, LawError> {
    let (samples, ts) = (71, 0.1);
    let system =
        LiftedSystem::paper(samples, ts).map_err(|e| LawError::Dimensions(e.to_string()))?;
    let limits = InputLimits::paper();
    let reference = paper_reference(samples, ts);
    let mut patient = LegPressPatient::with_parameters(params.clone(), ts, options);
    let mut input = first_input(samples, ts, &limits);
    let mut history: Vec<CycleRecord> = Vec::new();
    let mut out = Vec::with_capacity(cycles);
    for cycle in 1..=cycles {
        let output = patient.run(&input);
        history.push(CycleRecord {
            input: input.clone(),
            output: output.clone(),
            samples_run: None,
            force: None,
        });
        let start = Instant::now();
        let ctx = StepContext {
            system: &system,
            limits: &limits,
            reference: &reference,
            history: &history,
        };
        let step = law_impl.next_input(&ctx)?;
        let seconds = start.elapsed().as_secs_f64();
        let alpha_now = &deinterleave(&input, 2)[0];
        let alpha_next = &deinterleave(&step.input, 2)[0];
        out.push(SimCycle {
            cycle,
            figures: tracking(&reference, &output),
            rms_alpha_change: rms_change(alpha_now, alpha_next),
            lambda: step.diagnostics.lambda,
            status: step.diagnostics.status,
            solve_seconds: seconds,
            force: patient.force().to_vec(),
            input: input.clone(),
            output,
        });
        input = step.input;
    }
    Ok(out)
}
