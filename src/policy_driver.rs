//! A learned policy as a simulator driver: lives in the online crate
//! ([`hdsac_online::policy_driver`]), next to the evaluations that use it; re-exported here for
//! the commands.

pub use hdsac_online::policy_driver::{PolicyDriver, PolicyDriverError};
