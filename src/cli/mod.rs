//! Subcommands: thin adapters from the command line to the library.

pub mod backup;
mod console;
pub mod patient;
pub mod robot;
pub mod schema;
pub mod serve;
pub mod step;
pub mod study;
pub mod user;
pub mod verify;

use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
use rehab_ilc::law::LawName;

/// The service configuration at `path` (embedded defaults without one).
pub fn service_config(
    path: Option<&std::path::Path>,
) -> Result<rehab_ilc::app::ServeConfig, String> {
    match path {
        None => Ok(rehab_ilc::app::ServeConfig::default()),
        Some(path) => std::fs::read_to_string(path)
            .map_err(|e| format!("{}: {e}", path.display()))
            .and_then(|t| rehab_ilc::app::ServeConfig::from_toml(&t)),
    }
}

/// The service database of the configuration at `path` (embedded defaults without one) and
/// the name CLI changes are audited under (`cli:<user>`).
pub fn service_store(
    path: Option<&std::path::Path>,
) -> Result<(rehab_ilc::storage::SharedStore, String), String> {
    let config = match path {
        None => rehab_ilc::app::ServeConfig::default(),
        Some(path) => std::fs::read_to_string(path)
            .map_err(|e| format!("{}: {e}", path.display()))
            .and_then(|t| rehab_ilc::app::ServeConfig::from_toml(&t))?,
    };
    let store = rehab_ilc::app::open_store(&config).map_err(|e| e.to_string())?;
    let by = format!(
        "cli:{}",
        std::env::var("USER").unwrap_or_else(|_| "unknown".into())
    );
    Ok((store, by))
}

/// `--law`: the names of the law registry, each with its label as help; anything else is
/// refused by clap with the list of valid names.
pub fn law_parser() -> impl TypedValueParser<Value = LawName> {
    PossibleValuesParser::new(LawName::ALL.map(|l| PossibleValue::new(l.as_str()).help(l.label())))
        .try_map(|s| s.parse::<LawName>())
}
