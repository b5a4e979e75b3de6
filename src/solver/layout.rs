//! Variables and constraints shared by every learning step: the input change, the model
//! recursion that predicts its effect, and the limit rows.

use nalgebra::DVector;

use super::program::{Cone, ConicProgram, Row};
use crate::limits::InputLimits;
use crate::model::LiftedSystem;

/// Variable layout of a step program:
/// `v` (scaled input change, `du = D v`, `l (N+1)` entries, interleaved) followed by the model
/// states `x(1..N)` (`n N` entries) and then any law-specific extras.
///
/// `D = diag(d_c)` scales each input channel by its allowed range so that the alpha (deg) and
/// y (m) channels reach the solver with comparable magnitudes (DESIGN.md section 2: the
/// unscaled Theta channel, gain -600 deg/m, made Clarabel stall at "AlmostSolved").
#[derive(Debug, Clone)]
pub struct StepLayout {
    /// Inputs l.
    pub l: usize,
    /// Outputs m.
    pub m: usize,
    /// States n.
    pub n: usize,
    /// Samples N + 1.
    pub samples: usize,
    /// Input scale d_c per channel.
    pub scale: Vec<f64>,
}

impl StepLayout {
    /// Layout for one system under the given limits.
    pub fn new(system: &LiftedSystem, limits: &InputLimits) -> Self {
        Self {
            l: system.inputs(),
            m: system.outputs(),
            n: system.model().states(),
            samples: system.samples(),
            scale: limits.channels().iter().map(|c| c.max - c.min).collect(),
        }
    }

    /// Index of `v` for sample k, channel c.
    pub fn v(&self, k: usize, c: usize) -> usize {
        k * self.l + c
    }

    /// Index of state i at sample k (k >= 1; `x(0) = 0` is not a variable).
    pub fn x(&self, k: usize, i: usize) -> usize {
        self.l * self.samples + (k - 1) * self.n + i
    }

    /// First index after the shared variables.
    pub fn extras(&self) -> usize {
        self.l * self.samples + self.n * (self.samples - 1)
    }

    /// Coefficients of the predicted output change `(G du)_c(k) = C_c x(k)`; empty for k = 0.
    pub fn output(&self, system: &LiftedSystem, k: usize, c: usize) -> Vec<(usize, f64)> {
        if k == 0 {
            return Vec::new();
        }
        let cm = &system.model().c;
        (0..self.n)
            .filter(|&i| cm[(c, i)] != 0.0)
            .map(|i| (self.x(k, i), cm[(c, i)]))
            .collect()
    }

    /// Unscales a solution: `du = D v`.
    pub fn input_change(&self, x: &[f64]) -> DVector<f64> {
        DVector::from_fn(self.l * self.samples, |i, _| x[i] * self.scale[i % self.l])
    }

    /// Adds the model recursion `x(k) = A x(k-1) + B D v(k-1)`, k = 1..N, as equality rows.
    pub fn add_dynamics(&self, prog: &mut ConicProgram, system: &LiftedSystem) {
        let (a, b) = (&system.model().a, &system.model().b);
        let mut rows = Vec::with_capacity(self.n * (self.samples - 1));
        for k in 1..self.samples {
            for i in 0..self.n {
                let mut coeffs = vec![(self.x(k, i), 1.0)];
                if k >= 2 {
                    for j in 0..self.n {
                        if a[(i, j)] != 0.0 {
                            coeffs.push((self.x(k - 1, j), -a[(i, j)]));
                        }
                    }
                }
                for c in 0..self.l {
                    if b[(i, c)] != 0.0 {
                        coeffs.push((self.v(k - 1, c), -b[(i, c)] * self.scale[c]));
                    }
                }
                rows.push(Row::new(coeffs, 0.0));
            }
        }
        prog.push_block(Cone::Equality, rows);
    }

    /// Adds the bounds (9d) and per-sample rate bounds (9e) on `u_j + D v` as inequality rows,
    /// each divided by `d_c` so that every row has unit coefficients.
    pub fn add_limits(&self, prog: &mut ConicProgram, limits: &InputLimits, base: &DVector<f64>) {
        let mut rows = Vec::with_capacity(4 * self.l * self.samples);
        for k in 0..self.samples {
            for (c, ch) in limits.channels().iter().enumerate() {
                let d = self.scale[c];
                let u = base[k * self.l + c];
                let v = self.v(k, c);
                rows.push(Row::new(vec![(v, 1.0)], (ch.max - u) / d));
                rows.push(Row::new(vec![(v, -1.0)], (u - ch.min) / d));
                if k > 0 {
                    let du = u - base[(k - 1) * self.l + c];
                    let vp = self.v(k - 1, c);
                    rows.push(Row::new(vec![(v, 1.0), (vp, -1.0)], (ch.rate - du) / d));
                    rows.push(Row::new(vec![(v, -1.0), (vp, 1.0)], (ch.rate + du) / d));
                }
            }
        }
        prog.push_block(Cone::Inequality, rows);
    }

    /// Adds `sum_c qd_c d_c^2 v_c(k)^2` (the `||du||^2_Qd` term) to the objective.
    pub fn add_input_penalty(&self, prog: &mut ConicProgram, q_delta: &[f64]) {
        for k in 0..self.samples {
            for (c, (&q, &d)) in q_delta.iter().zip(&self.scale).enumerate() {
                let w = q * d * d;
                prog.add_quadratic(self.v(k, c), self.v(k, c), 2.0 * w);
            }
        }
    }
}
