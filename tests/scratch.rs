use rehab_ilc::law::*;
use rehab_ilc::limits::InputLimits;
use rehab_ilc::model::*;
use rehab_ilc::plant::*;
use rehab_ilc::reference::*;
use rehab_ilc::signal::*;

#[test]
fn scratch() {
    let sys = LiftedSystem::paper(71, 0.1).unwrap();
    let limits = InputLimits::paper();
    let r = paper_reference(71, 0.1);
    let plant = LinearPlant::mismatched(0.1);
    for kind in [LawKind::Ptype, LawKind::Hoilc, LawKind::Noilc, LawKind::Roilc, LawKind::Aoilc] {
        let mut law = LawConfig::paper(kind).build();
        let u0 = nominal_first_input(&paper_theta(71, 0.1), FirstOrderChannel::PAPER_FLEXION, OperatingPoint::PAPER, &limits);
        let mut hist = vec![CycleRecord { output: plant.run(&u0), input: u0 }];
        for j in 0..15 {
            let last = hist.last().unwrap();
            let e = &r - &last.output;
            let ctx = StepContext { system: &sys, limits: &limits, reference: &r, history: &hist };
            let out = law.next_input(&ctx).unwrap();
            println!("{:?} j={} |e|={:.4} maxM={:.3} rmseT={:.3} status={:?} lam={:?} w={:?} t={:.2}ms it={}", kind, j+1, e.norm(), channel_max_abs(&e,2,0), channel_rms(&e,2,1), out.diagnostics.status, out.diagnostics.lambda, out.diagnostics.uncertainty, out.diagnostics.solve_seconds*1e3, out.diagnostics.iterations);
            limits.check(&out.input).unwrap();
            let y = plant.run(&out.input);
            hist.push(CycleRecord { input: out.input, output: y });
        }
    }
}
