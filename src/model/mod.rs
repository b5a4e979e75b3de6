//! Plant models and their lifted (trial-domain) form.
//!
//! Everything here is pure linear algebra: no solver, no I/O.

mod lifted;
mod state_space;

pub use lifted::{InitialState, LiftedSystem};
pub use state_space::{FirstOrderChannel, ModelError, StateSpace};
