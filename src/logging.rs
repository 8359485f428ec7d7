//! Logs of every `hdsac` command: `tracing` events (this project's and zenoh's, which logs
//! through `tracing` too) to stderr, filtered by `RUST_LOG`.

use std::io::IsTerminal;

use tracing_subscriber::EnvFilter;

/// What is shown without `RUST_LOG`: warnings and errors of every crate, so a refused TLS
/// handshake or access-control rule is never silent; but for zenoh's peer-routing notice that
/// gossip is off, which every hdsac session says at start (hdsac turns gossip off on purpose:
/// a session discovers nothing it was not told).
pub const DEFAULT_FILTER: &str = "warn,zenoh::net::routing::hat::peer=error";

/// Installs the stderr logger once (later calls, e.g. from tests, do nothing). A `RUST_LOG`
/// that does not parse falls back to [`DEFAULT_FILTER`] with a warning saying so.
pub fn init() {
    let (filter, bad) = match std::env::var("RUST_LOG") {
        Ok(s) if !s.trim().is_empty() => match EnvFilter::try_new(&s) {
            Ok(f) => (f, None),
            Err(e) => (EnvFilter::new(DEFAULT_FILTER), Some(format!("{s:?}: {e}"))),
        },
        _ => (EnvFilter::new(DEFAULT_FILTER), None),
    };
    let installed = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_target(true)
        .try_init()
        .is_ok();
    if let (true, Some(bad)) = (installed, bad) {
        tracing::warn!("RUST_LOG {bad}; logging with {DEFAULT_FILTER:?}");
    }
}
