//! Live zenoh nodes: vehicle, actor, learner, recorder, watchdog, and the session that runs
//! them in one process.
//!
//! Nodes talk only through the `hdsac/v1/<vehicle>/...` keys with protobuf payloads
//! ([`hdsac_schemas`]); in-process state is shared only for start and stop.
//! - [`vehicle`]: native sim + simulated human, the watchdog and the action checks.
//! - [`actor`]: answers observations with the policy, swaps weights on a PolicyUpdate.
//! - [`learner`]: step reports -> the ingest [`hdsac_ingest::Assembler`] -> replay buffers ->
//!   H-DSAC updates -> PolicyUpdate.
//! - [`recorder`]: every message to MCAP.
//! - [`security`]: mutual TLS and access control of a session's `[net]` (`docs/SECURITY.md`).
//! - [`session`]: all of them on one zenoh session.

pub mod actor;
pub mod config;
pub mod convert;
pub mod error;
pub mod learner;
pub mod net;
pub mod recorder;
pub mod security;
pub mod session;
pub mod vehicle;

pub use config::{ClockMode, SessionConfig};
pub use error::OnlineError;
pub use session::{SessionResult, run_session};
