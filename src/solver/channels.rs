//! Structure-exploiting path for the common case: decoupled first-order channels and no active
//! limit. Then each channel's step is a tridiagonal linear system in its predicted output.
//!
//! For channel c with `z(k+1) = a z(k) + b du(k)`, `z(0) = 0`, write the step in the output
//! change `z(1..N)`: `du(k) = (z(k+1) - a z(k)) / b` for `k < N`, `du(N) = 0` (it reaches no
//! output). The objective `beta ||e - z||^2 + gamma_z ||z||^2 + gamma_u ||du||^2` then has the
//! normal equations `((beta + gamma_z) I + gamma_u / b^2 D'D) z = beta e`, D the bidiagonal
//! difference `(D z)(k) = z(k+1) - a z(k)`: tridiagonal, solved in O(N).
//!
//! - NOILC: `beta = q_e`, `gamma_z = 0`, `gamma_u = q_delta`.
//! - Robust step at fixed `mu` (the paper's lambda): `J_dual` of eq. (10)-(12) with
//!   `beta = mu q / (mu - q)` (eq. 11), `gamma_z = mu w^2` for `W = w G` or
//!   `gamma_u = q_delta + mu w^2` for `W = w I` (eq. 12). The worst-case optimum is
//!   `min_mu phi(mu)`, `phi(mu) = min_du J_dual(du, mu)`; every stationary point of `phi` gives
//!   a `du` at which the convex worst-case cost has zero gradient, so a sign change of
//!   `phi'(mu)` (bisection on `ln(mu - max q)`) locates the global optimum.
//!
//! Callers accept the answer only if `u_j + du` satisfies every limit; otherwise they solve the
//! constrained program with Clarabel.

use nalgebra::DVector;

use super::{NoilcProblem, RobustProblem, UncertaintyWeight};
use crate::signal::{deinterleave, interleave};

/// Solution of one channel's tridiagonal system.
struct ChannelStep {
    /// z(1..N)
    z: Vec<f64>,
    /// du(0..N)
    du: Vec<f64>,
}

/// Solves `((beta + gamma_z) I + gamma_u/b^2 D'D) z = beta e(1..N)` by the Thomas algorithm.
fn solve_channel(a: f64, b: f64, e: &[f64], beta: f64, gamma_z: f64, gamma_u: f64) -> ChannelStep {
    let n = e.len() - 1; // unknowns z(1..N)
    let g = gamma_u / (b * b);
    let diag = |i: usize| beta + gamma_z + g * if i + 1 < n { 1.0 + a * a } else { 1.0 };
    let off = -g * a;
    // forward sweep
    let mut c_prime = vec![0.0; n];
    let mut d_prime = vec![0.0; n];
    for i in 0..n {
        let rhs = beta * e[i + 1];
        if i == 0 {
            c_prime[0] = off / diag(0);
            d_prime[0] = rhs / diag(0);
        } else {
            let m = diag(i) - off * c_prime[i - 1];
            c_prime[i] = off / m;
            d_prime[i] = (rhs - off * d_prime[i - 1]) / m;
        }
    }
    let mut z = vec![0.0; n];
    for i in (0..n).rev() {
        z[i] = if i + 1 < n {
            d_prime[i] - c_prime[i] * z[i + 1]
        } else {
            d_prime[i]
        };
    }
    let mut du = vec![0.0; n + 1];
    for k in 0..n {
        let prev = if k == 0 { 0.0 } else { z[k - 1] };
        du[k] = (z[k] - a * prev) / b;
    }
    ChannelStep { z, du }
}

/// Unconstrained NOILC minimiser, or `None` when the model is not decoupled first-order.
pub(super) fn norm_optimal(problem: &NoilcProblem<'_>) -> Option<DVector<f64>> {
    let ab = problem.system.decoupled_channels()?;
    let weights = problem.weights;
    let errors = deinterleave(problem.error, ab.len());
    let du: Vec<Vec<f64>> = ab
        .iter()
        .zip(&errors)
        .enumerate()
        .map(|(c, (&(a, b), e))| solve_channel(a, b, e, weights.q_e[c], 0.0, weights.q_delta[c]).du)
        .collect();
    Some(interleave(&du))
}

