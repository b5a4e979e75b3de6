//! Simulated plants the laws are run against (no robot needed).

mod linear;

pub use linear::{nominal_first_input, LinearPlant, OperatingPoint};
