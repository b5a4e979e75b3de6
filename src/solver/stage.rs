//! The step programs of decoupled first-order channels in stage form, for the interior-point
//! method of [`super::interior`].
//!
//! Channel c's unknowns are its predicted output changes `z(1..N)` (the forms of
//! [`super::channels`]: `zhat(k)` and `b du(k)`, with the last-sample rule eliminated), scaled
//! as `z = |b| d_c zeta` (`d_c` the channel's range) so that the limit rows read in fractions
//! of the range. Every limit row touches at most three neighbouring unknowns:
//!
//! - `u_j(k) + du(k) <= max`, `>= min` for `k < N`;
//! - `|u_j(k) + du(k) - u_j(k-1) - du(k-1)| <= rate` for `1 <= k < N`;
//! - at `k = N` the rule `u(N) = u(N-1)` makes the bound rows repeat those of `N - 1` and the
//!   rate row read `0 <= rate`, so they are left out.
//!
//! The robust step (single block) is `min_(du, s) J_dual(du, mu)` with `mu = q_max / s`,
//! `0 < s < 1` (eq. 10-12 of the paper; `J_dual` as in [`super::channels`]):
//! `sum_c q_c / (1 - s q_c / q_max) ||e_c - zhat_c||^2 + (q_max / s) ||W du||^2 + ||du||^2_Qd`.
//! Minimising over `mu` gives the exact worst case (the S-lemma), so the joint minimum is the
//! optimum of (A.1); every term is the perspective of a convex quadratic in `(du, s)`.

use nalgebra::DVector;

use super::channels::{Channel, Term as Form};
use super::interior::{self, Block, Program, Quadratic, Row, Term, Trouble, Weight};
use super::{NoilcProblem, RobustProblem, UncertaintyWeight};
use crate::limits::{ChannelLimits, InputLimits};
use crate::signal::{deinterleave, interleave};

/// One channel of a step: its recursion, limits, base input and error.
struct Stage<'a> {
    channel: Channel,
    limits: ChannelLimits,
    base: Vec<f64>,
    error: &'a [f64],
    /// `z = scale zeta`.
    scale: f64,
}

impl Stage<'_> {
    /// Unknowns `zeta(0..N-1)`.
    fn unknowns(&self) -> usize {
        self.base.len() - 1
    }

    fn scaled(&self, f: Form, by: f64) -> (Vec<(usize, f64)>, f64) {
        (
            f.terms()
                .iter()
                .map(|&(i, v)| (i, v * self.scale * by))
                .collect(),
            f.c * by,
        )
    }

    /// `||e - zhat||^2`, `||zhat||^2` and `||du||^2` in the unknowns `zeta`.
    fn quadratics(&self) -> [Quadratic; 3] {
        self.channel.quadratics(self.error, self.scale)
    }

    /// `du(k)` as a form in `zeta` plus constant.
    fn du(&self, k: usize) -> (Vec<(usize, f64)>, f64) {
        let n = self.unknowns();
        self.scaled(self.channel.scaled_input(k, n), 1.0 / self.channel.b)
    }

    /// The limit rows of the module documentation.
    fn rows(&self) -> Vec<Row> {
        let n = self.unknowns();
        let ch = self.limits;
        let mut rows = Vec::with_capacity(2 * n);
        for k in 0..n {
            let (du, c) = self.du(k);
            let u = self.base[k] + c;
            rows.extend(Row::new(&du, ch.min - u, ch.max - u));
            if k >= 1 {
                let (prev, cp) = self.du(k - 1);
                let mut diff = du.clone();
                diff.extend(prev.iter().map(|&(i, v)| (i, -v)));
                let step = u - self.base[k - 1] - cp;
                rows.extend(Row::new(&diff, -ch.rate - step, ch.rate - step));
            }
        }
        rows
    }

    /// The unknowns `zeta` of an input change `du(0..N)` (the recursion `z(1) = b du(0) / d0`,
    /// `z(k+1) = a z(k) + b du(k)`).
    fn unknowns_of(&self, du: &[f64]) -> Vec<f64> {
        let Channel { a, b, at_rest, .. } = self.channel;
        let d0 = if at_rest { 1.0 - a } else { 1.0 };
        let mut z = Vec::with_capacity(self.unknowns());
        let mut zk = b * du[0] / d0;
        z.push(zk / self.scale);
        for &duk in &du[1..self.unknowns()] {
            zk = a * zk + b * duk;
            z.push(zk / self.scale);
        }
        z
    }

    /// `u_j + du` respects the channel's bounds and rate bound at every sample.
    fn admits(&self, du: &[f64]) -> bool {
        let ch = self.limits;
        let u = |k: usize| self.base[k] + du[k];
        (0..du.len()).all(|k| {
            let v = u(k);
            v >= ch.min && v <= ch.max && (k == 0 || (v - u(k - 1)).abs() <= ch.rate)
        })
    }

    /// `du(0..N)` from the solved `zeta`.
    fn input_change(&self, zeta: &[f64]) -> Vec<f64> {
        let z: Vec<f64> = zeta.iter().map(|v| v * self.scale).collect();
        let n = self.unknowns();
        (0..=n)
            .map(|k| self.channel.scaled_input(k, n).at(&z) / self.channel.b)
            .collect()
    }
}

