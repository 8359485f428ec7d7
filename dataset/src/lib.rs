//! Replay tables on disk (Parquet) and in-memory human/novice replay buffers.

pub mod buffer;
pub mod table;
pub mod transitions;

pub use buffer::{
    Batch, BatchSplit, BufferError, ReplayBuffer, ReplayBuffers, Sampler, SamplerState,
    TransitionRef,
};
pub use table::{
    AppendOutcome, NewRecording, RecordingProvenance, TableError, TableInfo, TableLock, WriteMode,
    append_table, read_info, read_table, write_table, write_table_with,
};
pub use transitions::{ColumnsError, Dims, TransitionColumns, TransitionRow};
