//! Subcommands: thin adapters from the command line to the library.

pub mod robot;
pub mod schema;
pub mod serve;
pub mod step;
pub mod study;
pub mod user;
