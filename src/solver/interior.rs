//! A primal-dual interior-point method (Mehrotra predictor-corrector) for the stage-structured
//! step programs: each output channel's unknowns form a block whose Newton matrix is
//! pentadiagonal, and at most one scalar *border* variable `s in (0, 1)` couples the blocks.
//!
//! The program is
//!
//! ```text
//! minimize    f(x, s) = sum_b sum_t phi_bt(s) ||F_bt x_b - t_bt||^2
//! subject to  l_i <= a_i' x_b <= u_i    (rows over at most three neighbouring unknowns of
//!                                       one block)
//!             0 < s < 1          (when the program has the border)
//! ```
//!
//! with `phi` one of `w`, `w / (1 - r s)` (`0 < r <= 1`) and `w / s`: every term is a perspective
//! of a convex quadratic, so `f` is jointly convex in `(x, s)` on its domain. This covers the
//! NOILC QP (no border, fixed weights), the projection onto the limits (the same with the
//! identity), and the robust step in the form `min_(du, s) J_dual` (eq. 10-12 of the paper with
//! `mu = q_max / s`, see [`super::stage`]).
//!
//! Each iteration solves `(H + A' W^-1 Y A) dx = rhs` (`H` the Hessian of `f`, `W`, `Y` the
//! slacks and multipliers) by one banded Cholesky factorisation per block and a scalar Schur
//! complement for the border: O(N) work per iteration. The iterates keep `0 < s < 1` exactly
//! (its bound rows start feasible and the step keeps their slacks positive), so `f` is always
//! evaluated inside its domain; `s` starts at its minimiser for the start point.
//!
//! `f` is not quadratic in `s`, so with the border a step must also lower the barrier merit
//! `f - tau sum log w` (backtracking; the centred direction when the corrected one does not
//! descend). Quadratic terms are evaluated as sums of squares of their rows: near the optimum a
//! tracking residual is tiny against the error it tracks, and the expanded form would lose it
//! to cancellation.
//!
//! Termination (on the program as scaled by the builder, the start costing 1): primal residual
//! below [`FEASIBILITY`], dual residual below it relative to the size of its terms (the
//! gradient's and `A'y`'s, as OSQP and Clarabel measure it), and
//! complementarity `w'y` below [`GAP`] relative to `max(|f|, 1e-3)`. Anything else (a
//! non-finite value, a pivot that is not positive, no progress, the iteration limit) is
//! reported as [`Trouble`], unless an earlier iterate met Clarabel's default tolerances
//! (1e-8); the caller then solves the same step with Clarabel.

use super::banded::Pentadiagonal;

/// How a term's weight depends on the border variable `s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Weight {
    /// `w` (no dependence on `s`).
    Fixed(f64),
    /// `w / (1 - r s)` with `0 < r <= 1`.
    Tracking { w: f64, r: f64 },
    /// `w / s`.
    Inverse(f64),
}

impl Weight {
    /// `(phi(s), phi'(s), phi''(s))`.
    fn eval(self, s: f64) -> (f64, f64, f64) {
        match self {
            Self::Fixed(w) => (w, 0.0, 0.0),
            Self::Tracking { w, r } => {
                let d = 1.0 - r * s;
                (w / d, w * r / (d * d), 2.0 * w * r * r / (d * d * d))
            }
            Self::Inverse(w) => (w / s, -w / (s * s), 2.0 * w / (s * s * s)),
        }
    }

    fn scaled(self, k: f64) -> Self {
        match self {
            Self::Fixed(w) => Self::Fixed(w * k),
            Self::Tracking { w, r } => Self::Tracking { w: w * k, r },
            Self::Inverse(w) => Self::Inverse(w * k),
        }
    }
}

/// `||F x + c||^2` with `M = F'F` tridiagonal: each row of `F` touches at most two
/// neighbouring unknowns. The value and gradient are evaluated from the rows themselves (a sum
/// of squares, free of the cancellation of `x'Mx + 2 c'Fx + c'c` when the residual is small
/// against `c`, as it is near the optimum of a tracking term); `M` serves the Hessian.
#[derive(Debug, Clone, PartialEq)]
pub struct Quadratic {
    diag: Vec<f64>,
    /// `M(i, i + 1)`.
    off: Vec<f64>,
    /// Rows `(first unknown, coefficients, count, constant)`.
    rows: Vec<(usize, [f64; 2], usize, f64)>,
}

impl Quadratic {
    /// The zero quadratic in `n` unknowns.
    pub fn new(n: usize) -> Self {
        Self {
            diag: vec![0.0; n],
            off: vec![0.0; n],
            rows: Vec::with_capacity(n + 1),
        }
    }

