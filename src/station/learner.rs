//! The learning state of a station's session: the nominal model and reference, the learned
//! history, and the law that turns it into the next input (run by [`LawRunner`]).

use std::sync::Arc;
use std::time::Duration;

use nalgebra::DVector;

use super::guard::{LawFault, LawInput, LawRunner};
use crate::law::{
    CycleRecord, ForceScheduled, LawConfig, LearningLaw, LearningSupervisor, MomentCalibration,
    StepOutcome, SupervisorReport, SupervisorSettings,
};
use crate::limits::InputLimits;
use crate::model::LiftedSystem;
use crate::protocol::{CycleMsg, TrajectoryMsg};
use crate::signal::interleave;
use crate::solver::project_onto_limits;

/// Learned cycles kept for the law (HOILC uses three, AOILC two, the others one).
pub const KEEP_HISTORY: usize = 16;

/// Keeps the last `keep` of `v`, trimming in batches so that pushes stay O(1) amortised.
pub(super) fn trim<T>(v: &mut Vec<T>, keep: usize) {
    if v.len() > 2 * keep {
        v.drain(..v.len() - keep);
    }
}

/// Keeps of the `n = v.len()` records of a reopened station exactly what a station that ran
/// them without a restart holds after [`trim`]ming at every push: all of them up to
/// `2 keep`, then `keep + (n - 2 keep - 1) mod (keep + 1)`. A station reopened by a restart
/// or taken over by another instance then learns exactly as an uninterrupted one (the
/// supervisor's best input is taken over the history it holds).
pub(super) fn resume<T>(v: &mut Vec<T>, keep: usize) {
    let n = v.len();
    if n > 2 * keep {
        let held = keep + (n - 2 * keep - 1) % (keep + 1);
        v.drain(..n - held);
    }
}

/// The law of `config` under the learning supervisor (`law::LearningSupervisor`: it
/// re-identifies the gain, shortens steps and backs off when the moment error grows), as
/// every station runs its configured law. With a calibration fit of the session
/// (`docs/conventions.md` section 4) the supervised law steps on the model scheduled on the
/// last cycle's measured force ([`ForceScheduled`]), its prior gain bound that of
/// [`SupervisorSettings::force_scheduled`]: the configuration `rehab-ilc cohort --calibrate
/// --measured-force` measures (`docs/reproduction.md`).
pub(super) fn supervised(
    config: &LawConfig,
    calibration: Option<&MomentCalibration>,
) -> Box<dyn LearningLaw> {
    match calibration {
        None => Box::new(LearningSupervisor::new(
            config.build(),
            SupervisorSettings::default(),
        )),
        Some(fit) => Box::new(ForceScheduled::new(
            Box::new(LearningSupervisor::new(
                config.build(),
                SupervisorSettings::force_scheduled(),
            )),
            Some(*fit),
        )),
    }
}

/// A submitted cycle as the laws see it (lifted, interleaved per sample). An aborted cycle is
/// completed to the full horizon by [`CycleRecord::aborted`] (zero error where it did not run)
/// with the trajectory `issued` for it and the lifted `reference`. The measured plate force
/// goes with it when the robot sent one ([`CycleRecord::with_force`]: an aborted cycle's last
/// value held to the end).
pub(super) fn record(
    msg: &CycleMsg,
    issued: &TrajectoryMsg,
    reference: &DVector<f64>,
) -> CycleRecord {
    let input = interleave(&[msg.alpha.clone(), msg.y.clone()]);
    let output = interleave(&[msg.m.clone(), msg.theta.clone()]);
    let r = if msg.aborted {
        let issued = interleave(&[issued.alpha.clone(), issued.y.clone()]);
        CycleRecord::aborted(&input, &output, &issued, reference, msg.samples_run())
    } else {
        CycleRecord::new(input, output)
    };
    match &msg.force {
        Some(force) => r.with_force(force),
        None => r,
    }
}

/// Model, reference, learned history and the law.
pub(super) struct Learner {
    /// Nominal lifted model G.
    pub(super) system: LiftedSystem,
    /// Lifted reference `[r_M, r_Theta]` per sample.
    pub(super) reference: DVector<f64>,
    /// The law (taken while it runs on its thread; rebuilt if lost to a fault).
    law: Option<Box<dyn LearningLaw>>,
    /// The thread the law runs on.
    runner: LawRunner,
    /// Learned cycles, oldest first (the last [`KEEP_HISTORY`] after trimming); shared with the
    /// law's thread for a step, not copied (the thread lets go of it before it answers, so the
    /// next change is made in place; only a law abandoned mid-step leaves a copy behind).
    history: Arc<Vec<CycleRecord>>,
    /// The session's calibration fit, if it made one: the law steps on the force-scheduled
    /// model ([`supervised`]).
    calibration: Option<MomentCalibration>,
}

