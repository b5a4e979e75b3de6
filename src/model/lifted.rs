//! The lifted system of eq. (14): one cycle's input sequence to its output sequence.
//!
//! Ordering (`docs/conventions.md` section 1, `proto/README.md`): sample-major, channels
//! interleaved, `u = [alpha(0), y(0), alpha(1), y(1), ...]`,
//! `y = [M(0), Theta(0), M(1), Theta(1), ...]`.
//!
//! Initial state (`docs/conventions.md` section 3): before every cycle the robot holds the
//! plate at the cycle's first input u(0), so the lags start **at rest at u(0)**,
//! `x(0) = (I - A)^-1 B u(0)`, not at zero. A change of u(0) therefore acts on the outputs from
//! sample 0 on, and the lifted map from input to output is `y = G u` with
//!
//! ```text
//! block (k, 0) = C A^(k-1) (I - A)^-1 B   for k >= 1,   block (0, 0) = C (I - A)^-1 B,
//! block (k, i) = C A^(k-1-i) B            for k > i >= 1, zero otherwise,
//! ```
//!
//! i.e. eq. (14) with its first column replaced by the initial state's free response plus
//! u(0)'s forced response. [`InitialState::Zero`] keeps eq. (14) as printed (`x(0) = 0`).

use nalgebra::{DMatrix, DVector};

use super::{FirstOrderChannel, ModelError, StateSpace};

/// How a cycle's state starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum InitialState {
    /// At rest at the first input: `x(0) = (I - A)^-1 B u(0)` (the robot holds u(0) before the
    /// cycle; every plant of the project and the real leg press start so). The default.
    #[default]
    AtRest,
    /// `x(0) = 0`: eq. (14) as printed, whose first block row is zero. Kept to compare with the
    /// paper; it mispredicts a change of u(0) at samples 0 and 1.
    Zero,
}

/// A discrete LTI model lifted over one cycle of `samples = N + 1` samples.
///
/// `G` has block `(k, i) = C A^(k-1-i) B` for `k > i >= 1` and zero for `k <= i`; its first
/// block column depends on the [`InitialState`]: at rest (the default)
/// `(k, 0) = C A^(k-1) (I - A)^-1 B` for `k >= 1` and `(0, 0) = C (I - A)^-1 B` (u(0) acts from
/// sample 0, through the initial state); with a zero state eq. (14), `(k, 0) = C A^(k-1) B`,
/// `(0, 0) = 0`. The dense matrix is available through [`LiftedSystem::dense`]; solvers should
/// use the recursion (`x(k+1) = A x(k) + B u(k)`, `x(0) = X0 B u(0)` with
/// [`LiftedSystem::initial_input_map`] `X0`), which keeps the cost linear in N.
#[derive(Debug, Clone, PartialEq)]
pub struct LiftedSystem {
    model: StateSpace,
    samples: usize,
    ts: f64,
    initial: InitialState,
    /// `X0` with `x(1) = X0 B u(0)`: `(I - A)^-1` at rest, `I` for a zero state.
    x1_of_u0: DMatrix<f64>,
}

impl LiftedSystem {
    /// Lifts a state-space model over `samples` samples taken every `ts` seconds, starting
    /// each cycle at rest at u(0) ([`InitialState::AtRest`]); fails when `I - A` is singular
    /// (a model without a steady state has no rest).
    pub fn new(model: StateSpace, samples: usize, ts: f64) -> Result<Self, ModelError> {
        Self::with_initial_state(model, samples, ts, InitialState::AtRest)
    }

    /// Lifts a state-space model with the given [`InitialState`].
    pub fn with_initial_state(
        model: StateSpace,
        samples: usize,
        ts: f64,
        initial: InitialState,
    ) -> Result<Self, ModelError> {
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
        let n = model.states();
        let x1_of_u0 = match initial {
            InitialState::Zero => DMatrix::identity(n, n),
            InitialState::AtRest => (DMatrix::identity(n, n) - &model.a)
                .try_inverse()
                .filter(|m| m.iter().all(|v| v.is_finite()))
                .ok_or_else(|| ModelError::InvalidParameter {
                    field: "initial_state",
                    reason: "I - A is singular: the model has no rest to start a cycle at".into(),
                })?,
        };
        Ok(Self {
            model,
            samples,
            ts,
            initial,
            x1_of_u0,
        })
    }