    /// Unknowns.
    pub fn unknowns(&self) -> usize {
        self.diag.len()
    }

    /// Adds `(sum_j f_j x_(i_j) + c)^2`; the indices lie within one of each other.
    pub fn add_square(&mut self, form: &[(usize, f64)], c: f64) {
        let start = form.iter().map(|&(i, _)| i).min().unwrap_or(0);
        let mut coeffs = [0.0; 2];
        let mut len = 0;
        for &(i, fi) in form {
            debug_assert!(i - start < 2, "form wider than two unknowns");
            coeffs[i - start] += fi;
            len = len.max(i - start + 1);
            for &(j, fj) in form {
                match j.checked_sub(i) {
                    Some(0) => self.diag[i] += fi * fj,
                    Some(1) => self.off[i] += fi * fj,
                    _ => {}
                }
            }
        }
        self.rows.push((start, coeffs, len, c));
    }

    /// `F'(F x + c)` into `out`, and returns `||F x + c||^2`.
    fn residual(&self, x: &[f64], out: &mut [f64]) -> f64 {
        out.fill(0.0);
        let mut value = 0.0;
        for &(start, coeffs, len, c) in &self.rows {
            let mut r = c;
            for j in 0..len {
                r += coeffs[j] * x[start + j];
            }
            value += r * r;
            for j in 0..len {
                out[start + j] += coeffs[j] * r;
            }
        }
        value
    }

    /// Adds `k M` to the tridiagonal `(diag, off)` and `-k F'c` to `rhs`: the normal equations
    /// of `min k ||F x + c||^2` accumulate this way.
    pub fn accumulate(&self, k: f64, diag: &mut [f64], off: &mut [f64], rhs: &mut [f64]) {
        for (d, m) in diag.iter_mut().zip(&self.diag) {
            *d += k * m;
        }
        for (o, m) in off.iter_mut().zip(&self.off) {
            *o += k * m;
        }
        for &(start, coeffs, len, c) in &self.rows {
            for j in 0..len {
                rhs[start + j] -= k * coeffs[j] * c;
            }
        }
    }

    /// `||F x + c||^2`.
    pub fn value(&self, x: &[f64]) -> f64 {
        self.rows
            .iter()
            .map(|&(start, coeffs, len, c)| {
                let r = c + (0..len).map(|j| coeffs[j] * x[start + j]).sum::<f64>();
                r * r
            })
            .sum()
    }

    /// Adds `k M` to `m`.
    fn add_to(&self, k: f64, m: &mut Pentadiagonal) {
        let n = self.diag.len();
        for i in 0..n {
            m.add(i, i, k * self.diag[i]);
            if i + 1 < n {
                m.add(i + 1, i, k * self.off[i]);
            }
        }
    }
}

/// One weighted quadratic term of a block.
#[derive(Debug, Clone, PartialEq)]
pub struct Term {
    pub weight: Weight,
    pub quadratic: Quadratic,
}

/// A two-sided row `lower <= a'x <= upper` over at most three neighbouring unknowns of a
/// block, divided by its largest coefficient. Its two sides have a slack and a multiplier
/// each (`a'x + w_u = upper`, `-a'x + w_l = -lower`), but `a'x` is formed once.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    start: usize,
    coeffs: [f64; 3],
    len: usize,
    lower: f64,
    upper: f64,
}

impl Row {
    /// `lower <= form . x <= upper`, normalised; `None` for a form without a non-zero
    /// coefficient.
    pub fn new(form: &[(usize, f64)], lower: f64, upper: f64) -> Option<Self> {
        let start = form.iter().map(|&(i, _)| i).min()?;
        let norm = form.iter().fold(0.0_f64, |m, &(_, v)| m.max(v.abs()));
        if norm == 0.0 {
            return None;
        }
        let mut coeffs = [0.0; 3];
        let mut len = 0;
        for &(i, v) in form {
            coeffs[i - start] += v / norm;
            len = len.max(i - start + 1);
        }
        Some(Self {
            start,
            coeffs,
            len,
            lower: lower / norm,
            upper: upper / norm,
        })
    }

    fn terms(&self) -> impl Iterator<Item = (usize, f64)> + '_ {
        self.coeffs[..self.len]
            .iter()
            .enumerate()
            .map(|(j, &v)| (self.start + j, v))
    }

    fn dot(&self, x: &[f64]) -> f64 {
        let mut v = 0.0;
        for j in 0..self.len {
            v += self.coeffs[j] * x[self.start + j];
        }
        v
    }
}

