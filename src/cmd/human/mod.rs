//! `hdsac human`: a human station. Reads a wheel with pedals or a gamepad (gilrs) or the
//! keyboard (crossterm), maps it with `hdsac_online::human_map` and publishes `HumanInput` on
//! the vehicle's human key at a fixed rate; the vehicle (with `human.source = "input"`) decides
//! the takeover from it.

#[cfg(feature = "gamepad")]
mod gamepad;
#[cfg(not(feature = "gamepad"))]
mod gamepad {
    //! Without the `gamepad` feature: every wheel/gamepad entry point says how to get one.
    use anyhow::Result;

    fn missing<T>() -> Result<T> {
        anyhow::bail!(
            "this hdsac was built without wheel/gamepad support: rebuild with \
             `cargo build --release --features gamepad` (needs libudev-dev and pkg-config); \
             `--device keyboard` works in every build"
        )
    }
    pub(super) fn available() -> Result<()> {
        missing()
    }
    pub(super) fn list() -> Result<()> {
        missing()
    }
    pub(super) fn probe() -> Result<()> {
        missing()
    }
    pub(super) fn run(
        _publisher: &mut hdsac_online::human_node::HumanPublisher,
        _args: &super::HumanArgs,
        _kind: &str,
        _mapping: hdsac_online::human_map::PadMapping,
        _rate_hz: f64,
        _stop: &std::sync::atomic::AtomicBool,
    ) -> Result<hdsac_online::human_node::HumanNodeReport> {
        missing()
    }
}
mod keyboard;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use hdsac_online::human_map::{HumanDeviceConfig, HumanSample};
use hdsac_online::human_node::{DevicePoll, HumanNodeReport, HumanPublisher, run_human_node};
use hdsac_online::net;
use hdsac_schemas::VehicleId;

/// The input device.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum Device {
    /// Arrows/WASD steer and drive, Space held takes over (q, Esc or Ctrl-C quits).
    #[default]
    Keyboard,
    /// A wheel with pedals (`[wheel]` of the config; defaults: Logitech G29).
    Wheel,
    /// A gamepad (`[gamepad]` of the config: left stick, triggers, shoulder buttons).
    Gamepad,
}

/// Publishes a real human's input (wheel, gamepad or keyboard) to a vehicle.
#[derive(Debug, Args)]
pub struct HumanArgs {
    /// The vehicle to drive: its HumanInput key is `hdsac/v1/<ID>/human`.
    #[arg(long, default_value = "sim-0")]
    pub vehicle_id: VehicleId,
    /// Zenoh endpoints of the vehicle's session or a router (e.g. `tcp/127.0.0.1:7447`);
    /// repeat for several.
    #[arg(long)]
    pub connect: Vec<String>,
    /// Endpoints to listen on so that the vehicle's session can connect here instead.
    #[arg(long)]
    pub listen: Vec<String>,
    /// The input device.
    #[arg(long, value_enum, default_value_t = Device::Keyboard)]
    pub device: Device,
    /// TOML mapping file: only what differs from the defaults (`--print-config` shows them
    /// all): `rate_hz`, and `[wheel]`, `[gamepad]` (axes, buttons, inversions, dead zones,
    /// gains, engage/release thresholds), `[keyboard]`.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Messages per second (overrides the config's `rate_hz`, default 50).
    #[arg(long)]
    pub rate: Option<f64>,
    /// Stop after this many seconds (default: until quit or Ctrl-C).
    #[arg(long, value_parser = crate::cmd::parse_seconds)]
    pub duration: Option<f64>,
    /// Print the connected wheels/gamepads and exit.
    #[arg(long)]
    pub list: bool,
    /// Print every wheel/gamepad event with the source names a mapping can use (`code:N`
    /// and gilrs names), without publishing; Ctrl-C stops.
    #[arg(long)]
    pub probe: bool,
    /// Print the effective mapping (defaults + --config) as TOML and exit.
    #[arg(long)]
    pub print_config: bool,
    /// No status line.
    #[arg(long)]
    pub quiet: bool,
    #[command(flatten)]
    pub security: crate::cmd::record::NetSecurityArgs,
}

