//! `rehab-ilc simulate`, `identify` and `reproduce`: the simulation study on the command line.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use rehab_ilc::law::{LawConfig, LawName, SupervisorSettings};
use rehab_ilc::model::FirstOrderChannel;
use rehab_ilc::plant::{KneeType, Population, SimulationOptions, OPERATING_THETA};
use rehab_ilc::signal::deinterleave;
use rehab_ilc::study::{
    cohort, cohort_csv, cohort_summary, cohort_svg, first_cycles_summary, fit_first_order,
    identify_patient, reproduce, simulate_patient, simulate_patient_with, uncertainty_bound,
    ChannelFit, CohortOptions, NewPatientOptions, ReproduceOptions, StudyResult,
};

fn knee(s: &str) -> Result<KneeType, String> {
    KneeType::parse(s)
        .ok_or_else(|| format!("--patient must be varus, normal or valgus, got {s:?}"))
}

fn fail(e: impl std::fmt::Display) -> ExitCode {
    eprintln!("error: {e}");
    ExitCode::from(2)
}

/// Arguments of `rehab-ilc simulate`.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// A named knee: varus, normal or valgus (1000 N, the OpenSim-calibrated leg).
    #[arg(long, conflicts_with = "member")]
    pub patient: Option<String>,
    /// Instead of a named knee: the population member drawn from this seed, with its own force,
    /// alignment, laxity, fatigue, force drift, voluntary variation and foot repositioning.
    #[arg(long)]
    pub member: Option<u64>,
    /// Population member only: set its force so that its alpha -> M gain at 30 deg flexion is
    /// this factor times the model's (-11.45 Nm/deg).
    #[arg(long, requires = "member")]
    pub gain_factor: Option<f64>,
    /// The learning law.
    #[arg(long, value_parser = super::law_parser())]
    pub law: LawName,
    /// Cycles to run.
    #[arg(long, default_value_t = 10)]
    pub cycles: usize,
    /// Seed of the session's random draws (noise, variation, force, repositioning); default 0
    /// for a named knee, the member's own session seed for a member.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Mean plate force [N] (default: the patient's; 1000 N for a named knee).
    #[arg(long)]
    pub force: Option<f64>,
    /// Measurement noise on M [Nm] (default 0.05).
    #[arg(long)]
    pub noise_m: Option<f64>,
    /// Measurement noise on Theta [deg] (default 0.1).
    #[arg(long)]
    pub noise_theta: Option<f64>,
    /// Fatigue: fraction of the force lost per cycle.
    #[arg(long)]
    pub fatigue: Option<f64>,
    /// Session drift of the force: standard deviation of the log-force change per cycle.
    #[arg(long)]
    pub force_walk: Option<f64>,
    /// Voluntary force variation within a cycle (relative standard deviation).
    #[arg(long)]
    pub voluntary: Option<f64>,
    /// Foot repositioning: probability per cycle (a 3 mm step of the frontal offset).
    #[arg(long)]
    pub repositioning: Option<f64>,
    /// Wrap the law in the learning supervisor (`law::LearningSupervisor`, default settings).
    #[arg(long)]
    pub supervised: bool,
    /// One JSON object per line.
    #[arg(long)]
    pub json: bool,
    /// Write every cycle's trajectories (t, alpha, y, M, Theta) as CSV into this directory.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Runs the learning loop and prints one line per cycle.
