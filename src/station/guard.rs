//! Runs the learning law under a deadline, on its own thread, so that a law that errs,
//! panics or hangs cannot take the station with it. The law's state is its history (the
//! laws are deterministic functions of it), so a law lost to a panic or a missed deadline is
//! rebuilt from its configuration without losing anything.

use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

use nalgebra::DVector;

use crate::law::{CycleRecord, LearningLaw, StepContext, StepOutcome};
use crate::limits::InputLimits;
use crate::model::LiftedSystem;
use crate::protocol::FaultCode;

/// Why the law gave no usable answer.
#[derive(Debug, Clone, PartialEq)]
pub struct LawFault {
    /// What went wrong.
    pub code: FaultCode,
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
    /// Learned cycles, oldest first (shared with the station; the law's thread lets go of
    /// them before it answers).
    pub history: Arc<Vec<CycleRecord>>,
}

type Job = (Box<dyn LearningLaw>, LawInput);
type Answer = (
    Box<dyn LearningLaw>,
    Result<StepOutcome, crate::law::LawError>,
);

/// The station's law thread, started on first use and kept between cycles (no thread start
/// per step); abandoned when it misses a deadline or panics, and started afresh next time.
#[derive(Default)]
pub struct LawRunner {
    worker: Option<(mpsc::Sender<Job>, mpsc::Receiver<Answer>)>,
}

fn spawn_worker() -> std::io::Result<(mpsc::Sender<Job>, mpsc::Receiver<Answer>)> {
    let (job_tx, job_rx) = mpsc::channel::<Job>();
    let (answer_tx, answer_rx) = mpsc::channel::<Answer>();
    std::thread::Builder::new()
        .name("learning-law".into())
        .spawn(move || {
            while let Ok((mut law, input)) = job_rx.recv() {
                let ctx = StepContext {
                    system: &input.system,
                    limits: &input.limits,
                    reference: &input.reference,
                    history: &input.history,
                };
                let result = law.next_input(&ctx);
                // before the answer: the station then changes its history in place
                drop(input);
                if answer_tx.send((law, result)).is_err() {
                    break; // abandoned after a missed deadline
                }
            }
        })?;
    Ok((job_tx, answer_rx))
}

impl LawRunner {
    /// Runs `law` on `input`; waits at most `deadline`. Returns the law back (unless it was
    /// lost to a panic or is still running past the deadline), the outcome, and the time
    /// taken [s].
    pub fn run(
        &mut self,
        law: Box<dyn LearningLaw>,
        input: LawInput,
        deadline: Duration,
    ) -> (
        Option<Box<dyn LearningLaw>>,
        Result<StepOutcome, LawFault>,
        f64,
    ) {
        let start = Instant::now();
        let mut job = (law, input);
        let (tx, rx) = loop {
            let worker = match self.worker.take() {
                Some(w) => w,
                None => match spawn_worker() {
                    Ok(w) => w,
                    Err(e) => {
                        let fault = LawFault {
                            code: FaultCode::LawFailed,
                            message: format!("could not start the law's thread: {e}"),
                        };
                        return (Some(job.0), Err(fault), 0.0);
                    }
                },
            };
            match worker.0.send(job) {
                Ok(()) => break worker,
                // the thread ended (a panic in an earlier step): start another
                Err(mpsc::SendError(back)) => job = back,
            }
        };
        let answer = rx.recv_timeout(deadline);
        let seconds = start.elapsed().as_secs_f64();
        match answer {
            Ok((law, result)) => {
                self.worker = Some((tx, rx));
                let result = result.map_err(|e| LawFault {
                    code: FaultCode::LawFailed,
                    message: e.to_string(),
                });
                (Some(law), result, seconds)
            }
            Err(mpsc::RecvTimeoutError::Timeout) => (
                None,
                Err(LawFault {
                    code: FaultCode::LawDeadline,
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
                    code: FaultCode::LawPanicked,
                    message: "the law panicked".into(),
                }),
                seconds,
            ),
        }
    }
}
