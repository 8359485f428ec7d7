//! Replay tables on disk (Parquet) and in-memory human/novice replay buffers.

pub mod buffer;
pub mod transitions;

pub use buffer::{
    Batch, BatchSplit, BufferError, ReplayBuffer, ReplayBuffers, Sampler, SamplerState,
    TransitionRef,
};
pub use transitions::{ColumnsError, Dims, TransitionColumns};