pub fn run_simulate(args: &SimulateArgs) -> ExitCode {
    let member = match (&args.patient, args.member) {
        (Some(p), None) => match knee(p) {
            Ok(k) => Population::named(k, 0),
            Err(e) => return fail(e),
        },
        (None, Some(seed)) => match args.gain_factor {
            None => Population::default().member(seed),
            Some(f) => match Population::default().member_with_gain(
                seed,
                f,
                FirstOrderChannel::PAPER_MOMENT.gain,
            ) {
                Some(m) => m,
                None => return fail(format!("--gain-factor {f}: no force reaches it")),
            },
        },
        _ => return fail("give --patient varus|normal|valgus or --member SEED"),
    };
    let law = LawConfig::paper(args.law);
    let mut opts = member.session;
    if let Some(seed) = args.seed {
        opts.seed = seed;
    }
    if let Some(v) = args.force {
        if !(v.is_finite() && v > 0.0) {
            return fail(format!(
                "--force must be a positive number of newtons, got {v}"
            ));
        }
        opts.force = Some(v);
    }
    let [noise_m, noise_theta] = &mut opts.noise;
    for (value, field, name) in [
        (args.noise_m, noise_m, "--noise-m"),
        (args.noise_theta, noise_theta, "--noise-theta"),
        (args.fatigue, &mut opts.fatigue, "--fatigue"),
        (args.force_walk, &mut opts.force_walk, "--force-walk"),
        (args.voluntary, &mut opts.voluntary, "--voluntary"),
        (
            args.repositioning,
            &mut opts.repositioning.probability,
            "--repositioning",
        ),
    ] {
        if let Some(v) = value {
            if !(v.is_finite() && v >= 0.0) {
                return fail(format!("{name} must be a non-negative number, got {v}"));
            }
            *field = v;
        }
    }
    let run = if args.supervised {
        let mut sup = law.build_supervised(SupervisorSettings::default());
        simulate_patient_with(&mut sup, &member.params, args.cycles, opts)
    } else {
        simulate_patient(&law, &member.params, args.cycles, opts)
    };
    let run = match run {
        Ok(r) => r,
        Err(e) => return fail(e),
    };
    if !args.json {
        println!("cycle  rmse_m  rmse_theta  max_abs_m  max_abs_theta_error  rms_alpha_change  lambda  solve_seconds");
    }
    for c in &run {
        let f = c.figures;
        if args.json {
            let v = serde_json::json!({
                "cycle": c.cycle, "rmse_m": f.rmse_m, "rmse_theta": f.rmse_theta,
                "max_abs_m": f.max_abs_m, "max_abs_theta_error": f.max_abs_theta_error,
                "rms_alpha_change": c.rms_alpha_change, "lambda": c.lambda,
                "status": c.status.as_str(), "solve_seconds": c.solve_seconds,
            });
            println!("{v}");
        } else {
            let lambda = c.lambda.map_or("-".to_string(), |l| format!("{l:.3}"));
            println!(
                "{:>5} {:>7.3} {:>11.3} {:>10.3} {:>20.3} {:>17.4} {:>7} {:>14.6}",
                c.cycle,
                f.rmse_m,
                f.rmse_theta,
                f.max_abs_m,
                f.max_abs_theta_error,
                c.rms_alpha_change,
                lambda,
                c.solve_seconds
            );
        }
    }
    if let Some(dir) = &args.out {
        if let Err(e) = std::fs::create_dir_all(dir) {
            return fail(format!("{}: {e}", dir.display()));
        }
        for c in &run {
            let (u, y) = (deinterleave(&c.input, 2), deinterleave(&c.output, 2));
            let mut s = String::from("t_s,alpha_deg,y_m,m_nm,theta_deg,force_n\n");
            for k in 0..u[0].len() {
                let _ = writeln!(
                    s,
                    "{:.3},{},{},{},{},{}",
                    k as f64 * 0.1,
                    u[0][k],
                    u[1][k],
                    y[0][k],
                    y[1][k],
                    c.force.get(k).copied().unwrap_or(f64::NAN)
                );
            }
            let path = dir.join(format!("cycle_{:03}.csv", c.cycle));
            if let Err(e) = std::fs::write(&path, s) {
                return fail(format!("{}: {e}", path.display()));
            }
        }
    }
    ExitCode::SUCCESS
}

/// Arguments of `rehab-ilc identify`.
#[derive(Debug, Args)]
pub struct IdentifyArgs {
    /// Simulated patients to run the step experiments on (repeatable).
    #[arg(long = "patient")]
    pub patients: Vec<String>,
    /// Knee angle of the operating point [deg].
    #[arg(long, default_value_t = OPERATING_THETA, allow_hyphen_values = true)]
    pub theta_op: f64,
    /// Instead of simulating: a recorded step response, CSV `time,input,output` with the step
    /// at the first row (input = step size in deg or m, output = response in Nm or deg).
    #[arg(long)]
    pub data: Option<PathBuf>,
}

