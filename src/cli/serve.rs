//! `rehab-ilc serve`: host the stations over Zenoh until interrupted.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::Args;
use rehab_ilc::app::{database_name, open_store, App, ServeConfig};
use rehab_ilc::plant::KneeType;
use rehab_ilc::robot::{run_robot, RobotOptions};
use rehab_ilc::service::ZenohSettings;

use super::console::Console;

/// Arguments of `rehab-ilc serve`.
#[derive(Debug, Args)]
pub struct ServeArgs {
    /// Configuration file (TOML, example in deploy/rehab-ilc.toml); default: embedded defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Demo: a virtual robot on every station (varus, normal, valgus knee in turn), learning
    /// live.
    #[arg(long)]
    pub demo: bool,
    /// Demo only: time compression of the virtual robots (7 s cycles take 7/speedup s).
    #[arg(long, default_value_t = 7.0)]
    pub speedup: f64,
    /// Dashboard address, overriding `[dashboard] listen` (e.g. `127.0.0.1:8081`).
    #[arg(long)]
    pub dashboard: Option<String>,
    /// Zenoh endpoint to listen on, overriding `[zenoh] listen` (e.g. `tcp/0.0.0.0:7448`;
    /// repeat for several).
    #[arg(long = "zenoh-listen", value_name = "ENDPOINT")]
    pub zenoh_listen: Vec<String>,
    /// Do not serve the dashboard.
    #[arg(long)]
    pub no_dashboard: bool,
    /// Serve Prometheus metrics (`GET /metrics`) on this address, overriding `[metrics]
    /// listen` (e.g. `127.0.0.1:9464`; off unless given here or in `[metrics]`).
    #[arg(long, value_name = "ADDR")]
    pub metrics: Option<String>,
    /// How log events are written to stderr: `text` (for a person) or `json` (one object per
    /// line, for journald, Loki or ELK).
    #[arg(long, value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,
}

/// The format of the log on stderr.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    /// One line per event for a person (colours only at a terminal).
    Text,
    /// One JSON object per line: `timestamp` (RFC 3339, UTC), `level`, `target`, `message`
    /// and the event's fields at the top level (`station`, `robot`, `cycle`, `code`, ...).
    Json,
}

/// Log events (refusals, alarms, controls, robot presence; Zenoh's own) go to stderr through
/// `tracing`; `RUST_LOG` selects them (default: `info` for rehab-ilc, `warn` for the rest).
fn init_logging(format: LogFormat) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn,rehab_ilc=info"));
    let log = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    let _ = match format {
        // colour codes only for a person at a terminal, never into a log (journald, a file)
        LogFormat::Text => log
            .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
            .try_init(),
        LogFormat::Json => log
            .json()
            .flatten_event(true)
            .with_current_span(false)
            .with_span_list(false)
            .try_init(),
    };
}

