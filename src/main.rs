//! The `hdsac` command: simulator, recording, replay tables, training and live sessions.

use clap::{Parser, Subcommand};

/// Human-in-the-loop distributional RL (H-DSAC) for driving.
#[derive(Debug, Parser)]
#[command(name = "hdsac", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Print the crate versions and build profile (a placeholder until the simulator lands).
    Version,
}

// Not yet called by a command: the lead wires `render` into the CLI.
#[allow(dead_code)]
mod render;

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Command::Version => {
            println!("hdsac {}", env!("CARGO_PKG_VERSION"));
            Ok(())
        }
    }
}
