//! Native MetaDrive-compatible driving simulator and a privileged expert driver.
//!
//! The simulator speaks the language of MetaDrive's `SafeMetaDriveEnv`: the same 259-value
//! lidar-state observation, the same `[steering, throttle_brake]` action, and the same reward,
//! cost and termination rules, on seeded procedural maps built from MetaDrive's blocks.

pub mod geom;
pub mod map;
pub mod takeover;
