//! `rehab-ilc schema`: writes the interface schemas.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;

/// Arguments of `rehab-ilc schema`.
#[derive(Debug, Args)]
pub struct SchemaArgs {
    /// Directory to write into.
    #[arg(long, default_value = "proto")]
    pub out: PathBuf,
}

/// Writes every schema of [`rehab_ilc::schema::all`].
pub fn run(args: &SchemaArgs) -> ExitCode {
    for (name, text) in rehab_ilc::schema::all() {
        let path = args.out.join(name);
        if let Err(e) = std::fs::write(&path, text) {
            eprintln!("error: cannot write {}: {e}", path.display());
            return ExitCode::from(1);
        }
        println!("wrote {}", path.display());
    }
    ExitCode::SUCCESS
}
