//! The `rehab-ilc` command line.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod cli;

/// Safe, self-tuning iterative learning control for robot-assisted leg-press training.
#[derive(Debug, Parser)]
#[command(name = "rehab-ilc", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Compute the next input trajectory from recorded cycles (JSON in, JSON out).
    Step(cli::step::StepArgs),
    /// Host the training stations over Zenoh (the main job).
    Serve(cli::serve::ServeArgs),
    /// Run a virtual robot controller with a simulated patient against a station.
    Robot(cli::robot::RobotArgs),
    /// Run a learning law on a simulated patient, one line per cycle.
    Simulate(cli::study::SimulateArgs),
    /// Fit first-order models to step responses (simulated patients or a recorded file).
    Identify(cli::study::IdentifyArgs),
    /// The paper's study: all laws on all patients, table, criteria and SVG plots.
    Reproduce(cli::study::ReproduceArgs),
    /// Every law on seeded population members with 0.5x-3x the model's moment gain.
    Cohort(cli::study::CohortArgs),
    /// Manage dashboard accounts (add, list, delete).
    User(cli::user::UserArgs),
    /// Manage patients and their prescriptions (add, prescribe, list, show).
    Patient(cli::patient::PatientArgs),
    /// Write the JSON Schemas of the interfaces (what `proto/` holds).
    Schema(cli::schema::SchemaArgs),
    /// Walk the tamper-evident record (audit trail and cycles) and name the first entry of
    /// each chain that was altered, deleted or inserted.
    Verify(cli::verify::VerifyArgs),
    /// Copy the SQLite database while `serve` runs (consistent, checked).
    Backup(cli::backup::BackupArgs),
    /// Check a backup and install it as the database (with the service stopped).
    Restore(cli::backup::RestoreArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Step(args) => cli::step::run(&args),
        Command::Schema(args) => cli::schema::run(&args),
        Command::User(args) => cli::user::run(&args),
        Command::Patient(args) => cli::patient::run(&args),
        Command::Serve(args) => cli::serve::run(&args),
        Command::Robot(args) => cli::robot::run(&args),
        Command::Simulate(args) => cli::study::run_simulate(&args),
        Command::Identify(args) => cli::study::run_identify(&args),
        Command::Reproduce(args) => cli::study::run_reproduce(&args),
        Command::Cohort(args) => cli::study::run_cohort(&args),
        Command::Verify(args) => cli::verify::run(&args),
        Command::Backup(args) => cli::backup::backup(&args),
        Command::Restore(args) => cli::backup::restore(&args),
    }
}
