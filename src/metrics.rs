//! Figures of a finished cycle, shared by the station service and the offline study.

use nalgebra::DVector;

use crate::signal::{channel_max_abs, channel_rms};

/// Tracking figures of one cycle (`e = r - y`, lifted, channels M and Theta).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackingFigures {
    /// RMS of the moment error [Nm].
    pub rmse_m: f64,
    /// RMS of the knee-angle error [deg].
    pub rmse_theta: f64,
    /// Largest |M - r_M| [Nm].
    pub max_abs_m: f64,
    /// Largest |Theta - r_Theta| [deg].
    pub max_abs_theta_error: f64,
}

/// Tracking figures of `e = reference - output`.
pub fn tracking(reference: &DVector<f64>, output: &DVector<f64>) -> TrackingFigures {
    let e = reference - output;
    TrackingFigures {
        rmse_m: channel_rms(&e, 2, 0),
        rmse_theta: channel_rms(&e, 2, 1),
        max_abs_m: channel_max_abs(&e, 2, 0),
        max_abs_theta_error: channel_max_abs(&e, 2, 1),
    }
}

/// RMS change of alpha between two trajectories [deg] (the paper's convergence measure:
/// converged below 0.01 deg).
pub fn rms_change(before: &[f64], after: &[f64]) -> f64 {
    let n = before.len().max(1) as f64;
    (before
        .iter()
        .zip(after)
        .map(|(a, b)| (a - b) * (a - b))
        .sum::<f64>()
        / n)
        .sqrt()
}
