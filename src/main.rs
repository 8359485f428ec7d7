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
    /// Train an algorithm offline from a replay table.
    Train(cmd::train::TrainArgs),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Train(args) => {
            let summary = cmd::train::run(&args)?;
            cmd::train::print(&summary, args.json)
        }
    }
}
