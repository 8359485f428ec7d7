//! `hdsac vehicle ros2`: the UGV adapter (`hdsac_online::ugv`), a vehicle of the hdsac.v1 wire
//! whose world is a ROS 2 vehicle's topics on zenoh; `hdsac vehicle ros2-standin`: the native
//! simulator behind those same ROS 2 topics (`hdsac_online::ugv_standin`), so a whole
//! real-time session runs through the adapter on one machine.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use hdsac_online::net;
use hdsac_online::session::run_id;
use hdsac_online::ugv::{UgvAdapter, UgvReport};
use hdsac_online::ugv_standin::run_standin;

use crate::report::Summary;

/// `hdsac vehicle ...`.
#[derive(Debug, Clone, Args)]
pub struct VehicleCommand {
    #[command(subcommand)]
    pub command: VehicleSub,
}

/// The vehicle-side programs.
#[derive(Debug, Clone, Subcommand)]
pub enum VehicleSub {
    /// The vehicle-side adapter of a ROS 2 vehicle (rmw_zenoh or zenoh-bridge-ros2dds keys):
    /// its odometry, detections, route, autopilot switch and driver override become hdsac.v1
    /// Observations and StepReports at 10 Hz, the policy's ActionCommands its control command;
    /// no fresh valid action within the deadline, or inputs older than their limits: it
    /// commands a full brake.
    Ros2(VehicleArgs),
    /// The native simulator publishing a UGV's ROS 2 topics (ground-truth boxes as detections,
    /// the route as checkpoints, the simulated human as the safety driver's override) and
    /// executing the control command: a stand-in for the real vehicle.
    Ros2Standin(VehicleArgs),
}

/// Options of `hdsac vehicle ros2` and `hdsac vehicle ros2-standin`.
#[derive(Debug, Clone, Args)]
pub struct VehicleArgs {
    /// TOML session file: its [ugv] table (vehicle id, topics and their types, key style,
    /// observation, freshness and control limits, stand-in knobs), and for the stand-in its
    /// [env], [human] and `scenarios`; the rest belongs to the learning side. Without it, the
    /// defaults (vehicle `ugv-0`, rmw_zenoh keys on domain 0, /odom, /detections, /route,
    /// /cmd, /cmd_executed, /autopilot, /driver_override).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The network (the learner's session, a router, the vehicle's ROS 2 zenoh router) and
    /// when to stop.
    #[command(flatten)]
    pub link: crate::cmd::VehicleLinkArgs,
    /// Steps to drive, then stop (default: until Ctrl-C or SIGTERM).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Adapter: drive at once instead of waiting for an actor's heartbeat (the watchdog
    /// brakes until actions come).
    #[arg(long)]
    pub no_wait_for_actor: bool,
    /// Print the report as one JSON object at the end.
    #[arg(long)]
    pub json: bool,
}

/// `hdsac vehicle`.
///
/// # Errors
/// A bad config or endpoint, a zenoh or simulator failure.
pub fn run(cmd: &VehicleCommand) -> Result<()> {
    match &cmd.command {
        VehicleSub::Ros2(args) => adapter(args),
        VehicleSub::Ros2Standin(args) => standin(args),
    }
}

fn quantile_ms(series: &[u64], q: f64) -> String {
    UgvReport::quantile_us(series, q).map_or("-".into(), |us| format!("{:.3}", us as f64 / 1e3))
}

fn adapter(args: &VehicleArgs) -> Result<()> {
    let cfg = hdsac_online::run_dir::read_config(args.config.as_deref())?;
    let settings = cfg
        .ugv
        .settings(
            args.steps.unwrap_or(0),
            cfg.fleet.heartbeat_ms,
            !args.no_wait_for_actor,
            run_id(),
        )
        .context("[ugv]")?;
    let vehicle = settings.vehicle.clone();
    let (stop, session) = args.link.open()?;
    eprintln!(
        "ros2 adapter {vehicle} (pid {}): {} -> hdsac/v1/{vehicle}, commands on {}",
        std::process::id(),
        settings.topics.odometry,
        settings.topics.command,
    );
    let report = UgvAdapter::new(&session, settings)
        .context("starting the adapter")?
        .run_until(&stop, &mut |_| {})
        .context("driving")?;
    net::close(session);
    if args.json {
        let mut v = serde_json::to_value(&report)?;
        v["observation_latency_p99_ms"] = serde_json::json!(
            UgvReport::quantile_us(&report.observation_latency_us, 0.99).map(|us| us as f64 / 1e3)
        );
        v["command_latency_p99_ms"] = serde_json::json!(
            UgvReport::quantile_us(&report.command_latency_us, 0.99).map(|us| us as f64 / 1e3)
        );
        println!("{v}");
        return Ok(());
    }
    let mut s = Summary::new(format!("vehicle ros2 {vehicle}"));
    s.row("steps", report.steps)
        .row(
            "episodes (successes)",
            format!("{} ({})", report.episodes, report.successes),
        )
        .row(
            "human steps / takeovers",
            format!("{} / {}", report.human_steps, report.takeovers),
        )
        .row("watchdog stops", report.watchdog_stops)
        .row(
            "stale / invalid actions",
            format!("{} / {}", report.stale_actions, report.invalid_actions),
        )
        .row("ticks not ready", format!("{:?}", report.not_ready))
        .row(
            "inputs received / refused",
            format!("{} / {:?}", report.inputs_received, report.refused_inputs),
        )
        .row("late ticks", report.late_ticks)
        .row(
            "pose -> observation p50 / p99 ms",
            format!(
                "{} / {}",
                quantile_ms(&report.observation_latency_us, 0.5),
                quantile_ms(&report.observation_latency_us, 0.99)
            ),
        )
        .row(
            "action -> command p50 / p99 ms",
            format!(
                "{} / {}",
                quantile_ms(&report.command_latency_us, 0.5),
                quantile_ms(&report.command_latency_us, 0.99)
            ),
        )
        .float("wall seconds", report.wall_seconds);
    eprintln!("{}", s.render());
    Ok(())
}

fn standin(args: &VehicleArgs) -> Result<()> {
    let cfg = hdsac_online::run_dir::read_config(args.config.as_deref())?;
    let settings = hdsac_online::ugv::standin_settings(&cfg, args.steps.unwrap_or(u64::MAX));
    let (stop, session) = args.link.open()?;
    eprintln!(
        "ros2 stand-in (pid {}): publishing {}, {}, {}; executing {}",
        std::process::id(),
        settings.topics.odometry,
        settings.topics.detections,
        settings.topics.route,
        settings.topics.command,
    );
    let report = run_standin(&session, &settings, &stop).context("driving the stand-in")?;
    net::close(session);
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
        return Ok(());
    }
    let mut s = Summary::new("vehicle ros2-standin");
    s.row("steps", report.steps)
        .row(
            "episodes (successes)",
            format!("{} ({})", report.episodes, report.successes),
        )
        .row("takeover steps", report.takeover_steps)
        .row(
            "commands received / refused",
            format!("{} / {}", report.commands_received, report.commands_refused),
        )
        .row("steps without a command", report.steps_without_command)
        .row("late ticks", report.late_ticks);
    eprintln!("{}", s.render());
    Ok(())
}
