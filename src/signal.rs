//! Lifted (interleaved) vectors and their per-channel views.
//!
//! A lifted vector holds sample-major data, channels interleaved:
//! `[ch0(0), ch1(0), ch0(1), ch1(1), ...]` (`docs/conventions.md` section 1).

use nalgebra::DVector;

/// Interleaves per-channel sequences of equal length into one lifted vector.
///
/// Panics if the channels differ in length: callers validate lengths at the boundary.
pub fn interleave(channels: &[Vec<f64>]) -> DVector<f64> {
    let l = channels.len();
    let n = channels.first().map_or(0, Vec::len);
    assert!(
        channels.iter().all(|c| c.len() == n),
        "channels must have equal length"
    );
    DVector::from_fn(l * n, |i, _| channels[i % l][i / l])
}

/// Splits a lifted vector into `channels` sequences.
pub fn deinterleave(v: &DVector<f64>, channels: usize) -> Vec<Vec<f64>> {
    (0..channels)
        .map(|c| v.iter().skip(c).step_by(channels).copied().collect())
        .collect()
}

/// Root mean square of one channel of a lifted vector.
pub fn channel_rms(v: &DVector<f64>, channels: usize, channel: usize) -> f64 {
    let vals: Vec<f64> = v.iter().skip(channel).step_by(channels).copied().collect();
    if vals.is_empty() {
        return 0.0;
    }
    (vals.iter().map(|x| x * x).sum::<f64>() / vals.len() as f64).sqrt()
}

/// Largest absolute value of one channel of a lifted vector.
pub fn channel_max_abs(v: &DVector<f64>, channels: usize, channel: usize) -> f64 {
    v.iter()
        .skip(channel)
        .step_by(channels)
        .fold(0.0, |m, x| m.max(x.abs()))
}

/// The last-sample rule (`docs/conventions.md` section 3): `u(N) = u(N-1)` per channel of a
/// lifted input. The last sample reaches no output (relative degree one), so it holds the pose
/// before it: no step at the end of a cycle.
pub fn hold_last_sample(u: &mut DVector<f64>, channels: usize) {
    let n = u.len();
    if n >= 2 * channels {
        for c in 0..channels {
            u[n - channels + c] = u[n - 2 * channels + c];
        }
    }
}
