//! The reference trajectory of eq. (6)-(7).

use nalgebra::DVector;

use crate::signal::interleave;

/// The paper's knee-flexion reference, generalised to any cycle length `T = N Ts`:
/// `r_Theta(t) = -70 + 50 (t (T - t) / (T/2)^2)^2` deg, which for T = 7 s is
/// `-70 + 50 (t (7 - t) / 12.25)^2`, i.e. eq. (7) with its printed (rounded) coefficients
/// c4 = 0.3332, c3 = -4.6647, c2 = 16.3265, c1 = 0, c0 = -70. Goes -70 -> -20 -> -70 deg.
pub fn paper_theta(samples: usize, ts: f64) -> Vec<f64> {
    let period = (samples.saturating_sub(1)) as f64 * ts;
    let half_sq = (period / 2.0).powi(2);
    (0..samples)
        .map(|k| {
            let t = k as f64 * ts;
            let s = if half_sq > 0.0 {
                t * (period - t) / half_sq
            } else {
                0.0
            };
            -70.0 + 50.0 * s * s
        })
        .collect()
}

/// The lifted reference `r = [r_M(0), r_Theta(0), ...]` with `r_M = 0` (protect the knee).
pub fn paper_reference(samples: usize, ts: f64) -> DVector<f64> {
    interleave(&[vec![0.0; samples], paper_theta(samples, ts)])
}
