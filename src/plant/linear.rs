//! A linear leg-press plant with a deliberate, documented mismatch to the nominal model.

use nalgebra::DVector;

use crate::limits::InputLimits;
use crate::model::FirstOrderChannel;
use crate::signal::interleave;

/// Where the nominal model is linearised: plate position `y_op` [m] gives knee flexion
/// `theta_op` [deg]; alpha = 0 deg gives M = 0 Nm on a neutral knee.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OperatingPoint {
    /// Plate position at the linearisation point [m].
    pub y_op: f64,
    /// Knee flexion at `y_op` [deg].
    pub theta_op: f64,
}

impl OperatingPoint {
    /// `y = 0.8 m` (the outer limit) gives -70 deg, the start of the reference; with the
    /// nominal -600 deg/m, -20 deg is then reached at y = 0.717 m, inside the limits.
    pub const PAPER: Self = Self {
        y_op: 0.8,
        theta_op: -70.0,
    };

    /// The simulated normal knee's step-response operating point (30 deg flexion), where its
    /// flexion gain is the paper's -600 deg/m: the default of every station.
    pub fn leg_press() -> Self {
        super::LegParameters::of(super::KneeType::Normal).operating_point()
    }
}

/// `M = m_offset + K_M' alpha` and `Theta = theta_op + K_T' (y - y_op)`, each channel a
/// first-order lag (ZOH, sample time `ts`), starting each cycle settled at the first sample's
/// input (the robot holds the plate there before the cycle begins).
///
/// The mismatch against the nominal model is explicit: `channels` hold the true gains and time
/// constants, `m_offset` a constant moment the model does not know (e.g. a knee alignment).
#[derive(Debug, Clone, PartialEq)]
pub struct LinearPlant {
    /// True alpha -> M and y -> Theta channels.
    pub channels: [FirstOrderChannel; 2],
    /// Constant external knee adduction moment [Nm].
    pub m_offset: f64,
    /// Linearisation point.
    pub op: OperatingPoint,
    /// Sample time [s].
    pub ts: f64,
}

impl LinearPlant {
    /// The engine's test plant: gains 0.7x (moment) and 1.3x (flexion) the paper's model,
    /// time constants as the model, and a constant 8 Nm moment offset.
    pub fn mismatched(ts: f64) -> Self {
        let (m, t) = (
            crate::model::FirstOrderChannel::PAPER_MOMENT,
            crate::model::FirstOrderChannel::PAPER_FLEXION,
        );
        Self {
            channels: [
                FirstOrderChannel {
                    gain: 0.7 * m.gain,
                    tau: m.tau,
                },
                FirstOrderChannel {
                    gain: 1.3 * t.gain,
                    tau: t.tau,
                },
            ],
            m_offset: 8.0,
            op: OperatingPoint::PAPER,
            ts,
        }
    }

    /// Runs one cycle with lifted input `[alpha(0), y(0), ...]`, returns `[M(0), Theta(0), ...]`.
    pub fn run(&self, input: &DVector<f64>) -> DVector<f64> {
        let n1 = input.len() / 2;
        let mut out = DVector::zeros(2 * n1);
        let bias = [0.0, self.op.y_op];
        let base = [self.m_offset, self.op.theta_op];
        for (c, ch) in self.channels.iter().enumerate() {
            let a = (-self.ts / ch.tau).exp();
            let b = ch.gain * (1.0 - a);
            let mut x = ch.gain * (input[c] - bias[c]);
            for k in 0..n1 {
                if k > 0 {
                    x = a * x + b * (input[2 * (k - 1) + c] - bias[c]);
                }
                out[2 * k + c] = base[c] + x;
            }
        }
        out
    }
}

/// The documented first input u_0: alpha = 0 deg, and y from the nominal flexion model's static
/// inverse of the reference, `y(k) = y_op + (r_Theta(k) - theta_op) / K_Theta`, then clamped
/// into the limits ([`InputLimits::clamp_forward`]); its last sample holds the one before,
/// `u(N) = u(N-1)`, as every law's input does (`docs/conventions.md` section 3).
pub fn nominal_first_input(
    theta_reference: &[f64],
    flexion: FirstOrderChannel,
    op: OperatingPoint,
    limits: &InputLimits,
) -> DVector<f64> {
    let alpha = vec![0.0; theta_reference.len()];
    let y = theta_reference
        .iter()
        .map(|r| op.y_op + (r - op.theta_op) / flexion.gain)
        .collect();
    let mut u = interleave(&[alpha, y]);
    limits.clamp_forward(&mut u);
    crate::signal::hold_last_sample(&mut u, limits.len());
    u
}