/// Unconstrained robust minimiser and the paper's lambda (`None`: the minimum lies at
/// `lambda -> infinity`, i.e. no change), or `None` overall when the structure does not apply.
pub(super) fn robust(problem: &RobustProblem<'_>) -> Option<(DVector<f64>, Option<f64>)> {
    let NoilcProblem {
        system,
        error,
        weights,
        ..
    } = problem.nominal;
    let w = problem.weight;
    let ab = system.decoupled_channels()?;
    let m = ab.len();
    let errors = deinterleave(error, m);
    let q_max = weights.q_e.iter().copied().fold(f64::MIN, f64::max);
    // phi'(mu) by the envelope theorem, with the channel solutions at mu
    let evaluate = |mu: f64| -> (f64, Vec<Vec<f64>>) {
        let mut slope = 0.0;
        let mut dus = Vec::with_capacity(m);
        for (c, &(a, b)) in ab.iter().enumerate() {
            let q = weights.q_e[c];
            let beta = mu * q / (mu - q);
            let d_beta = -q * q / ((mu - q) * (mu - q));
            let wc = w.factors()[c];
            let (gz, gu, dgz, dgu) = match w {
                UncertaintyWeight::ScaleModel(_) => {
                    (mu * wc * wc, weights.q_delta[c], wc * wc, 0.0)
                }
                UncertaintyWeight::ScaleIdentity(_) => {
                    (0.0, weights.q_delta[c] + mu * wc * wc, 0.0, wc * wc)
                }
            };
            let e = &errors[c];
            let step = solve_channel(a, b, e, beta, gz, gu);
            let residual: f64 = e[0] * e[0]
                + step
                    .z
                    .iter()
                    .zip(&e[1..])
                    .map(|(z, e)| (e - z) * (e - z))
                    .sum::<f64>();
            let zz: f64 = step.z.iter().map(|z| z * z).sum();
            let uu: f64 = step.du.iter().map(|u| u * u).sum();
            slope += d_beta * residual + dgz * zz + dgu * uu;
            dus.push(step.du);
        }
        (slope, dus)
    };
    let (mut lo, mut hi) = (-30.0_f64, 40.0_f64);
    let mu_of = |s: f64| q_max + s.exp();
    if evaluate(mu_of(hi)).0 < 0.0 {
        // phi still falls at lambda = e^40: its minimum is at infinity (stall)
        return Some((DVector::zeros(system.input_len()), None));
    }
    if evaluate(mu_of(lo)).0 > 0.0 {
        return None; // minimum pressed against mu = max q: leave it to the conic solver
    }
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if evaluate(mu_of(mid)).0 < 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo < 1e-12 {
            break;
        }
    }
    let mu = mu_of(0.5 * (lo + hi));
    Some((interleave(&evaluate(mu).1), Some(mu)))
}

#[cfg(test)]
mod tests {
    use super::solve_channel;

    #[test]
    fn channel_step_solves_its_normal_equations() {
        let (a, b) = (0.9, -1.5);
        let (beta, gamma_z, gamma_u) = (2.0, 0.3, 0.7);
        let e = [0.0, 1.0, -2.0, 0.5, 3.0];
        let step = solve_channel(a, b, &e, beta, gamma_z, gamma_u);
        let n = e.len() - 1;
        // ((beta + gamma_z) I + gamma_u / b^2 D'D) z = beta e(1..N) with z[i] = z(i + 1),
        // (D z)(k) = z[k] - a z[k - 1] (z[-1] = 0) and du(k) = (D z)(k) / b
        let d = |z: &[f64], k: usize| if k == 0 { z[0] } else { z[k] - a * z[k - 1] };
        for i in 0..n {
            let dtd = d(&step.z, i)
                - if i + 1 < n {
                    a * d(&step.z, i + 1)
                } else {
                    0.0
                };
            let lhs = (beta + gamma_z) * step.z[i] + gamma_u / (b * b) * dtd;
            assert!((lhs - beta * e[i + 1]).abs() < 1e-12, "row {i}: {lhs}");
        }
        for k in 0..n {
            assert!((step.du[k] - d(&step.z, k) / b).abs() < 1e-12);
        }
        assert_eq!(step.du[n], 0.0);
    }
}
