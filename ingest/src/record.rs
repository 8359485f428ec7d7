//! Recording every message to MCAP.
//!
//! Chunks are small (a few hundred messages or about a second of log time) and written whole
//! (`disable_seeking`: no header patched afterwards), so a recorder killed at any instant
//! leaves a file whose complete chunks [`crate::mcap_read`] recovers without a summary.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use hdsac_schemas::{
    MESSAGE_ENCODING_PROTOBUF, NamedMessage, SCHEMA_ENCODING_PROTOBUF, Topic, VehicleId,
};

/// When to close a chunk.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RecorderOptions {
    /// Close the chunk after this many messages.
    pub chunk_messages: usize,
    /// Close the chunk once its messages span this much log time.
    pub chunk_interval_ns: u64,
    /// Close the chunk at this many uncompressed bytes (mcap's own limit).
    pub chunk_bytes: u64,
    pub zstd_level: u32,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        Self {
            chunk_messages: 512,
            chunk_interval_ns: 1_000_000_000,
            chunk_bytes: 1 << 20,
            zstd_level: 3,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// A recording is never overwritten: the caller removes the old file first when asked to.
    #[error("{path} exists: a recording is never overwritten")]
    Exists { path: String },
    #[error("cannot create recording {path}: {source}")]
    Create {
        path: String,
        source: std::io::Error,
    },
    #[error("mcap write failed on topic {topic:?}: {source}")]
    Mcap {
        topic: String,
        source: mcap::McapError,
    },
    #[error("too many channels in one recording (at most {max})")]
    TooManyChannels { max: usize },
}

/// Writes hdsac (and foxglove) messages to an MCAP file, one channel per topic, schemas and
/// channels registered the first time a topic is written.
pub struct Recorder<W: Write + Seek> {
    writer: mcap::Writer<W>,
    options: RecorderOptions,
    schemas: HashMap<String, u16>,
    channels: HashMap<String, u16>,
    /// Per channel MCAP sequence number.
    sequences: HashMap<u16, u32>,
    in_chunk: usize,
    chunk_first_log_time: Option<u64>,
    messages: u64,
}

impl<W: Write + Seek> std::fmt::Debug for Recorder<W> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("options", &self.options)
            .field("channels", &self.channels.len())
            .field("messages", &self.messages)
            .finish_non_exhaustive()
    }
}

impl Recorder<BufWriter<File>> {
    /// Creates a new recording file; one that exists is refused, never truncated (checked by
    /// the create itself, so two recorders cannot both take one path).
    ///
    /// # Errors
    /// [`RecordError::Exists`], [`RecordError::Create`], or [`RecordError::Mcap`] when the
    /// header cannot be written.
    pub fn create(path: &Path, options: RecorderOptions) -> Result<Self, RecordError> {
        let file = File::options()
            .write(true)
            .create_new(true)
            .open(path)
            .map_err(|source| {
                let path = path.display().to_string();
                if source.kind() == std::io::ErrorKind::AlreadyExists {
                    RecordError::Exists { path }
                } else {
                    RecordError::Create { path, source }
                }
            })?;
        Self::new(BufWriter::with_capacity(1 << 16, file), options)
    }
}