fn print_fit(name: &str, unit: &str, f: &ChannelFit) {
    println!(
        "  {name}: gain {:.3} {unit}, tau {:.4} s, R^2 {:.6}",
        f.gain, f.tau, f.r2
    );
}

/// Fits first-order models to step responses; with several patients also the W bounding all.
pub fn run_identify(args: &IdentifyArgs) -> ExitCode {
    if let Some(path) = &args.data {
        let text = match std::fs::read_to_string(path) {
            Ok(t) => t,
            Err(e) => return fail(format!("{}: {e}", path.display())),
        };
        let mut rows = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let cols: Vec<f64> = line
                .split(',')
                .filter_map(|c| c.trim().parse().ok())
                .collect();
            if cols.len() == 3 {
                rows.push(cols);
            } else if i > 0 {
                return fail(format!(
                    "{}:{}: expected time,input,output",
                    path.display(),
                    i + 1
                ));
            }
        }
        if rows.len() < 3 {
            return fail("need at least 3 samples");
        }
        let (t0, y0, step) = (rows[0][0], rows[0][2], rows[0][1]);
        let ts = rows[1][0] - t0;
        let response: Vec<f64> = rows.iter().map(|r| r[2] - y0).collect();
        println!("recorded step response {}", path.display());
        print_fit(
            "channel",
            "per input unit",
            &fit_first_order(&response, step, ts),
        );
        return ExitCode::SUCCESS;
    }
    let names = if args.patients.is_empty() {
        vec!["normal".to_string()]
    } else {
        args.patients.clone()
    };
    let mut fits = Vec::new();
    for name in &names {
        let k = match knee(name) {
            Ok(k) => k,
            Err(e) => return fail(e),
        };
        // along the path as well as at the operating point: the bound must hold everywhere
        for theta in [args.theta_op, -20.0, -45.0, -70.0] {
            let f = identify_patient(k, theta, SimulationOptions::exact());
            if theta == args.theta_op {
                println!("{name} at Theta = {theta} deg:");
                print_fit("alpha -> M", "Nm/deg", &f.moment);
                print_fit("y -> Theta", "deg/m", &f.flexion);
            }
            fits.push(f);
        }
    }
    let nominal = [
        FirstOrderChannel::PAPER_MOMENT,
        FirstOrderChannel::PAPER_FLEXION,
    ];
    let w = uncertainty_bound(nominal, &fits, 0.1);
    println!(
        "uncertainty bound over {} patient(s) and Theta in {{{}, -20, -45, -70}} deg: W = diag({:.3}, {:.3}) G  (law.uncertainty = {{\"scale_model\": [{:.3}, {:.3}]}})",
        names.len(), args.theta_op, w[0], w[1], w[0], w[1]
    );
    ExitCode::SUCCESS
}

/// Arguments of `rehab-ilc reproduce`.
#[derive(Debug, Args)]
pub struct ReproduceArgs {
    /// Output directory (fig4.svg, fig5.svg, fig5.csv, summary.csv).
    #[arg(long)]
    pub out: PathBuf,
    /// Cycles per run.
    #[arg(long, default_value_t = 15)]
    pub cycles: usize,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Seeds for the steady-state figures (steady.csv).
    #[arg(long, default_value_t = 1)]
    pub seeds: u64,
}

