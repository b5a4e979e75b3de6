//! The lifted system of eq. (14): one cycle's input sequence to its output sequence.
//!
//! Ordering (`docs/conventions.md` section 1, `proto/README.md`): sample-major, channels
//! interleaved, `u = [alpha(0), y(0), alpha(1), y(1), ...]`,
//! `y = [M(0), Theta(0), M(1), Theta(1), ...]`.

use nalgebra::{DMatrix, DVector};

use super::{FirstOrderChannel, ModelError, StateSpace};

/// A discrete LTI model lifted over one cycle of `samples = N + 1` samples.
///
/// `G` (eq. 14) has block `(k, i) = C A^(k-1-i) B` for `k > i` and zero otherwise, so its first
/// block row is zero (relative degree one). The dense matrix is available through
/// [`LiftedSystem::dense`]; solvers should use the recursion in [`LiftedSystem::model`]
/// (`x(k+1) = A x(k) + B u(k)`, `x(0) = 0`), which keeps the cost linear in N.
#[derive(Debug, Clone, PartialEq)]
pub struct LiftedSystem {
    model: StateSpace,
    samples: usize,
    ts: f64,
}

impl LiftedSystem {
    /// Lifts a state-space model over `samples` samples taken every `ts` seconds.
    pub fn new(model: StateSpace, samples: usize, ts: f64) -> Result<Self, ModelError> {
        if samples < 2 {
            return Err(ModelError::InvalidParameter {
                field: "samples",
                reason: format!("need at least 2 samples, got {samples}"),
            });
        }
        if !(ts.is_finite() && ts > 0.0) {
            return Err(ModelError::InvalidParameter {
                field: "ts",
                reason: format!("must be a positive finite number, got {ts}"),
            });
        }
        Ok(Self { model, samples, ts })
    }

    /// Lifts decoupled first-order channels (the paper's model, eq. 14 with first-order blocks).
    pub fn from_channels(
        channels: &[FirstOrderChannel],
        samples: usize,
        ts: f64,
    ) -> Result<Self, ModelError> {
        Self::new(StateSpace::from_channels(channels, ts)?, samples, ts)
    }

    /// The paper's model: alpha -> M (-11.45 Nm/deg, 0.1 s), y -> Theta (-600 deg/m, 0.01 s).
    pub fn paper(samples: usize, ts: f64) -> Result<Self, ModelError> {
        Self::from_channels(
            &[
                FirstOrderChannel::PAPER_MOMENT,
                FirstOrderChannel::PAPER_FLEXION,
            ],
            samples,
            ts,
        )
    }

    /// The underlying recursion.
    pub fn model(&self) -> &StateSpace {
        &self.model
    }
    /// Samples per cycle, N + 1.
    pub fn samples(&self) -> usize {
        self.samples
    }
    /// Sample time [s].
    pub fn ts(&self) -> f64 {
        self.ts
    }
    /// Input channels l.
    pub fn inputs(&self) -> usize {
        self.model.inputs()
    }
    /// Output channels m.
    pub fn outputs(&self) -> usize {
        self.model.outputs()
    }
    /// Length of a lifted input vector, l (N + 1).
    pub fn input_len(&self) -> usize {
        self.inputs() * self.samples
    }
    /// Length of a lifted output vector, m (N + 1).
    pub fn output_len(&self) -> usize {
        self.outputs() * self.samples
    }

    /// Dense `G` of eq. (14), size `m(N+1) x l(N+1)`, interleaved ordering.
    pub fn dense(&self) -> DMatrix<f64> {
        let (m, l, n1) = (self.outputs(), self.inputs(), self.samples);
        let mut g = DMatrix::zeros(m * n1, l * n1);
        // ab = A^(lag-1) B, so C ab is the Markov parameter of block lag.
        let mut ab = self.model.b.clone();
        for lag in 1..n1 {
            let markov = &self.model.c * &ab;
            for i in 0..n1 - lag {
                let k = i + lag;
                g.view_mut((k * m, i * l), (m, l)).copy_from(&markov);
            }
            ab = &self.model.a * ab;
        }
        g
    }

    /// `G du` by running the recursion (O(N n^2)), identical to `dense() * du`.
    pub fn apply(&self, du: &DVector<f64>) -> DVector<f64> {
        let (m, l, n1) = (self.outputs(), self.inputs(), self.samples);
        assert_eq!(du.len(), l * n1, "lifted input has the wrong length");
        let mut x = DVector::zeros(self.model.states());
        let mut out = DVector::zeros(m * n1);
        for k in 1..n1 {
            let u_prev = du.rows((k - 1) * l, l);
            x = &self.model.a * &x + &self.model.b * u_prev;
            out.rows_mut(k * m, m).copy_from(&(&self.model.c * &x));
        }
        out
    }

    /// `(a_c, b_c)` per channel when the model is decoupled first-order channels
    /// (A and B diagonal, C = I, every `b_c != 0`): channel c is `z(k+1) = a_c z(k) + b_c u(k)`.
    /// The structure-exploiting solver path needs exactly this form.
    pub fn decoupled_channels(&self) -> Option<Vec<(f64, f64)>> {
        let (a, b, c) = (&self.model.a, &self.model.b, &self.model.c);
        let n = a.nrows();
        if b.ncols() != n || c.nrows() != n || c != &nalgebra::DMatrix::identity(n, n) {
            return None;
        }
        let off_diagonal_zero =
            |m: &nalgebra::DMatrix<f64>| (0..n).all(|i| (0..n).all(|j| i == j || m[(i, j)] == 0.0));
        if !off_diagonal_zero(a) || !off_diagonal_zero(b) || (0..n).any(|i| b[(i, i)] == 0.0) {
            return None;
        }
        Some((0..n).map(|i| (a[(i, i)], b[(i, i)])).collect())
    }

    /// Sign of the diagonal of the first Markov parameter `C B`, per channel: the direction in
    /// which input c moves output c one sample later (used by P-type and HOILC).
    pub fn channel_sign(&self, channel: usize) -> f64 {
        let cb = self.model.markov(0);
        if cb[(channel, channel)] < 0.0 {
            -1.0
        } else {
            1.0
        }
    }
}
