//! Median time of one learning step (`cargo bench --bench learning_step`).
//!
//! Problems: the mismatched linear plant's first cycle from the nominal first input, the
//! paper's limits and weights, N + 1 = 71 (Ts = 0.1 s) and N + 1 = 701 (Ts = 0.01 s).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use nalgebra::DVector;
use rehab_ilc::law::{CycleRecord, LawConfig, LawName, StepContext};
use rehab_ilc::limits::InputLimits;
use rehab_ilc::model::{FirstOrderChannel, LiftedSystem};
use rehab_ilc::plant::{nominal_first_input, LinearPlant, OperatingPoint};
use rehab_ilc::reference::{paper_reference, paper_theta};

struct Case {
    system: LiftedSystem,
    limits: InputLimits,
    reference: DVector<f64>,
    history: Vec<CycleRecord>,
}

fn case(samples: usize) -> Case {
    let ts = 7.0 / (samples - 1) as f64;
    let limits = InputLimits::paper();
    let u0 = nominal_first_input(
        &paper_theta(samples, ts),
        FirstOrderChannel::PAPER_FLEXION,
        OperatingPoint::PAPER,
        &limits,
    );
    let plant = LinearPlant::mismatched(ts);
    let u1 = {
        // a second cycle so that AOILC identifies W
        let y0 = plant.run(&u0);
        let mut u = u0.clone();
        for k in 0..samples {
            u[2 * k] = (u[2 * k] + 0.05 * y0[2 * k] / 8.0).clamp(-2.5, 2.5);
        }
        limits.clamp_forward(&mut u);
        u
    };
    let history = vec![
        CycleRecord {
            output: plant.run(&u0),
            input: u0,
            samples_run: None,
        },
        CycleRecord {
            output: plant.run(&u1),
            input: u1,
            samples_run: None,
        },
    ];
    Case {
        system: LiftedSystem::paper(samples, ts).unwrap(),
        limits,
        reference: paper_reference(samples, ts),
        history,
    }
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("learning_step");
    group.sample_size(30);
    for samples in [71, 701] {
        let case = case(samples);
        for kind in [LawName::Noilc, LawName::Roilc, LawName::Aoilc] {
            let mut law = LawConfig::paper(kind).build();
            group.bench_with_input(
                BenchmarkId::new(kind.as_str(), samples),
                &case,
                |b, case| {
                    b.iter(|| {
                        let ctx = StepContext {
                            system: &case.system,
                            limits: &case.limits,
                            reference: &case.reference,
                            history: &case.history,
                        };
                        law.next_input(&ctx).unwrap()
                    })
                },
            );
        }
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