/// Exit codes: 0 after Ctrl-C or SIGTERM, 1 if the service cannot start.
pub fn run(args: &ServeArgs) -> ExitCode {
    init_logging(args.log_format);
    let mut config = match &args.config {
        None => ServeConfig::default(),
        Some(path) => match std::fs::read_to_string(path)
            .map_err(|e| e.to_string())
            .and_then(|t| ServeConfig::from_toml(&t))
        {
            Ok(c) => c,
            Err(e) => {
                eprintln!("error: {}: {e}", path.display());
                return ExitCode::from(1);
            }
        },
    };
    if let Some(addr) = &args.dashboard {
        config.dashboard.listen = addr.clone();
    }
    if !args.zenoh_listen.is_empty() {
        config.zenoh.listen = args.zenoh_listen.clone();
    }
    if args.no_dashboard {
        config.dashboard.enabled = false;
    }
    if let Some(addr) = &args.metrics {
        config.metrics = Some(rehab_ilc::app::MetricsSettings {
            listen: addr.clone(),
        });
    }
    if config.stations.is_empty() {
        eprintln!("error: no [[station]] configured");
        return ExitCode::from(1);
    }
    let runtime = match tokio::runtime::Runtime::new() {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(1);
        }
    };
    runtime.block_on(async move {
        // registered before anything starts: a SIGTERM while the service starts stops it as
        // cleanly as one while it serves
        let mut stop = StopSignals::register();
        let started = tokio::select! {
            started = App::start(&config) => started,
            () = stop.wait() => {
                // nothing was served yet, so nothing was acknowledged
                println!("stopped while starting");
                return ExitCode::SUCCESS;
            }
        };
        let service = match started {
            Ok(s) => s,
            Err(e) if in_use(&e.to_string()) => {
                eprintln!(
                    "error: Zenoh cannot listen on {}: Address already in use; choose another \
                     endpoint with --zenoh-listen or `[zenoh] listen` in the configuration",
                    config.zenoh.listen.join(", ")
                );
                return ExitCode::from(1);
            }
            Err(e) => {
                eprintln!("error: {e}");
                return ExitCode::from(1);
            }
        };
        println!(
            "rehab-ilc serving {} station(s) [{}] on {:?}, prefix {:?}, database {}",
            service.station_ids().len(),
            service.station_ids().join(", "),
            config.zenoh.listen,
            config.prefix,
            database_name(&config)
        );
        if let Some(metrics) = &config.metrics {
            let listener = match tokio::net::TcpListener::bind(&metrics.listen).await {
                Ok(l) => l,
                Err(e) => {
                    eprintln!(
                        "error: metrics on {}: {e}; choose another address with --metrics or \
                         `[metrics] listen` in the configuration",
                        metrics.listen
                    );
                    service.close().await;
                    return ExitCode::from(1);
                }
            };
            let addr = listener
                .local_addr()
                .map_or(metrics.listen.clone(), |a| a.to_string());
            println!("metrics on http://{addr}/metrics");
            let exporter = service.exporter();
            tokio::spawn(async move {
                if let Err(e) = exporter.serve(listener).await {
                    eprintln!("metrics: {e}");
                }
            });
        }
        if config.dashboard.enabled {
            let listener = match tokio::net::TcpListener::bind(&config.dashboard.listen).await {
                Ok(l) => l,
                Err(e) if e.kind() == std::io::ErrorKind::AddrInUse => {
                    eprintln!(
                        "error: the dashboard cannot listen on {}: Address already in use; \
                         choose another address with --dashboard or `[dashboard] listen` in the \
                         configuration (or --no-dashboard)",
                        config.dashboard.listen
                    );
                    service.close().await;
                    return ExitCode::from(1);
                }
                Err(e) => {
                    eprintln!("error: dashboard on {}: {e}", config.dashboard.listen);
                    service.close().await;
                    return ExitCode::from(1);
                }
            };
            let addr = listener
                .local_addr()
                .map_or(config.dashboard.listen.clone(), |a| a.to_string());
            // the address once (the demo's welcome names it)
            if !args.demo {
                println!("dashboard on http://{addr}/");
            }
            if args.demo {
                demo_welcome(&config, &addr);
                demo_patients(&config);
            }
            let dashboard = service.dashboard(&config.dashboard).await;
            tokio::spawn(async move {
                if let Err(e) = dashboard.serve(listener).await {
                    eprintln!("dashboard: {e}");
                }
            });
        }
        if args.demo {
            start_demo_robots(&config, args.speedup);
        }
        if args.demo {
            println!("Ctrl-C stops the service and its virtual robots.");
        }
        let console = Console::new();
        for id in service.station_ids() {
            if let Some(h) = service.station(&id) {
                let mut rx = h.watch();
                let mut line = console.line();
                line.show(&rx.borrow_and_update().status);
                tokio::spawn(async move {
                    while rx.changed().await.is_ok() {
                        let status = rx.borrow_and_update().status.clone();
                        line.show(&status);
                    }
                });
            }
        }
        notify_systemd(&service);
        stop.wait().await;
        let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
        service.close().await;
        // every cycle acknowledged to a robot was committed before its answer
        println!("stopped; nothing acknowledged is lost");
        ExitCode::SUCCESS
    })
}

/// Whether a start error says an address is taken.
fn in_use(message: &str) -> bool {
    message.contains("Address already in use")
        || message.contains("os error 98")
        || message.contains("AddrInUse")
}

/// Demo only: what to open and how to log in. With no account in the database, creates
/// `demo` (admin) with a random password and prints it, once.
fn demo_welcome(config: &ServeConfig, addr: &str) {
    use rehab_ilc::storage::AccountStore;
    println!("dashboard on http://{addr}/ (open it in a browser)");
    let Ok(mut store) = open_store(config) else {
        return;
    };
    if store.users().map(|u| u.is_empty()).unwrap_or(false) {
        let password = rehab_ilc::accounts::random_token()[..16].to_string();
        match rehab_ilc::accounts::add_user(
            &mut store,
            "demo",
            rehab_ilc::accounts::Role::Admin,
            &password,
            "serve --demo",
        ) {
            Ok(()) => {
                println!("demo account: user demo, password {password} (admin)");
                println!(
                    "The password is shown only this once; note it now (`rehab-ilc user \
                     add demo --role admin` sets another)."
                );
            }
            Err(e) => eprintln!("demo account: {e}"),
        }
    } else {
        println!(
            "Log in with an account of {} (the demo account's password was shown at its first \
             start; `rehab-ilc user add demo --role admin` sets another).",
            database_name(config)
        );
    }
}

