//! Subcommands: thin adapters from the command line to the library.

pub mod schema;
pub mod step;