/// The unknowns, terms and rows of one block.
#[derive(Debug, Clone, PartialEq)]
pub struct Block {
    pub unknowns: usize,
    pub terms: Vec<Term>,
    pub rows: Vec<Row>,
}

/// A program: blocks, whether the border variable `s` is present, and a start point.
#[derive(Debug, Clone, PartialEq)]
pub struct Program {
    pub blocks: Vec<Block>,
    /// The border variable `s` couples the blocks through the terms' weights.
    pub border: bool,
    /// Start unknowns per block (`None`: zero). The start need not satisfy the rows.
    pub start: Option<Vec<Vec<f64>>>,
}

/// The optimum found.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    /// Unknowns per block.
    pub x: Vec<Vec<f64>>,
    /// Border variable.
    pub s: Option<f64>,
    /// `f(x, s)` in the program's units.
    pub objective: f64,
    /// Iterations.
    pub iterations: u32,
}

/// Why the interior-point method gave up (the caller falls back to Clarabel).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Trouble {
    /// A Newton matrix was not positive definite.
    Pivot,
    /// A value became non-finite.
    NonFinite,
    /// No step could be taken.
    NoProgress,
    /// [`MAX_ITERATIONS`] reached.
    IterationLimit,
}

/// Iteration cap.
pub const MAX_ITERATIONS: u32 = 60;
/// Primal and dual residual tolerance (the dual one relative to `1 + max(|grad f|, |A'||y|)`).
pub const FEASIBILITY: f64 = 1e-9;
/// Complementarity tolerance, relative to `max(|f|, 1e-3 f_start)`.
pub const GAP: f64 = 1e-9;
/// Looser tolerances (as Clarabel's defaults) of an iterate kept in case round-off stops the
/// method before it meets [`FEASIBILITY`] and [`GAP`].
const ACCEPTABLE: f64 = 1e-8;
/// The start: slacks at least `.0` (rows are in fractions of a channel's range) and
/// multipliers `.1` (the objective is scaled so that the start costs 1), for programs without
/// and with the border; chosen by the iteration counts on the paper's problems (NOILC at 71
/// samples: 17 iterations with (1, 1), 13 with (0.01, 10); the robust step keeps (1, 1), with
/// which it converges at every size from 71 to 1401).
const START: [(f64, f64); 2] = [(0.01, 10.0), (1.0, 1.0)];
/// Fraction of the way to the boundary that a step may go.
const STEP_FRACTION: f64 = 0.99;
/// ... and at most this once `mu = w'y / p` is small (`fraction = 1 - mu` in between): one
/// iteration less on most of the paper's problems; 0.9999 made one fall back to Clarabel.
const LATE_STEP_FRACTION: f64 = 0.999;
/// The border variable stays within `[S_FLOOR, 1 - S_FLOOR]`.
const S_FLOOR: f64 = 1e-14;

/// Solves `program`; see the module documentation.
pub fn solve(program: &Program) -> Result<Solution, Trouble> {
    Solver::new(program).run()
}

struct Solver<'a> {
    p: &'a Program,
    offsets: Vec<usize>,
    /// `(block, row)` of every row; row `i` owns slacks `2i` (its upper side) and `2i + 1`
    /// (its lower side).
    rows: Vec<(usize, Row)>,
    n: usize,
    /// The objective's scale: terms are divided by it.
    scale: f64,
    terms: Vec<Vec<Term>>,
}

/// Newton matrix of one iteration, factored.
struct Newton {
    blocks: Vec<Pentadiagonal>,
    /// `H_zs` (flattened like `x`), and `K^-1 H_zs`.
    coupling: Vec<f64>,
    coupled: Vec<f64>,
    /// `H_ss`, then the Schur complement `H_ss - H_zs' K^-1 H_zs`.
    hss: f64,
}

/// The working state: unknowns, the border variable at its minimiser for them, slacks and
/// multipliers of the rows.
struct Iterate {
    x: Vec<f64>,
    s: f64,
    w: Vec<f64>,
    y: Vec<f64>,
}

struct Direction {
    x: Vec<f64>,
    s: f64,
    w: Vec<f64>,
    y: Vec<f64>,
}

impl Direction {
    fn zeros(n: usize, p: usize) -> Self {
        Self {
            x: vec![0.0; n],
            s: 0.0,
            w: vec![0.0; p],
            y: vec![0.0; p],
        }
    }
}

/// `f`, its gradient in `s` and the size `sum |d phi/ds q|` of that gradient's terms.
struct Derivatives {
    f: f64,
    gs: f64,
    gs_size: f64,
}

/// The dual (`rd`, `rds`) and primal (`rp`) residuals of an iterate.
struct Residuals<'r> {
    rd: &'r [f64],
    rds: f64,
    rp: &'r [f64],
}

