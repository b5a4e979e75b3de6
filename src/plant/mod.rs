//! Simulated plants the laws are run against (no robot needed).

mod linear;
mod patient;

pub use linear::{nominal_first_input, LinearPlant, OperatingPoint};
pub use patient::{KneeType, SimulatedPatient, MEASUREMENT_NOISE};
