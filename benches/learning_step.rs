//! Median time of one learning step (`cargo bench --bench learning_step`).
//!
//! Problems: the mismatched linear plant's first two cycles from the nominal first input, the
//! paper's weights, N + 1 = 71, 141, 351, 701, 1401 (Ts = 7 s / N), with the paper's limits
//! (active: the steps press against them) and with limits wide enough never to bind.
//!
//! Groups:
//! - `learning_step/<law>-<limits>/<N+1>`: a whole law step (`LawInstance::next_input`).
//! - `step_solver/<program>-<backend>/<N+1>`: the solver alone on the same first-cycle
//!   problem with the paper's limits: NOILC (paper weights) and the robust step (W = 0.5 G, one
//!   block), every path (`auto`) against Clarabel alone (`clarabel`, the reference).
//! - `station_law/noilc-history/<cycles>`: the law as a station runs it (NOILC under the
//!   learning supervisor, which re-derives its state from the whole history every step), N + 1
//!   = 71, paper limits, after 1, 8, 16 and 32 learned cycles of the mismatched plant (a station
//!   keeps 16 to 32).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use nalgebra::DVector;
use rehab_ilc::law::{
    CycleRecord, LawConfig, LawName, LearningLaw, LearningSupervisor, StepContext, StepOutcome,
    SupervisorSettings,
};
use rehab_ilc::limits::{ChannelLimits, InputLimits};
use rehab_ilc::model::{FirstOrderChannel, LiftedSystem};
use rehab_ilc::plant::{nominal_first_input, LinearPlant, OperatingPoint};
use rehab_ilc::reference::{paper_reference, paper_theta};
use rehab_ilc::solver::{
    solve_norm_optimal_with, solve_robust_with, Backend, NoilcProblem, RobustProblem,
    TrackingWeights, UncertaintyStructure, UncertaintyWeight,
};

struct Case {
    system: LiftedSystem,
    limits: InputLimits,
    reference: DVector<f64>,
    history: Vec<CycleRecord>,
}

/// The paper's limits, or limits so wide that no step reaches them.
fn limits(active: bool) -> InputLimits {
    if active {
        return InputLimits::paper();
    }
    let wide = ChannelLimits {
        min: -1e3,
        max: 1e3,
        rate: 1e3,
    };
    InputLimits::new(vec![wide, wide]).expect("valid limits")
}

fn case(samples: usize, active: bool) -> Case {
    let ts = 7.0 / (samples - 1) as f64;
    let paper = InputLimits::paper();
    let u0 = nominal_first_input(
        &paper_theta(samples, ts),
        FirstOrderChannel::PAPER_FLEXION,
        OperatingPoint::PAPER,
        &paper,
    );
    let plant = LinearPlant::mismatched(ts);
    let u1 = {
        // a second cycle so that AOILC identifies W
        let y0 = plant.run(&u0);
        let mut u = u0.clone();
        for k in 0..samples {
            u[2 * k] = (u[2 * k] + 0.05 * y0[2 * k] / 8.0).clamp(-2.5, 2.5);
        }
        paper.clamp_forward(&mut u);
        u
    };
    let history = vec![
        CycleRecord {
            output: plant.run(&u0),
            input: u0,
            samples_run: None,
            force: None,
        },
        CycleRecord {
            output: plant.run(&u1),
            input: u1,
            samples_run: None,
            force: None,
        },
    ];
    Case {
        system: LiftedSystem::paper(samples, ts).unwrap(),
        limits: limits(active),
        reference: paper_reference(samples, ts),
        history,
    }
}

const SAMPLES: [usize; 5] = [71, 141, 351, 701, 1401];

/// One step of `law` on `case`.
fn step(law: &mut dyn LearningLaw, case: &Case) -> StepOutcome {
    let ctx = StepContext {
        system: &case.system,
        limits: &case.limits,
        reference: &case.reference,
        history: &case.history,
    };
    law.next_input(&ctx).unwrap()
}

fn laws(c: &mut Criterion) {
    let mut group = c.benchmark_group("learning_step");
    group.sample_size(20);
    group.warm_up_time(std::time::Duration::from_millis(500));
    group.measurement_time(std::time::Duration::from_secs(2));
    for samples in SAMPLES {
        for active in [true, false] {
            let case = case(samples, active);
            for kind in [
                LawName::Noilc,
                LawName::Roilc,
                LawName::Aoilc,
                LawName::AoilcN,
            ] {
                let mut law = LawConfig::paper(kind).build();
                let limits = if active { "active" } else { "inactive" };
                group.bench_with_input(
                    BenchmarkId::new(format!("{}-{limits}", kind.as_str()), samples),
                    &case,
                    |b, case| b.iter(|| step(law.as_mut(), case)),
                );
            }
        }
    }
    group.finish();
}

/// The supervised NOILC's step after `cycles` cycles it learned itself on the mismatched plant.
fn station_law(c: &mut Criterion) {
    let mut group = c.benchmark_group("station_law");
    group.sample_size(20);
    group.warm_up_time(std::time::Duration::from_millis(500));
    group.measurement_time(std::time::Duration::from_secs(2));
    let samples = 71;
    let ts = 7.0 / (samples - 1) as f64;
    let mut case = case(samples, true);
    case.history.truncate(1);
    let plant = LinearPlant::mismatched(ts);
    let supervised = || {
        LearningSupervisor::new(
            LawConfig::paper(LawName::Noilc).build(),
            SupervisorSettings::default(),
        )
    };
    let mut learner = supervised();
    for cycles in 1..=32 {
        if [1, 8, 16, 32].contains(&cycles) {
            let mut law = supervised();
            group.bench_with_input(
                BenchmarkId::new("noilc-history", cycles),
                &case,
                |b, case| b.iter(|| step(&mut law, case)),
            );
        }
        let input = step(&mut learner, &case).input;
        case.history.push(CycleRecord {
            output: plant.run(&input),
            input,
            samples_run: None,
            force: None,
        });
    }
    group.finish();
}

fn solvers(c: &mut Criterion) {
    let mut group = c.benchmark_group("step_solver");
    group.sample_size(20);
    group.warm_up_time(std::time::Duration::from_millis(500));
    group.measurement_time(std::time::Duration::from_secs(2));
    let weights = TrackingWeights {
        q_e: vec![1.0, 10.0],
        q_delta: vec![1e-3, 1e-3],
    };
    let w = UncertaintyWeight::ScaleModel(vec![0.5, 0.5]);
    for samples in SAMPLES {
        let case = case(samples, true);
        let first = &case.history[0];
        let error = &case.reference - &first.output;
        let nominal = NoilcProblem {
            system: &case.system,
            limits: &case.limits,
            base: &first.input,
            error: &error,
            weights: &weights,
        };
        let robust = RobustProblem {
            nominal,
            weight: &w,
            structure: UncertaintyStructure::SingleBlock,
        };
        for (backend, name) in [(Backend::Auto, "auto"), (Backend::Clarabel, "clarabel")] {
            group.bench_function(BenchmarkId::new(format!("noilc-{name}"), samples), |b| {
                b.iter(|| solve_norm_optimal_with(&nominal, backend).unwrap())
            });
            group.bench_function(BenchmarkId::new(format!("robust-{name}"), samples), |b| {
                b.iter(|| solve_robust_with(&robust, backend).unwrap())
            });
        }
    }
    group.finish();
}

criterion_group!(benches, laws, solvers, station_law);
criterion_main!(benches);
