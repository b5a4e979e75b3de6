//! `rehab-ilc step`: one learning step on recorded data.

use std::io::Read;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use rehab_ilc::problem::{solve_json, StepError};

/// Arguments of `rehab-ilc step`.
#[derive(Debug, Args)]
pub struct StepArgs {
    /// Problem file (JSON, format in proto/step-problem.schema.json); `-` or absent: stdin.
    pub file: Option<PathBuf>,
    /// Pretty-print the reply.
    #[arg(long)]
    pub pretty: bool,
}

/// Exit codes: 0 success, 1 unreadable input, 2 invalid problem, 3 the law failed.
pub fn run(args: &StepArgs) -> ExitCode {
    let text = match read_input(args.file.as_ref()) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("error: cannot read problem: {e}");
            return ExitCode::from(1);
        }
    };
    match solve_json(&text) {
        Ok(reply) => {
            let out = if args.pretty {
                serde_json::to_string_pretty(&reply)
            } else {
                serde_json::to_string(&reply)
            };
            match out {
                Ok(s) => {
                    println!("{s}");
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("error: cannot encode reply: {e}");
                    ExitCode::from(1)
                }
            }
        }
        Err(e) => {
            let one_line = e.to_string().replace('\n', " ");
            eprintln!("error: {one_line}");
            ExitCode::from(match e {
                StepError::Problem(_) => 2,
                StepError::Law(_) => 3,
            })
        }
    }
}

/// Reads at most one byte more than the limit, so oversized input is refused without being
/// read whole.
fn read_input(file: Option<&PathBuf>) -> std::io::Result<String> {
    let limit = rehab_ilc::problem::MAX_PROBLEM_BYTES as u64 + 1;
    let mut s = String::new();
    match file {
        Some(p) if p.as_os_str() != "-" => {
            std::fs::File::open(p)?.take(limit).read_to_string(&mut s)?;
        }
        _ => {
            std::io::stdin().take(limit).read_to_string(&mut s)?;
        }
    }
    Ok(s)
}
