//! Structure-exploiting path for the common case: decoupled first-order channels and no active
//! limit. Then each channel's step is a tridiagonal linear system in its predicted output.
//!
//! For channel c with `z(k+1) = a z(k) + b du(k)`, write the step in the output change
//! `z(1..N)` (the unknowns):
//!
//! - predicted outputs `zhat(k) = z(k)` for `k >= 1`, and `zhat(0) = z(1)` when the cycle starts
//!   at rest at u(0) (`z(0) = z(1) = K du(0)`, `docs/conventions.md` section 3) or `zhat(0) = 0`
//!   from a zero state;
//! - input changes `du(k) = (z(k+1) - a z(k)) / b` for `1 <= k < N`, `du(0) = d0 z(1) / b` with
//!   `d0 = 1 - a` at rest and `1` from a zero state, and by the last-sample rule
//!   `du(N) = du(N-1) + h` with `h = u_j(N-1) - u_j(N)`, so that `u_{j+1}(N) = u_{j+1}(N-1)`.
//!
//! The objective `beta ||e - zhat||^2 + gamma_z ||zhat||^2 + gamma_u ||du||^2` is a sum of
//! squares of forms in at most two neighbouring unknowns, so its normal equations are
//! tridiagonal, solved in O(N) (Thomas algorithm).
//!
//! - NOILC: `beta = q_e`, `gamma_z = 0`, `gamma_u = q_delta`.
//! - Robust step at fixed `mu` (the paper's lambda): `J_dual` of eq. (10)-(12) with
//!   `beta = mu q / (mu - q)` (eq. 11), `gamma_z = mu w^2` for `W = w G` or
//!   `gamma_u = q_delta + mu w^2` for `W = w I` (eq. 12). The worst-case optimum is
//!   `min_mu phi(mu)`, `phi(mu) = min_du J_dual(du, mu)`; every stationary point of `phi` gives
//!   a `du` at which the convex worst-case cost has zero gradient, so a sign change of
//!   `phi'(mu)` (regula falsi with the Illinois rule on `ln(mu - max q)`, safeguarded by
//!   bisection) locates the global optimum.
//!
//! Callers accept the answer only if `u_j + du` satisfies every limit; otherwise they solve the
//! constrained program with Clarabel.

use nalgebra::DVector;

use super::interior::Quadratic;
use super::{NoilcProblem, RobustProblem, UncertaintyWeight};
use crate::signal::{deinterleave, interleave};

/// One decoupled channel of a step: its recursion, initial state and last-sample offset.
#[derive(Debug, Clone, Copy)]
pub(super) struct Channel {
    pub a: f64,
    pub b: f64,
    /// The cycle starts at rest at u(0).
    pub at_rest: bool,
    /// `h = u_j(N-1) - u_j(N)`: the last-sample rule `du(N) = du(N-1) + h`.
    pub hold: f64,
}

/// A form `sum coeff z[index] + c` over at most two neighbouring unknowns (on the stack: the
/// fast path builds one per sample and call).
#[derive(Debug, Clone, Copy)]
pub(super) struct Term {
    terms: [(usize, f64); 2],
    len: usize,
    pub c: f64,
}

impl Term {
    fn new(terms: &[(usize, f64)]) -> Self {
        let mut t = Term {
            terms: [(0, 0.0); 2],
            len: terms.len(),
            c: 0.0,
        };
        t.terms[..terms.len()].copy_from_slice(terms);
        t
    }

    pub fn terms(&self) -> &[(usize, f64)] {
        &self.terms[..self.len]
    }

    /// Its value at `z`.
    pub fn at(&self, z: &[f64]) -> f64 {
        self.c + self.terms().iter().map(|&(i, v)| v * z[i]).sum::<f64>()
    }
}

impl Channel {
    /// `zhat(k)` as a form in the unknowns `z[i] = z(i + 1)`.
    pub fn output(&self, k: usize) -> Term {
        match k {
            0 if self.at_rest => Term::new(&[(0, 1.0)]),
            0 => Term::new(&[]),
            k => Term::new(&[(k - 1, 1.0)]),
        }
    }

    /// `b du(k)` as a form plus constant, `k = 0..=n` with `n = N`.
    pub fn scaled_input(&self, k: usize, n: usize) -> Term {
        if k == n {
            let mut t = self.scaled_input(n - 1, n);
            t.c += self.b * self.hold;
            return t;
        }
        if k == 0 {
            let d0 = if self.at_rest { 1.0 - self.a } else { 1.0 };
            return Term::new(&[(0, d0)]);
        }
        Term::new(&[(k, 1.0), (k - 1, -self.a)])
    }