/// The stages of a problem with decoupled first-order channels, or `None`.
fn stages<'a>(problem: &NoilcProblem<'_>, errors: &'a [Vec<f64>]) -> Option<Vec<Stage<'a>>> {
    let channels = super::channels::channels(problem)?;
    let bases = deinterleave(problem.base, channels.len());
    Some(
        channels
            .into_iter()
            .zip(bases)
            .zip(errors)
            .zip(problem.limits.channels())
            .map(|(((channel, base), error), &limits)| Stage {
                scale: channel.b.abs() * (limits.max - limits.min),
                channel,
                limits,
                base,
                error,
            })
            .collect(),
    )
}

/// The NOILC step by the interior-point method: one program per channel (the QP separates),
/// starting from `start` (the unconstrained optimum) when known. `None` when the model is not
/// decoupled first-order channels.
pub(super) fn norm_optimal(
    problem: &NoilcProblem<'_>,
    start: Option<&DVector<f64>>,
) -> Option<Result<Answer, Trouble>> {
    let errors = deinterleave(problem.error, problem.system.outputs());
    let stages = stages(problem, &errors)?;
    let starts = start.map(|du| deinterleave(du, stages.len()));
    let w = problem.weights;
    let mut dus = Vec::with_capacity(stages.len());
    let mut iterations = 0;
    for (c, st) in stages.iter().enumerate() {
        // the QP separates: a channel whose unconstrained optimum respects its limits has it
        // as its answer
        if let Some(du) = starts.as_ref().map(|du| &du[c]) {
            if st.admits(du) {
                dus.push(du.clone());
                continue;
            }
        }
        let program = Program {
            blocks: vec![Block {
                unknowns: st.unknowns(),
                terms: {
                    let [tracking, _, inputs] = st.quadratics();
                    vec![
                        term(Weight::Fixed(w.q_e[c]), tracking),
                        term(Weight::Fixed(w.q_delta[c]), inputs),
                    ]
                },
                rows: st.rows(),
            }],
            border: false,
            start: starts.as_ref().map(|du| vec![st.unknowns_of(&du[c])]),
        };
        let sol = match interior::solve(&program) {
            Ok(s) => s,
            Err(t) => return Some(Err(t)),
        };
        iterations += sol.iterations;
        dus.push(st.input_change(&sol.x[0]));
    }
    Some(Ok(Answer {
        du: interleave(&dus),
        mu: None,
        objective: None,
        iterations,
    }))
}

