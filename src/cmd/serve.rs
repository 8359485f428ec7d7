//! `hdsac sim serve`: the native simulator's vehicle node (`hdsac_online::vehicle`) as its own
//! process, talking only hdsac/v1 over zenoh. `hdsac online --workers N` starts N of these;
//! several machines can run them against one learner through a zenoh router.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use hdsac_online::net;
use hdsac_online::session::run_id;
use hdsac_online::vehicle::{VehicleNode, VehicleSettings};
use hdsac_schemas::VehicleId;

use crate::report::Summary;

/// Options of `hdsac sim serve`.
#[derive(Debug, Clone, Args)]
pub struct ServeArgs {
    /// Vehicle id: the `<vehicle>` segment of its keys `hdsac/v1/<vehicle>/...`
    /// ([A-Za-z0-9_-], at most 64 bytes). Every vehicle of one network needs its own.
    #[arg(long)]
    pub vehicle_id: String,
    #[command(flatten)]
    pub link: crate::cmd::VehicleLinkArgs,
    /// TOML session file: its [env], [human], [clock], `scenarios`, `heartbeat_every` and
    /// [fleet] heartbeat_ms are used (the rest belongs to the learning side).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Steps to drive, then close the episode and exit (default: until Ctrl-C or SIGTERM).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Scenario index of the first episode: workers of one session start at different
    /// places of the scenario cycle.
    #[arg(long, default_value_t = 0)]
    pub first_episode: u64,
    /// Drive at once instead of waiting for an actor's heartbeat before the first step (the
    /// watchdog brakes until actions come).
    #[arg(long)]
    pub no_wait_for_actor: bool,
    /// Print the vehicle's report as one JSON object at the end.
    #[arg(long)]
    pub json: bool,
}

/// `hdsac sim serve`.
///
/// # Errors
/// A bad vehicle id, config or endpoint, a simulator or zenoh failure.
pub fn run(args: &ServeArgs) -> Result<()> {
    let vehicle = VehicleId::new(args.vehicle_id.as_str())
        .with_context(|| format!("--vehicle-id {:?}", args.vehicle_id))?;
    let cfg = hdsac_online::run_dir::read_config(args.config.as_deref())?;
    let (stop, session) = args.link.open()?;
    let settings = VehicleSettings {
        vehicle: vehicle.clone(),
        steps: args.steps.unwrap_or(u64::MAX),
        scenarios: cfg.scenarios,
        clock: cfg.clock.clone(),
        heartbeat_every: cfg.heartbeat_every,
        curve_every: cfg.curve_every,
        env: cfg.env.clone(),
        human: cfg.human.clone(),
        run_id: run_id(),
        first_episode: args.first_episode,
        heartbeat_ms: cfg.fleet.heartbeat_ms,
        wait_for_actor: !args.no_wait_for_actor,
    };
    eprintln!(
        "vehicle {vehicle} (pid {}): announcing on {}, {}",
        std::process::id(),
        args.link.endpoints(),
        args.steps
            .map_or("until Ctrl-C/SIGTERM".to_owned(), |n| format!("{n} steps"))
    );
    let report = VehicleNode::new(&session, settings)
        .context("starting the vehicle node")?
        .run_until(&stop, &mut |_| {})
        .context("driving")?;
    net::close(session);
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    let mut s = Summary::new(format!("sim serve {vehicle}"));
    s.row("steps", report.steps)
        .row("episodes finished", report.episodes.len())
        .row("human steps", report.human_steps)
        .row(
            "stale / invalid actions",
            format!("{} / {}", report.stale_actions, report.invalid_actions),
        )
        .row("watchdog stops", report.watchdog_stops)
        .float("wall seconds", report.wall_seconds);
    eprintln!("{}", s.render());
    Ok(())
}
