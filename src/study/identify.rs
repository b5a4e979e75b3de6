//! Step-response identification of first-order models (the paper's Sect. 2.3) and the constant
//! uncertainty weight that bounds several patients.

use crate::plant::{KneeType, LegParameters, LegPressPatient, SimulationOptions};

/// A fitted `K / (tau s + 1)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChannelFit {
    /// Static gain (Nm/deg or deg/m).
    pub gain: f64,
    /// Time constant [s].
    pub tau: f64,
    /// Coefficient of determination of the fit (1 = perfect).
    pub r2: f64,
}

/// Both channels of one patient.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PatientFit {
    /// alpha -> M.
    pub moment: ChannelFit,
    /// y -> Theta.
    pub flexion: ChannelFit,
}

/// Least-squares fit of `response(t) = K step (1 - exp(-t / tau))` to a step response sampled
/// every `ts` from the step on (`response` is the change from the value before the step).
/// Grid search over tau (log-spaced, 1 ms to 2 s) with the optimal K in closed form, then a
/// golden-section refinement.
pub fn fit_first_order(response: &[f64], step: f64, ts: f64) -> ChannelFit {
    let sse_and_gain = |tau: f64| -> (f64, f64) {
        let basis: Vec<f64> = (0..response.len())
            .map(|k| step * (1.0 - (-(k as f64) * ts / tau).exp()))
            .collect();
        let bb: f64 = basis.iter().map(|b| b * b).sum();
        let by: f64 = basis.iter().zip(response).map(|(b, y)| b * y).sum();
        let gain = if bb > 0.0 { by / bb } else { 0.0 };
        let sse = basis
            .iter()
            .zip(response)
            .map(|(b, y)| (y - gain * b).powi(2))
            .sum();
        (sse, gain)
    };
    let grid: Vec<f64> = (0..=200)
        .map(|i| 1e-3 * 2000f64.powf(i as f64 / 200.0))
        .collect();
    let best = grid
        .iter()
        .copied()
        .min_by(|a, b| sse_and_gain(*a).0.total_cmp(&sse_and_gain(*b).0))
        .unwrap_or(0.1);
    let (mut lo, mut hi) = ((best / 1.04).ln(), (best * 1.04).ln());
    let phi = 0.618_033_988_749_895;
    for _ in 0..60 {
        let a = hi - phi * (hi - lo);
        let b = lo + phi * (hi - lo);
        if sse_and_gain(a.exp()).0 < sse_and_gain(b.exp()).0 {
            hi = b;
        } else {
            lo = a;
        }
    }
    let tau = (0.5 * (lo + hi)).exp();
    let (sse, gain) = sse_and_gain(tau);
    let mean = response.iter().sum::<f64>() / response.len().max(1) as f64;
    let sst: f64 = response.iter().map(|y| (y - mean).powi(2)).sum();
    ChannelFit {
        gain,
        tau,
        r2: if sst > 0.0 { 1.0 - sse / sst } else { 0.0 },
    }
}

/// Sample time of the step experiments [s] (fine enough to see the 0.01 s flexion lag).
pub const STEP_TS: f64 = 0.002;
/// Length of each step experiment [s].
pub const STEP_DURATION: f64 = 1.0;
/// Step sizes: alpha +1 deg, y +5 mm.
pub const STEP_SIZES: [f64; 2] = [1.0, 0.005];

/// The paper's step-response experiments on a simulated patient around knee angle
/// `theta_op` [deg]: hold alpha = 0 and the plate at the operating point, then step alpha by
/// +1 deg (y held), and separately y by +5 mm (alpha held); fit each response.
pub fn identify_patient(knee: KneeType, theta_op: f64, options: SimulationOptions) -> PatientFit {
    identify_leg(&LegParameters::of(knee), theta_op, options)
}

/// [`identify_patient`] on a patient with the given parameters (e.g. a population member).
pub fn identify_leg(
    params: &LegParameters,
    theta_op: f64,
    options: SimulationOptions,
) -> PatientFit {
    let mut patient = LegPressPatient::with_parameters(params.clone(), STEP_TS, options);
    let y_op = patient.params.y_for_theta(theta_op);
    let n = (STEP_DURATION / STEP_TS) as usize + 1;
    let mut run = |channel: usize| -> Vec<f64> {
        // sample 0 at the hold pose; the step is applied from sample 1 on
        let input = nalgebra::DVector::from_fn(2 * n, |i, _| {
            let base = if i % 2 == 0 { 0.0 } else { y_op };
            if i % 2 == channel && i >= 2 {
                base + STEP_SIZES[channel]
            } else {
                base
            }
        });
        let out = patient.run(&input);
        let y0 = out[channel];
        (1..n).map(|k| out[2 * k + channel] - y0).collect()
    };
    // the response at sample k >= 1 is the step's effect k - 1 samples after it acted
    let (m, t) = (run(0), run(1));
    PatientFit {
        moment: fit_first_order(&m, STEP_SIZES[0], STEP_TS),
        flexion: fit_first_order(&t, STEP_SIZES[1], STEP_TS),
    }
}

/// Factors `w_c` of the constant `W = diag(w_c) G` that bounds the mismatch of every fitted
/// model against the nominal one: for first-order channels,
/// `w_c = max_fits max_omega |G_fit(j omega) - G(j omega)| / |G(j omega)|`, evaluated on a
/// frequency grid up to the Nyquist frequency of `ts`, so that `|G_fit - G| <= w_c |G|` at
/// every frequency.
pub fn uncertainty_bound(
    nominal: [crate::model::FirstOrderChannel; 2],
    fits: &[PatientFit],
    ts: f64,
) -> [f64; 2] {
    let nyquist = std::f64::consts::PI / ts;
    let mut w = [0.0_f64; 2];
    for fit in fits {
        for (c, f) in [fit.moment, fit.flexion].into_iter().enumerate() {
            let g = nominal[c];
            for i in 0..=400 {
                let omega = 1e-3 * (nyquist / 1e-3).powf(i as f64 / 400.0);
                // G(j omega) = K / (1 + j omega tau) as (re, im)
                let resp = |k: f64, tau: f64| -> (f64, f64) {
                    let d = 1.0 + (omega * tau).powi(2);
                    (k / d, -k * omega * tau / d)
                };
                let (a, b) = (resp(f.gain, f.tau), resp(g.gain, g.tau));
                let diff = ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt();
                let mag = (b.0 * b.0 + b.1 * b.1).sqrt();
                w[c] = w[c].max(diff / mag);
            }
        }
    }
    w
}
