//! The `hdsac` application: command implementations behind the `hdsac` binary, kept in a
//! library so end-to-end tests can drive them without a subprocess where that is simpler.

pub mod cmd;
pub mod metrics;
pub mod plot;
pub mod policy_driver;
pub mod render;
pub mod report;