    /// `||e - zhat||^2`, `||zhat||^2` and `||du||^2` as quadratics in the unknowns
    /// `z(1..N) / scale`.
    pub fn quadratics(&self, e: &[f64], scale: f64) -> [Quadratic; 3] {
        let n = e.len() - 1;
        let (mut tracking, mut outputs, mut inputs) =
            (Quadratic::new(n), Quadratic::new(n), Quadratic::new(n));
        let scaled = |f: Term, by: f64| -> Vec<(usize, f64)> {
            f.terms()
                .iter()
                .map(|&(i, v)| (i, v * scale * by))
                .collect()
        };
        for (k, &ek) in e.iter().enumerate() {
            let out = self.output(k);
            tracking.add_square(&scaled(out, 1.0), out.c - ek);
            outputs.add_square(&scaled(out, 1.0), out.c);
            let input = self.scaled_input(k, n);
            inputs.add_square(&scaled(input, 1.0 / self.b), input.c / self.b);
        }
        [tracking, outputs, inputs]
    }

    /// The input changes du(0..N) of the unknowns `z(1..N)`.
    fn input_change(&self, z: &[f64]) -> Vec<f64> {
        let n = z.len();
        (0..=n)
            .map(|k| self.scaled_input(k, n).at(z) / self.b)
            .collect()
    }
}

/// Minimises `beta ||e - zhat||^2 + gamma_z ||zhat||^2 + gamma_u ||du||^2` over z(1..N), given
/// the three quadratics of [`Channel::quadratics`]: a tridiagonal linear system.
fn minimise(parts: &[Quadratic; 3], beta: f64, gamma_z: f64, gamma_u: f64) -> Vec<f64> {
    let n = parts[0].unknowns();
    let (mut diag, mut off, mut rhs) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    for (k, part) in [beta, gamma_z, gamma_u].into_iter().zip(parts) {
        part.accumulate(k, &mut diag, &mut off, &mut rhs);
    }
    thomas(&diag, &off, &rhs)
}

/// Solves the symmetric tridiagonal system `T z = rhs` (`diag` on, `off` beside the diagonal).
fn thomas(diag: &[f64], off: &[f64], rhs: &[f64]) -> Vec<f64> {
    let n = diag.len();
    let mut c_prime = vec![0.0; n];
    let mut d_prime = vec![0.0; n];
    for i in 0..n {
        let lower = if i > 0 { off[i - 1] } else { 0.0 };
        let upper = if i + 1 < n { off[i] } else { 0.0 };
        let m = diag[i] - if i > 0 { lower * c_prime[i - 1] } else { 0.0 };
        let inverse = 1.0 / m;
        c_prime[i] = upper * inverse;
        d_prime[i] = (rhs[i] - if i > 0 { lower * d_prime[i - 1] } else { 0.0 }) * inverse;
    }
    let mut z = vec![0.0; n];
    for i in (0..n).rev() {
        z[i] = d_prime[i]
            - if i + 1 < n {
                c_prime[i] * z[i + 1]
            } else {
                0.0
            };
    }
    z
}

/// The channels of a step problem, or `None` when the model is not decoupled first-order.
pub(super) fn channels(problem: &NoilcProblem<'_>) -> Option<Vec<Channel>> {
    let ab = problem.system.decoupled_channels()?;
    let (l, n) = (ab.len(), problem.system.samples() - 1);
    let at_rest = problem.system.acts_at_sample_zero();
    let base = problem.base;
    Some(
        ab.into_iter()
            .enumerate()
            .map(|(c, (a, b))| Channel {
                a,
                b,
                at_rest,
                hold: base[(n - 1) * l + c] - base[n * l + c],
            })
            .collect(),
    )
}