/// Runs the study with a progress bar and prints the table and the criteria.
pub fn run_reproduce(args: &ReproduceArgs) -> ExitCode {
    let bar = ProgressBar::new(0);
    if let Ok(style) = ProgressStyle::with_template("{bar:40} {pos}/{len} runs {msg}") {
        bar.set_style(style);
    }
    let opts = ReproduceOptions {
        cycles: args.cycles.max(1),
        out: args.out.clone(),
        seed: args.seed,
        seeds: args.seeds,
    };
    let result = reproduce(&opts, |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    });
    bar.finish_and_clear();
    match result {
        Ok(r) => {
            print!("{}", r.table_text());
            println!("cycles to max|M| < 1 Nm / to convergence (RMS alpha change < 0.01 deg):");
            for (p, l, run) in &r.runs {
                let opt = |v: Option<usize>| v.map_or("never".into(), |c: usize| c.to_string());
                println!(
                    "  {p:>6} {l:>8}: {:>5} / {:>5}",
                    opt(StudyResult::cycles_to_moment(run)),
                    opt(StudyResult::cycles_to_convergence(run))
                );
            }
            println!(
                "steady state over {} seed(s), last third of the cycles:",
                args.seeds.max(1)
            );
            for (p, l, stalls, steps, m, t) in &r.steady {
                println!("  {p:>6} {l:>8}: stalled {stalls:>3}/{steps:<3} rmse_m {m:.4} Nm rmse_theta {t:.3} deg");
            }
            println!("wrote {}", args.out.display());
            ExitCode::SUCCESS
        }
        Err(e) => fail(e),
    }
}

/// Arguments of `rehab-ilc cohort`.
#[derive(Debug, Args)]
pub struct CohortArgs {
    /// Population members (seeds `seed .. seed + patients`).
    #[arg(long, default_value_t = 100)]
    pub patients: usize,
    /// First member seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Cycles per run.
    #[arg(long, default_value_t = 15)]
    pub cycles: usize,
    /// Switch the members' session disturbances off (force drift, fatigue, voluntary
    /// variation, foot repositioning): measurement noise and trial-to-trial variation only.
    #[arg(long)]
    pub no_disturbances: bool,
    /// Write `cohort.csv` (one row per member, law and variant) and `cohort.svg` (members
    /// meeting the moment criterion by cycle, per law) into this directory.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Only this law (repeatable; default every law).
    #[arg(long)]
    pub law: Vec<String>,
    /// Each member runs the calibration cycle at their own light push before the first
    /// loaded cycle.
    #[arg(long)]
    pub calibrate: bool,
    /// The robot reports the measured plate force: the laws step on the force-scheduled
    /// model.
    #[arg(long)]
    pub measured_force: bool,
}

/// Runs every law, plain and supervised, on the cohort and prints the per-law summary.
pub fn run_cohort(args: &CohortArgs) -> ExitCode {
    let mut laws = Vec::new();
    for name in &args.law {
        match name.parse::<LawName>() {
            Ok(l) => laws.push(l),
            Err(e) => return fail(e),
        }
    }
    let opts = CohortOptions {
        patients: args.patients,
        seed: args.seed,
        cycles: args.cycles,
        disturbances: !args.no_disturbances,
        laws: (!laws.is_empty()).then_some(laws),
        new_patient: NewPatientOptions {
            calibrate: args.calibrate,
            measured_force: args.measured_force,
        },
        ..CohortOptions::default()
    };
    let bar = ProgressBar::new(0);
    if let Ok(style) = ProgressStyle::with_template("{bar:40} {pos}/{len} runs {msg}") {
        bar.set_style(style);
    }
    let runs = cohort(&opts, |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    });
    bar.finish_and_clear();
    let runs = match runs {
        Ok(r) => r,
        Err(e) => return fail(e),
    };
    print!("{}", cohort_summary(&runs));
    println!();
    print!("{}", first_cycles_summary(&runs));
    if let Some(dir) = &args.out {
        if let Err(e) = std::fs::create_dir_all(dir) {
            return fail(format!("{}: {e}", dir.display()));
        }
        let path = dir.join("cohort.csv");
        if let Err(e) = std::fs::write(&path, cohort_csv(&runs)) {
            return fail(format!("{}: {e}", path.display()));
        }
        let svg = dir.join("cohort.svg");
        if let Err(e) = cohort_svg(&runs, opts.cycles, &svg) {
            return fail(format!("{}: {e}", svg.display()));
        }
        println!("wrote {} and {}", path.display(), svg.display());
    }
    ExitCode::SUCCESS
}
