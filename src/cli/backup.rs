//! `rehab-ilc backup` and `rehab-ilc restore`: a consistent copy of the SQLite database taken
//! while `serve` runs, and its installation with the service stopped
//! (`rehab_ilc::storage::sqlite_backup`). PostgreSQL has its own tools (`pg_dump`, or
//! continuous archiving; `deploy/ha.md`).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::Args;
use rehab_ilc::app::{database_path, ServeConfig};
use rehab_ilc::storage::sqlite_backup::{self, BackupReport};

/// Arguments of `rehab-ilc backup`.
#[derive(Debug, Args)]
pub struct BackupArgs {
    /// Service configuration (its database); default: embedded defaults (`./data`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The backup file to write (must not exist).
    #[arg(long)]
    pub out: PathBuf,
}

/// Arguments of `rehab-ilc restore`.
#[derive(Debug, Args)]
pub struct RestoreArgs {
    /// Service configuration (its database); default: embedded defaults (`./data`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The backup to install (checked first).
    #[arg(long)]
    pub from: PathBuf,
    /// Replace an existing database (stop the service first).
    #[arg(long)]
    pub replace: bool,
}

/// The SQLite database of a configuration (an error for PostgreSQL).
fn database(config: Option<&Path>) -> Result<PathBuf, String> {
    let config = match config {
        None => ServeConfig::default(),
        Some(path) => std::fs::read_to_string(path)
            .map_err(|e| format!("{}: {e}", path.display()))
            .and_then(|t| ServeConfig::from_toml(&t))?,
    };
    if config.storage.postgres.is_some() {
        return Err(
            "the database is PostgreSQL: back it up with pg_dump or continuous \
                    archiving (deploy/ha.md, \"Backups\")"
                .into(),
        );
    }
    Ok(database_path(&config))
}

fn describe(r: &BackupReport) -> String {
    format!(
        "{} cycles, schema {}, {} bytes, integrity ok",
        r.cycles, r.schema, r.bytes
    )
}

/// Runs `rehab-ilc backup`: 0 when the copy is written and checked, 1 otherwise.
pub fn backup(args: &BackupArgs) -> ExitCode {
    let result = database(args.config.as_deref())
        .and_then(|db| sqlite_backup::backup(&db, &args.out).map_err(|e| e.0));
    match result {
        Ok(r) => {
            println!("backup {}: {}", args.out.display(), describe(&r));
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(1)
        }
    }
}

/// Runs `rehab-ilc restore`: 0 when the backup is checked and installed, 1 otherwise.
pub fn restore(args: &RestoreArgs) -> ExitCode {
    let result = database(args.config.as_deref()).and_then(|db| {
        sqlite_backup::restore(&args.from, &db, args.replace)
            .map(|r| (db, r))
            .map_err(|e| e.0)
    });
    match result {
        Ok((db, r)) => {
            println!(
                "restored {} from {}: {}",
                db.display(),
                args.from.display(),
                describe(&r)
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(1)
        }
    }
}
