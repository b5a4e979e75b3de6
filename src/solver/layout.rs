//! Variables and constraints shared by every learning step: how the input change `du` and its
//! predicted effect `G du` are expressed in the solver's variables, and the limit rows.

use nalgebra::DVector;

use super::program::{Cone, ConicProgram, Row};
use crate::limits::InputLimits;
use crate::model::LiftedSystem;

/// A linear form `sum coeff * x_index` in the program's variables.
pub type Form = Vec<(usize, f64)>;

/// How a step is parameterised.
#[derive(Debug, Clone)]
enum Parameters {
    /// General MIMO model: scaled input changes `v` (`du = D v`, `D = diag(range_c)`) and the
    /// model states `x(1..N)` tied to them by the recursion `x(k) = A x(k-1) + B D v(k-1)`
    /// (sparse equality rows, banded KKT system).
    Recursion,
    /// Decoupled first-order channels `z(k+1) = a z(k) + b du(k)`: the predicted output
    /// changes `z_c(1..N)` are the variables and `du_c(k) = (z_c(k+1) - a z_c(k)) / b` for
    /// `1 <= k < N`; `du_c(0) = d0 z_c(1) / b` with `d0 = 1 - a` at rest (`z(1) = z(0) = K
    /// du(0)`) and `d0 = 1` from a zero state (`z(0) = 0`). The last input change `du_c(N)`
    /// (which reaches no output) is its own variable, scaled by the channel's range. No state
    /// variables; the only equality rows are the last-sample rule's.
    Outputs(Vec<(f64, f64)>),
}

/// Variable layout of a step program, followed by any law-specific extras.
#[derive(Debug, Clone)]
pub struct StepLayout {
    /// Inputs l.
    pub l: usize,
    /// Outputs m.
    pub m: usize,
    /// States n (0 for the output parameterisation).
    n: usize,
    /// Samples N + 1.
    pub samples: usize,
    /// Range of each input channel, used to scale input variables.
    pub scale: Vec<f64>,
    /// u(0) acts on the output of sample 0 (the cycle starts at rest at u(0)).
    at_rest: bool,
    params: Parameters,
}

impl StepLayout {
    /// Layout for one system under the given limits: the output parameterisation when the
    /// model is decoupled first-order channels, the recursion otherwise.
    pub fn new(system: &LiftedSystem, limits: &InputLimits) -> Self {
        let scale = limits.channels().iter().map(|c| c.max - c.min).collect();
        let (params, n) = match system.decoupled_channels() {
            Some(ab) => (Parameters::Outputs(ab), 0),
            None => (Parameters::Recursion, system.model().states()),
        };
        Self {
            l: system.inputs(),
            m: system.outputs(),
            n,
            samples: system.samples(),
            scale,
            at_rest: system.acts_at_sample_zero(),
            params,
        }
    }

    /// Layout with the scaled input changes as the only variables (no model).
    pub fn inputs_only(limits: &InputLimits, samples: usize) -> Self {
        Self {
            l: limits.len(),
            m: 0,
            n: 0,
            samples,
            scale: limits.channels().iter().map(|c| c.max - c.min).collect(),
            at_rest: false,
            params: Parameters::Recursion,
        }
    }

    fn idx(&self, k: usize, c: usize) -> usize {
        k * self.l + c
    }

    fn x(&self, k: usize, i: usize) -> usize {
        self.l * self.samples + (k - 1) * self.n + i
    }

    /// First index after the shared variables.
    pub fn extras(&self) -> usize {
        self.l * self.samples + self.n * (self.samples - 1)
    }

    /// `du_c(k)` in deg or m.
    pub fn du(&self, k: usize, c: usize) -> Form {
        match &self.params {
            Parameters::Recursion => vec![(self.idx(k, c), self.scale[c])],
            Parameters::Outputs(ab) => {
                if k + 1 == self.samples {
                    return vec![(self.idx(k, c), self.scale[c])];
                }
                let (a, b) = ab[c];
                if k == 0 {
                    let d0 = if self.at_rest { 1.0 - a } else { 1.0 };
                    return vec![(self.idx(0, c), d0 / b)];
                }
                vec![(self.idx(k, c), 1.0 / b), (self.idx(k - 1, c), -a / b)]
            }
        }
    }

