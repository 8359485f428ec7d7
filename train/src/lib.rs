//! H-DSAC and its baselines, networks, optimisers and checkpoints.
//!
//! This crate is filled in by its own issue; it holds only its documentation until then.