impl Learner {
    /// A learner over `history` with the law of `config` (on the force-scheduled model when
    /// the session has a `calibration` fit).
    pub(super) fn new(
        system: LiftedSystem,
        reference: DVector<f64>,
        config: &LawConfig,
        mut history: Vec<CycleRecord>,
        calibration: Option<MomentCalibration>,
    ) -> Self {
        resume(&mut history, KEEP_HISTORY);
        Self {
            system,
            reference,
            law: Some(supervised(config, calibration.as_ref())),
            runner: LawRunner::default(),
            history: Arc::new(history),
            calibration,
        }
    }

    /// Forgets the history and the calibration and starts the law of `config` afresh (a new
    /// session).
    pub(super) fn reset(&mut self, config: &LawConfig) {
        Arc::make_mut(&mut self.history).clear();
        self.calibration = None;
        self.law = Some(supervised(config, None));
    }

    /// Switches to the law of `config` (a therapist's choice), keeping the calibration.
    pub(super) fn switch_law(&mut self, config: &LawConfig) {
        self.law = Some(supervised(config, self.calibration.as_ref()));
    }

    /// A calibration cycle's fit: the law of `config` steps on the model it schedules from
    /// now on (the history stays).
    pub(super) fn calibrate(&mut self, fit: MomentCalibration, config: &LawConfig) {
        self.calibration = Some(fit);
        self.switch_law(config);
    }

    /// The session's calibration fit in force.
    pub(super) fn calibration(&self) -> Option<&MomentCalibration> {
        self.calibration.as_ref()
    }

    /// Replaces the law (as it is: a custom law runs unsupervised).
    pub(super) fn replace_law(&mut self, law: Box<dyn LearningLaw>) {
        self.law = Some(law);
    }

    /// The supervisor's report on the last step, if the law is supervised.
    pub(super) fn supervision(&self) -> Option<&SupervisorReport> {
        self.law.as_ref().and_then(|l| l.supervision())
    }

    /// Learns from `record` tentatively: runs the law of `config` on the history with it
    /// under `deadline`. On success the record stays in the history until
    /// [`Learner::forget_last`] takes it back; on a fault it is taken back at once (two cycles
    /// with the same input tell the learner nothing; AOILC would identify W from 0 / 0).
    pub(super) fn learn(
        &mut self,
        record: CycleRecord,
        limits: &InputLimits,
        config: &LawConfig,
        deadline: Duration,
    ) -> Result<(StepOutcome, f64), LawFault> {
        Arc::make_mut(&mut self.history).push(record);
        let calibration = self.calibration;
        let rebuilt = || supervised(config, calibration.as_ref());
        let law = self.law.take().unwrap_or_else(rebuilt);
        let input = LawInput {
            system: self.system.clone(),
            limits: limits.clone(),
            reference: self.reference.clone(),
            history: Arc::clone(&self.history),
        };
        let (law, result, seconds) = self.runner.run(law, input, deadline);
        self.law = Some(law.unwrap_or_else(rebuilt));
        if result.is_err() {
            Arc::make_mut(&mut self.history).pop();
        }
        result.map(|out| (out, seconds))
    }

    /// Takes back the record of the last successful [`Learner::learn`] (its step was not
    /// sent, or its commit failed).
    pub(super) fn forget_last(&mut self) {
        Arc::make_mut(&mut self.history).pop();
    }

    /// Keeps the history bounded.
    pub(super) fn trim(&mut self) {
        trim(Arc::make_mut(&mut self.history), KEEP_HISTORY);
    }

    /// A cycle whose applied input lies outside `limits` (the robot ran the trajectory a
    /// limits override superseded, or tracked a saturated bound with a small error) is
    /// learned from as if the closest admissible input `u'` had been applied: the output is
    /// moved by the nominal model, `y' = y + G (u' - u)`. The laws see the same predicted
    /// error `e - G (u_next - u)` as without the shift (so the step is unchanged in its
    /// tracking term), and their base input is admissible.
    pub(super) fn rebase(&self, mut r: CycleRecord, limits: &InputLimits) -> CycleRecord {
        if limits.check(&r.input).is_ok() {
            return r;
        }
        let admissible = project_onto_limits(&self.system, limits, &r.input).unwrap_or_else(|_| {
            let mut u = r.input.clone();
            limits.clamp_forward(&mut u);
            u
        });
        r.output += self.system.apply(&(&admissible - &r.input));
        r.input = admissible;
        r
    }
}

#[cfg(test)]
mod resume_tests {
    use super::{resume, trim};

    /// Resuming from all records holds what trimming at every push holds.
    #[test]
    fn resuming_holds_what_an_uninterrupted_run_holds() {
        for keep in [1, 2, 5, 16] {
            let mut running = Vec::new();
            for n in 1..=200_usize {
                running.push(n);
                trim(&mut running, keep);
                let mut reopened: Vec<usize> = (1..=n).collect();
                resume(&mut reopened, keep);
                assert_eq!(reopened, running, "keep {keep}, n {n}");
            }
        }
    }
}
