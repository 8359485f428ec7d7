//! `hdsac inspect PATH [--json]`: what a recording (.mcap) or a replay table (directory) holds.

use std::path::PathBuf;

use anyhow::Context;
use hdsac_ingest::Summary as Inspection;
use hdsac_ingest::inspect::{InspectError, inspect_path_with};

use crate::report::Summary;

/// Summarise a recording or a replay table.
#[derive(Debug, Clone, clap::Args)]
pub struct InspectArgs {
    /// An MCAP recording or a replay-table directory.
    pub path: PathBuf,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// How a ROS 2 bag is read (as `hdsac ingest --ros2-config`).
    #[arg(long, value_name = "FILE.toml")]
    pub ros2_config: Option<PathBuf>,
}

/// # Errors
/// When the path cannot be read or is not an MCAP file (damage inside a recording is
/// counted, not an error).
pub fn run(args: &InspectArgs) -> anyhow::Result<Inspection> {
    let ros2 = crate::cmd::ingest::ros2_config(args.ros2_config.as_deref())?;
    match inspect_path_with(&args.path, &ros2) {
        // "x.txt is not an MCAP file (no MCAP magic)" already names the path.
        Err(e @ InspectError::NotMcap { .. }) => Err(e.into()),
        r => r.with_context(|| format!("inspecting {}", args.path.display())),
    }
}

/// # Errors
/// JSON serialisation.
pub fn print(s: &Inspection, json: bool) -> anyhow::Result<()> {
    if json {
        println!("{}", serde_json::to_string(s)?);
        return Ok(());
    }
    let mut t = Summary::new(format!("{} {}", s.kind, s.path.display()));
    t.row("vehicles", s.vehicles.join(", "))
        .row("episodes", s.episodes)
        .row("transitions (steps)", s.transitions)
        .row("human transitions", s.human_transitions)
        .row("takeover starts", s.takeover_starts)
        .float("takeover rate", s.takeover_rate)
        .float("total cost", s.total_cost)
        .float("total reward", s.total_reward)
        .row("successes", s.successes)
        .float("success rate", s.success_rate)
        .float("duration s", s.duration_s);
    if let Some((a, b)) = s.time_span_ns {
        t.row("time span ns", format!("{a} .. {b}"));
    }
    if let Some(m) = s.messages {
        t.row("messages", m);
    }
    if let Some(i) = s.issues {
        t.row("issues", i);
    }
    if let Some(r) = s.recordings {
        t.row("recordings", r);
    }
    println!("{}", t.render());
    if let Some(r) = &s.ros2 {
        let mut topics = Summary::new(format!("ROS 2 bag, vehicle {}", r.vehicle_id));
        for (name, topic) in &r.topics {
            topics.row(
                name,
                format!(
                    "{} x {} ({:?})",
                    topic.messages, topic.type_name, topic.used
                ),
            );
        }
        let d = &r.drive;
        topics
            .row(
                "ticks / steps / episodes",
                format!("{} / {} / {}", d.ticks, d.steps, d.episodes),
            )
            .row(
                "ticks without an observation",
                format!("{:?}", d.not_ready_ticks),
            )
            .row("waiting to start", format!("{:?}", d.waiting));
        if let Some(e) = &r.config_error {
            topics.row("not driven", e);
        }
        println!("{}", topics.render());
    }
    Ok(())
}
