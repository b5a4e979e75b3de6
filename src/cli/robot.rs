//! `rehab-ilc robot`: the virtual robot controller (reference integration).

use std::process::ExitCode;
use std::time::Duration;

use clap::Args;
use rehab_ilc::plant::KneeType;
use rehab_ilc::protocol::TrajectoryMsg;
use rehab_ilc::robot::{default_robot_id, run_robot, RobotError, RobotOptions, TrajectoryObserver};
use rehab_ilc::service::ZenohSettings;

/// Arguments of `rehab-ilc robot`.
#[derive(Debug, Args)]
pub struct RobotArgs {
    /// Station id.
    #[arg(long)]
    pub station: String,
    /// This robot's id, stable across its restarts: `[A-Za-z0-9._@-]{1,64}`. Default
    /// `<station>@<host name>`; under mutual TLS use the certificate's common name (e.g.
    /// `robot-station-1`). See proto/README.md, "Robot ids".
    #[arg(long)]
    pub robot_id: Option<String>,
    /// While the station serves another robot (`station_busy`), keep asking with a back-off
    /// instead of exiting.
    #[arg(long)]
    pub wait_while_busy: bool,
    /// Simulated patient: varus, normal or valgus.
    #[arg(long, default_value = "normal")]
    pub patient: String,
    /// Cycles to run.
    #[arg(long, default_value_t = 10)]
    pub cycles: u64,
    /// Time compression (7 s cycles take 7/speedup s; 0: no waiting).
    #[arg(long, default_value_t = 1.0)]
    pub speedup: f64,
    /// Seed of the measurement noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Zenoh endpoint of the service or router.
    #[arg(long, default_value = "tcp/127.0.0.1:7447")]
    pub connect: Vec<String>,
    /// Zenoh configuration file (JSON5) with this robot's TLS client certificate, e.g.
    /// `deploy/zenoh-robot-tls.json5`; `--connect` overrides its endpoints.
    #[arg(long)]
    pub zenoh_config: Option<std::path::PathBuf>,
    /// Key-expression prefix.
    #[arg(long, default_value = "rehab")]
    pub prefix: String,
    /// Seconds to keep retrying while the service does not answer.
    #[arg(long, default_value_t = 30.0)]
    pub patience: f64,
    /// Print every received trajectory as one JSON line, as it arrives.
    #[arg(long)]
    pub json: bool,
}

/// Exit codes: 0 all cycles accepted, 2 a request was refused, 3 the service did not answer
/// or the station stayed halted, 1 other failures.
pub fn run(args: &RobotArgs) -> ExitCode {
    let Some(knee) = KneeType::parse(&args.patient) else {
        eprintln!("error: --patient must be varus, normal or valgus");
        return ExitCode::from(1);
    };
    let observer = args.json.then(|| {
        TrajectoryObserver(std::sync::Arc::new(|t: &TrajectoryMsg| {
            use std::io::Write;
            let mut out = std::io::stdout().lock();
            // one line per trajectory, flushed: a reader sees what was acknowledged so far
            let _ = writeln!(out, "{}", serde_json::to_string(t).unwrap_or_default());
            let _ = out.flush();
        }))
    });
    let opts = RobotOptions {
        station: args.station.clone(),
        robot_id: args
            .robot_id
            .clone()
            .unwrap_or_else(|| default_robot_id(&args.station)),
        wait_while_busy: args.wait_while_busy,
        on_trajectory: observer,
        knee,
        cycles: args.cycles,
        speedup: args.speedup,
        seed: args.seed,
        prefix: args.prefix.clone(),
        zenoh: ZenohSettings {
            listen: Vec::new(),
            connect: args.connect.clone(),
            config_file: args.zenoh_config.clone(),
            ..ZenohSettings::default()
        },
        patience: Duration::from_secs_f64(args.patience.max(0.0)),
    };
    let runtime = match tokio::runtime::Runtime::new() {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(1);
        }
    };
    match runtime.block_on(run_robot(&opts)) {
        Ok(report) => {
            eprintln!(
                "robot {}: {} cycles accepted, {} retries{}",
                args.station,
                report.accepted,
                report.retries,
                if report.prescription_complete {
                    "; the prescription is complete"
                } else {
                    ""
                }
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: robot {}: {e}", args.station);
            ExitCode::from(match e {
                RobotError::Refused(_) => 2,
                RobotError::Unreachable(_) | RobotError::Halted => 3,
                _ => 1,
            })
        }
    }
}
