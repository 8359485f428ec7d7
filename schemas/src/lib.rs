//! Protobuf messages, zenoh keys, MCAP topics and the replay-table Arrow schema of hdsac.
//!
//! This crate is filled in by its own issue; it holds only its documentation until then.