/// Unconstrained NOILC minimiser, or `None` when the model is not decoupled first-order.
pub(super) fn norm_optimal(problem: &NoilcProblem<'_>) -> Option<DVector<f64>> {
    let chans = channels(problem)?;
    let weights = problem.weights;
    let errors = deinterleave(problem.error, chans.len());
    let du: Vec<Vec<f64>> = chans
        .iter()
        .zip(&errors)
        .enumerate()
        .map(|(c, (ch, e))| {
            let z = minimise(
                &ch.quadratics(e, 1.0),
                weights.q_e[c],
                0.0,
                weights.q_delta[c],
            );
            ch.input_change(&z)
        })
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
    let chans = channels(&problem.nominal)?;
    let m = chans.len();
    let errors = deinterleave(error, m);
    let q_max = weights.q_e.iter().copied().fold(f64::MIN, f64::max);
    // the three quadratics of every channel, once: ||e - zhat||^2, ||zhat||^2, ||du||^2
    let parts: Vec<[Quadratic; 3]> = chans
        .iter()
        .zip(&errors)
        .map(|(ch, e)| ch.quadratics(e, 1.0))
        .collect();
    // phi'(mu) by the envelope theorem, with the channel solutions at mu
    let evaluate = |mu: f64, keep: bool| -> (f64, Vec<Vec<f64>>) {
        let mut slope = 0.0;
        let mut zs = Vec::with_capacity(if keep { m } else { 0 });
        for (c, part) in parts.iter().enumerate() {
            let [tracking, outputs, inputs] = part;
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
            let z = minimise(part, beta, gz, gu);
            slope += d_beta * tracking.value(&z) + dgz * outputs.value(&z) + dgu * inputs.value(&z);
            if keep {
                zs.push(z);
            }
        }
        (slope, zs)
    };
    let (mut lo, mut hi) = (-30.0_f64, 40.0_f64);
    let mu_of = |s: f64| q_max + s.exp();
    let mut f_hi = evaluate(mu_of(hi), false).0;
    if f_hi < 0.0 {
        // phi still falls at lambda = e^40: its minimum is at infinity (stall)
        return Some((DVector::zeros(system.input_len()), None));
    }
    let mut f_lo = evaluate(mu_of(lo), false).0;
    if f_lo > 0.0 {
        return None; // minimum pressed against mu = max q: leave it to the conic solver
    }
    // the sign change of phi' by regula falsi with the Illinois rule (the end kept twice in a
    // row has its value halved), and a bisection whenever a step fails to halve the bracket
    let mut kept = 0_i8; // +1: lo kept last, -1: hi kept last
    let mut widths = [f64::INFINITY; 2]; // the bracket one and two steps ago
    for _ in 0..200 {
        let width = hi - lo;
        if width < 1e-12 || f_lo == 0.0 || f_hi == 0.0 {
            break;
        }
        let falsi = hi - f_hi * width / (f_hi - f_lo);
        let x = if width > 0.5 * widths[1] || falsi <= lo || falsi >= hi {
            0.5 * (lo + hi)
        } else {
            falsi
        };
        widths = [width, widths[0]];
        let f = evaluate(mu_of(x), false).0;
        if f < 0.0 {
            lo = x;
            f_lo = f;
            if kept == -1 {
                f_hi *= 0.5;
            }
            kept = -1;
        } else {
            hi = x;
            f_hi = f;
            if kept == 1 {
                f_lo *= 0.5;
            }
            kept = 1;
        }
    }
    let mu = mu_of(if f_lo == 0.0 {
        lo
    } else if f_hi == 0.0 {
        hi
    } else {
        0.5 * (lo + hi)
    });
    let dus: Vec<Vec<f64>> = chans
        .iter()
        .zip(evaluate(mu, true).1)
        .map(|(ch, z)| ch.input_change(&z))
        .collect();
    Some((interleave(&dus), Some(mu)))
}

/// The exact-tracking step of a one-channel robust problem, when it is the unconstrained
/// optimum: the kink of the worst case `q (||e - zhat|| + ||W du||)^2 + q_delta ||du||^2` at
/// `e_hat = 0` (where the multiplier sits at `mu = q` and [`robust`] gives up).
///
/// Exact tracking sets `zhat = e`, i.e. `z(k) = e(k)` for `k >= 1` (possible when `e(0) =
/// e(1)` at rest, or `e(0) = 0` from a zero state). It is the global unconstrained optimum iff
/// `0` lies in the subdifferential there: with `t = ||W du||`, some `v`, `||v|| <= 1`, solves
/// `Z'v = g = grad t + grad(q_delta ||du||^2) / (2 q t)` (`Z` maps `z` to `zhat`). The
/// least-norm `v` is `(g_1 / 2, g_1 / 2, g_2, ...)` at rest and `(0, g_1, g_2, ...)` from a zero
/// state, so the test is `||v|| <= 1`. Returns `du`, or `None` when the conditions fail.
pub(super) fn exact_tracking(problem: &RobustProblem<'_>) -> Option<DVector<f64>> {
    let chans = channels(&problem.nominal)?;
    let [ch] = chans.as_slice() else {
        return None;
    };
    let e = problem.nominal.error.as_slice();
    let (q, qd) = (
        problem.nominal.weights.q_e[0],
        problem.nominal.weights.q_delta[0],
    );
    let w = problem.weight.factors()[0];
    let n = e.len() - 1;
    let first_ok = if ch.at_rest {
        e[0] == e[1]
    } else {
        e[0] == 0.0
    };
    if !first_ok || n < 2 || q.is_nan() || q <= 0.0 || w.is_nan() || w <= 0.0 {
        return None;
    }
    let z = &e[1..];
    let du: Vec<f64> = (0..=n)
        .map(|k| ch.scaled_input(k, n).at(z) / ch.b)
        .collect();
    // d du(k) / d z as a form: grad of sum_k c_k du(k) is sum_k c_k (form of du(k))
    let pull_back = |c: &dyn Fn(usize) -> f64| -> Vec<f64> {
        let mut g = vec![0.0; n];
        for k in 0..=n {
            let ck = c(k);
            for &(i, v) in ch.scaled_input(k, n).terms() {
                g[i] += ck * v / ch.b;
            }
        }
        g
    };
    let du_norm = du.iter().map(|v| v * v).sum::<f64>().sqrt();
    let (t, grad_t) = match problem.weight {
        UncertaintyWeight::ScaleModel(_) => {
            let zhat_norm = e.iter().map(|v| v * v).sum::<f64>().sqrt();
            // zhat = Z z: grad ||zhat|| = Z' zhat / ||zhat||
            let mut g: Vec<f64> = z.iter().map(|v| w * v / zhat_norm).collect();
            if ch.at_rest {
                g[0] += w * e[0] / zhat_norm;
            }
            (w * zhat_norm, g)
        }
        UncertaintyWeight::ScaleIdentity(_) => {
            let g = pull_back(&|k| w * du[k] / du_norm);
            (w * du_norm, g)
        }
    };
    if !t.is_finite() || t <= 0.0 {
        return None;
    }
    let grad_pen = pull_back(&|k| 2.0 * qd * du[k]);
    let g: Vec<f64> = grad_t
        .iter()
        .zip(&grad_pen)
        .map(|(gt, gp)| gt + gp / (2.0 * q * t))
        .collect();
    let norm2 = if ch.at_rest {
        g[0] * g[0] / 2.0 + g[1..].iter().map(|v| v * v).sum::<f64>()
    } else {
        g.iter().map(|v| v * v).sum::<f64>()
    };
    (norm2 <= 1.0 - 1e-9).then(|| DVector::from_vec(du))
}

