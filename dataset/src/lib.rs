//! Replay tables on disk (Parquet) and in-memory human/novice replay buffers.

pub mod transitions;

pub use transitions::{ColumnsError, Dims, TransitionColumns};