    /// The same model and samples with another initial state.
    pub fn starting(&self, initial: InitialState) -> Result<Self, ModelError> {
        Self::with_initial_state(self.model.clone(), self.samples, self.ts, initial)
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
    /// How a cycle's state starts.
    pub fn initial_state(&self) -> InitialState {
        self.initial
    }
    /// `X0` (n x n) with `x(1) = X0 B u(0)`: `(I - A)^-1` at rest (then also `x(0) = x(1)`,
    /// the state held before the cycle), `I` for a zero initial state (`x(0) = 0`).
    pub fn initial_input_map(&self) -> &DMatrix<f64> {
        &self.x1_of_u0
    }
    /// Whether u(0) already acts on the outputs of sample 0 (at rest: `y(0) = C x(0)` with
    /// `x(0) = (I - A)^-1 B u(0)`).
    pub fn acts_at_sample_zero(&self) -> bool {
        self.initial == InitialState::AtRest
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

    /// Dense `G`, size `m(N+1) x l(N+1)`, interleaved ordering: eq. (14) with the first block
    /// column of the [`InitialState`] (see [`LiftedSystem`]).
    pub fn dense(&self) -> DMatrix<f64> {
        let (m, l, n1) = (self.outputs(), self.inputs(), self.samples);
        let mut g = DMatrix::zeros(m * n1, l * n1);
        // ab = A^(lag-1) B, so C ab is the Markov parameter of block lag.
        let mut ab = self.model.b.clone();
        for lag in 1..n1 {
            let markov = &self.model.c * &ab;
            for i in 1..n1 - lag {
                let k = i + lag;
                g.view_mut((k * m, i * l), (m, l)).copy_from(&markov);
            }
            ab = &self.model.a * ab;
        }
        // first column: x(1) = X0 B u(0), x(k) = A^(k-1) x(1); at rest also y(0) = C x(1)
        let mut x = &self.x1_of_u0 * &self.model.b;
        if self.acts_at_sample_zero() {
            g.view_mut((0, 0), (m, l)).copy_from(&(&self.model.c * &x));
        }
        for k in 1..n1 {
            g.view_mut((k * m, 0), (m, l))
                .copy_from(&(&self.model.c * &x));
            x = &self.model.a * x;
        }
        g
    }

    /// `G du` by running the recursion (O(N n^2)), identical to `dense() * du`:
    /// `x(1) = X0 B du(0)`, `x(k+1) = A x(k) + B du(k)`, `y(k) = C x(k)`, and at rest
    /// `y(0) = C x(1)` (the state held before the cycle).
    pub fn apply(&self, du: &DVector<f64>) -> DVector<f64> {
        let (m, l, n1) = (self.outputs(), self.inputs(), self.samples);
        assert_eq!(du.len(), l * n1, "lifted input has the wrong length");
        if self.is_diagonal() {
            return self.apply_per_channel(du);
        }
        let states = self.model.states();
        // (no allocation per sample: the step runs once per history pair in the supervisor)
        let mut x = DVector::zeros(states);
        let mut next = DVector::zeros(states);
        let mut out = DVector::zeros(m * n1);
        for k in 1..n1 {
            let u_prev = du.rows((k - 1) * l, l);
            if k == 1 {
                let mut bu = DVector::zeros(states);
                bu.gemv(1.0, &self.model.b, &u_prev, 0.0);
                x.gemv(1.0, &self.x1_of_u0, &bu, 0.0);
            } else {
                next.gemv(1.0, &self.model.a, &x, 0.0);
                next.gemv(1.0, &self.model.b, &u_prev, 1.0);
                std::mem::swap(&mut x, &mut next);
            }
            out.rows_mut(k * m, m).gemv(1.0, &self.model.c, &x, 0.0);
            if k == 1 && self.acts_at_sample_zero() {
                out.rows_mut(0, m).gemv(1.0, &self.model.c, &x, 0.0);
            }
        }
        out
    }

    /// A, B and `X0` diagonal, C the identity: decoupled first-order channels.
    fn is_diagonal(&self) -> bool {
        let (a, b, c, x0) = (&self.model.a, &self.model.b, &self.model.c, &self.x1_of_u0);
        let n = a.nrows();
        [a, b, x0, c]
            .into_iter()
            .all(|m| is_diagonal_of_order(m, n))
            && (0..n).all(|i| c[(i, i)] == 1.0)
    }

    /// [`Self::apply`] for decoupled first-order channels, channel by channel: `z(1) = x0
    /// (b du(0))`, `z(k+1) = a z(k) + b du(k)` (the same operations as the matrix form, so the
    /// same result to the bit).
    fn apply_per_channel(&self, du: &DVector<f64>) -> DVector<f64> {
        let (n, n1) = (self.model.states(), self.samples);
        let mut out = DVector::zeros(n * n1);
        for c in 0..n {
            let (a, b, x0) = (
                self.model.a[(c, c)],
                self.model.b[(c, c)],
                self.x1_of_u0[(c, c)],
            );
            let mut z = x0 * (b * du[c]);
            out[n + c] = z;
            if self.acts_at_sample_zero() {
                out[c] = z;
            }
            for k in 2..n1 {
                z = a * z + b * du[(k - 1) * n + c];
                out[k * n + c] = z;
            }
        }
        out
    }

    /// `(a_c, b_c)` per channel when the model is decoupled first-order channels
    /// (A and B diagonal, C = I, every `b_c != 0`): channel c is `z(k+1) = a_c z(k) + b_c u(k)`,
    /// starting from `z(1) = b_c / (1 - a_c) u(0) = z(0)` at rest or `z(1) = b_c u(0)`, `z(0) = 0`
    /// from a zero state ([`LiftedSystem::initial_state`]).
    /// The structure-exploiting solver path needs exactly this form.
    pub fn decoupled_channels(&self) -> Option<Vec<(f64, f64)>> {
        let (a, b, c) = (&self.model.a, &self.model.b, &self.model.c);
        let n = a.nrows();
        if c.nrows() != n || c != &nalgebra::DMatrix::identity(n, n) {
            return None;
        }
        if !is_diagonal_of_order(a, n)
            || !is_diagonal_of_order(b, n)
            || (0..n).any(|i| b[(i, i)] == 0.0)
        {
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

/// `m` is `n x n` and zero off its diagonal.
fn is_diagonal_of_order(m: &DMatrix<f64>, n: usize) -> bool {
    m.nrows() == n && m.ncols() == n && (0..n).all(|i| (0..n).all(|j| i == j || m[(i, j)] == 0.0))
}
