//! One module per `hdsac` subcommand: clap arguments, `run`, and how results are printed.

pub mod train;
