//! MCAP reading, decoder registry and the transition assembler that builds replay tables.
//!
//! This crate is filled in by its own issue; it holds only its documentation until then.
