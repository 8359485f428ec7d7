//! Native MetaDrive-compatible driving simulator and a privileged expert driver.
//!
//! The simulator speaks the language of MetaDrive's `SafeMetaDriveEnv`: the same 259-value
//! lidar-state observation, the same `[steering, throttle_brake]` action, and the same reward,
//! cost and termination rules, on seeded procedural maps built from MetaDrive's blocks.

pub mod config_check;
pub mod env;
pub mod error;
pub mod expert;
pub mod geom;
pub mod lidar;
pub mod map;
mod navigation;
pub mod observation;
pub mod rollout;
pub mod scenario;
pub mod scenario_file;
pub mod takeover;
pub mod traffic;
pub mod vehicle;

pub use env::{EgoView, Env, EnvConfig, MapBuilder, Prediction, Scene, Step, StepInfo};
pub use error::SimError;
pub use expert::{Expert, ExpertAction, ExpertConfig, ExpertDebug};
pub use observation::{OBS_DIM, Observation};
pub use scenario::ScenarioSet;
pub use scenario_file::{LoadReport, ScenarioFile, ScenarioFileError, WorldSnapshot};

/// The hdsac version this crate was built from (the workspace's), which the MetaDrive bridge's
/// extension module reports so that a bridge can refuse a module built from another hdsac.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");
