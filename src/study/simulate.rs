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

/// The calibration cycle's plate path: the nominal model's inverse of the reference shortened
/// at its extended end ([`crate::law::calibration_theta`]), clamped into the limits (the
/// calibration's tilt steps go on it, [`crate::law::calibration_input`]).
pub fn calibration_base(samples: usize, ts: f64, limits: &InputLimits) -> DVector<f64> {
    nominal_first_input(
        &crate::law::calibration_theta(&paper_theta(samples, ts)),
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
    let setup = Setup::paper()?;
    let mut patient = LegPressPatient::with_parameters(params.clone(), setup.ts, options);
    let first = setup.first();
    setup.loaded(law_impl, &mut patient, first, cycles, false)
}

/// The paper's model, limits and reference (N + 1 = 71, Ts = 0.1 s) of the simulations.
struct Setup {
    ts: f64,
    system: LiftedSystem,
    limits: InputLimits,
    reference: DVector<f64>,
}

impl Setup {
    fn paper() -> Result<Self, LawError> {
        let (samples, ts) = (71, 0.1);
        Ok(Self {
            ts,
            system: LiftedSystem::paper(samples, ts)
                .map_err(|e| LawError::Dimensions(e.to_string()))?,
            limits: InputLimits::paper(),
            reference: paper_reference(samples, ts),
        })
    }

    /// The documented first input ([`first_input`]).
    fn first(&self) -> DVector<f64> {
        first_input(self.system.samples(), self.ts, &self.limits)
    }

    /// `cycles` loaded cycles of `law` on `patient` from `input`; each cycle's record carries
    /// the force plate's reading when `measured_force`.
    fn loaded(
        &self,
        law: &mut dyn LearningLaw,
        patient: &mut LegPressPatient,
        mut input: DVector<f64>,
        cycles: usize,
        measured_force: bool,
    ) -> Result<Vec<SimCycle>, LawError> {
        let mut history: Vec<CycleRecord> = Vec::new();
        let mut out = Vec::with_capacity(cycles);
        for cycle in 1..=cycles {
            let output = patient.run(&input);
            let record = CycleRecord::new(input.clone(), output.clone());
            history.push(if measured_force {
                record.with_force(patient.measured_force())
            } else {
                record
            });
            let start = Instant::now();
            let ctx = StepContext {
                system: &self.system,
                limits: &self.limits,
                reference: &self.reference,
                history: &history,
            };
            let step = law.next_input(&ctx)?;
            let seconds = start.elapsed().as_secs_f64();
            let alpha_now = &deinterleave(&input, 2)[0];
            let alpha_next = &deinterleave(&step.input, 2)[0];
            out.push(SimCycle {
                cycle,
                figures: tracking(&self.reference, &output),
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
}

/// Calibration cycles a simulated new patient runs at most: one, and one more if the fit's
/// quality check refused the first.
pub const CALIBRATION_ATTEMPTS: usize = 2;

/// How a new patient's first cycles are run ([`simulate_new_patient`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NewPatient {
    /// Run the calibration cycle first ([`crate::law::calibration_input`]) at the light push
    /// `light_force`, and start the first loaded cycle from its fit.
    pub calibrate: bool,
    /// The robot reports the measured plate force, so the law steps on the force-scheduled
    /// model ([`crate::law::ForceScheduled`]).
    pub measured_force: bool,
    /// The patient's light push during calibration [N] (their own, with their own variation
    /// within the cycle).
    pub light_force: f64,
}

/// A new patient's run: the calibration, if one ran, and the loaded cycles.
#[derive(Debug, Clone, PartialEq)]
pub struct NewPatientRun {
    /// The (last) calibration cycle (at the light push), if one ran.
    pub calibration_cycle: Option<SimCycle>,
    /// What it identified, or why not.
    pub calibration: Option<Result<crate::law::MomentCalibration, crate::law::CalibrationError>>,
    /// The loaded cycles, from 1.
    pub cycles: Vec<SimCycle>,
    /// The supervisor's back-offs over the run (0 for a law on its own).
    pub backoffs: usize,
}

/// A new patient's session: the calibration cycle at a light push if asked (its fit gives
/// the first loaded cycle's tilt and the moment's gain per newton), then `cycles` loaded
/// cycles of `law_impl`, on the force-scheduled model when the force is measured. With
/// neither, exactly [`simulate_patient_with`].
pub fn simulate_new_patient(
    law_impl: Box<dyn LearningLaw>,
    params: &LegParameters,
    cycles: usize,
    options: SimulationOptions,
    new: NewPatient,
) -> Result<NewPatientRun, LawError> {
    let setup = Setup::paper()?;
    let (ts, limits, reference) = (setup.ts, &setup.limits, &setup.reference);
    let mut patient = LegPressPatient::with_parameters(params.clone(), ts, options);
    let nominal = setup.first();
    let (input, calibration_cycle, calibration) = if new.calibrate {
        let base = calibration_base(setup.system.samples(), ts, limits);
        let cal_input = crate::law::calibration_input(&base, limits);
        // a fit the quality check refuses is repeated once, as a therapist would
        let mut attempt = None;
        for _ in 0..CALIBRATION_ATTEMPTS {
            let full = patient.params.force;
            patient.params.force = new.light_force;
            let output = patient.run(&cal_input);
            patient.params.force = full;
            // the fit needs the force the plate measured
            let record = CycleRecord::new(cal_input.clone(), output.clone())
                .with_force(patient.measured_force());
            let fit = crate::law::MomentCalibration::identify(
                &record,
                FirstOrderChannel::PAPER_MOMENT,
                ts,
            );
            let ok = fit.is_ok();
            attempt = Some((output, fit, patient.force().to_vec()));
            if ok {
                break;
            }
        }
        let (output, fit, force) = attempt.ok_or(LawError::EmptyHistory)?;
        // the first loaded cycle along the whole reference
        let theta = deinterleave(reference, 2).swap_remove(1);
        let first = fit.as_ref().map_or_else(
            |_| nominal.clone(),
            |c| c.first_input(&nominal, theta.as_slice(), limits),
        );
        let sim = SimCycle {
            cycle: 0,
            figures: tracking(reference, &output),
            rms_alpha_change: 0.0,
            lambda: None,
            status: crate::law::StepStatus::Direct,
            solve_seconds: 0.0,
            force,
            input: cal_input,
            output,
        };
        (first, Some(sim), Some(fit))
    } else {
        (nominal, None, None)
    };
    let fitted = calibration.as_ref().and_then(|f| f.as_ref().ok().copied());
    let mut law: Box<dyn LearningLaw> = if new.measured_force {
        Box::new(crate::law::ForceScheduled::new(law_impl, fitted))
    } else {
        law_impl
    };
    let out = setup.loaded(
        law.as_mut(),
        &mut patient,
        input,
        cycles,
        new.measured_force,
    )?;
    Ok(NewPatientRun {
        calibration_cycle,
        calibration,
        cycles: out,
        backoffs: law.supervision().map_or(0, |r| r.backoffs),
    })
}
