//! The paper's simulation study on simulated leg-press patients: step-response
//! identification, closed-loop runs, and the reproduction of Sect. 3.2.

mod cohort;
mod identify;
mod plot;
mod reproduce;

mod simulate;

pub use crate::plant::light_force;
pub use cohort::{
    cohort, cohort_csv, cohort_summary, cohort_svg, first_cycles_summary, gain_factor,
    CohortOptions, CohortRun, NewPatientOptions, FORCE_BANDS, MOMENT_ALARM,
};
pub use identify::{
    fit_first_order, identify_leg, identify_patient, uncertainty_bound, ChannelFit, PatientFit,
};

pub use reproduce::{reproduce, study_laws, ReproduceOptions, StudyResult, PATIENTS};
pub use simulate::{
    calibration_base, first_input, simulate, simulate_new_patient, simulate_patient,
    simulate_patient_with, NewPatient, NewPatientRun, SimCycle,
};
