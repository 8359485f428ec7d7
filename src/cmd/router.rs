//! `hdsac router`: a zenoh router in this binary (what `zenohd` is, without its plugins), so
//! sessions and vehicles on several hosts meet without a separate install.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Args;
use hdsac_online::net;

/// Routes an hdsac network between hosts.
#[derive(Debug, Args)]
pub struct RouterArgs {
    /// Endpoints to listen on (e.g. `tcp/0.0.0.0:7447`, or `tls/0.0.0.0:7447` with the TLS
    /// flags); repeat for several. Sessions and vehicles give it as `--connect`.
    #[arg(long, required = true)]
    pub listen: Vec<String>,
    /// Other routers to connect to (a mesh of routers); repeat for several.
    #[arg(long)]
    pub connect: Vec<String>,
    /// Stop after this many seconds (default: until Ctrl-C or SIGTERM).
    #[arg(long, value_parser = crate::cmd::parse_seconds)]
    pub duration: Option<f64>,
    #[command(flatten)]
    pub security: crate::cmd::record::NetSecurityArgs,
}

/// `hdsac router`.
///
/// # Errors
/// Invalid endpoints or TLS/ACL files, a port already taken, the Ctrl-C handler.
pub fn run(args: &RouterArgs) -> Result<()> {
    let net_config = net::with_free_ports(&args.security.net(&args.listen, &args.connect));
    let session = net::open_router(&net_config).context("opening the zenoh router")?;
    // One line a script can wait for, with the ports that `:0` was given.
    println!("router listening on {}", net_config.listen.join(", "));
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed))
        .context("installing the Ctrl-C handler")?;
    let started = Instant::now();
    let limit = args.duration.map(Duration::from_secs_f64);
    while !stop.load(Ordering::Relaxed) && limit.is_none_or(|l| started.elapsed() < l) {
        std::thread::sleep(Duration::from_millis(100));
    }
    net::close(session);
    Ok(())
}
