//! A small builder for Clarabel's standard form
//! `min 1/2 x'Px + q'x  s.t.  b - A x in K`, assembled from row blocks.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};

use super::SolverError;

/// Kind of cone a block of rows belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cone {
    /// `a'x = b` for every row.
    Equality,
    /// `a'x <= b` for every row.
    Inequality,
    /// `s = b - A x` lies in the second-order cone `s0 >= ||s1..||`.
    SecondOrder,
}

/// One row `b - a'x` of the constraint system.
#[derive(Debug, Clone, Default)]
pub struct Row {
    /// Sparse coefficients `(variable, value)` of `a`.
    pub coeffs: Vec<(usize, f64)>,
    /// Right-hand side `b`.
    pub b: f64,
}

impl Row {
    /// `a'x` with right-hand side `b`.
    pub fn new(coeffs: Vec<(usize, f64)>, b: f64) -> Self {
        Self { coeffs, b }
    }
}

/// Problem under construction.
#[derive(Debug, Clone)]
pub struct ConicProgram {
    vars: usize,
    p: Vec<(usize, usize, f64)>,
    q: Vec<f64>,
    blocks: Vec<(Cone, Vec<Row>)>,
}

/// What the solver returned.
#[derive(Debug, Clone)]
pub struct Solution {
    /// Primal solution.
    pub x: Vec<f64>,
    /// Objective `1/2 x'Px + q'x` at the solution.
    pub objective: f64,
    /// `true` for `Solved`, `false` for `AlmostSolved`.
    pub exact: bool,
    /// Interior-point iterations.
    pub iterations: u32,
}

impl ConicProgram {
    /// A program in `vars` variables with zero objective and no constraints.
    pub fn new(vars: usize) -> Self {
        Self {
            vars,
            p: Vec::new(),
            q: vec![0.0; vars],
            blocks: Vec::new(),
        }
    }

    /// Adds `1/2 * value * x_i x_j` (and its mirror) to the quadratic term; stores the upper
    /// triangle only, as Clarabel expects.
    pub fn add_quadratic(&mut self, i: usize, j: usize, value: f64) {
        let (r, c) = if i <= j { (i, j) } else { (j, i) };
        self.p.push((r, c, value));
    }

    /// Adds `weight * (a'x)^2` for the sparse form `a`.
    pub fn add_square(&mut self, form: &[(usize, f64)], weight: f64) {
        for (n, &(i, ci)) in form.iter().enumerate() {
            for &(j, cj) in &form[n..] {
                self.add_quadratic(i, j, 2.0 * weight * ci * cj);
            }
        }
    }

    /// Adds `value * x_i` to the linear term.
    pub fn add_linear(&mut self, i: usize, value: f64) {
        self.q[i] += value;
    }

    /// Appends a block of rows of one cone.
    pub fn push_block(&mut self, cone: Cone, rows: Vec<Row>) {
        if !rows.is_empty() {
            self.blocks.push((cone, rows));
        }
    }

    /// Solves with Clarabel. `Solved` and `AlmostSolved` are answers; anything else is an error.
    pub fn solve(&self) -> Result<Solution, SolverError> {
        let n = self.vars;
        let (pi, pj, pv) = unzip3(&self.p);
        let p = CscMatrix::new_from_triplets(n, n, pi, pj, pv);

        let (mut ai, mut aj, mut av, mut b, mut cones) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut row = 0;
        for (cone, rows) in &self.blocks {
            for r in rows {
                for &(j, v) in &r.coeffs {
                    ai.push(row);
                    aj.push(j);
                    av.push(v);
                }
                b.push(r.b);
                row += 1;
            }
            cones.push(match cone {
                Cone::Equality => SupportedConeT::ZeroConeT(rows.len()),
                Cone::Inequality => SupportedConeT::NonnegativeConeT(rows.len()),
                Cone::SecondOrder => SupportedConeT::SecondOrderConeT(rows.len()),
            });
        }
        let a = CscMatrix::new_from_triplets(row, n, ai, aj, av);

        // the first attempt is tuned for speed; when Clarabel stalls numerically (seen on
        // badly scaled random problems in the property tests) the same program is solved
        // again with stronger regularisation, more refinement and reduced-accuracy fallback
        let mut last = String::new();
        for careful in [false, true] {
            let mut builder = DefaultSettingsBuilder::default();
            builder.verbose(false).tol_feas(1e-7).presolve_enable(false);
            if careful {
                builder
                    .static_regularization_constant(1e-7)
                    .iterative_refinement_max_iter(50)
                    .iterative_refinement_reltol(1e-14)
                    .max_step_fraction(0.95)
                    .max_iter(400)
                    .equilibrate_max_iter(50);
            }
            let settings = builder
                .build()
                .map_err(|e| SolverError::Setup(e.to_string()))?;
            let mut solver = DefaultSolver::new(&p, &self.q, &a, &b, &cones, settings)
                .map_err(|e| SolverError::Setup(e.to_string()))?;
            solver.solve();
            let sol = &solver.solution;
            let exact = match sol.status {
                SolverStatus::Solved => true,
                SolverStatus::AlmostSolved => false,
                SolverStatus::PrimalInfeasible
                | SolverStatus::DualInfeasible
                | SolverStatus::AlmostPrimalInfeasible
                | SolverStatus::AlmostDualInfeasible => {
                    return Err(SolverError::Failed(format!("{:?}", sol.status)))
                }
                other => {
                    last = format!("{other:?}");
                    continue;
                }
            };
            return Ok(Solution {
                x: sol.x.clone(),
                objective: sol.obj_val,
                exact,
                iterations: sol.iterations,
            });
        }
        Err(SolverError::Failed(last))
    }
}

fn unzip3(t: &[(usize, usize, f64)]) -> (Vec<usize>, Vec<usize>, Vec<f64>) {
    let mut a = Vec::with_capacity(t.len());
    let mut b = Vec::with_capacity(t.len());
    let mut c = Vec::with_capacity(t.len());
    for &(i, j, v) in t {
        a.push(i);
        b.push(j);
        c.push(v);
    }
    (a, b, c)
}
