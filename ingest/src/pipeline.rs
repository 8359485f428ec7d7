//! Scan, decode and assemble one recording: [`read_stream`] hands the rows over as they are
//! completed (a recording of any size), [`read_recording`] collects them (one in memory).

use std::collections::BTreeMap;
use std::sync::Arc;

use hdsac_dataset::TransitionColumns;
use hdsac_schemas::{MESSAGE_ENCODING_PROTOBUF, Topic, VehicleId, limits};

use crate::assemble::{Assembler, AssemblerConfig, AssemblyReport};
use crate::decode::{DecodeError, Decoder, DecoderRegistry, is_known_unused};
use crate::mcap_read::{ReadAt, ReadLimits, ScanReport, scan};
use crate::ros2_bag::{Ros2Bag, Ros2BagConfig, Ros2BagReport, TopicUse, is_ros2_channel};

/// What decoding skipped.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct DecodeReport {
    /// Messages handed to a decoder.
    pub decoded: u64,
    /// Messages on channels whose schema we record but do not learn from (actions, human
    /// input, policy updates, scene).
    pub ignored: u64,
    /// Messages whose schema no decoder knows, by "encoding:name".
    pub unknown_schema: BTreeMap<String, u64>,
    /// Messages that failed to decode, by schema, with the first few file offsets (those that
    /// decode but break the wire's limits are the assembler's `refused`).
    pub malformed: BTreeMap<String, u64>,
    pub malformed_offsets: Vec<u64>,
}

impl DecodeReport {
    /// Counts a message of `schema` at file offset `offset` that failed to decode.
    pub(crate) fn malformed_at(&mut self, schema: &str, offset: u64) {
        match self.malformed.get_mut(schema) {
            Some(n) => *n += 1,
            None => {
                self.malformed.insert(schema.to_owned(), 1);
            }
        }
        if self.malformed_offsets.len() < MAX_LISTED_OFFSETS {
            self.malformed_offsets.push(offset);
        }
    }
}

/// Everything read from one recording.
#[derive(Clone, Debug, PartialEq)]
pub struct RecordingRead {
    pub columns: TransitionColumns,
    pub scan: ScanReport,
    pub decode: DecodeReport,
    pub assembly: AssemblyReport,
    /// Log time span of the messages read (ns), if any.
    pub log_time_span: Option<(u64, u64)>,
    /// A ROS 2 bag's topics and drive ([`crate::ros2_bag`]), if the file has ROS 2 channels.
    pub ros2: Option<Ros2BagReport>,
}

/// Everything read from one recording but its rows, which [`read_stream`] handed over.
#[derive(Clone, Debug, PartialEq)]
pub struct StreamRead {
    pub scan: ScanReport,
    pub decode: DecodeReport,
    pub assembly: AssemblyReport,
    /// Log time span of the messages read (ns), if any.
    pub log_time_span: Option<(u64, u64)>,
    /// Rows handed over.
    pub transitions: u64,
    /// A ROS 2 bag's topics and drive ([`crate::ros2_bag`]), if the file has ROS 2 channels.
    pub ros2: Option<Ros2BagReport>,
}

/// Rows [`read_stream`] hands over at a time when streaming. Small on purpose: a batch's
/// vectors (about 1 MB each at 259-float observations) are then reused by the allocator from
/// batch to batch, where 8192-row batches were mapped and faulted in afresh each time (decode
/// 0.42 s against 0.77 s of CPU per 100k transitions, `docs/experiments/ingest-throughput.md`).
pub const STREAM_BATCH_ROWS: usize = 1024;

const MAX_LISTED_OFFSETS: usize = 100;

/// Reads one recording held in memory. Never panics on bad input: damage shows up in the
/// reports.
#[must_use]
pub fn read_recording(
    bytes: &[u8],
    source: &str,
    registry: &DecoderRegistry,
    config: AssemblerConfig,
    limits: &ReadLimits,
) -> RecordingRead {
    read_recording_with(
        bytes,
        source,
        registry,
        config,
        limits,
        &Ros2BagConfig::default(),
    )
}

