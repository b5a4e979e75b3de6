//! Symmetric positive definite matrices of half-bandwidth two (pentadiagonal), factored by
//! banded Cholesky in O(n): the Newton matrices of the stage-structured step programs
//! ([`super::interior`]).

/// A symmetric pentadiagonal matrix, stored by its lower bands, and after [`Self::factor`] its
/// Cholesky factor `L` (`A = L L'`, `L` lower triangular with the same bands).
///
/// A pivot that round-off makes tiny or negative (the interior-point method's row weights grow
/// without bound near the optimum) is raised to [`PIVOT_FLOOR`] times the row's diagonal, and
/// [`Self::solve`] then refines its answer against the original matrix.
#[derive(Debug, Clone, PartialEq)]
pub struct Pentadiagonal {
    /// `A(i, i)`, then `L(i, i)`.
    d: Vec<f64>,
    /// `A(i + 1, i)`, then `L(i + 1, i)`.
    e1: Vec<f64>,
    /// `A(i + 2, i)`, then `L(i + 2, i)`.
    e2: Vec<f64>,
    /// `1 / L(i, i)` after [`Self::factor`] (substitution multiplies: a division would sit
    /// on the recurrence's critical path).
    inverse: Vec<f64>,
    /// The matrix itself, copied by [`Self::factor`] (for refinement after a raised pivot).
    original: [Vec<f64>; 3],
    /// A pivot was raised by the last factorisation.
    raised: bool,
}

/// Relative size below which a pivot is raised (dynamic regularisation).
pub const PIVOT_FLOOR: f64 = 1e-13;
/// Refinement steps after a raised pivot.
const REFINEMENT_STEPS: usize = 3;

/// The matrix is not (numerically) positive definite: the pivot of row `0` was not positive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NotPositiveDefinite(pub usize);

impl Pentadiagonal {
    /// The n x n zero matrix.
    pub fn zeros(n: usize) -> Self {
        Self {
            d: vec![0.0; n],
            e1: vec![0.0; n],
            e2: vec![0.0; n],
            inverse: vec![0.0; n],
            original: [vec![0.0; n], vec![0.0; n], vec![0.0; n]],
            raised: false,
        }
    }

    /// Back to the zero matrix of the same order (its storage kept).
    pub fn clear(&mut self) {
        self.d.fill(0.0);
        self.e1.fill(0.0);
        self.e2.fill(0.0);
        self.raised = false;
    }

    /// Order n.
    pub fn len(&self) -> usize {
        self.d.len()
    }

    /// Adds `v` to `A(i, j)` and `A(j, i)` (once on the diagonal); `|i - j| <= 2`.
    pub fn add(&mut self, i: usize, j: usize, v: f64) {
        let (hi, lo) = if i >= j { (i, j) } else { (j, i) };
        match hi - lo {
            0 => self.d[lo] += v,
            1 => self.e1[lo] += v,
            2 => self.e2[lo] += v,
            _ => debug_assert!(false, "entry ({i}, {j}) outside the band"),
        }
    }

    /// Adds `v` to every diagonal entry.
    pub fn shift(&mut self, v: f64) {
        self.d.iter_mut().for_each(|d| *d += v);
    }

    /// Largest diagonal entry (before factoring).
    pub fn max_diagonal(&self) -> f64 {
        self.d.iter().copied().fold(0.0, f64::max)
    }

    /// Replaces the matrix by its Cholesky factor: `L(i,i) = sqrt(A(i,i) - L(i,i-1)^2 -
    /// L(i,i-2)^2)`, `L(i+1,i) = (A(i+1,i) - L(i+1,i-1) L(i,i-1)) / L(i,i)`, `L(i+2,i) =
    /// A(i+2,i) / L(i,i)`.
    pub fn factor(&mut self) -> Result<(), NotPositiveDefinite> {
        let n = self.len();
        self.original[0].copy_from_slice(&self.d);
        self.original[1].copy_from_slice(&self.e1);
        self.original[2].copy_from_slice(&self.e2);
        let mut raised = false;
        for (i, &diagonal) in self.original[0].iter().enumerate() {
            let mut pivot = self.d[i];
            if i >= 1 {
                pivot -= self.e1[i - 1] * self.e1[i - 1];
            }
            if i >= 2 {
                pivot -= self.e2[i - 2] * self.e2[i - 2];
            }
            let floor = PIVOT_FLOOR * diagonal;
            if !pivot.is_finite() || floor.is_nan() || floor <= 0.0 {
                return Err(NotPositiveDefinite(i));
            }
            if pivot < floor {
                pivot = floor;
                raised = true;
            }
            let lii = pivot.sqrt();
            let inverse = 1.0 / lii;
            self.d[i] = lii;
            self.inverse[i] = inverse;
            if i + 1 < n {
                let mut v = self.e1[i];
                if i >= 1 {
                    v -= self.e2[i - 1] * self.e1[i - 1];
                }
                self.e1[i] = v * inverse;
            }
            if i + 2 < n {
                self.e2[i] *= inverse;
            }
        }
        self.raised = raised;
        Ok(())
    }

