//! The `hdsac` application: command implementations behind the `hdsac` binary, kept in a
//! library so end-to-end tests can drive them without a subprocess where that is simpler.

pub mod cmd;
pub mod drawing;
pub mod episodes;
pub mod experiment;
pub mod logging;
pub mod metrics;
pub mod online_figures;
pub mod plot;
pub mod render;
pub mod report;
pub mod sim_record;
