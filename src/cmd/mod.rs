//! Command implementations behind the `hdsac` binary (argument types and `run` functions), in
//! the library so end-to-end tests can call them too.

pub mod bench;
pub mod bench_fleet;
pub mod bench_ingest;
pub mod conform;
pub mod eval;
pub mod human;
pub mod ingest;
pub mod inspect;
pub mod metadrive;
pub mod online;
pub mod policy;
pub mod record;
pub mod router;
pub mod schemas;
pub mod serve;
pub mod sim;
pub mod train;
pub mod view;

use hdsac_sim::rollout::{Driver, ExpertDriver, RandomDriver, ZeroDriver};

/// Who drives the ego.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum DriverChoice {
    /// The privileged expert (reads the map and true object states), acting with its mean.
    #[default]
    Expert,
    /// Uniform random actions in [-1, 1]^2 (seeded by --seed).
    Random,
    /// Always [0, 0]: the car stays where it spawned.
    Zero,
}

impl DriverChoice {
    /// A fresh driver; `seed` seeds the random driver's action stream.
    #[must_use]
    pub fn build(self, seed: u64) -> Box<dyn Driver> {
        match self {
            Self::Expert => Box::new(ExpertDriver::default()),
            Self::Random => Box::new(RandomDriver::new(seed)),
            Self::Zero => Box::new(ZeroDriver),
        }
    }
}

/// The longest `--duration` any command takes: about 31 years, far inside what a
/// `std::time::Duration` holds (a larger f64 panics there).
pub const MAX_SECONDS: f64 = 1e9;

/// A `--duration` in seconds: finite and within `0..=MAX_SECONDS`, refused at parse time
/// otherwise (NaN would mean "forever", 1e20 a panic).
///
/// # Errors
/// A message naming the allowed range.
pub fn parse_seconds(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .parse()
        .map_err(|_| format!("{s:?} is not a number of seconds"))?;
    if v.is_finite() && (0.0..=MAX_SECONDS).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{s} s is outside 0..={MAX_SECONDS:e} s"))
    }
}
