//! `hdsac record`: record whatever crosses a zenoh network under some keys to MCAP, with the
//! same recorder node a live session runs.

use std::path::PathBuf;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Args;
use hdsac_online::config::NetConfig;
use hdsac_online::net;
use hdsac_online::recorder::RecorderHandle;

use crate::report::Summary;

/// Records a zenoh network to MCAP until Ctrl-C (or `--duration`).
#[derive(Debug, Args)]
pub struct RecordArgs {
    /// Zenoh endpoints of peers or routers to connect to (e.g. `tcp/10.0.0.5:7447`); repeat for
    /// several.
    #[arg(long)]
    pub connect: Vec<String>,
    /// Endpoints to listen on so that vehicles can connect here instead (e.g.
    /// `tcp/0.0.0.0:7447`).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Key expression of what to record; keys that are not hdsac topics are counted, not
    /// recorded (their schema is unknown).
    #[arg(long, default_value = "hdsac/v1/**")]
    pub keys: String,
    /// Output MCAP file (chunked, zstd; a killed recorder keeps every complete chunk).
    #[arg(short = 'o', long = "output")]
    pub output: PathBuf,
    /// Stop after this many seconds instead of waiting for Ctrl-C.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Print the summary as one JSON object.
    #[arg(long)]
    pub json: bool,
}

/// `hdsac record`.
///
/// # Errors
/// Invalid endpoints, an unwritable output, a failing write.
pub fn run(args: &RecordArgs) -> Result<()> {
    if args.connect.is_empty() && args.listen.is_empty() {
        anyhow::bail!("nothing to record from: give --connect ENDPOINT and/or --listen ENDPOINT");
    }
    let session = net::open(&NetConfig {
        listen: args.listen.clone(),
        connect: args.connect.clone(),
    })
    .context("opening the zenoh session")?;
    let recorder = RecorderHandle::spawn_keys(&session, &args.output, &args.keys)
        .with_context(|| format!("recording to {}", args.output.display()))?;
    let (stop_tx, stop_rx) = mpsc::channel();
    ctrlc::set_handler(move || {
        // The receiver may be gone when the recording already ended; nothing left to stop.
        let _ = stop_tx.send(());
    })
    .context("installing the Ctrl-C handler")?;
    eprintln!(
        "recording {} to {} ({})",
        args.keys,
        args.output.display(),
        args.duration
            .map_or("Ctrl-C stops".to_owned(), |d| format!("for {d} s"))
    );
    let started = Instant::now();
    let limit = args
        .duration
        .filter(|d| d.is_finite() && *d >= 0.0)
        .map(Duration::from_secs_f64);
    match limit {
        Some(d) => {
            let _ = stop_rx.recv_timeout(d);
        }
        None => {
            let _ = stop_rx.recv();
        }
    }
    let report = recorder.stop().context("finishing the recording")?;
    let wall = started.elapsed().as_secs_f64();
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "path": report.path,
                "messages": report.messages,
                "foreign": report.foreign,
                "wall_seconds": wall,
            })
        );
        return Ok(());
    }
    let mut s = Summary::new(format!("record {}", args.keys));
    s.row("file", report.path.display())
        .row("messages", report.messages)
        .row("not hdsac topics (skipped)", report.foreign)
        .float("seconds", wall);
    println!("{}", s.render());
    Ok(())
}
