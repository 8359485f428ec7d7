//! `hdsac record`: record whatever crosses a zenoh network under some keys to MCAP, with the
//! same recorder node a live session runs.

use std::path::PathBuf;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Args;
use hdsac_online::config::{NetConfig, TlsConfig};
use hdsac_online::net;
use hdsac_online::recorder::RecorderHandle;

use crate::report::Summary;

/// Records a zenoh network to MCAP until Ctrl-C (or `--duration`).
#[derive(Debug, Args)]
pub struct RecordArgs {
    /// Zenoh endpoints of peers or routers to connect to (e.g. `tcp/10.0.0.5:7447`, or
    /// `tls/HOST:7447` with --tls-*); repeat for several.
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
    /// Replace --output when it exists (refused otherwise: a recording is never overwritten
    /// silently).
    #[arg(long)]
    pub force: bool,
    /// Stop after this many seconds instead of waiting for Ctrl-C.
    #[arg(long, value_parser = crate::cmd::parse_seconds)]
    pub duration: Option<f64>,
    /// Print the summary as one JSON object.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub security: NetSecurityArgs,
}

/// Mutual TLS and access control of a process's zenoh session, as flags (the session file's
/// `[net.tls]` and `[net] acl`; `docs/SECURITY.md`).
#[derive(Debug, Clone, Default, Args)]
pub struct NetSecurityArgs {
    /// TLS: certificate (PEM) of the network's CA; with --tls-cert and --tls-key every
    /// endpoint must be `tls/HOST:PORT`, and only peers with a certificate of this CA connect.
    #[arg(long, value_name = "PEM", requires_all = ["tls_cert", "tls_key"])]
    pub tls_ca: Option<PathBuf>,
    /// TLS: this process's certificate (PEM); its common name is its identity (`recorder`).
    #[arg(long, value_name = "PEM", requires = "tls_ca")]
    pub tls_cert: Option<PathBuf>,
    /// TLS: the private key (PEM) of --tls-cert.
    #[arg(long, value_name = "PEM", requires = "tls_ca")]
    pub tls_key: Option<PathBuf>,
    /// TLS: accept a listener's certificate of the CA without checking it names the host
    /// connected to.
    #[arg(long, requires = "tls_ca")]
    pub tls_no_verify_name: bool,
    /// zenoh access-control file (JSON5, e.g. `docs/examples/acl.json5`); turns access
    /// control on.
    #[arg(long, value_name = "JSON5")]
    pub acl: Option<PathBuf>,
}

impl NetSecurityArgs {
    /// The session's network: `listen` and `connect` with these TLS and access-control
    /// settings.
    #[must_use]
    pub fn net(&self, listen: &[String], connect: &[String]) -> NetConfig {
        let tls = match (&self.tls_ca, &self.tls_cert, &self.tls_key) {
            (Some(ca), Some(cert), Some(key)) => Some(TlsConfig {
                ca: ca.clone(),
                cert: cert.clone(),
                key: key.clone(),
                verify_name: !self.tls_no_verify_name,
            }),
            // clap requires all three together.
            _ => None,
        };
        NetConfig {
            listen: listen.to_vec(),
            connect: connect.to_vec(),
            acl: self.acl.clone(),
            tls,
        }
    }
}

/// `hdsac record`.
///
/// # Errors
/// Invalid endpoints, an unwritable output, a failing write.
pub fn run(args: &RecordArgs) -> Result<()> {
    if args.connect.is_empty() && args.listen.is_empty() {
        anyhow::bail!("nothing to record from: give --connect ENDPOINT and/or --listen ENDPOINT");
    }
    crate::cmd::claim_recording(&args.output, args.force)?;
    let session = net::open(&args.security.net(&args.listen, &args.connect))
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