/// The defaults with the file's values laid over them.
///
/// # Errors
/// An unreadable file, bad TOML, unknown keys or out-of-range values.
pub fn load_config(path: Option<&Path>) -> Result<HumanDeviceConfig> {
    let Some(path) = path else {
        return Ok(HumanDeviceConfig::default());
    };
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let value: serde_json::Value =
        toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    HumanDeviceConfig::with_overrides(value).with_context(|| format!("in {}", path.display()))
}

/// A status line at most this often.
const STATUS_EVERY: Duration = Duration::from_millis(200);

/// `hdsac human`.
///
/// # Errors
/// Invalid config or endpoints, no device, a device or zenoh failure.
pub fn run(args: &HumanArgs) -> Result<()> {
    let mut cfg = load_config(args.config.as_deref())?;
    if let Some(r) = args.rate {
        cfg.rate_hz = r;
        cfg.validate()?;
    }
    if args.print_config {
        print!("{}", toml::to_string_pretty(&cfg)?);
        return Ok(());
    }
    if args.list {
        return gamepad::list();
    }
    if args.probe {
        return gamepad::probe();
    }
    if args.connect.is_empty() && args.listen.is_empty() {
        anyhow::bail!("no vehicle to reach: give --connect ENDPOINT and/or --listen ENDPOINT");
    }
    if args.device != Device::Keyboard {
        // Before any connection: a build without the reader says so at once.
        gamepad::available()?;
    }
    let stop = Arc::new(AtomicBool::new(false));
    // `parse_seconds` already refused NaN, negatives and durations too long to hold.
    if let Some(d) = args.duration {
        let flag = Arc::clone(&stop);
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_secs_f64(d));
            flag.store(true, Ordering::Relaxed);
        });
    }
    let session = net::open(&args.security.net(&args.listen, &args.connect))
        .context("opening the zenoh session")?;
    let kind = match args.device {
        Device::Keyboard => "keyboard",
        Device::Wheel => "wheel",
        Device::Gamepad => "gamepad",
    };
    let mut publisher = HumanPublisher::new(&session, &args.vehicle_id, kind)?;
    let report = match args.device {
        Device::Keyboard => keyboard::run(&mut publisher, args, &cfg, &stop)?,
        Device::Wheel | Device::Gamepad => {
            let flag = Arc::clone(&stop);
            ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed))
                .context("installing the Ctrl-C handler")?;
            let mapping = if args.device == Device::Wheel {
                cfg.wheel.clone()
            } else {
                cfg.gamepad.clone()
            };
            gamepad::run(&mut publisher, args, kind, mapping, cfg.rate_hz, &stop)?
        }
    };
    eprintln!(
        "sent {} HumanInput messages ({} engaged, {} takeovers) in {:.1} s",
        report.messages, report.engaged_messages, report.engagements, report.wall_seconds
    );
    Ok(())
}

/// Publishes with `poll` until it quits or `stop`, with a status line on stderr (rewritten in
/// place with `\r`, which raw mode keeps) unless `quiet`.
fn drive(
    publisher: &mut HumanPublisher,
    rate_hz: f64,
    stop: &AtomicBool,
    poll: &mut dyn FnMut(Duration) -> DevicePoll,
    quiet: bool,
) -> Result<HumanNodeReport> {
    let mut last = Instant::now();
    let mut status = |s: &HumanSample| {
        if quiet || last.elapsed() < STATUS_EVERY {
            return;
        }
        last = Instant::now();
        eprint!(
            "\r{:<9} steer {:+.2}  throttle/brake {:+.2}   ",
            if s.engaged { "ENGAGED" } else { "released" },
            s.action[0],
            s.action[1]
        );
    };
    let report = run_human_node(publisher, rate_hz, stop, poll, &mut status)?;
    if !quiet {
        eprint!("\r\n");
    }
    Ok(report)
}
