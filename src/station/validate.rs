//! Validation of a submitted cycle: lengths, finiteness, plausible ranges, applied vs issued.

use crate::limits::InputLimits;
use crate::protocol::{CycleMsg, ErrorCode, TrajectoryMsg};

/// Plausible external knee adduction moment [Nm]: beyond this the measurement pipeline is
/// broken (1000 N plate force on a lever of at most 0.15 m).
pub const M_RANGE: (f64, f64) = (-150.0, 150.0);
/// Plausible knee flexion [deg] in this sign convention (flexion negative): from full extension
/// with slight hyperextension (+10) to deep flexion (-140).
pub const THETA_RANGE: (f64, f64) = (-140.0, 10.0);
/// Plausible plate normal force [N] (`CycleMsg.force`): never negative (the plate cannot pull
/// the foot), at most twice the heaviest leg-press load (500-3000 N); beyond it the force plate
/// is broken or overloaded.
pub const FORCE_RANGE: (f64, f64) = (0.0, 6000.0);
/// How far an applied input may lie outside the device's hard limits and still be a plausible
/// reading (robot tracking error): [deg, m].
pub const APPLIED_MARGIN: [f64; 2] = [0.1, 0.005];
/// Largest per-sample deviation of the applied input from the issued trajectory that is still
/// learned from: [deg, m]. Beyond it the cycle is accepted, recorded and flagged, not learned.
pub const ISSUED_TOLERANCE: [f64; 2] = [0.05, 0.002];

/// A refusal: the submission changes nothing.
#[derive(Debug, Clone, PartialEq)]
pub struct Refusal {
    /// Stable code.
    pub code: ErrorCode,
    /// Detail.
    pub message: String,
    /// The cycle expected next, where it applies.
    pub expected_cycle: Option<u64>,
}

impl Refusal {
    /// A refusal without expected cycle.
    pub fn new(code: ErrorCode, message: impl Into<String>) -> Self {
        Self {
            code,
            message: message.into(),
            expected_cycle: None,
        }
    }
}

/// The arrays of a submission with their plausible ranges: applied alpha and y within
/// the device's hard limits widened by [`APPLIED_MARGIN`], M in [`M_RANGE`], Theta in
/// [`THETA_RANGE`], and the plate force in [`FORCE_RANGE`] when it was measured.
fn fields<'a>(
    msg: &'a CycleMsg,
    device: &InputLimits,
) -> Vec<(&'static str, &'a [f64], (f64, f64))> {
    let d = device.channels();
    let mut fields: Vec<(&'static str, &'a [f64], (f64, f64))> = vec![
        (
            "alpha",
            &msg.alpha,
            (d[0].min - APPLIED_MARGIN[0], d[0].max + APPLIED_MARGIN[0]),
        ),
        (
            "y",
            &msg.y,
            (d[1].min - APPLIED_MARGIN[1], d[1].max + APPLIED_MARGIN[1]),
        ),
        ("m", &msg.m, M_RANGE),
        ("theta", &msg.theta, THETA_RANGE),
    ];
    if let Some(force) = &msg.force {
        fields.push(("force", force, FORCE_RANGE));
    }
    fields
}

/// A protocol mistake of the robot (`bad_length`): a full cycle whose arrays (the plate force
/// too, when present) do not hold one value per sample; an aborted cycle (`proto/README.md`,
/// "Aborted cycles") whose arrays are empty, hold the whole cycle, or differ in length.
pub fn check_lengths(msg: &CycleMsg, samples: usize, device: &InputLimits) -> Result<(), Refusal> {
    let bad = |m: String| Err(Refusal::new(ErrorCode::BadLength, m));
    let run = msg.samples_run();
    if msg.aborted && !(1..samples).contains(&run) {
        return bad(format!(
            "an aborted cycle holds 1 to {} samples, alpha has {run}",
            samples - 1
        ));
    }
    let expected = if msg.aborted { run } else { samples };
    for (name, values, _) in fields(msg, device) {
        if values.len() != expected {
            return bad(if msg.aborted {
                format!(
                    "{name} has {} values, alpha {run}: an aborted cycle's arrays have one \
                     length",
                    values.len()
                )
            } else {
                format!("{name} has {} values, expected {samples}", values.len())
            });
        }
    }
    Ok(())
}

/// A hazard, not a protocol mistake: the first value the robot reports as applied or measured
/// that is not finite or lies outside its plausible range (a broken or overloaded sensor, a
/// robot outside its hard limits). `None` when every value is plausible.
pub fn implausible(msg: &CycleMsg, device: &InputLimits) -> Option<String> {
    let fields = fields(msg, device);
    for (name, values, _) in &fields {
        if let Some(k) = values.iter().position(|v| !v.is_finite()) {
            return Some(format!("{name}[{k}] is not a finite number"));
        }
    }
    for (name, values, (lo, hi)) in &fields {
        if let Some(k) = values.iter().position(|v| *v < *lo || *v > *hi) {
            return Some(format!(
                "{name}[{k}] = {} outside the plausible range [{lo}, {hi}]",
                values[k]
            ));
        }
    }
    None
}

/// `Some(reason)` when the applied input deviates from the issued trajectory beyond
/// [`ISSUED_TOLERANCE`].
pub fn deviation(msg: &CycleMsg, issued: &TrajectoryMsg) -> Option<String> {
    for (name, applied, sent, tol) in [
        ("alpha", &msg.alpha, &issued.alpha, ISSUED_TOLERANCE[0]),
        ("y", &msg.y, &issued.y, ISSUED_TOLERANCE[1]),
    ] {
        let worst = applied
            .iter()
            .zip(sent)
            .map(|(a, s)| (a - s).abs())
            .enumerate()
            .fold((0, 0.0_f64), |b, (k, d)| if d > b.1 { (k, d) } else { b });
        if worst.1 > tol {
            return Some(format!(
                "applied {name}[{}] deviates {:.4} from the issued trajectory (tolerance {tol})",
                worst.0, worst.1
            ));
        }
    }
    None
}