/// [`read_recording`] reading a ROS 2 bag with `ros2`.
#[must_use]
pub fn read_recording_with(
    bytes: &[u8],
    source: &str,
    registry: &DecoderRegistry,
    config: AssemblerConfig,
    limits: &ReadLimits,
    ros2: &Ros2BagConfig,
) -> RecordingRead {
    let mut columns = None;
    // One batch: the rows come over once, at the end, as the assembler holds them.
    let read = read_stream_with(
        bytes,
        source,
        registry,
        config,
        limits,
        ros2,
        usize::MAX,
        &mut |c| {
            columns = Some(c);
            None
        },
    );
    RecordingRead {
        columns: columns.unwrap_or_default(),
        scan: read.scan,
        decode: read.decode,
        assembly: read.assembly,
        log_time_span: read.log_time_span,
        ros2: read.ros2,
    }
}

/// Reads one recording from `src` (a file: [`crate::mcap_read::FileSource`]) through the
/// scan's window, handing the completed rows to `on_rows` whenever `batch_rows` of them are
/// ready, and the rest at the end (that last call may have none). `on_rows` may hand back a
/// buffer it is done with (the batch itself, or an earlier one): the next batch is
/// assembled into it, so that a long recording does not allocate batch after batch.
/// Memory holds the scan's window and chunk, the assembler's reordering state and a batch
/// or two, not the recording. Never panics on bad input: damage shows up in the reports.
/// A ROS 2 bag is read with the default [`Ros2BagConfig`] ([`read_stream_with`]).
pub fn read_stream<R: ReadAt + ?Sized>(
    src: &R,
    source: &str,
    registry: &DecoderRegistry,
    config: AssemblerConfig,
    limits: &ReadLimits,
    batch_rows: usize,
    on_rows: &mut dyn FnMut(TransitionColumns) -> Option<TransitionColumns>,
) -> StreamRead {
    read_stream_with(
        src,
        source,
        registry,
        config,
        limits,
        &Ros2BagConfig::default(),
        batch_rows,
        on_rows,
    )
}

/// [`read_stream`] reading the ROS 2 channels of a file (a ROS 2 bag) with `ros2`: their
/// messages drive [`crate::ros2_bag`], whose hdsac messages join the same assembler.
#[allow(clippy::too_many_arguments)] // read_stream's, and the bag's settings
pub fn read_stream_with<R: ReadAt + ?Sized>(
    src: &R,
    source: &str,
    registry: &DecoderRegistry,
    config: AssemblerConfig,
    limits: &ReadLimits,
    ros2: &Ros2BagConfig,
    batch_rows: usize,
    on_rows: &mut dyn FnMut(TransitionColumns) -> Option<TransitionColumns>,
) -> StreamRead {
    let mut assembler = Assembler::new(config, source);
    // Made at the first ROS 2 channel: a file of hdsac channels reports none.
    let mut bag: Option<Ros2Bag> = None;
    let mut transitions = 0u64;
    let mut spare: Option<TransitionColumns> = None;
    let mut decode = DecodeReport::default();
    // Decoder per channel id, resolved on first sight: the hash lookup by strings happens
    // once per channel, not once per message.
    let mut routes: Vec<Option<Route>> = Vec::new();
    let mut span: Option<(u64, u64)> = None;
    let scan_report = scan(src, limits, |m| {
        span = Some(match span {
            None => (m.log_time, m.log_time),
            Some((a, b)) => (a.min(m.log_time), b.max(m.log_time)),
        });
        let idx = usize::from(m.channel.id);
        if routes.len() <= idx {
            routes.resize(idx + 1, None);
        }
        let route = routes[idx].get_or_insert_with(|| {
            if is_ros2_channel(m.channel) {
                let (used, key) = bag
                    .get_or_insert_with(|| Ros2Bag::new(ros2, source))
                    .channel_use(m.channel);
                Route::Ros2(used, key)
            } else {
                Route::of(registry, m.channel)
            }
        });
        match route {
            Route::Decode(decoder, key_vehicle) => match decoder.decode(m.data) {
                // Streams are assembled by the header's vehicle: one naming another vehicle
                // than its channel's topic would write into that vehicle's stream.
                Ok(msg)
                    if let Some(v) = key_vehicle
                        && let Err(error) =
                            limits::check_header_vehicle(msg.header(), v.as_str()) =>
                {
                    assembler.refuse(v.as_str(), &error);
                }
                Ok(msg) => {
                    decode.decoded += 1;
                    assembler.push(msg);
                }
                Err(DecodeError::Refused { error, .. }) => {
                    // Counted for the channel's vehicle: a header's id is the peer's to forge.
                    let vehicle = Topic::parse(&m.channel.topic).map(|(v, _)| v);
                    assembler.refuse(vehicle.as_ref().map_or("", VehicleId::as_str), &error);
                }
                Err(DecodeError::Malformed { .. }) => {
                    let schema = m.channel.schema.as_ref().map_or("", |s| s.name.as_str());
                    decode.malformed_at(schema, m.offset);
                }
            },
            Route::Ros2(used, key) => {
                if let Some(b) = bag.as_mut() {
                    b.message(*used, key, &m, &mut assembler, &mut decode);
                }
            }
            Route::Ignore => decode.ignored += 1,
            Route::Unknown(key) => *decode.unknown_schema.entry(key.clone()).or_insert(0) += 1,
        }
        if assembler.pending_rows() >= batch_rows {
            let rows = match spare.take() {
                Some(buffer) => assembler.pop_into(buffer),
                // A report can complete several rows at once: a little room over.
                None => assembler.pop_reserving(batch_rows.saturating_add(16)),
            };
            transitions += rows.len() as u64;
            spare = on_rows(rows);
        }
    });
    // The bag's open episode closes before the assembler releases what it holds.
    let ros2_report = bag.map(|b| b.finish(&mut assembler));
    assembler.finish();
    let rows = assembler.pop();
    transitions += rows.len() as u64;
    drop(on_rows(rows));
    StreamRead {
        scan: scan_report,
        decode,
        assembly: assembler.report().clone(),
        log_time_span: span,
        transitions,
        ros2: ros2_report,
    }
}