/// Demo only: registers the patients of the stations (P-001..P-003 by default) with their
/// station's prescription, so that their pages and the patient list show them.
fn demo_patients(config: &ServeConfig) {
    let Ok(mut store) = open_store(config) else {
        return;
    };
    for spec in &config.stations {
        if let Err(e) = rehab_ilc::station::register_configured(&mut store, spec, "serve --demo") {
            eprintln!("demo patient of {}: {e}", spec.id);
        }
    }
}

/// How long a demo robot waits for a halted station (or a silent service): the session.
const DEMO_PATIENCE: Duration = Duration::from_secs(365 * 24 * 3600);

/// Demo only: a virtual robot on every station, varus, normal and valgus knee in turn.
fn start_demo_robots(config: &ServeConfig, speedup: f64) {
    let zenoh = ZenohSettings {
        listen: Vec::new(),
        connect: config.zenoh.listen.clone(),
        ..ZenohSettings::default()
    };
    for (i, spec) in config.stations.iter().enumerate() {
        let knee = [KneeType::Varus, KneeType::Normal, KneeType::Valgus][i % 3];
        let opts = RobotOptions {
            station: spec.id.to_string(),
            // stable across restarts: after a restart of the service and its robots together
            // each station serves its robot again by itself
            robot_id: spec
                .robot
                .clone()
                .unwrap_or_else(|| format!("demo-{}", spec.id)),
            wait_while_busy: true,
            on_trajectory: None,
            knee,
            cycles: u64::MAX,
            speedup,
            seed: i as u64,
            prefix: config.prefix.clone(),
            zenoh: zenoh.clone(),
            // a demo robot waits through any halt until a therapist resumes the station
            patience: DEMO_PATIENCE,
        };
        tokio::spawn(async move {
            if let Err(e) = run_robot(&opts).await {
                eprintln!("virtual robot {}: {e}", opts.station);
            }
        });
    }
}

/// Ctrl-C or SIGTERM (what systemd sends on stop).
/// systemd (`Type=notify`, `deploy/rehab-ilc.service`): `READY=1` once the service serves;
/// with `WatchdogSec`, `WATCHDOG=1` at half its interval while the instance is well (its Zenoh
/// session open, its database answering a read within the interval), so that a hung service
/// is restarted. Without systemd (no `NOTIFY_SOCKET`) nothing is sent.
fn notify_systemd(service: &App) {
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Ready]);
    let Some(interval) = sd_notify::watchdog_enabled() else {
        return;
    };
    let zenoh_up = service.zenoh_probe();
    let host = service.host().clone();
    tokio::spawn(async move {
        let mut tick = tokio::time::interval(interval / 2);
        loop {
            tick.tick().await;
            let host = host.clone();
            let read = tokio::task::spawn_blocking(move || host.database_answers());
            let database = matches!(tokio::time::timeout(interval / 2, read).await, Ok(Ok(true)));
            if database && zenoh_up() {
                let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
            }
        }
    });
}

/// Ctrl-C (SIGINT) and SIGTERM, the signals that stop `serve`: their handlers are installed
/// when registered, so one that arrives while the service starts is kept until
/// [`StopSignals::wait`].
struct StopSignals {
    #[cfg(unix)]
    term: Option<tokio::signal::unix::Signal>,
    #[cfg(unix)]
    interrupt: Option<tokio::signal::unix::Signal>,
}

impl StopSignals {
    /// Installs the handlers (inside the runtime).
    fn register() -> Self {
        #[cfg(unix)]
        {
            use tokio::signal::unix::{signal, SignalKind};
            Self {
                term: signal(SignalKind::terminate()).ok(),
                interrupt: signal(SignalKind::interrupt()).ok(),
            }
        }
        #[cfg(not(unix))]
        Self {}
    }

    /// Resolves at the first of the signals (also one that came before this call).
    async fn wait(&mut self) {
        #[cfg(unix)]
        if let (Some(term), Some(interrupt)) = (self.term.as_mut(), self.interrupt.as_mut()) {
            tokio::select! {
                _ = term.recv() => {}
                _ = interrupt.recv() => {}
            }
            return;
        }
        let _ = tokio::signal::ctrl_c().await;
    }
}
