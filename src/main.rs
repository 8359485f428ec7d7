//! The `hdsac` command: simulator, recording, replay tables, training and live sessions.

use clap::{Parser, Subcommand};
use hdsac::cmd;

/// Human-in-the-loop distributional RL (H-DSAC) for driving.
#[derive(Debug, Parser)]
#[command(name = "hdsac", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run episodes of the native simulator (expert, random or zero driver, optionally with a
    /// simulated human taking over) and print their figures; `sim render` draws a scenario.
    Sim(cmd::sim::SimCommand),
    /// Benchmarks that print tables (`bench sim`: env steps/s and expert decision times).
    Bench(cmd::bench::BenchCommand),
    /// Train an algorithm offline from a replay table.
    Train(cmd::train::TrainArgs),
    /// A live H-DSAC session over zenoh with the simulated human, then its replay table,
    /// checkpoint and an evaluation on `test`.
    Online(cmd::online::OnlineArgs),
    /// Print the crate version.
    Version,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Sim(c) => cmd::sim::run(&c),
        Command::Bench(c) => cmd::bench::run(&c),
        Command::Version => {
            println!("hdsac {}", env!("CARGO_PKG_VERSION"));
            Ok(())
        }
        Command::Online(args) => {
            let r = cmd::online::run_online(&args)?;
            cmd::online::print(&r, args.json)
        }
        Command::Train(args) => {
            let summary = cmd::train::run(&args)?;
            cmd::train::print(&summary, args.json)
        }
    }
}
