//! `rehab-ilc verify`: walks the hash chains of the service database (the audit trail and the
//! stored cycles, `storage::chain`) and names the first entry of each chain that was altered,
//! deleted or inserted behind the service's back. Exit status 0: every chain intact; 1:
//! something was found; 2: the database could not be read.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use rehab_ilc::storage::chain::{verify, ChainReport, CLINIC_CHAIN};
use rehab_ilc::storage::Store;

/// Arguments of `rehab-ilc verify`.
#[derive(Debug, Args)]
pub struct VerifyArgs {
    /// Service configuration (its database); default: embedded defaults (`./data`).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Only this chain: a station id, or `clinic` for accounts and patients.
    #[arg(long)]
    pub chain: Option<String>,
    /// One JSON line per chain instead of text.
    #[arg(long)]
    pub json: bool,
}

/// A chain's name for people.
pub fn chain_name(chain: &str) -> String {
    if chain == CLINIC_CHAIN {
        "accounts and patients".into()
    } else {
        format!("station {chain}")
    }
}

fn line(r: &ChainReport) -> String {
    let head: String = r.head.chars().take(16).collect();
    match &r.broken {
        None => format!(
            "{}: intact, {} entries, head {} ({head}...)",
            chain_name(&r.chain),
            r.entries,
            r.head_seq
        ),
        Some(b) => format!("{}: BROKEN: {b}", chain_name(&r.chain)),
    }
}

/// Runs `rehab-ilc verify`.
pub fn run(args: &VerifyArgs) -> ExitCode {
    let store = super::service_store(args.config.as_deref()).map(|(s, _)| s);
    let chain = args.chain.as_deref().map(|c| match c {
        "clinic" => CLINIC_CHAIN,
        station => station,
    });
    let reports = store.and_then(|mut s| {
        let (rows, heads) = s.chain_rows(chain).map_err(|e| e.to_string())?;
        Ok(verify(rows, &heads))
    });
    let reports = match reports {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    for r in &reports {
        if args.json {
            println!("{}", serde_json::to_string(r).unwrap_or_default());
        } else {
            println!("{}", line(r));
        }
    }
    let broken = reports.iter().filter(|r| r.broken.is_some()).count();
    if !args.json {
        println!(
            "{} chains, {} entries: {}",
            reports.len(),
            reports.iter().map(|r| r.entries).sum::<usize>(),
            if broken == 0 {
                "every chain intact".to_string()
            } else {
                format!("{broken} broken")
            }
        );
    }
    if broken == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    }
}