impl<'a> Solver<'a> {
    fn new(p: &'a Program) -> Self {
        let mut offsets = Vec::with_capacity(p.blocks.len());
        let mut n = 0;
        let mut rows = Vec::new();
        for (b, block) in p.blocks.iter().enumerate() {
            offsets.push(n);
            n += block.unknowns;
            rows.extend(block.rows.iter().map(|r| (b, *r)));
        }
        let mut s = Self {
            p,
            offsets,
            rows,
            n,
            scale: 1.0,
            terms: p.blocks.iter().map(|b| b.terms.clone()).collect(),
        };
        // divide the objective by its value at the start, so that the tolerances are relative
        let x0 = s.start();
        let f0 = s.objective(&x0, s.border_minimiser(&x0));
        if f0.is_finite() && f0 > 0.0 {
            s.scale = f0;
            for terms in &mut s.terms {
                for t in terms.iter_mut() {
                    t.weight = t.weight.scaled(1.0 / f0);
                }
            }
        }
        s
    }

    fn start(&self) -> Vec<f64> {
        match &self.p.start {
            Some(x) => x.iter().flatten().copied().collect(),
            None => vec![0.0; self.n],
        }
    }

    fn block<'x>(&self, b: usize, x: &'x [f64]) -> &'x [f64] {
        &x[self.offsets[b]..self.offsets[b] + self.p.blocks[b].unknowns]
    }

    /// `f(x, s)`.
    fn objective(&self, x: &[f64], s: f64) -> f64 {
        let mut f = 0.0;
        for (b, terms) in self.terms.iter().enumerate() {
            let xb = self.block(b, x);
            for t in terms {
                f += t.weight.eval(s).0 * t.quadratic.value(xb);
            }
        }
        f
    }

    /// `argmin_s f(x, s)` over `(0, 1)` (1 when there is no border, unused then): a convex
    /// scalar problem, solved by Newton's method safeguarded by bisection on `f_s`.
    fn border_minimiser(&self, x: &[f64]) -> f64 {
        if !self.p.border {
            return 1.0;
        }
        let mut weighted: Vec<(Weight, f64)> = Vec::new();
        for (b, terms) in self.terms.iter().enumerate() {
            let xb = self.block(b, x);
            for t in terms {
                if !matches!(t.weight, Weight::Fixed(_)) {
                    let q = t.quadratic.value(xb);
                    weighted.push((t.weight, q));
                }
            }
        }
        let slope = |s: f64| -> (f64, f64) {
            weighted.iter().fold((0.0, 0.0), |(d1, d2), &(w, q)| {
                let (_, a, b) = w.eval(s);
                (d1 + a * q, d2 + b * q)
            })
        };
        let (mut lo, mut hi) = (S_FLOOR, 1.0 - S_FLOOR);
        if slope(lo).0 >= 0.0 {
            return lo;
        }
        if slope(hi).0 <= 0.0 {
            return hi;
        }
        let mut s = 0.5;
        for _ in 0..200 {
            let (d1, d2) = slope(s);
            if d1 < 0.0 {
                lo = s;
            } else {
                hi = s;
            }
            let newton = s - d1 / d2;
            let next = if newton > lo && newton < hi && d2 > 0.0 {
                newton
            } else {
                0.5 * (lo + hi)
            };
            if (next - s).abs() <= 1e-16 * s.max(1e-300) || hi - lo <= 4.0 * f64::EPSILON * hi {
                return next;
            }
            s = next;
        }
        s
    }

    /// `A (x, s)`: `a'x` and `-a'x` of every block row (its upper and lower side), then (with
    /// the border) the rows `-s <= 0` and `s <= 1`.
    fn apply_rows(&self, x: &[f64], s: f64, out: &mut Vec<f64>) {
        out.clear();
        for &(b, r) in &self.rows {
            let v = r.dot(&x[self.offsets[b]..]);
            out.push(v);
            out.push(-v);
        }
        if self.p.border {
            out.push(-s);
            out.push(s);
        }
    }

    /// The size of `A' y`'s terms: `max_j sum_i |a_ij y_i|` over the unknowns, and the same
    /// for `s` (its bound rows).
    fn transposed_size(&self, y: &[f64], scratch: &mut [f64]) -> (f64, f64) {
        scratch.fill(0.0);
        for (&(b, r), y) in self.rows.iter().zip(y.chunks_exact(2)) {
            let o = self.offsets[b] + r.start;
            let yi = y[0].abs() + y[1].abs();
            for j in 0..r.len {
                scratch[o + j] += r.coeffs[j].abs() * yi;
            }
        }
        let s = if self.p.border {
            let p = 2 * self.rows.len();
            y[p].abs() + y[p + 1].abs()
        } else {
            0.0
        };
        (inf_norm(scratch), s)
    }

    /// Adds `A' v` to `(g, gs)`.
    fn add_transposed(&self, v: &[f64], g: &mut [f64], gs: &mut f64) {
        for (&(b, r), v) in self.rows.iter().zip(v.chunks_exact(2)) {
            let o = self.offsets[b] + r.start;
            let vi = v[0] - v[1];
            for j in 0..r.len {
                g[o + j] += r.coeffs[j] * vi;
            }
        }
        if self.p.border {
            let p = 2 * self.rows.len();
            *gs += v[p + 1] - v[p];
        }
    }

    /// An unfactored Newton matrix of the program's shape.
    fn newton(&self) -> Newton {
        Newton {
            blocks: self
                .p
                .blocks
                .iter()
                .map(|b| Pentadiagonal::zeros(b.unknowns))
                .collect(),
            coupling: vec![0.0; self.n],
            coupled: vec![0.0; self.n],
            hss: 0.0,
        }
    }

    /// `f`, its gradient (into `gx`, and `gs` returned) and the Newton matrix `H + A' D A`
    /// at `(x, s)` (into `newton`, not yet factored).
    fn derivatives(
        &self,
        it: &Iterate,
        d: &[f64],
        gx: &mut [f64],
        newton: &mut Newton,
    ) -> Derivatives {
        let mut f = 0.0;
        let mut gs = 0.0;
        let mut gs_size = 0.0;
        gx.fill(0.0);
        let mut hss = 0.0;
        let coupling = &mut newton.coupling;
        coupling.fill(0.0);
        let blocks = &mut newton.blocks;
        let mut r = Vec::new();
        for (b, terms) in self.terms.iter().enumerate() {
            let o = self.offsets[b];
            let xb = self.block(b, &it.x);
            let nb = xb.len();
            r.resize(nb, 0.0);
            let k = &mut blocks[b];
            k.clear();
            for t in terms {
                let (phi, d1, d2) = t.weight.eval(it.s);
                let q = t.quadratic.residual(xb, &mut r);
                f += phi * q;
                gs += d1 * q;
                gs_size += (d1 * q).abs();
                hss += d2 * q;
                for i in 0..nb {
                    gx[o + i] += 2.0 * phi * r[i];
                    coupling[o + i] += 2.0 * d1 * r[i];
                }
                t.quadratic.add_to(2.0 * phi, k);
            }
            // a tiny static regularisation against round-off on flat directions, relative to
            // the objective's curvature (not to the rows' weights, which grow without bound)
            let delta = 1e-14 * k.max_diagonal().max(1e-300);
            k.shift(delta);
        }
        for (&(b, r), d) in self.rows.iter().zip(d.chunks_exact(2)) {
            let k = &mut blocks[b];
            let di = d[0] + d[1];
            for (i, ai) in r.terms() {
                for (j, aj) in r.terms() {
                    if j <= i {
                        k.add(i, j, di * ai * aj);
                    }
                }
            }
        }
        if self.p.border {
            let p = 2 * self.rows.len();
            hss += d[p] + d[p + 1];
        }
        newton.hss = hss;
        Derivatives { f, gs, gs_size }
    }

    fn factor(&self, newton: &mut Newton) -> Result<(), Trouble> {
        for k in &mut newton.blocks {
            k.factor().map_err(|_| Trouble::Pivot)?;
        }
        if self.p.border {
            let v = &mut newton.coupled;
            v.copy_from_slice(&newton.coupling);
            for (b, k) in newton.blocks.iter().enumerate() {
                let o = self.offsets[b];
                k.solve(&mut v[o..o + k.len()]);
            }
            // positive: the Hessian of f is semidefinite and the bound rows of s add to H_ss
            let schur = newton.hss - dot(&newton.coupling, v);
            if !schur.is_finite() {
                return Err(Trouble::NonFinite);
            }
            if schur.is_nan() || schur <= 1e-14 * newton.hss.abs() {
                return Err(Trouble::Pivot);
            }
            newton.hss = schur;
        }
        Ok(())
    }

    /// Solves the Newton system for `(rx, rs)` in place and returns `ds`: block solves and
    /// the scalar Schur complement of the border.
    fn newton_solve(&self, newton: &Newton, rx: &mut [f64], rs: f64) -> f64 {
        for (b, k) in newton.blocks.iter().enumerate() {
            let o = self.offsets[b];
            k.solve(&mut rx[o..o + k.len()]);
        }
        if !self.p.border {
            return 0.0;
        }
        let ds = (rs - dot(&newton.coupling, rx)) / newton.hss;
        for (x, v) in rx.iter_mut().zip(&newton.coupled) {
            *x -= v * ds;
        }
        ds
    }

    fn run(&self) -> Result<Solution, Trouble> {
        let mut b: Vec<f64> = self
            .rows
            .iter()
            .flat_map(|(_, r)| [r.upper, -r.lower])
            .collect();
        if self.p.border {
            b.extend([0.0, 1.0]);
        }
        let p = b.len();
        let x0 = self.start();
        // the border starts at its minimiser for the start, inside (0, 1)
        let s0 = self.border_minimiser(&x0).clamp(1e-6, 1.0 - 1e-6);
        let mut ax = Vec::with_capacity(p);
        self.apply_rows(&x0, s0, &mut ax);
        let (start_slack, start_multiplier) = START[usize::from(self.p.border)];
        let mut w: Vec<f64> = ax
            .iter()
            .zip(&b)
            .map(|(a, b)| (b - a).max(start_slack))
            .collect();
        if self.p.border {
            // the bound rows of s start (and so stay) exactly feasible
            w[p - 2] = s0;
            w[p - 1] = 1.0 - s0;
        }
        let mut it = Iterate {
            s: s0,
            x: x0,
            y: vec![start_multiplier; p],
            w,
        };
        let mut gx = vec![0.0; self.n];
        let (mut rd, mut rp) = (vec![0.0; self.n], vec![0.0; p]);
        let mut size = vec![0.0; self.n];
        let mut stalls = 0;
        let mut acceptable: Option<(Vec<f64>, u32)> = None;
        let fallback = |acceptable: Option<(Vec<f64>, u32)>, trouble: Trouble| match acceptable {
            Some((x, iterations)) => Ok(self.solution(&x, iterations)),
            None => Err(trouble),
        };
        let mut newton = self.newton();
        let mut d = vec![0.0; p];
        let mut affine = Direction::zeros(self.n, p);
        let mut step = Direction::zeros(self.n, p);
        for iteration in 0..MAX_ITERATIONS {
            for (d, (y, w)) in d.iter_mut().zip(it.y.iter().zip(&it.w)) {
                *d = y / w;
            }
            let Derivatives { f, gs, gs_size } = self.derivatives(&it, &d, &mut gx, &mut newton);
            rd.copy_from_slice(&gx);
            let mut rds = gs;
            self.add_transposed(&it.y, &mut rd, &mut rds);
            self.apply_rows(&it.x, it.s, &mut ax);
            for i in 0..p {
                rp[i] = ax[i] + it.w[i] - b[i];
            }
            let gap: f64 = dot(&it.w, &it.y);
            if !(f.is_finite() && gap.is_finite()) {
                return fallback(acceptable, Trouble::NonFinite);
            }
            // the dual residual relative to the size of its terms, the gradient and `A'y`
            // (large multipliers cancel in `A'y`, and the Newton solves lose digits to them);
            // in s relative to the size of its terms, which near the pole of a tracking
            // weight are large and cancel
            let primal = inf_norm(&rp);
            let (ay_size, ays_size) = self.transposed_size(&it.y, &mut size);
            let dual = (inf_norm(&rd) / (1.0 + inf_norm(&gx).max(ay_size)))
                .max(rds.abs() / (1.0 + gs_size.max(ays_size)));
            // relative to the optimum itself, down to a thousandth of the start's cost (the
            // objective is scaled so that the start costs 1)
            let scale = f.abs().max(1e-3);
            if primal <= FEASIBILITY && dual <= FEASIBILITY && gap <= GAP * scale {
                return Ok(self.solution(&it.x, iteration));
            }
            if primal <= ACCEPTABLE && dual <= ACCEPTABLE && gap <= ACCEPTABLE * scale {
                acceptable = Some((it.x.clone(), iteration));
            }
            if let Err(t) = self.factor(&mut newton) {
                return fallback(acceptable, t);
            }
            let mu = if p > 0 { gap / p as f64 } else { 0.0 };
            let residuals = Residuals {
                rd: &rd,
                rds,
                rp: &rp,
            };
            // predictor (affine) and corrector directions
            self.direction(
                &newton,
                &it,
                &residuals,
                |i| -it.w[i] * it.y[i],
                &mut affine,
            );
            let a_aff = step_length(&it, &affine, 1.0);
            let mu_aff = if p > 0 {
                (0..p)
                    .map(|i| (it.w[i] + a_aff * affine.w[i]) * (it.y[i] + a_aff * affine.y[i]))
                    .sum::<f64>()
                    / p as f64
            } else {
                0.0
            };
            let sigma = if mu > 0.0 {
                (mu_aff / mu).powi(3).clamp(0.0, 1.0)
            } else {
                0.0
            };
            self.direction(
                &newton,
                &it,
                &residuals,
                |i| -it.w[i] * it.y[i] - affine.w[i] * affine.y[i] + sigma * mu,
                &mut step,
            );
            // closer to the boundary as the iterates converge (the last steps then contract
            // the residuals by more than 100)
            let fraction = (1.0 - mu).clamp(STEP_FRACTION, LATE_STEP_FRACTION);
            let mut alpha = step_length(&it, &step, fraction);
            if p > 0 && primal <= 1e-6 {
                // a nearly feasible iterate: no step beyond the minimiser of the gap along
                // the direction, `w'y + a c1 + a^2 c2` (a QP's `c2 = dx' H dx >= 0`), which
                // keeps Mehrotra's corrector from cycling on degenerate vertices
                let (c1, c2) = gap_slopes(&it, &step);
                if c2 > 0.0 && c1 < 0.0 {
                    let best = -c1 / (2.0 * c2);
                    if best < alpha {
                        alpha = best;
                    }
                }
            }
            if self.p.border && primal <= 1e-9 {
                // globalisation for the nonlinear border: backtrack until the barrier merit
                // f(x, s) - tau sum log w decreases (rows are feasible, so w = b - Ax); when
                // the corrected direction does not descend, the centred Newton direction of
                // the barrier problem (which does) is tried
                let tau = (sigma * mu).max(1e-300);
                let merit = |x: &[f64], s: f64, w: &[f64]| {
                    self.objective(x, s) - tau * w.iter().map(|v| v.ln()).sum::<f64>()
                };
                let now = merit(&it.x, it.s, &it.w);
                let descends = |d: &Direction, alpha: &mut f64| {
                    let mut trial_x = it.x.clone();
                    let mut trial_w = it.w.clone();
                    for _ in 0..12 {
                        for (t, (x, dx)) in trial_x.iter_mut().zip(it.x.iter().zip(&d.x)) {
                            *t = x + *alpha * dx;
                        }
                        for (t, (w, dw)) in trial_w.iter_mut().zip(it.w.iter().zip(&d.w)) {
                            *t = w + *alpha * dw;
                        }
                        // a change at round-off level counts as descent (near the optimum)
                        if merit(&trial_x, it.s + *alpha * d.s, &trial_w) <= now + 1e-13 * now.abs()
                        {
                            return true;
                        }
                        *alpha *= 0.5;
                    }
                    false
                };
                if !descends(&step, &mut alpha) {
                    // (the affine direction's storage holds the centred one)
                    let centred = &mut affine;
                    self.direction(
                        &newton,
                        &it,
                        &residuals,
                        |i| -it.w[i] * it.y[i] + tau.max(0.1 * mu),
                        centred,
                    );
                    let mut a = step_length(&it, centred, fraction);
                    if descends(centred, &mut a) {
                        std::mem::swap(&mut step, centred);
                        alpha = a;
                    } else {
                        alpha = 0.0;
                    }
                }
            }
            if alpha < 1e-10 {
                stalls += 1;
                if stalls >= 2 {
                    return fallback(acceptable, Trouble::NoProgress);
                }
            }
            for (x, dx) in it.x.iter_mut().zip(&step.x) {
                *x += alpha * dx;
            }
            it.s += alpha * step.s;
            for i in 0..p {
                it.w[i] += alpha * step.w[i];
                it.y[i] += alpha * step.y[i];
            }
        }
        fallback(acceptable, Trouble::IterationLimit)
    }

    /// The Newton direction for the complementarity right-hand side `rc(i)`, into `out`:
    /// `(H + A'DA) dx = -rd - A' W^-1 (rc + Y rp)`, `dw = -rp - A dx`, `dy = (rc - Y dw) / W`.
    fn direction(
        &self,
        newton: &Newton,
        it: &Iterate,
        r: &Residuals<'_>,
        rc: impl Fn(usize) -> f64,
        out: &mut Direction,
    ) {
        let p = r.rp.len();
        // rc in dy's place until dy is formed, W^-1 (rc + Y rp) in dw's
        out.y.clear();
        out.y.extend((0..p).map(rc));
        out.w.clear();
        out.w
            .extend((0..p).map(|i| -(out.y[i] + it.y[i] * r.rp[i]) / it.w[i]));
        out.x.clear();
        out.x.extend(r.rd.iter().map(|r| -r));
        let mut ds = -r.rds;
        self.add_transposed(&out.w, &mut out.x, &mut ds);
        out.s = self.newton_solve(newton, &mut out.x, ds);
        self.apply_rows(&out.x, out.s, &mut out.w);
        for i in 0..p {
            out.w[i] = -r.rp[i] - out.w[i];
            out.y[i] = (out.y[i] - it.y[i] * out.w[i]) / it.w[i];
        }
    }

    /// The answer at `x` (the border variable at its minimiser).
    fn solution(&self, x: &[f64], iterations: u32) -> Solution {
        let s = self.border_minimiser(x);
        let objective = self.objective(x, s) * self.scale;
        let blocks = (0..self.p.blocks.len())
            .map(|b| self.block(b, x).to_vec())
            .collect();
        Solution {
            x: blocks,
            s: self.p.border.then_some(s),
            objective,
            iterations,
        }
    }
}