    /// `rhs - A x` with the original matrix.
    fn residual(a: &[Vec<f64>; 3], x: &[f64], rhs: &[f64]) -> Vec<f64> {
        let n = x.len();
        let [d, e1, e2] = a;
        (0..n)
            .map(|i| {
                let mut v = d[i] * x[i];
                if i >= 1 {
                    v += e1[i - 1] * x[i - 1];
                }
                if i >= 2 {
                    v += e2[i - 2] * x[i - 2];
                }
                if i + 1 < n {
                    v += e1[i] * x[i + 1];
                }
                if i + 2 < n {
                    v += e2[i] * x[i + 2];
                }
                rhs[i] - v
            })
            .collect()
    }

    /// Solves `A x = rhs` in place with the factor from [`Self::factor`] (refined against the
    /// original matrix after a raised pivot).
    pub fn solve(&self, x: &mut [f64]) {
        if !self.raised {
            self.substitute(x);
            return;
        }
        let a = &self.original;
        let rhs = x.to_vec();
        let size = rhs.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        self.substitute(x);
        for _ in 0..REFINEMENT_STEPS {
            let mut r = Self::residual(a, x, &rhs);
            if r.iter().all(|v| v.abs() <= 1e-15 * size) {
                break;
            }
            self.substitute(&mut r);
            for (xi, ri) in x.iter_mut().zip(&r) {
                *xi += ri;
            }
        }
    }

    /// Forward and back substitution with the factor.
    fn substitute(&self, x: &mut [f64]) {
        let n = self.len();
        // L y = rhs
        for i in 0..n {
            let mut v = x[i];
            if i >= 1 {
                v -= self.e1[i - 1] * x[i - 1];
            }
            if i >= 2 {
                v -= self.e2[i - 2] * x[i - 2];
            }
            x[i] = v * self.inverse[i];
        }
        // L' x = y
        for i in (0..n).rev() {
            let mut v = x[i];
            if i + 1 < n {
                v -= self.e1[i] * x[i + 1];
            }
            if i + 2 < n {
                v -= self.e2[i] * x[i + 2];
            }
            x[i] = v * self.inverse[i];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};

    /// A pseudo-random SPD pentadiagonal matrix (diagonally dominant after the shift).
    fn sample(n: usize, seed: u64) -> (Pentadiagonal, DMatrix<f64>) {
        let mut state = seed;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        let mut p = Pentadiagonal::zeros(n);
        let mut dense = DMatrix::zeros(n, n);
        for i in 0..n {
            for j in i.saturating_sub(2)..=i {
                let v = if i == j { 5.0 + next() } else { next() };
                p.add(i, j, v);
                dense[(i, j)] += v;
                if i != j {
                    dense[(j, i)] += v;
                }
            }
        }
        (p, dense)
    }

    #[test]
    fn solves_like_a_dense_cholesky() {
        for (n, seed) in [(1, 1), (2, 2), (3, 3), (17, 4), (200, 5)] {
            let (mut p, dense) = sample(n, seed);
            let rhs = DVector::from_fn(n, |i, _| (i as f64 * 0.37).sin());
            let expected = dense.cholesky().expect("SPD").solve(&rhs);
            p.factor().expect("SPD");
            let mut x = rhs.as_slice().to_vec();
            p.solve(&mut x);
            for i in 0..n {
                assert!((x[i] - expected[i]).abs() < 1e-12, "n {n} entry {i}");
            }
        }
    }

    #[test]
    fn a_zero_diagonal_is_refused_at_its_pivot() {
        let mut p = Pentadiagonal::zeros(3);
        p.add(0, 0, 1.0);
        p.add(2, 2, 1.0);
        assert_eq!(p.factor(), Err(NotPositiveDefinite(1)));
    }

    /// `1e8 [[1, 1], [1, 1]]` is singular (its second pivot is lost); the raised pivot still
    /// solves the system for a right-hand side in its range.
    #[test]
    fn a_lost_pivot_is_raised() {
        let mut p = Pentadiagonal::zeros(2);
        p.add(0, 0, 1e8);
        p.add(1, 0, 1e8);
        p.add(1, 1, 1e8);
        p.factor().expect("raised, not refused");
        let mut x = vec![2e8, 2e8];
        p.solve(&mut x);
        assert!(((x[0] + x[1]) - 2.0).abs() < 1e-9, "{x:?}");
    }
}
