//! Discrete linear time-invariant models of the leg-press plant.

use nalgebra::DMatrix;
use thiserror::Error;

/// Why a model cannot be built.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ModelError {
    /// A gain, time constant or sample time is not a finite number in its allowed range.
    #[error("{field}: {reason}")]
    InvalidParameter {
        /// Name of the offending parameter.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// Matrix dimensions of (A, B, C) do not agree.
    #[error("state-space dimensions do not agree: {0}")]
    Dimensions(String),
}

/// One input channel driving one output channel through `K / (tau s + 1)`.
///
/// Units follow the channel: `gain` is output unit per input unit
/// (Nm/deg for alpha -> M, deg/m for y -> Theta), `tau` is in seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FirstOrderChannel {
    /// Static gain K (output unit per input unit).
    pub gain: f64,
    /// Time constant tau [s]; must be positive.
    pub tau: f64,
}

impl FirstOrderChannel {
    /// The paper's identified alpha -> M model: K = -11.45 Nm/deg, tau = 0.1 s (Tab. B.1).
    pub const PAPER_MOMENT: Self = Self {
        gain: -11.45,
        tau: 0.1,
    };
    /// The paper's identified y -> Theta model: K = -600 deg/m, tau = 0.01 s (Tab. B.1).
    pub const PAPER_FLEXION: Self = Self {
        gain: -600.0,
        tau: 0.01,
    };

    /// Zero-order-hold discretisation `z(k+1) = a z(k) + b u(k)` with
    /// `a = exp(-Ts/tau)` and `b = K (1 - a)`.
    pub fn discretise(&self, ts: f64) -> Result<(f64, f64), ModelError> {
        check_positive("ts", ts)?;
        check_positive("tau", self.tau)?;
        if !self.gain.is_finite() {
            return Err(ModelError::InvalidParameter {
                field: "gain",
                reason: format!("must be finite, got {}", self.gain),
            });
        }
        let a = (-ts / self.tau).exp();
        Ok((a, self.gain * (1.0 - a)))
    }
}

fn check_positive(field: &'static str, v: f64) -> Result<(), ModelError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ModelError::InvalidParameter {
            field,
            reason: format!("must be a positive finite number, got {v}"),
        })
    }
}

/// A discrete MIMO model `x(k+1) = A x(k) + B u(k)`, `y(k) = C x(k)`; how a cycle's state
/// starts is the lifted system's [`super::InitialState`] (at rest at u(0) by default).
///
/// The lifted matrix of eq. (14) is built from it; the solver uses the recursion itself.
#[derive(Debug, Clone, PartialEq)]
pub struct StateSpace {
    /// System matrix A (n x n).
    pub a: DMatrix<f64>,
    /// Input matrix B (n x l).
    pub b: DMatrix<f64>,
    /// Output matrix C (m x n).
    pub c: DMatrix<f64>,
}

impl StateSpace {
    /// Checks dimensions and finiteness.
    pub fn new(a: DMatrix<f64>, b: DMatrix<f64>, c: DMatrix<f64>) -> Result<Self, ModelError> {
        let n = a.nrows();
        if a.ncols() != n || b.nrows() != n || c.ncols() != n || n == 0 {
            return Err(ModelError::Dimensions(format!(
                "A {}x{}, B {}x{}, C {}x{}",
                a.nrows(),
                a.ncols(),
                b.nrows(),
                b.ncols(),
                c.nrows(),
                c.ncols()
            )));
        }
        if a.iter()
            .chain(b.iter())
            .chain(c.iter())
            .any(|v| !v.is_finite())
        {
            return Err(ModelError::InvalidParameter {
                field: "state_space",
                reason: "A, B and C must be finite".into(),
            });
        }
        Ok(Self { a, b, c })
    }

    /// Decoupled first-order channels (input c drives output c), discretised with ZOH.
    /// This is the paper's plant structure: A = diag(a_c), B = diag(b_c), C = I.
    pub fn from_channels(channels: &[FirstOrderChannel], ts: f64) -> Result<Self, ModelError> {
        let n = channels.len();
        let mut a = DMatrix::zeros(n, n);
        let mut b = DMatrix::zeros(n, n);
        for (i, ch) in channels.iter().enumerate() {
            let (ad, bd) = ch.discretise(ts)?;
            a[(i, i)] = ad;
            b[(i, i)] = bd;
        }
        Self::new(a, b, DMatrix::identity(n, n))
    }

    /// Number of states n.
    pub fn states(&self) -> usize {
        self.a.nrows()
    }
    /// Number of inputs l.
    pub fn inputs(&self) -> usize {
        self.b.ncols()
    }
    /// Number of outputs m.
    pub fn outputs(&self) -> usize {
        self.c.nrows()
    }

    /// Markov parameter `C A^i B` (m x l).
    pub fn markov(&self, i: usize) -> DMatrix<f64> {
        let mut ab = self.b.clone();
        for _ in 0..i {
            ab = &self.a * ab;
        }
        &self.c * ab
    }
}