/// `(c1, c2)` of the gap after a step, `(w + a dw)' (y + a dy) = w'y + a c1 + a^2 c2`.
fn gap_slopes(it: &Iterate, d: &Direction) -> (f64, f64) {
    it.w.iter()
        .zip(&d.w)
        .zip(it.y.iter().zip(&d.y))
        .fold((0.0, 0.0), |(c1, c2), ((w, dw), (y, dy))| {
            (c1 + w * dy + y * dw, c2 + dw * dy)
        })
}

/// The largest `alpha <= 1` with `w + alpha dw >= (1 - fraction) w` and the same for `y`,
/// i.e. `fraction` of the way to the boundary.
fn step_length(it: &Iterate, d: &Direction, fraction: f64) -> f64 {
    let mut alpha: f64 = 1.0;
    for (v, dv) in it.w.iter().zip(&d.w).chain(it.y.iter().zip(&d.y)) {
        if *dv < 0.0 {
            alpha = alpha.min(-fraction * v / dv);
        }
    }
    alpha
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(a, b)| a * b).sum()
}

fn inf_norm(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |m, x| m.max(x.abs()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// min (x0 - 3)^2 + (x1 + x0 - 1)^2 s.t. x0 <= 1: optimum x0 = 1, x1 = 0.
    #[test]
    fn a_small_qp_meets_its_kkt_point() {
        let mut q = Quadratic::new(2);
        q.add_square(&[(0, 1.0)], -3.0);
        q.add_square(&[(0, 1.0), (1, 1.0)], -1.0);
        let program = Program {
            blocks: vec![Block {
                unknowns: 2,
                terms: vec![Term {
                    weight: Weight::Fixed(1.0),
                    quadratic: q,
                }],
                rows: vec![Row::new(&[(0, 2.0)], -10.0, 2.0).expect("row")],
            }],
            border: false,
            start: None,
        };
        let sol = solve(&program).expect("solved");
        assert!((sol.x[0][0] - 1.0).abs() < 1e-8, "{:?}", sol.x);
        assert!(sol.x[0][1].abs() < 1e-8, "{:?}", sol.x);
        assert!((sol.objective - 4.0).abs() < 1e-8);
    }

    /// `min_s 1/(1 - s) a + b/s` over `0 < s < 1`: the minimiser `s = sqrt(b)/(sqrt(a) +
    /// sqrt(b))`, value `(sqrt(a) + sqrt(b))^2` (the worst case of one channel).
    #[test]
    fn the_border_finds_the_s_lemma_multiplier() {
        let (a, b) = (4.0_f64, 9.0_f64);
        let mut qa = Quadratic::new(1);
        qa.add_square(&[(0, 0.0)], a.sqrt());
        let mut qb = Quadratic::new(1);
        qb.add_square(&[(0, 0.0)], b.sqrt());
        let mut reg = Quadratic::new(1);
        reg.add_square(&[(0, 1.0)], 0.0);
        let program = Program {
            blocks: vec![Block {
                unknowns: 1,
                terms: vec![
                    Term {
                        weight: Weight::Tracking { w: 1.0, r: 1.0 },
                        quadratic: qa,
                    },
                    Term {
                        weight: Weight::Inverse(1.0),
                        quadratic: qb,
                    },
                    Term {
                        weight: Weight::Fixed(1.0),
                        quadratic: reg,
                    },
                ],
                rows: Vec::new(),
            }],
            border: true,
            start: None,
        };
        let sol = solve(&program).expect("solved");
        let s = sol.s.expect("border");
        assert!((s - 3.0 / 5.0).abs() < 1e-7, "{s}");
        assert!((sol.objective - 25.0).abs() < 1e-8, "{}", sol.objective);
    }
}