/// The robust single-block step by the interior-point method (see the module documentation),
/// starting from `start` (the unconstrained optimum) when known. `None` when the model is not
/// decoupled first-order channels.
pub(super) fn robust(
    problem: &RobustProblem<'_>,
    start: Option<&DVector<f64>>,
) -> Option<Result<Answer, Trouble>> {
    let nominal = &problem.nominal;
    let errors = deinterleave(nominal.error, nominal.system.outputs());
    let stages = stages(nominal, &errors)?;
    let w = nominal.weights;
    let q_max = w.q_e.iter().copied().fold(f64::MIN, f64::max);
    if w.q_e.iter().any(|&q| q.is_nan() || q <= 0.0) {
        return None;
    }
    let blocks = stages
        .iter()
        .enumerate()
        .map(|(c, st)| {
            let q = w.q_e[c];
            let wc = problem.weight.factors()[c];
            let [tracking, outputs, inputs] = st.quadratics();
            let uncertainty = match problem.weight {
                UncertaintyWeight::ScaleModel(_) => outputs,
                UncertaintyWeight::ScaleIdentity(_) => inputs.clone(),
            };
            Block {
                unknowns: st.unknowns(),
                terms: vec![
                    term(Weight::Tracking { w: q, r: q / q_max }, tracking),
                    term(Weight::Inverse(q_max * wc * wc), uncertainty),
                    term(Weight::Fixed(w.q_delta[c]), inputs),
                ],
                rows: st.rows(),
            }
        })
        .collect();
    let start = start.map(|du| {
        deinterleave(du, stages.len())
            .iter()
            .zip(&stages)
            .map(|(du, st)| st.unknowns_of(du))
            .collect()
    });
    let program = Program {
        blocks,
        border: true,
        start,
    };
    let sol = match interior::solve(&program) {
        Ok(s) => s,
        Err(t) => return Some(Err(t)),
    };
    let dus: Vec<Vec<f64>> = stages
        .iter()
        .zip(&sol.x)
        .map(|(st, z)| st.input_change(z))
        .collect();
    Some(Ok(Answer {
        du: interleave(&dus),
        mu: sol.s.map(|s| q_max / s),
        objective: Some(sol.objective),
        iterations: sol.iterations,
    }))
}

fn term(weight: Weight, quadratic: Quadratic) -> Term {
    Term { weight, quadratic }
}

/// An interior-point answer, before the caller's acceptance checks.
pub(super) struct Answer {
    /// `du` (interleaved).
    pub du: DVector<f64>,
    /// The paper's multiplier `mu = q_max / s` (robust step).
    pub mu: Option<f64>,
    /// `J_dual(du, mu)` (robust step).
    pub objective: Option<f64>,
    pub iterations: u32,
}

/// The projection `argmin ||(u - target) / d||^2` onto the limits (and the last-sample rule when
/// `hold_last`), one program per input channel; unknowns `nu = (u - target) / d_c` for
/// `k = 0..N` (`k < N` under the rule, with `nu(N) = nu(N-1) + (target(N-1) - target(N)) / d_c`).
pub(super) fn projection(
    limits: &InputLimits,
    target: &DVector<f64>,
    hold_last: bool,
) -> Result<(DVector<f64>, u32), Trouble> {
    let l = limits.len();
    let targets = deinterleave(target, l);
    let mut us = Vec::with_capacity(l);
    let mut iterations = 0;
    for (ch, t) in limits.channels().iter().zip(&targets) {
        let range = ch.max - ch.min;
        let samples = t.len();
        let n = if hold_last { samples - 1 } else { samples };
        let h = t[samples - 2] - t[samples - 1];
        // nu(k) as (index, constant)
        let nu = |k: usize| {
            if k < n {
                (k, 0.0)
            } else {
                (n - 1, h / range)
            }
        };
        let mut q = Quadratic::new(n);
        for k in 0..samples {
            let (i, c) = nu(k);
            q.add_square(&[(i, 1.0)], c);
        }
        let mut rows = Vec::with_capacity(2 * n);
        for k in 0..n {
            rows.extend(Row::new(&[(k, range)], ch.min - t[k], ch.max - t[k]));
            if k >= 1 {
                let step = t[k] - t[k - 1];
                rows.extend(Row::new(
                    &[(k, range), (k - 1, -range)],
                    -ch.rate - step,
                    ch.rate - step,
                ));
            }
        }
        let program = Program {
            blocks: vec![Block {
                unknowns: n,
                terms: vec![term(Weight::Fixed(1.0), q)],
                rows,
            }],
            border: false,
            start: None,
        };
        let sol = interior::solve(&program)?;
        iterations += sol.iterations;
        us.push(
            (0..samples)
                .map(|k| {
                    let (i, c) = nu(k);
                    t[k] + range * (sol.x[0][i] + c)
                })
                .collect::<Vec<f64>>(),
        );
    }
    Ok((interleave(&us), iterations))
}

/// `u` respects the limits to `1e-7` of the narrowest channel's range: the acceptance check of
/// an interior-point answer (the laws then make the limits exact).
pub(super) fn admissible(limits: &InputLimits, u: &DVector<f64>) -> bool {
    let range = limits
        .channels()
        .iter()
        .map(|c| c.max - c.min)
        .fold(f64::INFINITY, f64::min);
    limits.check_with(u, 1e-7 * range).is_ok()
}
