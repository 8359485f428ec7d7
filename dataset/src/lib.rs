//! Replay tables on disk (Parquet) and in-memory human/novice replay buffers.
//!
//! This crate is filled in by its own issue; it holds only its documentation until then.
