//! Shared helpers of the integration tests: loopback ports ([`ports`]), the dashboard's API as
//! a client ([`dashboard`]), the fuzz campaigns' inputs ([`fuzz`]), stations and their
//! store ([`station`]), the service in-process ([`service`]) and as a child process
//! ([`serve`]), test certificates and the deploy/ TLS configurations ([`pki`]), the paper's
//! set-up and closed-loop runs (here). Each test binary uses a part of them.
#![allow(dead_code)]

pub mod dashboard;
pub mod fuzz;
pub mod pki;
pub mod ports;
pub mod postgres;
pub mod retry;
pub mod serve;
pub mod service;
pub mod station;
pub mod zenohd;

use std::path::Path;

use nalgebra::DVector;
use rehab_ilc::law::{CycleRecord, LawConfig, StepContext, StepOutcome};
use rehab_ilc::limits::InputLimits;
use rehab_ilc::model::{FirstOrderChannel, LiftedSystem};
use rehab_ilc::plant::{nominal_first_input, LinearPlant, OperatingPoint};
use rehab_ilc::reference::{paper_reference, paper_theta};

/// The paper's set-up: N + 1 = 71, Ts = 0.1 s.
pub fn paper_setup() -> (LiftedSystem, InputLimits, DVector<f64>) {
    (
        LiftedSystem::paper(71, 0.1).unwrap(),
        InputLimits::paper(),
        paper_reference(71, 0.1),
    )
}

/// One cycle of a closed-loop run.
pub struct Cycle {
    pub record: CycleRecord,
    pub error: DVector<f64>,
    /// Outcome of the step computed after this cycle.
    pub outcome: StepOutcome,
}

/// Runs `cycles` cycles of `law` against the mismatched linear plant from the nominal u_0.
pub fn closed_loop(law: &LawConfig, cycles: usize) -> Vec<Cycle> {
    let (sys, limits, r) = paper_setup();
    let plant = LinearPlant::mismatched(0.1);
    let mut law = law.build();
    let mut input = nominal_first_input(
        &paper_theta(71, 0.1),
        FirstOrderChannel::PAPER_FLEXION,
        OperatingPoint::PAPER,
        &limits,
    );
    let mut history: Vec<CycleRecord> = Vec::new();
    let mut out = Vec::new();
    for _ in 0..cycles {
        let output = plant.run(&input);
        history.push(CycleRecord {
            input: input.clone(),
            output: output.clone(),
            samples_run: None,
            force: None,
        });
        let ctx = StepContext {
            system: &sys,
            limits: &limits,
            reference: &r,
            history: &history,
        };
        let outcome = law.next_input(&ctx).expect("law step");
        input = outcome.input.clone();
        out.push(Cycle {
            record: history.last().unwrap().clone(),
            error: &r - &output,
            outcome,
        });
    }
    out
}

/// A plain SQL connection to the database file `db`, for tests that look at what was stored.
pub fn sql(db: &Path) -> rusqlite::Connection {
    rusqlite::Connection::open(db).unwrap()
}

/// A plain SQL connection to the service database in `dir`.
pub fn service_db(dir: &Path) -> rusqlite::Connection {
    sql(&dir.join(rehab_ilc::app::DATABASE))
}
