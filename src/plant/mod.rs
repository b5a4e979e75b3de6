//! Simulated plants the laws are run against (no robot needed).

mod leg;
mod linear;

pub use leg::{KneeType, LegParameters, LegPressPatient, SimulationOptions, OPERATING_THETA};
pub use linear::{nominal_first_input, LinearPlant, OperatingPoint};
