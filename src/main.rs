//! The `hdsac` command: simulator, recording, replay tables, training and live sessions.

use clap::{Parser, Subcommand};
use hdsac::cmd;

/// Human-in-the-loop distributional RL (H-DSAC) for driving.
///
/// Logs go to stderr: warnings and errors by default (zenoh's included, e.g. a TLS handshake
/// or an access-control refusal); `RUST_LOG` chooses more, e.g. `RUST_LOG=info`,
/// `RUST_LOG=zenoh=debug,hdsac=info` or `RUST_LOG=zenoh_transport=trace`.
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
    /// Benchmarks that print tables: `sim` (env steps/s, expert decision), `train` (grad
    /// steps/s vs matmul), `ingest` (transitions/s, MB/s), `online` (actor latency), `fleet`
    /// (whole-system env steps/s with 1, 2, 4 workers).
    Bench(cmd::bench::BenchCommand),
    /// Train an algorithm offline from a replay table.
    Train(cmd::train::TrainArgs),
    /// Evaluate a trained checkpoint's policy on the native simulator (the keys of `sim --json`).
    Eval(cmd::eval::EvalArgs),
    /// Build or extend a replay table from MCAP recordings (intervention labels included).
    Ingest(cmd::ingest::IngestArgs),
    /// Show what a recording (.mcap) or replay table (directory) holds.
    Inspect(cmd::inspect::InspectArgs),
    /// A live session over zenoh: H-DSAC (or `--algo` another learner) with the simulated
    /// human (or `--human none|input`), on the embedded vehicle, --workers processes or
    /// --vehicles elsewhere; then its replay table, checkpoint and an evaluation on `test`.
    Online(cmd::online::OnlineArgs),
    /// The policy file of an onboard actor (a vehicle that runs the policy itself): `init`
    /// writes a session's initial policy, `act` prints the Rust actor's actions from one.
    Policy(cmd::policy::PolicyCommand),
    /// Record whatever crosses a zenoh network under some keys to MCAP (Ctrl-C stops).
    Record(cmd::record::RecordArgs),
    /// Print hdsac.v1's zenoh keys and messages, or write its protobuf descriptor set
    /// (`--descriptor-set FILE`) for programs in other languages.
    Schemas(cmd::schemas::SchemasArgs),
    /// A human station: a wheel with pedals, a gamepad or the keyboard publishes HumanInput to
    /// a vehicle (whose session has `human.source = "input"`) to take over from the policy.
    Human(cmd::human::HumanArgs),
    /// The live view: serve a zenoh network to Foxglove over its WebSocket protocol (the
    /// recording's topics: scene, actions, takeovers, speed).
    View(cmd::view::ViewArgs),
    /// A zenoh router (what `zenohd` is, built in): sessions and vehicles on several hosts
    /// `--connect` to it.
    Router(cmd::router::RouterArgs),
    /// Experiments of many runs: `table1` runs the paper's Table I (every method, seeds,
    /// resumable), `report` makes its report again from the run folders.
    Experiment(cmd::experiment::ExperimentCommand),
    /// Vehicle-side programs of a ROS 2 vehicle: `ros2` is the adapter between its topics (on
    /// rmw_zenoh or zenoh-bridge-ros2dds keys) and hdsac.v1, `ros2-standin` the native
    /// simulator behind those same topics.
    Vehicle(cmd::vehicle::VehicleCommand),
    /// Print the crate version.
    Version,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    hdsac::logging::init();
    match cli.command {
        Command::Sim(c) => cmd::sim::run(&c),
        Command::Bench(c) => cmd::bench::run(&c),
        Command::Ingest(args) => {
            let report = cmd::ingest::run(&args)?;
            cmd::ingest::print(&report, args.json)
        }
        Command::Inspect(args) => {
            let summary = cmd::inspect::run(&args)?;
            cmd::inspect::print(&summary, args.json)
        }
        Command::Version => {
            println!("hdsac {}", env!("CARGO_PKG_VERSION"));
            Ok(())
        }
        Command::Eval(args) => cmd::eval::run(&args),
        Command::Record(args) => cmd::record::run(&args),
        Command::Policy(c) => cmd::policy::run(&c),
        Command::Vehicle(c) => cmd::vehicle::run(&c),
        Command::Schemas(args) => cmd::schemas::run(&args),
        Command::Human(args) => cmd::human::run(&args),
        Command::View(args) => cmd::view::run(&args),
        Command::Router(args) => cmd::router::run(&args),
        Command::Experiment(c) => cmd::experiment::run(&c),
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
