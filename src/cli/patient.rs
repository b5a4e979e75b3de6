//! `rehab-ilc patient`: patients and their prescriptions in the service database (the same
//! rules as the dashboard's `/api/patients`).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Subcommand};
use rehab_ilc::problem::LawName;
use rehab_ilc::station::{
    canonical_pseudonym, change_prescription, register_patient, Prescription,
};
use rehab_ilc::storage::PatientStore;

/// Arguments of `rehab-ilc patient`.
#[derive(Debug, Args)]
pub struct PatientArgs {
    /// Service configuration (its `data_dir` holds the database); default: embedded defaults
    /// (`./data`).
    #[arg(long, global = true)]
    pub config: Option<PathBuf>,
    #[command(subcommand)]
    pub command: PatientCommand,
}

/// A prescription on the command line; absent options keep the default (or, for
/// `prescribe`, the patient's current value).
#[derive(Debug, Args)]
pub struct RxArgs {
    /// Knee flexion range of motion FROM TO [deg], e.g. `--flexion 20 70`.
    #[arg(long, num_args = 2, value_names = ["FROM", "TO"])]
    pub flexion: Option<Vec<f64>>,
    /// Cycle duration [s].
    #[arg(long)]
    pub duration: Option<f64>,
    /// Sets per session.
    #[arg(long)]
    pub sets: Option<u32>,
    /// Repetitions per set.
    #[arg(long)]
    pub repetitions: Option<u32>,
    /// Rest between sets [s].
    #[arg(long)]
    pub rest: Option<f64>,
    /// Moment alarm threshold [Nm].
    #[arg(long)]
    pub moment_alarm: Option<f64>,
    /// Learning law.
    #[arg(long, value_parser = super::law_parser())]
    pub law: Option<LawName>,
}

impl RxArgs {
    fn over(&self, mut rx: Prescription) -> Prescription {
        if let Some(f) = &self.flexion {
            rx.flexion_deg = [f[0], f[1]];
        }
        rx.duration_s = self.duration.unwrap_or(rx.duration_s);
        rx.sets = self.sets.unwrap_or(rx.sets);
        rx.repetitions = self.repetitions.unwrap_or(rx.repetitions);
        rx.rest_s = self.rest.unwrap_or(rx.rest_s);
        rx.moment_alarm = self.moment_alarm.unwrap_or(rx.moment_alarm);
        rx.law = self.law.unwrap_or(rx.law);
        rx
    }
}

/// What to do.
#[derive(Debug, Subcommand)]
pub enum PatientCommand {
    /// Register a patient (a pseudonym such as P-017, never a name).
    Add {
        /// Pseudonym.
        pseudonym: String,
        #[command(flatten)]
        rx: RxArgs,
    },
    /// Change a patient's prescription (from the next session on).
    Prescribe {
        /// Pseudonym.
        pseudonym: String,
        #[command(flatten)]
        rx: RxArgs,
    },
    /// List patients and their prescriptions.
    List,
    /// A patient's prescription and sessions.
    Show {
        /// Pseudonym.
        pseudonym: String,
    },
}

/// Exit codes: 0 done, 1 failed (message on stderr).
pub fn run(args: &PatientArgs) -> ExitCode {
    match run_inner(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(1)
        }
    }
}

fn describe(rx: &Prescription) -> String {
    format!(
        "flexion {}-{} deg, {} s cycles, {} x {} (rest {} s), moment alarm {} Nm, {}",
        rx.flexion_deg[0],
        rx.flexion_deg[1],
        rx.duration_s,
        rx.sets,
        rx.repetitions,
        rx.rest_s,
        rx.moment_alarm,
        rx.law
    )
}

fn run_inner(args: &PatientArgs) -> Result<(), String> {
    let (mut store, by) = super::service_store(args.config.as_deref())?;
    let parse = |text: &str| serde_json::from_str::<Prescription>(text).map_err(|e| e.to_string());
    match &args.command {
        PatientCommand::Add { pseudonym, rx } => {
            let pseudonym = &canonical_pseudonym(pseudonym);
            let rx = rx.over(Prescription::default());
            // the clinic's form of pseudonyms, as the dashboard applies it
            let rule = super::service_config(args.config.as_deref())?
                .dashboard
                .pseudonym;
            register_patient(&mut store, pseudonym, &rx, &by, &rule).map_err(|e| e.to_string())?;
            println!("patient {pseudonym} registered: {}", describe(&rx));
        }
        PatientCommand::Prescribe { pseudonym, rx } => {
            let pseudonym = &canonical_pseudonym(pseudonym);
            let old = store
                .patient(pseudonym)
                .map_err(|e| e.to_string())?
                .ok_or_else(|| format!("no patient {pseudonym}"))?;
            let rx = rx.over(parse(&old.prescription)?);
            change_prescription(&mut store, pseudonym, &rx, &by).map_err(|e| e.to_string())?;
            println!("patient {pseudonym}: {}", describe(&rx));
        }
        PatientCommand::List => {
            for p in store.patients().map_err(|e| e.to_string())? {
                println!("{}\t{}", p.pseudonym, describe(&parse(&p.prescription)?));
            }
        }
        PatientCommand::Show { pseudonym } => {
            let pseudonym = &canonical_pseudonym(pseudonym);
            let p = store
                .patient(pseudonym)
                .map_err(|e| e.to_string())?
                .ok_or_else(|| format!("no patient {pseudonym}"))?;
            println!("{}: {}", p.pseudonym, describe(&parse(&p.prescription)?));
            for s in store
                .patient_sessions(pseudonym)
                .map_err(|e| e.to_string())?
            {
                let peak = |m: Option<&rehab_ilc::protocol::CycleMetrics>| {
                    m.map_or("-".to_string(), |c| format!("{:.2}", c.max_abs_m))
                };
                println!(
                    "session {} on {}: {} cycles, first max |M| {} Nm, last {} Nm{}{}",
                    s.id,
                    s.station,
                    s.metrics.len(),
                    peak(s.metrics.first()),
                    peak(s.metrics.last()),
                    s.carried_from
                        .map_or(String::new(), |f| format!(", warm start from session {f}")),
                    if s.active { " (active)" } else { "" }
                );
            }
        }
    }
    Ok(())
}
