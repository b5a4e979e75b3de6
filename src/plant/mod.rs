//! Simulated plants the laws are run against (no robot needed).

mod leg;
mod linear;
mod population;

pub use leg::{
    opensim_lever, KneeType, LegParameters, LegPressPatient, Repositioning, SimulationOptions,
    CALIBRATION_FORCE, NAMED_LAXITY, OPENSIM_MOMENT_GAIN, OPERATING_THETA,
};
pub use linear::{nominal_first_input, LinearPlant, OperatingPoint};
pub use population::{light_force, Member, Population};
