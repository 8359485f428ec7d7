//! MCAP reading, decoder registry and the transition assembler that builds replay tables.
//!
//! - [`record`]: every message to MCAP, crash-safe chunks.
//! - [`mcap_read`]: a record loop that survives truncation and corruption and reports it.
//! - [`decode`]: decoders keyed by (schema encoding, schema name).
//! - [`assemble`]: messages in, transitions out (shared with the live session).
//! - [`pipeline`]: the three together over one recording.
//! - [`ros2_bag`]: ROS 2 bags (CDR channels) read as the drive they log, into the assembler.
//! - [`ingest`], [`inspect`]: the library side of `hdsac ingest` / `hdsac inspect`.

pub mod assemble;
pub mod bench;
pub mod decode;
pub mod ingest;
pub mod inspect;
pub mod mcap_read;
pub mod pipeline;
pub mod record;
pub mod ros2_bag;
pub mod synth;

pub use assemble::{Assembler, AssemblerConfig, AssemblyReport};
pub use decode::{Decoder, DecoderRegistry, StreamMessage};
pub use ingest::{IngestError, IngestReport, ingest_files, is_unstarted_recording};
pub use inspect::{Summary, inspect_path, inspect_path_with};
pub use mcap_read::{ReadLimits, ScanReport, scan};
pub use pipeline::{RecordingRead, read_recording, read_recording_with};
pub use record::{RecordError, Recorder, RecorderOptions};
pub use ros2_bag::{Ros2BagConfig, Ros2BagReport, Ros2ConfigError, load_ros2_config};
