//! Subcommands: thin adapters from the command line to the library.

mod console;
pub mod patient;
pub mod robot;
pub mod schema;
pub mod serve;
pub mod step;
pub mod study;
pub mod user;

use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
use rehab_ilc::law::LawName;

/// `--law`: the names of the law registry, each with its label as help; anything else is
/// refused by clap with the list of valid names.
pub fn law_parser() -> impl TypedValueParser<Value = LawName> {
    PossibleValuesParser::new(LawName::ALL.map(|l| PossibleValue::new(l.as_str()).help(l.label())))
        .try_map(|s| s.parse::<LawName>())
}