#[derive(Clone, Debug)]
enum Route {
    /// A decoder, and the vehicle the channel's topic names (`None`: not an hdsac topic).
    Decode(Arc<dyn Decoder>, Option<VehicleId>),
    /// A ROS 2 channel: how the bag uses it, and its topic's key in the bag's report.
    Ros2(TopicUse, String),
    Ignore,
    Unknown(String),
}

impl Route {
    fn of(registry: &DecoderRegistry, channel: &crate::mcap_read::ChannelInfo) -> Self {
        let Some(schema) = &channel.schema else {
            return Route::Unknown(format!("(no schema):{}", channel.topic));
        };
        if channel.message_encoding != MESSAGE_ENCODING_PROTOBUF
            && schema.encoding == hdsac_schemas::SCHEMA_ENCODING_PROTOBUF
        {
            return Route::Unknown(format!("{}:{}", channel.message_encoding, schema.name));
        }
        match registry.get(&schema.encoding, &schema.name) {
            Some(d) => Route::Decode(d, Topic::parse(&channel.topic).map(|(v, _)| v)),
            None if is_known_unused(&schema.encoding, &schema.name) => Route::Ignore,
            None => Route::Unknown(format!("{}:{}", schema.encoding, schema.name)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::{Recorder, RecorderOptions};
    use crate::synth::{SynthConfig, expected_stats, record_synthetic};
    use hdsac_schemas::{HDSAC_V1_DESCRIPTOR_SET, names};

    #[test]
    fn unknown_schemas_and_malformed_messages_are_counted_not_fatal() {
        let cfg = SynthConfig {
            vehicles: 1,
            episodes_per_vehicle: 2,
            steps_per_episode: 20,
            obs_dim: 6,
            ..SynthConfig::default()
        };
        let mut rec =
            Recorder::new(std::io::Cursor::new(Vec::new()), RecorderOptions::default()).unwrap();
        record_synthetic(&mut rec, cfg).unwrap();
        for t in 0..3 {
            rec.write_encoded("vendor/blob", "vendor.Blob", b"\x00", t, b"opaque")
                .unwrap();
        }
        // Bytes that are not a StepReport, on a StepReport channel.
        rec.write_encoded(
            "hdsac/v1/veh-0/step",
            names::STEP_REPORT,
            HDSAC_V1_DESCRIPTOR_SET,
            99,
            &[0x12, 0xff, 0x01],
        )
        .unwrap();
        let bytes = rec.finish().unwrap().into_inner();
        let r = read_recording(
            &bytes,
            "t.mcap",
            &DecoderRegistry::hdsac(),
            AssemblerConfig::default(),
            &ReadLimits::default(),
        );
        assert_eq!(r.columns.len() as u64, expected_stats(&cfg).transitions);
        assert_eq!(
            r.decode.unknown_schema.get("protobuf:vendor.Blob"),
            Some(&3)
        );
        assert_eq!(r.decode.malformed.get(names::STEP_REPORT), Some(&1));
        assert_eq!(r.decode.malformed_offsets.len(), 1);
        assert!(
            r.decode.ignored > 0,
            "actions, human input and scenes are recorded, not decoded"
        );
    }

    #[test]
    fn streamed_batches_are_the_rows_read_whole() {
        let cfg = SynthConfig {
            vehicles: 3,
            episodes_per_vehicle: 3,
            steps_per_episode: 40,
            obs_dim: 6,
            ..SynthConfig::default()
        };
        let mut rec =
            Recorder::new(std::io::Cursor::new(Vec::new()), RecorderOptions::default()).unwrap();
        record_synthetic(&mut rec, cfg).unwrap();
        let bytes = rec.finish().unwrap().into_inner();
        let args = (
            DecoderRegistry::hdsac(),
            AssemblerConfig::default(),
            ReadLimits::default(),
        );
        let whole = read_recording(&bytes, "t.mcap", &args.0, args.1, &args.2);
        assert_eq!(whole.columns.len() as u64, expected_stats(&cfg).transitions);
        let mut batches = Vec::new();
        let read = read_stream(&bytes, "t.mcap", &args.0, args.1, &args.2, 50, &mut |c| {
            batches.push(c);
            None
        });
        assert!(batches.len() > 3);
        // Handed over once 50 are ready; the last has what finishing the stream released.
        let (_, full) = batches.split_last().unwrap();
        assert!(full.iter().all(|b| b.len() >= 50));
        let mut all = TransitionColumns::new(whole.columns.dims());
        for b in &batches {
            all.extend_from(b).unwrap();
        }
        assert_eq!(all, whole.columns);
        assert_eq!(read.transitions, whole.columns.len() as u64);
        // Each batch handed back to be refilled: the same rows.
        let mut copied = TransitionColumns::new(whole.columns.dims());
        read_stream(&bytes, "t.mcap", &args.0, args.1, &args.2, 50, &mut |c| {
            copied.extend_from(&c).unwrap();
            Some(c)
        });
        assert_eq!(copied, whole.columns);
        assert_eq!(
            (read.scan, read.decode, read.assembly, read.log_time_span),
            (
                whole.scan,
                whole.decode,
                whole.assembly,
                whole.log_time_span
            )
        );
    }

    /// Issue 22's sequence probe through ingest: a recording with a forged report far ahead
    /// (and a forged descriptor) mid-stream keeps every genuine row; both are counted for the
    /// channel's vehicle, not as malformed.
    /// A synthetic session of `cfg` recorded with, after each message, what `forge` makes of
    /// it: (topic, schema name, bytes) of hdsac.v1 messages to write next.
    fn record_forging(
        cfg: SynthConfig,
        mut forge: impl FnMut(&crate::synth::SynthMessage) -> Vec<(String, &'static str, Vec<u8>)>,
    ) -> Vec<u8> {
        let mut rec =
            Recorder::new(std::io::Cursor::new(Vec::new()), RecorderOptions::default()).unwrap();
        for m in crate::synth::synthetic_messages(cfg) {
            rec.write_encoded(
                &m.topic,
                m.schema_name,
                m.descriptor_set,
                m.log_time_ns,
                &m.data,
            )
            .unwrap();
            for (topic, schema, bytes) in forge(&m) {
                rec.write_encoded(
                    &topic,
                    schema,
                    HDSAC_V1_DESCRIPTOR_SET,
                    m.log_time_ns,
                    &bytes,
                )
                .unwrap();
            }
        }
        rec.finish().unwrap().into_inner()
    }

    #[test]
    fn a_recording_with_a_forged_jump_loses_no_rows() {
        use prost::Message;
        let cfg = SynthConfig {
            vehicles: 2,
            episodes_per_vehicle: 2,
            steps_per_episode: 30,
            obs_dim: 6,
            ..SynthConfig::default()
        };
        let mut steps = 0;
        let bytes = record_forging(cfg, |m| {
            if m.topic == "hdsac/v1/veh-0/step" {
                steps += 1;
            }
            if steps != 10 || m.topic != "hdsac/v1/veh-0/step" {
                return Vec::new();
            }
            let mut forged = hdsac_schemas::v1::StepReport::decode(m.data.as_slice()).unwrap();
            if let Some(h) = forged.header.as_mut() {
                h.sequence = 1_000_000_000_000_000;
                h.step += 1;
            }
            forged.reward = 1e30;
            let hb = hdsac_schemas::v1::Heartbeat {
                header: forged.header.clone(),
                role: "vehicle".into(),
                descriptor: Some(hdsac_schemas::v1::StreamDescriptor {
                    obs_dim: 4_000_000_000,
                    action_dim: 2,
                    obs_layout: String::new(),
                }),
                ..Default::default()
            };
            vec![
                (m.topic.clone(), names::STEP_REPORT, forged.encode_to_vec()),
                (
                    "hdsac/v1/veh-0/heartbeat".into(),
                    names::HEARTBEAT,
                    hb.encode_to_vec(),
                ),
            ]
        });
        let r = read_recording(
            &bytes,
            "t.mcap",
            &DecoderRegistry::hdsac(),
            AssemblerConfig::default(),
            &ReadLimits::default(),
        );
        assert_eq!(r.columns.len() as u64, expected_stats(&cfg).transitions);
        assert!(
            r.columns.reward.iter().all(|&x| x < 1e20),
            "the forged row entered"
        );
        let refused = &r.assembly.refused["veh-0"];
        assert_eq!(
            (refused.out_of_window_sequences, refused.invalid_descriptors),
            (1, 1)
        );
        assert!(r.decode.malformed.is_empty(), "{:?}", r.decode);
        assert_eq!(r.assembly.late_or_duplicate, 0);
    }

    #[test]
    fn a_header_naming_another_vehicle_than_its_channel_is_refused() {
        use prost::Message;
        let cfg = SynthConfig {
            vehicles: 2,
            episodes_per_vehicle: 1,
            steps_per_episode: 20,
            obs_dim: 6,
            ..SynthConfig::default()
        };
        // veh-0's channel carries copies of its reports that say they are veh-1's.
        let mut forged_count = 0;
        let bytes = record_forging(cfg, |m| {
            if m.topic != "hdsac/v1/veh-0/step" || forged_count == 5 {
                return Vec::new();
            }
            forged_count += 1;
            let mut forged = hdsac_schemas::v1::StepReport::decode(m.data.as_slice()).unwrap();
            if let Some(h) = forged.header.as_mut() {
                h.vehicle_id = "veh-1".into();
            }
            forged.reward = 1e30;
            vec![(m.topic.clone(), names::STEP_REPORT, forged.encode_to_vec())]
        });
        let r = read_recording(
            &bytes,
            "t.mcap",
            &DecoderRegistry::hdsac(),
            AssemblerConfig::default(),
            &ReadLimits::default(),
        );
        assert_eq!(r.columns.len() as u64, expected_stats(&cfg).transitions);
        assert!(
            r.columns.reward.iter().all(|&x| x < 1e20),
            "a forged row entered"
        );
        assert_eq!(r.assembly.refused["veh-0"].foreign_vehicle_headers, 5);
        assert!(!r.assembly.refused.contains_key("veh-1"));
        assert_eq!(r.assembly.late_or_duplicate, 0);
    }
}
