//! `rehab-ilc user`: dashboard accounts in the service database.

use std::io::{BufRead, IsTerminal};
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Subcommand, ValueEnum};
use rehab_ilc::accounts::{self, Role};
use rehab_ilc::storage::AccountStore;

/// Arguments of `rehab-ilc user`.
#[derive(Debug, Args)]
pub struct UserArgs {
    /// Service configuration (its `data_dir` holds the database); default: embedded defaults
    /// (`./data`).
    #[arg(long, global = true)]
    pub config: Option<PathBuf>,
    #[command(subcommand)]
    pub command: UserCommand,
}

/// What to do.
#[derive(Debug, Subcommand)]
pub enum UserCommand {
    /// Create or replace an account. The password (10-256 characters) is read from the
    /// terminal (asked twice) or, when stdin is not a terminal, from its first line.
    Add {
        /// Login name, 1-32 characters of [a-z0-9._-].
        name: String,
        /// What the account may do.
        #[arg(long, value_enum)]
        role: RoleArg,
    },
    /// List accounts and roles.
    List,
    /// Delete an account and end its logins.
    Delete {
        /// Login name.
        name: String,
    },
}

/// Roles on the command line.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum RoleArg {
    /// Sees, cannot act.
    Viewer,
    /// Acts on stations.
    Therapist,
    /// Also manages accounts.
    Admin,
}

impl From<RoleArg> for Role {
    fn from(r: RoleArg) -> Self {
        match r {
            RoleArg::Viewer => Role::Viewer,
            RoleArg::Therapist => Role::Therapist,
            RoleArg::Admin => Role::Admin,
        }
    }
}

fn read_password() -> Result<String, String> {
    if std::io::stdin().is_terminal() {
        let first = rpassword::prompt_password("password: ").map_err(|e| e.to_string())?;
        let again = rpassword::prompt_password("again: ").map_err(|e| e.to_string())?;
        if first != again {
            return Err("the passwords differ".into());
        }
        Ok(first)
    } else {
        let mut line = String::new();
        std::io::stdin()
            .lock()
            .read_line(&mut line)
            .map_err(|e| e.to_string())?;
        Ok(line.trim_end_matches(['\r', '\n']).to_string())
    }
}

/// Exit codes: 0 done, 1 failed (message on stderr).
pub fn run(args: &UserArgs) -> ExitCode {
    match run_inner(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(1)
        }
    }
}

fn run_inner(args: &UserArgs) -> Result<(), String> {
    let (mut store, by) = super::service_store(args.config.as_deref())?;
    match &args.command {
        UserCommand::Add { name, role } => {
            let password = read_password()?;
            accounts::add_user(&mut store, name, (*role).into(), &password, &by)
                .map_err(|e| e.to_string())?;
            println!("account {name} ({}) saved", Role::from(*role).as_str());
        }
        UserCommand::List => {
            for u in store.users().map_err(|e| e.to_string())? {
                println!("{}\t{}", u.name, u.role.as_str());
            }
        }
        UserCommand::Delete { name } => {
            if !accounts::delete_user(&mut store, name, &by).map_err(|e| e.to_string())? {
                return Err(format!("no account {name}"));
            }
            println!("account {name} deleted");
        }
    }
    Ok(())
}