    /// Predicted output change `(G du)_c(k)`. Sample 0: at rest the state held before the
    /// cycle, `y(0) = C x(1)` (the same form as sample 1); empty from a zero state.
    pub fn output(&self, system: &LiftedSystem, k: usize, c: usize) -> Form {
        if k == 0 {
            return if self.at_rest {
                self.output(system, 1, c)
            } else {
                Vec::new()
            };
        }
        match &self.params {
            Parameters::Outputs(_) => vec![(self.idx(k - 1, c), 1.0)],
            Parameters::Recursion => {
                let cm = &system.model().c;
                (0..self.n)
                    .filter(|&i| cm[(c, i)] != 0.0)
                    .map(|i| (self.x(k, i), cm[(c, i)]))
                    .collect()
            }
        }
    }

    /// Evaluates `du` from a solution.
    pub fn input_change(&self, x: &[f64]) -> DVector<f64> {
        DVector::from_fn(self.l * self.samples, |i, _| {
            self.du(i / self.l, i % self.l)
                .iter()
                .map(|&(j, v)| v * x[j])
                .sum()
        })
    }

    /// Adds the model recursion `x(1) = X0 B D v(0)` ([`LiftedSystem::initial_input_map`]:
    /// at rest `X0 = (I - A)^-1`) and `x(k) = A x(k-1) + B D v(k-1)`, k = 2..N, as equality
    /// rows (nothing for the output parameterisation, which needs none).
    pub fn add_dynamics(&self, prog: &mut ConicProgram, system: &LiftedSystem) {
        if self.n == 0 {
            return;
        }
        let a = &system.model().a;
        let x1 = system.initial_input_map() * &system.model().b;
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
                let b = if k == 1 { &x1 } else { &system.model().b };
                for c in 0..self.l {
                    if b[(i, c)] != 0.0 {
                        coeffs.push((self.idx(k - 1, c), -b[(i, c)] * self.scale[c]));
                    }
                }
                rows.push(Row::new(coeffs, 0.0));
            }
        }
        prog.push_block(Cone::Equality, rows);
    }

    /// Adds the last-sample rule (`docs/conventions.md` section 3) as equality rows: the next
    /// input holds its last sample, `u_{j+1}(N) = u_{j+1}(N-1)`, i.e.
    /// `du(N) - du(N-1) = u_j(N-1) - u_j(N)` per channel. u(N) reaches no output (relative
    /// degree one), so without the rule nothing but its penalty and the rate bound decides it.
    pub fn add_last_sample_hold(&self, prog: &mut ConicProgram, base: &DVector<f64>) {
        let n = self.samples - 1;
        let rows = (0..self.l)
            .map(|c| {
                let mut f = self.du(n, c);
                f.extend(self.du(n - 1, c).into_iter().map(|(j, v)| (j, -v)));
                Row::new(f, base[(n - 1) * self.l + c] - base[n * self.l + c])
            })
            .collect();
        prog.push_block(Cone::Equality, rows);
    }

    /// Adds `sum_c qd_c du_c(k)^2` (the `||du||^2_Qd` term) to the objective.
    pub fn add_input_penalty(&self, prog: &mut ConicProgram, q_delta: &[f64]) {
        for k in 0..self.samples {
            for (c, &q) in q_delta.iter().enumerate() {
                prog.add_square(&self.du(k, c), q);
            }
        }
    }

    /// Adds the limit rows `rows` (a subset of [`LimitRow::all`]) as inequality rows, each
    /// divided by its largest coefficient.
    pub fn add_limits(
        &self,
        prog: &mut ConicProgram,
        limits: &InputLimits,
        base: &DVector<f64>,
        rows: &[LimitRow],
    ) {
        let built = rows
            .iter()
            .map(|r| {
                let (form, rhs) = r.form(self, limits, base);
                let norm = form.iter().fold(0.0_f64, |m, &(_, v)| m.max(v.abs()));
                let form = form.into_iter().map(|(j, v)| (j, v / norm)).collect();
                Row::new(form, rhs / norm)
            })
            .collect();
        prog.push_block(Cone::Inequality, built);
    }
}

/// Which side of a limit a row bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    Max,
    Min,
    RateUp,
    RateDown,
}

/// One row of (9d) or (9e) on `u_j + du`: sample k, input channel c.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LimitRow {
    k: usize,
    c: usize,
    side: Side,
}

impl LimitRow {
    /// Every bound and rate row of a cycle.
    pub fn all(limits: &InputLimits, samples: usize) -> Vec<LimitRow> {
        let mut rows = Vec::with_capacity(4 * limits.len() * samples);
        for k in 0..samples {
            for c in 0..limits.len() {
                rows.push(LimitRow {
                    k,
                    c,
                    side: Side::Max,
                });
                rows.push(LimitRow {
                    k,
                    c,
                    side: Side::Min,
                });
                if k > 0 {
                    rows.push(LimitRow {
                        k,
                        c,
                        side: Side::RateUp,
                    });
                    rows.push(LimitRow {
                        k,
                        c,
                        side: Side::RateDown,
                    });
                }
            }
        }
        rows
    }

