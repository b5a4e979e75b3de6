//! The paper's simulation study on simulated leg-press patients: step-response
//! identification, closed-loop runs, and the reproduction of Sect. 3.2.

mod identify;
mod reproduce;

mod simulate;

pub use identify::{
    fit_first_order, identify_leg, identify_patient, uncertainty_bound, ChannelFit, PatientFit,
};

pub use reproduce::{reproduce, study_laws, ReproduceOptions, StudyResult, PATIENTS};
pub use simulate::{first_input, simulate, simulate_patient, SimCycle};
