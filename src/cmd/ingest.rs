//! `hdsac ingest a.mcap b.mcap -o replay/ [--append] [--json]`: recordings into a replay table.

use std::path::PathBuf;

use anyhow::Context;
use hdsac_ingest::ingest::{IngestOptions, IngestReport, ingest_files_waiting};

use crate::report::{Grid, Summary};

/// Build a replay table from recordings, or extend one.
#[derive(Debug, Clone, clap::Args)]
pub struct IngestArgs {
    /// MCAP recordings to ingest.
    #[arg(required = true, value_name = "FILE.mcap")]
    pub inputs: Vec<PathBuf>,
    /// Replay table directory.
    #[arg(short, long, value_name = "DIR")]
    pub output: PathBuf,
    /// Add to an existing table; recordings already in it (same blake3) are skipped.
    #[arg(long)]
    pub append: bool,
    /// Print the report as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// How ROS 2 bags among the inputs are read: a TOML file with `vehicle_id`, `period_ms`,
    /// [topics], [observation], [freshness] and [control], or a session file with a [ugv]
    /// table (docs/examples/ugv.toml). Default: the UGV topics of `hdsac vehicle ros2`, the
    /// command topic taken as what the vehicle executed.
    #[arg(long, value_name = "FILE.toml")]
    pub ros2_config: Option<PathBuf>,
}

/// The ROS 2 bag settings of `--ros2-config` (the defaults without it).
///
/// # Errors
/// An unreadable or invalid file.
pub fn ros2_config(path: Option<&std::path::Path>) -> anyhow::Result<hdsac_ingest::Ros2BagConfig> {
    Ok(match path {
        Some(p) => hdsac_ingest::load_ros2_config(p)?,
        None => hdsac_ingest::Ros2BagConfig::default(),
    })
}

/// Another ingest writing the same table is waited for (saying so on stderr); inputs that are
/// not MCAP files are left out with a warning on stderr (all of them: an error).
///
/// # Errors
/// Unreadable inputs, no MCAP input, mismatched dimensions, an existing table without
/// `--append`, or a failed table commit (the old table is then left as it was).
pub fn run(args: &IngestArgs) -> anyhow::Result<IngestReport> {
    let mut said = false;
    let report = ingest_files_waiting(
        &args.inputs,
        &args.output,
        args.append,
        &IngestOptions {
            ros2: std::sync::Arc::new(ros2_config(args.ros2_config.as_deref())?),
            ..IngestOptions::default()
        },
        &mut |lock| {
            if !said {
                said = true;
                eprintln!(
                    "waiting for the lock on {} ({}): another ingest is writing it",
                    args.output.display(),
                    lock.display()
                );
            }
        },
    )
    .with_context(|| format!("ingesting into {}", args.output.display()))?;
    for f in report.files.iter().filter(|f| f.not_mcap) {
        eprintln!(
            "warning: {} is not an MCAP file (no MCAP magic): not ingested",
            f.path.display()
        );
    }
    Ok(report)
}

/// Prints the report as tables or JSON.
///
/// # Errors
/// JSON serialisation.
pub fn print(report: &IngestReport, json: bool) -> anyhow::Result<()> {
    if json {
        println!("{}", serde_json::to_string(report)?);
        return Ok(());
    }
    let mut grid = Grid::new([
        "file",
        "MB",
        "messages",
        "transitions",
        "status",
        "gaps",
        "rejected",
        "damage",
    ]);
    for f in &report.files {
        let damage = f.scan.as_ref().map_or_else(String::new, |s| {
            let mut parts: Vec<String> = s
                .issue_counts
                .iter()
                .map(|(k, v)| format!("{k}={v}"))
                .collect();
            if let Some(first) = s.issues.first() {
                parts.push(format!("first: {first}"));
            }
            parts.join(" ")
        });
        grid.push([
            f.path.display().to_string(),
            format!("{:.2}", f.size_bytes as f64 / 1e6),
            f.scan
                .as_ref()
                .map_or_else(|| "-".into(), |s| s.messages.to_string()),
            f.transitions.to_string(),
            if f.not_mcap {
                "not an MCAP file (no MCAP magic)".into()
            } else if f.skipped_duplicate {
                "already in table".into()
            } else if f.scan.as_ref().is_some_and(|s| s.truncated) {
                "added (truncated)".into()
            } else {
                "added".into()
            },
            f.assembly
                .as_ref()
                .map_or_else(|| "-".into(), |a| a.gap_count.to_string()),
            f.assembly.as_ref().map_or_else(
                || "-".into(),
                |a| {
                    a.rejected
                        .iter()
                        .map(|(k, v)| format!("{k}={v}"))
                        .collect::<Vec<_>>()
                        .join(" ")
                },
            ),
            damage,
        ]);
    }
    println!("{}", grid.render());
    let c = &report.table.counts;
    let mut t = Summary::new("replay table");
    t.row("transitions added", report.transitions_added)
        .row("transitions", c.transitions)
        .row("human transitions", c.human_transitions)
        .row("recordings", c.recordings)
        .float("seconds", report.elapsed_s);
    println!("{}", t.render());
    Ok(())
}