impl<W: Write + Seek> Recorder<W> {
    /// # Errors
    /// [`RecordError::Mcap`] when the header cannot be written.
    pub fn new(w: W, options: RecorderOptions) -> Result<Self, RecordError> {
        let writer = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("hdsac-ingest ", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(options.zstd_level)
            .chunk_size(Some(options.chunk_bytes))
            .disable_seeking(true)
            .create(w)
            .map_err(|source| RecordError::Mcap {
                topic: String::new(),
                source,
            })?;
        Ok(Self {
            writer,
            options,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            sequences: HashMap::new(),
            in_chunk: 0,
            chunk_first_log_time: None,
            messages: 0,
        })
    }

    /// Messages written so far.
    #[must_use]
    pub fn messages(&self) -> u64 {
        self.messages
    }

    fn channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        descriptor_set: &[u8],
    ) -> Result<u16, RecordError> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let mcap_err = |source| RecordError::Mcap {
            topic: topic.to_owned(),
            source,
        };
        let schema_id = match self.schemas.get(schema_name) {
            Some(&id) => id,
            None => {
                let id = self
                    .writer
                    .add_schema(schema_name, SCHEMA_ENCODING_PROTOBUF, descriptor_set)
                    .map_err(mcap_err)?;
                self.schemas.insert(schema_name.to_owned(), id);
                id
            }
        };
        if self.channels.len() >= usize::from(u16::MAX) - 1 {
            return Err(RecordError::TooManyChannels {
                max: usize::from(u16::MAX) - 1,
            });
        }
        let id = self
            .writer
            .add_channel(
                schema_id,
                topic,
                MESSAGE_ENCODING_PROTOBUF,
                &std::collections::BTreeMap::new(),
            )
            .map_err(mcap_err)?;
        self.channels.insert(topic.to_owned(), id);
        Ok(id)
    }

    /// Writes already encoded protobuf bytes of message `schema_name` (defined in
    /// `descriptor_set`) on `topic`: what a live recorder does with a zenoh sample (key
    /// expression as topic, the encoding's schema as name).
    ///
    /// # Errors
    /// [`RecordError::Mcap`] on a write failure.
    pub fn write_encoded(
        &mut self,
        topic: &str,
        schema_name: &str,
        descriptor_set: &[u8],
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<(), RecordError> {
        let channel_id = self.channel(topic, schema_name, descriptor_set)?;
        let sequence = self.sequences.entry(channel_id).or_insert(0);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: *sequence,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        *sequence = sequence.wrapping_add(1);
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|source| RecordError::Mcap {
                topic: topic.to_owned(),
                source,
            })?;
        self.messages += 1;
        self.in_chunk += 1;
        let first = *self.chunk_first_log_time.get_or_insert(log_time_ns);
        if self.in_chunk >= self.options.chunk_messages
            || log_time_ns.saturating_sub(first) >= self.options.chunk_interval_ns
        {
            self.flush_chunk()?;
        }
        Ok(())
    }

    /// Encodes and writes `msg` on `topic`.
    ///
    /// # Errors
    /// [`RecordError::Mcap`] on a write failure.
    pub fn write<M: NamedMessage>(
        &mut self,
        topic: &str,
        log_time_ns: u64,
        msg: &M,
    ) -> Result<(), RecordError> {
        let data = msg.encode_to_vec();
        self.write_encoded(topic, M::FULL_NAME, M::DESCRIPTOR_SET, log_time_ns, &data)
    }

    /// Writes `msg` on the vehicle's topic (`hdsac/v1/<vehicle>/<topic>`).
    ///
    /// # Errors
    /// [`RecordError::Mcap`] on a write failure.
    pub fn write_vehicle<M: NamedMessage>(
        &mut self,
        vehicle: &VehicleId,
        topic: Topic,
        log_time_ns: u64,
        msg: &M,
    ) -> Result<(), RecordError> {
        self.write(&topic.mcap_topic(vehicle), log_time_ns, msg)
    }

    /// Closes the current chunk and flushes it to the underlying writer.
    ///
    /// # Errors
    /// [`RecordError::Mcap`] on a write failure.
    pub fn flush_chunk(&mut self) -> Result<(), RecordError> {
        self.in_chunk = 0;
        self.chunk_first_log_time = None;
        self.writer.flush().map_err(|source| RecordError::Mcap {
            topic: String::new(),
            source,
        })
    }

    /// Writes the last chunk, the summary and the footer; returns the underlying writer.
    ///
    /// # Errors
    /// [`RecordError::Mcap`] on a write failure.
    pub fn finish(mut self) -> Result<W, RecordError> {
        let err = |source| RecordError::Mcap {
            topic: String::new(),
            source,
        };
        self.writer.finish().map_err(err)?;
        let mut w = self.writer.into_inner();
        w.flush().map_err(|e| err(mcap::McapError::Io(e)))?;
        Ok(w)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{SynthConfig, expected_stats, record_to_vec};
    use hdsac_schemas::{HDSAC_V1_DESCRIPTOR_SET, names};

    fn small() -> SynthConfig {
        SynthConfig {
            vehicles: 2,
            episodes_per_vehicle: 2,
            steps_per_episode: 30,
            obs_dim: 16,
            ..SynthConfig::default()
        }
    }

    #[test]
    fn standard_mcap_reader_sees_protobuf_schemas_and_zstd_chunks() {
        let opts = RecorderOptions {
            chunk_messages: 50,
            ..RecorderOptions::default()
        };
        let bytes = record_to_vec(small(), opts).unwrap();
        let mut n = 0u64;
        let mut step_schema = None;
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            n += 1;
            assert_eq!(m.channel.message_encoding, MESSAGE_ENCODING_PROTOBUF);
            let s = m.channel.schema.clone().unwrap();
            assert_eq!(s.encoding, SCHEMA_ENCODING_PROTOBUF);
            if s.name == names::STEP_REPORT {
                step_schema = Some(s.data.to_vec());
            }
        }
        assert_eq!(n, expected_stats(&small()).messages);
        // The schema data is the embedded FileDescriptorSet itself.
        assert_eq!(step_schema.as_deref(), Some(HDSAC_V1_DESCRIPTOR_SET));
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        assert!(summary.chunk_indexes.len() > 3, "small chunks expected");
        assert!(
            summary
                .chunk_indexes
                .iter()
                .all(|c| c.compression == "zstd")
        );
    }

    #[test]
    fn an_existing_file_is_refused_and_left_as_it_was() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("drive.mcap");
        std::fs::write(&path, b"an earlier drive").unwrap();
        let e = Recorder::create(&path, RecorderOptions::default()).unwrap_err();
        assert!(matches!(e, RecordError::Exists { .. }), "{e}");
        assert_eq!(std::fs::read(&path).unwrap(), b"an earlier drive");
        let fresh = dir.path().join("new.mcap");
        Recorder::create(&fresh, RecorderOptions::default())
            .unwrap()
            .finish()
            .unwrap();
        assert!(std::fs::metadata(&fresh).unwrap().len() > 0);
    }

    #[test]
    fn chunk_closes_after_the_configured_message_count() {
        let mut rec = Recorder::new(
            std::io::Cursor::new(Vec::new()),
            RecorderOptions {
                chunk_messages: 10,
                ..RecorderOptions::default()
            },
        )
        .unwrap();
        let hb = hdsac_schemas::v1::Heartbeat::default();
        for t in 0..35 {
            rec.write("hdsac/v1/a/heartbeat", t, &hb).unwrap();
        }
        assert_eq!(rec.messages(), 35);
        let bytes = rec.finish().unwrap().into_inner();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        assert_eq!(summary.chunk_indexes.len(), 4);
    }
}