#[cfg(test)]
mod tests {
    use super::Channel;
    use nalgebra::{DMatrix, DVector};

    /// The dense least-squares problem of a channel: `zhat = Z z + z0`, `b du = U z + u0`.
    fn dense(ch: &Channel, n: usize) -> (DMatrix<f64>, DVector<f64>, DMatrix<f64>) {
        let (mut zm, mut um, mut u0) = (
            DMatrix::zeros(n + 1, n),
            DMatrix::zeros(n + 1, n),
            DVector::zeros(n + 1),
        );
        for k in 0..=n {
            for &(i, v) in ch.output(k).terms() {
                zm[(k, i)] += v;
            }
            let input = ch.scaled_input(k, n);
            for &(i, v) in input.terms() {
                um[(k, i)] += v;
            }
            u0[k] = input.c;
        }
        (zm, u0, um)
    }

    #[test]
    fn channel_step_is_the_dense_least_squares_optimum() {
        let e = [0.7, 1.0, -2.0, 0.5, 3.0];
        let n = e.len() - 1;
        for (at_rest, hold) in [(true, 0.0), (true, 0.3), (false, -0.2), (false, 0.0)] {
            let ch = Channel {
                a: 0.9,
                b: -1.5,
                at_rest,
                hold,
            };
            let (beta, gamma_z, gamma_u) = (2.0, 0.3, 0.7);
            let z = super::minimise(&ch.quadratics(&e, 1.0), beta, gamma_z, gamma_u);
            let step_zhat: Vec<f64> = (0..=n).map(|k| ch.output(k).at(&z)).collect();
            let step_du = ch.input_change(&z);
            let (zm, u0, um) = dense(&ch, n);
            let g = gamma_u / (ch.b * ch.b);
            // normal equations of beta |e - Z z|^2 + gamma_z |Z z|^2 + g |U z + u0|^2
            let h = zm.transpose() * &zm * (beta + gamma_z) + um.transpose() * &um * g;
            let rhs =
                zm.transpose() * DVector::from_row_slice(&e) * beta - um.transpose() * &u0 * g;
            let z = h.lu().solve(&rhs).expect("regular");
            let zhat = &zm * &z;
            let du = (&um * &z + &u0) / ch.b;
            for k in 0..=n {
                assert!((step_zhat[k] - zhat[k]).abs() < 1e-10, "{at_rest} zhat {k}");
                assert!((step_du[k] - du[k]).abs() < 1e-10, "{at_rest} du {k}");
            }
            // the last-sample rule and the initial state
            assert!((step_du[n] - step_du[n - 1] - hold).abs() < 1e-12);
            if at_rest {
                assert_eq!(step_zhat[0], step_zhat[1]);
                assert!((step_zhat[1] - ch.b / (1.0 - ch.a) * step_du[0]).abs() < 1e-12);
            } else {
                assert_eq!(step_zhat[0], 0.0);
                assert!((step_zhat[1] - ch.b * step_du[0]).abs() < 1e-12);
            }
        }
    }
}