    /// Slack of the row at `u = base + du` in the channel's unit (negative: violated).
    pub fn slack(&self, limits: &InputLimits, base: &DVector<f64>, du: &DVector<f64>) -> f64 {
        let l = limits.len();
        let ch = limits.channels()[self.c];
        let u = |k: usize| base[k * l + self.c] + du[k * l + self.c];
        match self.side {
            Side::Max => ch.max - u(self.k),
            Side::Min => u(self.k) - ch.min,
            Side::RateUp => ch.rate - (u(self.k) - u(self.k - 1)),
            Side::RateDown => ch.rate + (u(self.k) - u(self.k - 1)),
        }
    }

    /// `form . x <= rhs`.
    fn form(&self, layout: &StepLayout, limits: &InputLimits, base: &DVector<f64>) -> (Form, f64) {
        let l = limits.len();
        let ch = limits.channels()[self.c];
        let (k, c) = (self.k, self.c);
        let u = base[k * l + c];
        let neg = |f: Form| f.into_iter().map(|(j, v)| (j, -v)).collect::<Form>();
        let diff = || {
            let mut f = layout.du(k, c);
            f.extend(neg(layout.du(k - 1, c)));
            f
        };
        match self.side {
            Side::Max => (layout.du(k, c), ch.max - u),
            Side::Min => (neg(layout.du(k, c)), u - ch.min),
            Side::RateUp => (diff(), ch.rate - (u - base[(k - 1) * l + c])),
            Side::RateDown => (neg(diff()), ch.rate + (u - base[(k - 1) * l + c])),
        }
    }
}

/// Largest violation, as a fraction of the channel's range, that counts as satisfied when
/// deciding whether a relaxed solution needs more rows (solver tolerance residue).
const ROW_TOLERANCE: f64 = 1e-9;

/// Solves a step program by constraint generation: `build(rows)` makes and solves the program
/// with the given limit rows and returns `(solution, du)`. Starting from the rows that `guess`
/// violates, rows the solution violates are added until it satisfies all of them (then it is
/// the optimum of the full problem, whose feasible set it lies in); after a few rounds, or if a
/// relaxed program fails, every row is included.
///
/// A limit that binds at sample k usually binds at its neighbours too (a ramp held at the rate
/// bound, a plateau at a bound), so rows within `reach` samples of a violated row join it; on
/// the paper's problems one round suffices.
pub fn with_limit_rows<S, E>(
    limits: &InputLimits,
    base: &DVector<f64>,
    samples: usize,
    guess: Option<&DVector<f64>>,
    mut build: impl FnMut(&[LimitRow]) -> Result<(S, DVector<f64>), E>,
) -> Result<(S, DVector<f64>), E> {
    let all = LimitRow::all(limits, samples);
    let l = limits.len();
    let mut by_sample: Vec<Vec<usize>> = vec![Vec::new(); samples * l];
    for (i, r) in all.iter().enumerate() {
        by_sample[r.k * l + r.c].push(i);
    }
    let reach = (samples / 70).max(2);
    let mut in_work = vec![false; all.len()];
    let mut work: Vec<LimitRow> = Vec::new();
    let widen = |du: &DVector<f64>, in_work: &mut [bool], work: &mut Vec<LimitRow>| {
        let found: Vec<LimitRow> = all
            .iter()
            .enumerate()
            .filter(|&(i, r)| {
                let range = limits.channels()[r.c].max - limits.channels()[r.c].min;
                !in_work[i] && r.slack(limits, base, du) < -ROW_TOLERANCE * range
            })
            .map(|(_, r)| *r)
            .collect();
        for r in &found {
            let (lo, hi) = (r.k.saturating_sub(reach), (r.k + reach).min(samples - 1));
            for k in lo..=hi {
                for &i in &by_sample[k * l + r.c] {
                    if !in_work[i] {
                        in_work[i] = true;
                        work.push(all[i]);
                    }
                }
            }
        }
        !found.is_empty()
    };
    if let Some(g) = guess {
        widen(g, &mut in_work, &mut work);
    }
    for _ in 0..MAX_ROUNDS {
        let Ok((sol, du)) = build(&work) else {
            break;
        };
        if !widen(&du, &mut in_work, &mut work) {
            return Ok((sol, du));
        }
    }
    build(&all)
}

/// Rounds of constraint generation before falling back to every row.
const MAX_ROUNDS: usize = 6;
