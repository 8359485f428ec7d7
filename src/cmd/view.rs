//! `hdsac view`: the live view for the human (and anyone watching), every hdsac message served
//! to Foxglove over its WebSocket protocol, on the recording's topics and schemas.

use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Args;
use hdsac_online::net;
use hdsac_online::view::{ViewServer, ViewSettings};
use hdsac_schemas::VehicleId;

use crate::report::Summary;

/// Serves a zenoh network live to Foxglove (WebSocket) until Ctrl-C (or `--duration`).
#[derive(Debug, Args)]
pub struct ViewArgs {
    /// Zenoh endpoints of the session or router to watch (e.g. `tcp/127.0.0.1:7447`); repeat
    /// for several.
    #[arg(long)]
    pub connect: Vec<String>,
    /// Endpoints to listen on so that sessions can connect here instead.
    #[arg(long)]
    pub listen: Vec<String>,
    /// Only this vehicle (its channels are advertised at once); default: every vehicle, each
    /// channel advertised with its first message.
    #[arg(long)]
    pub vehicle_id: Option<VehicleId>,
    /// WebSocket port; in Foxglove: Open connection -> Foxglove WebSocket -> ws://HOST:PORT.
    #[arg(long, default_value_t = 8765)]
    pub port: u16,
    /// Interface to serve on (`0.0.0.0` lets other machines connect).
    #[arg(long, default_value = "127.0.0.1")]
    pub host: String,
    /// Stop after this many seconds instead of waiting for Ctrl-C.
    #[arg(long, value_parser = crate::cmd::parse_seconds)]
    pub duration: Option<f64>,
    /// Print the summary as one JSON object.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub security: crate::cmd::record::NetSecurityArgs,
}

/// `hdsac view`.
///
/// # Errors
/// Invalid endpoints, a port in use, a zenoh failure.
pub fn run(args: &ViewArgs) -> Result<()> {
    if args.connect.is_empty() && args.listen.is_empty() {
        anyhow::bail!("nothing to view: give --connect ENDPOINT and/or --listen ENDPOINT");
    }
    let session = net::open(&args.security.net(&args.listen, &args.connect))
        .context("opening the zenoh session")?;
    let view = ViewServer::start(
        &session,
        &ViewSettings {
            host: args.host.clone(),
            port: args.port,
            vehicle: args.vehicle_id.clone(),
        },
    )?;
    let (stop_tx, stop_rx) = mpsc::channel();
    ctrlc::set_handler(move || {
        // The receiver may be gone when the view already ended; nothing left to stop.
        let _ = stop_tx.send(());
    })
    .context("installing the Ctrl-C handler")?;
    eprintln!(
        "live view on ws://{}:{} (Foxglove: Open connection -> Foxglove WebSocket); {}",
        args.host,
        view.port(),
        args.duration
            .map_or("Ctrl-C stops".to_owned(), |d| format!("for {d} s"))
    );
    let started = Instant::now();
    match args
        .duration
        .filter(|d| d.is_finite() && *d >= 0.0)
        .map(Duration::from_secs_f64)
    {
        Some(d) => {
            let _ = stop_rx.recv_timeout(d);
        }
        None => {
            let _ = stop_rx.recv();
        }
    }
    let report = view.stop()?;
    let wall = started.elapsed().as_secs_f64();
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "port": args.port,
                "messages": report.messages,
                "foreign": report.foreign,
                "channels": report.channels,
                "map_resends": report.map_resends,
                "wall_seconds": wall,
            })
        );
        return Ok(());
    }
    let mut s = Summary::new("view");
    s.row("messages served", report.messages)
        .row("channels", report.channels)
        .row("road lines re-sent to late viewers", report.map_resends)
        .row("not hdsac topics (skipped)", report.foreign)
        .float("seconds", wall);
    println!("{}", s.render());
    Ok(())
}
