//! Runs the learning law under a deadline, on its own thread, so that a law that errs,
//! panics or hangs cannot take the station with it. The law's state is its history (the
//! laws are deterministic functions of it), so a law lost to a panic or a missed deadline is
//! rebuilt from its configuration without losing anything.

use std::sync::mpsc;
use std::time::{Duration, Instant};

use nalgebra::DVector;

use crate::law::{CycleRecord, LearningLaw, StepContext, StepOutcome};
use crate::limits::InputLimits;
use crate::model::LiftedSystem;

/// Why the law gave no usable answer.
#[derive(Debug, Clone, PartialEq)]
pub struct LawFault {
    /// `law_failed`, `law_panicked` or `law_deadline`.
    pub code: &'static str,
    /// Detail.
    pub message: String,
}

/// What the law needs, owned (it crosses to the law's thread).
pub struct LawInput {
    /// Nominal lifted model.
    pub system: LiftedSystem,
    /// Limits in force.
    pub limits: InputLimits,
    /// Lifted reference.
    pub reference: DVector<f64>,
    /// Learned cycles, oldest first.
    pub history: Vec<CycleRecord>,
}

/// Runs `law` on `input`; waits at most `deadline`. Returns the law back (unless it was lost
/// to a panic or is still running past the deadline) and the outcome with the time taken.
pub fn run_law(
    mut law: Box<dyn LearningLaw>,
    input: LawInput,
    deadline: Duration,
) -> (
    Option<Box<dyn LearningLaw>>,
    Result<StepOutcome, LawFault>,
    f64,
) {
    let (tx, rx) = mpsc::channel();
    let start = Instant::now();
    let spawned = std::thread::Builder::new()
        .name("learning-law".into())
        .spawn(move || {
            let ctx = StepContext {
                system: &input.system,
                limits: &input.limits,
                reference: &input.reference,
                history: &input.history,
            };
            let result = law.next_input(&ctx);
            let _ = tx.send((law, result));
        });
    if let Err(e) = spawned {
        return (
            None,
            Err(LawFault {
                code: "law_failed",
                message: format!("could not start the law's thread: {e}"),
            }),
            0.0,
        );
    }
    let answer = rx.recv_timeout(deadline);
    let seconds = start.elapsed().as_secs_f64();
    match answer {
        Ok((law, Ok(outcome))) => (Some(law), Ok(outcome), seconds),
        Ok((law, Err(e))) => (
            Some(law),
            Err(LawFault {
                code: "law_failed",
                message: e.to_string(),
            }),
            seconds,
        ),
        Err(mpsc::RecvTimeoutError::Timeout) => (
            None,
            Err(LawFault {
                code: "law_deadline",
                message: format!(
                    "the law took longer than its deadline of {} ms",
                    deadline.as_millis()
                ),
            }),
            seconds,
        ),
        Err(mpsc::RecvTimeoutError::Disconnected) => (
            None,
            Err(LawFault {
                code: "law_panicked",
                message: "the law panicked".into(),
            }),
            seconds,
        ),
    }
}
