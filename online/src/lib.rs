//! Live zenoh nodes: vehicle, actor, learner, recorder, watchdog.
//!
//! This crate is filled in by its own issue; it holds only its documentation until then.
