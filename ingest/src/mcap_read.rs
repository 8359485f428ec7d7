//! A robust MCAP record loop: reads what is readable, skips what is damaged, says what it
//! skipped and where.
//!
//! Our own loop rather than mcap's readers because recovery is the point: a file without
//! summary or footer (killed recorder), a truncated tail, a chunk with a bad CRC or a garbled
//! length must cost only the damaged records. Every length is checked against what is left
//! and against [`ReadLimits`] before anything is allocated.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

/// Leading and trailing magic of an MCAP file.
pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

mod op {
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const DATA_END: u8 = 0x0F;
}

/// Opcode byte plus the u64 length.
const RECORD_PREFIX: usize = 9;
/// start, end, uncompressed size, crc, compression length prefix, records length.
const CHUNK_FIXED: usize = 8 + 8 + 8 + 4 + 4 + 8;
const FOOTER_LEN: usize = RECORD_PREFIX + 8 + 8 + 4;

/// Caps that stop a corrupt length from allocating gigabytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ReadLimits {
    /// Largest record (compressed chunk, or message) accepted.
    pub max_record_len: u64,
    /// Largest decompressed chunk accepted.
    pub max_chunk_uncompressed: u64,
}

impl Default for ReadLimits {
    fn default() -> Self {
        Self {
            max_record_len: 256 << 20,
            max_chunk_uncompressed: 256 << 20,
        }
    }
}

/// A schema record.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SchemaInfo {
    pub id: u16,
    pub name: String,
    pub encoding: String,
    pub data: Vec<u8>,
}

/// A channel record with its schema resolved (None: schema id 0 or never seen).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ChannelInfo {
    pub id: u16,
    pub topic: String,
    pub message_encoding: String,
    pub schema: Option<Arc<SchemaInfo>>,
}

/// One message as read, borrowing its bytes.
#[derive(Clone, Copy, Debug)]
pub struct MessageRef<'a> {
    pub channel: &'a ChannelInfo,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: &'a [u8],
    /// File offset of the record holding it (the chunk for chunked messages).
    pub offset: u64,
}

/// What went wrong at one place in a file.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize, thiserror::Error)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ReadIssue {
    #[error("file does not start with the MCAP magic")]
    BadMagic,
    #[error("record at {offset} needs {needed} bytes, {available} left: file truncated")]
    Truncated {
        offset: u64,
        needed: u64,
        available: u64,
    },
    #[error("record 0x{opcode:02x} at {offset} claims {len} bytes, more than the {max} allowed")]
    RecordTooLarge {
        offset: u64,
        opcode: u8,
        len: u64,
        max: u64,
    },
    #[error("chunk at {offset}: CRC {calculated:08x} does not match the saved {saved:08x}")]
    BadChunkCrc {
        offset: u64,
        saved: u32,
        calculated: u32,
    },
    #[error("chunk at {offset}: unsupported compression {compression:?}")]
    UnknownCompression { offset: u64, compression: String },
    #[error("chunk at {offset}: decompression failed: {message}")]
    Decompress { offset: u64, message: String },
    #[error("chunk at {offset}: decompressed to {actual} bytes, header says {declared}")]
    ChunkSizeMismatch {
        offset: u64,
        declared: u64,
        actual: u64,
    },
    #[error("record 0x{opcode:02x} at {offset} is malformed: {what}")]
    Malformed {
        offset: u64,
        opcode: u8,
        what: &'static str,
    },
    #[error("message at {offset} on channel {channel_id}, which was never defined")]
    UnknownChannel { offset: u64, channel_id: u16 },
    #[error("skipped {skipped} unreadable bytes from {offset} to the next chunk")]
    Resynced { offset: u64, skipped: u64 },
    #[error("summary at {offset}: CRC does not match the footer's; summary ignored")]
    BadSummaryCrc { offset: u64 },
}

impl ReadIssue {
    /// Stable name for counting.
    #[must_use]
    pub fn reason(&self) -> &'static str {
        match self {
            ReadIssue::BadMagic => "bad_magic",
            ReadIssue::Truncated { .. } => "truncated",
            ReadIssue::RecordTooLarge { .. } => "record_too_large",
            ReadIssue::BadChunkCrc { .. } => "bad_chunk_crc",
            ReadIssue::UnknownCompression { .. } => "unknown_compression",
            ReadIssue::Decompress { .. } => "decompress",
            ReadIssue::ChunkSizeMismatch { .. } => "chunk_size_mismatch",
            ReadIssue::Malformed { .. } => "malformed",
            ReadIssue::UnknownChannel { .. } => "unknown_channel",
            ReadIssue::Resynced { .. } => "resynced",
            ReadIssue::BadSummaryCrc { .. } => "bad_summary_crc",
        }
    }
}

/// At most this many issues are kept with their offsets; all are counted.
pub const MAX_LISTED_ISSUES: usize = 200;

/// Location and size of one chunk that was read whole.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct ChunkSpan {
    pub offset: u64,
    pub end: u64,
    pub messages: u64,
}

/// What a scan found.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct ScanReport {
    pub bytes: u64,
    pub messages: u64,
    pub chunks_read: u64,
    pub chunks_skipped: u64,
    /// Footer and summary present (the writer finished).
    pub complete: bool,
    /// The file ends early: no footer (a killed writer) or a record cut short.
    pub truncated: bool,
    pub issue_counts: BTreeMap<String, u64>,
    pub issues: Vec<ReadIssue>,
    /// Chunks read whole, in file order.
    #[serde(skip)]
    pub chunks: Vec<ChunkSpan>,
}

impl ScanReport {
    fn issue(&mut self, issue: ReadIssue) {
        *self
            .issue_counts
            .entry(issue.reason().to_owned())
            .or_insert(0) += 1;
        if self.issues.len() < MAX_LISTED_ISSUES {
            self.issues.push(issue);
        }
    }

    /// Count of one issue reason.
    #[must_use]
    pub fn count(&self, reason: &str) -> u64 {
        self.issue_counts.get(reason).copied().unwrap_or(0)
    }
}

/// Little-endian field reader over a record body; every read is bounds checked.
struct Cursor<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Cursor<'a> {
    fn new(buf: &'a [u8]) -> Self {
        Self { buf, pos: 0 }
    }
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let end = self.pos.checked_add(n)?;
        let s = self.buf.get(self.pos..end)?;
        self.pos = end;
        Some(s)
    }
    fn u16(&mut self) -> Option<u16> {
        Some(u16::from_le_bytes(self.take(2)?.try_into().ok()?))
    }
    fn u32(&mut self) -> Option<u32> {
        Some(u32::from_le_bytes(self.take(4)?.try_into().ok()?))
    }
    fn u64(&mut self) -> Option<u64> {
        Some(u64::from_le_bytes(self.take(8)?.try_into().ok()?))
    }
    fn str(&mut self) -> Option<&'a str> {
        let n = usize::try_from(self.u32()?).ok()?;
        std::str::from_utf8(self.take(n)?).ok()
    }
    fn bytes32(&mut self) -> Option<&'a [u8]> {
        let n = usize::try_from(self.u32()?).ok()?;
        self.take(n)
    }
    fn rest(&mut self) -> &'a [u8] {
        let s = self.buf.get(self.pos..).unwrap_or(&[]);
        self.pos = self.buf.len();
        s
    }
}

fn read_u64(bytes: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(
        bytes.get(at..at.checked_add(8)?)?.try_into().ok()?,
    ))
}

fn to_u64(n: usize) -> u64 {
    u64::try_from(n).unwrap_or(u64::MAX)
}

/// Scans a whole MCAP file in memory, calling `on_message` for every readable message in
/// file order.
pub fn scan(
    bytes: &[u8],
    limits: &ReadLimits,
    on_message: impl FnMut(MessageRef<'_>),
) -> ScanReport {
    let mut scanner = Scanner {
        limits: *limits,
        schemas: HashMap::new(),
        channels: HashMap::new(),
        report: ScanReport {
            bytes: to_u64(bytes.len()),
            ..ScanReport::default()
        },
        decompressor: None,
        buf: Vec::new(),
    };
    scanner.run(bytes, on_message);
    let mut report = scanner.report;
    report.truncated = !report.complete || report.count("truncated") > 0;
    report
}

struct Scanner {
    limits: ReadLimits,
    schemas: HashMap<u16, Arc<SchemaInfo>>,
    channels: HashMap<u16, ChannelInfo>,
    report: ScanReport,
    decompressor: Option<zstd::bulk::Decompressor<'static>>,
    buf: Vec<u8>,
}

enum Step {
    Next(usize),
    Stop,
}

impl Scanner {
    fn run(&mut self, bytes: &[u8], mut on_message: impl FnMut(MessageRef<'_>)) {
        // Channels defined only in a finished file's summary still name earlier messages
        // whose own channel record sat in a lost chunk.
        self.read_summary(bytes);
        let mut pos = if bytes.starts_with(MAGIC) {
            MAGIC.len()
        } else {
            self.report.issue(ReadIssue::BadMagic);
            match self.resync(bytes, 0) {
                Some(p) => p,
                None => return,
            }
        };
        while pos < bytes.len() {
            match self.record(bytes, pos, &mut on_message) {
                Step::Next(p) => pos = p,
                Step::Stop => break,
            }
        }
    }

    /// Handles the record at `pos`, returning where the next one starts.
    fn record(
        &mut self,
        bytes: &[u8],
        pos: usize,
        on_message: &mut impl FnMut(MessageRef<'_>),
    ) -> Step {
        let left = bytes.len() - pos;
        let offset = to_u64(pos);
        if left < RECORD_PREFIX {
            // The trailing magic, or a record cut inside its prefix.
            if bytes.get(pos..) != Some(MAGIC.as_slice()) {
                self.report.issue(ReadIssue::Truncated {
                    offset,
                    needed: to_u64(RECORD_PREFIX),
                    available: to_u64(left),
                });
            }
            return Step::Stop;
        }
        let opcode = bytes[pos];
        let len = read_u64(bytes, pos + 1).unwrap_or(u64::MAX);
        let body_start = pos + RECORD_PREFIX;
        let available = to_u64(left - RECORD_PREFIX);
        if len > self.limits.max_record_len || len > available {
            // A length that does not fit is either a cut file or a damaged length; a later
            // intact chunk tells the two apart.
            if let Some(next) = self.resync(bytes, pos + 1) {
                if len > self.limits.max_record_len {
                    self.report.issue(ReadIssue::RecordTooLarge {
                        offset,
                        opcode,
                        len,
                        max: self.limits.max_record_len,
                    });
                }
                return Step::Next(next);
            }
            self.report.issue(ReadIssue::Truncated {
                offset,
                needed: len.saturating_add(to_u64(RECORD_PREFIX)),
                available: to_u64(left),
            });
            return Step::Stop;
        }
        // len <= available < usize::MAX here.
        let end = body_start + usize::try_from(len).unwrap_or(0);
        let body = &bytes[body_start..end];
        match opcode {
            op::FOOTER => return Step::Stop,
            op::SCHEMA if self.schema(body).is_none() => {
                self.malformed(offset, opcode, "schema fields");
            }
            op::CHANNEL if self.channel(body).is_none() => {
                self.malformed(offset, opcode, "channel fields");
            }
            op::MESSAGE if self.message(body, offset, on_message) => {
                self.report.messages += 1;
            }
            op::CHUNK => self.chunk(body, offset, end, on_message),
            op::DATA_END => {
                // Summary records follow; read_summary already took what they offer.
                return Step::Stop;
            }
            _ => {}
        }
        Step::Next(end)
    }

    fn malformed(&mut self, offset: u64, opcode: u8, what: &'static str) {
        self.report.issue(ReadIssue::Malformed {
            offset,
            opcode,
            what,
        });
    }

    /// Finds the next plausible chunk at or after `from`: opcode, length and the chunk's own
    /// inner lengths must agree exactly, which random bytes almost never do.
    fn resync(&mut self, bytes: &[u8], from: usize) -> Option<usize> {
        let mut p = from;
        while p < bytes.len() {
            let rel = bytes[p..].iter().position(|&b| b == op::CHUNK)?;
            let at = p + rel;
            if self.plausible_chunk(bytes, at) {
                self.report.issue(ReadIssue::Resynced {
                    offset: to_u64(from),
                    skipped: to_u64(at - from),
                });
                return Some(at);
            }
            p = at + 1;
        }
        None
    }

    fn plausible_chunk(&self, bytes: &[u8], at: usize) -> bool {
        let Some(len) = read_u64(bytes, at + 1) else {
            return false;
        };
        let body_start = at + RECORD_PREFIX;
        let available = to_u64(bytes.len().saturating_sub(body_start));
        if len > available || len > self.limits.max_record_len || len < to_u64(CHUNK_FIXED) {
            return false;
        }
        let Ok(n) = usize::try_from(len) else {
            return false;
        };
        let mut c = Cursor::new(&bytes[body_start..body_start + n]);
        let fields = (|| {
            let start = c.u64()?;
            let end = c.u64()?;
            let _size = c.u64()?;
            let _crc = c.u32()?;
            let compression = c.str()?;
            let records_len = c.u64()?;
            Some((start, end, compression, records_len))
        })();
        match fields {
            Some((start, end, compression, records_len)) => {
                start <= end
                    && matches!(compression, "" | "zstd" | "lz4")
                    && to_u64(c.pos).checked_add(records_len) == Some(len)
            }
            None => false,
        }
    }

    fn schema(&mut self, body: &[u8]) -> Option<()> {
        let mut c = Cursor::new(body);
        let id = c.u16()?;
        let name = c.str()?.to_owned();
        let encoding = c.str()?.to_owned();
        let data = c.bytes32()?.to_vec();
        if id != 0 {
            self.schemas.entry(id).or_insert_with(|| {
                Arc::new(SchemaInfo {
                    id,
                    name,
                    encoding,
                    data,
                })
            });
        }
        Some(())
    }

    fn channel(&mut self, body: &[u8]) -> Option<()> {
        let mut c = Cursor::new(body);
        let id = c.u16()?;
        let schema_id = c.u16()?;
        let topic = c.str()?.to_owned();
        let message_encoding = c.str()?.to_owned();
        // Metadata map follows; we do not need it.
        let schema = self.schemas.get(&schema_id).cloned();
        let entry = self.channels.entry(id).or_insert_with(|| ChannelInfo {
            id,
            topic,
            message_encoding,
            schema: None,
        });
        // A summary channel read first may lack its schema; fill it in when it appears.
        if entry.schema.is_none() {
            entry.schema = schema;
        }
        Some(())
    }

    /// Returns whether a message was delivered.
    fn message(
        &mut self,
        body: &[u8],
        offset: u64,
        on_message: &mut impl FnMut(MessageRef<'_>),
    ) -> bool {
        let mut c = Cursor::new(body);
        let parsed = (|| Some((c.u16()?, c.u32()?, c.u64()?, c.u64()?)))();
        let Some((channel_id, sequence, log_time, publish_time)) = parsed else {
            self.malformed(offset, op::MESSAGE, "message header");
            return false;
        };
        let data = c.rest();
        match self.channels.get(&channel_id) {
            Some(channel) => {
                on_message(MessageRef {
                    channel,
                    sequence,
                    log_time,
                    publish_time,
                    data,
                    offset,
                });
                true
            }
            None => {
                self.report
                    .issue(ReadIssue::UnknownChannel { offset, channel_id });
                false
            }
        }
    }

    fn chunk(
        &mut self,
        body: &[u8],
        offset: u64,
        end: usize,
        on_message: &mut impl FnMut(MessageRef<'_>),
    ) {
        let mut c = Cursor::new(body);
        let fields = (|| {
            let _start = c.u64()?;
            let _end = c.u64()?;
            let size = c.u64()?;
            let crc = c.u32()?;
            let compression = c.str()?;
            let records_len = usize::try_from(c.u64()?).ok()?;
            let records = c.take(records_len)?;
            Some((size, crc, compression, records))
        })();
        let Some((size, crc, compression, records)) = fields else {
            self.malformed(offset, op::CHUNK, "chunk header");
            self.report.chunks_skipped += 1;
            return;
        };
        if size > self.limits.max_chunk_uncompressed {
            self.report.issue(ReadIssue::RecordTooLarge {
                offset,
                opcode: op::CHUNK,
                len: size,
                max: self.limits.max_chunk_uncompressed,
            });
            self.report.chunks_skipped += 1;
            return;
        }
        let mut buf = std::mem::take(&mut self.buf);
        let ok = self.decompress(compression, records, size, offset, &mut buf);
        if ok {
            let data: &[u8] = if compression.is_empty() {
                records
            } else {
                &buf
            };
            let calculated = if crc == 0 { 0 } else { crc32fast::hash(data) };
            if crc != 0 && calculated != crc {
                self.report.issue(ReadIssue::BadChunkCrc {
                    offset,
                    saved: crc,
                    calculated,
                });
                self.report.chunks_skipped += 1;
            } else {
                let delivered = self.chunk_records(data, offset, on_message);
                self.report.messages += delivered;
                self.report.chunks_read += 1;
                self.report.chunks.push(ChunkSpan {
                    offset,
                    end: to_u64(end),
                    messages: delivered,
                });
            }
        } else {
            self.report.chunks_skipped += 1;
        }
        self.buf = buf;
    }

    fn decompress(
        &mut self,
        compression: &str,
        records: &[u8],
        size: u64,
        offset: u64,
        buf: &mut Vec<u8>,
    ) -> bool {
        let declared = size;
        let actual = match compression {
            "" => to_u64(records.len()),
            "zstd" => {
                buf.clear();
                // size was checked against max_chunk_uncompressed.
                buf.reserve(usize::try_from(size).unwrap_or(0));
                if self.decompressor.is_none() {
                    match zstd::bulk::Decompressor::new() {
                        Ok(d) => self.decompressor = Some(d),
                        Err(e) => {
                            self.report.issue(ReadIssue::Decompress {
                                offset,
                                message: e.to_string(),
                            });
                            return false;
                        }
                    }
                }
                let Some(d) = self.decompressor.as_mut() else {
                    return false;
                };
                if let Err(e) = d.decompress_to_buffer(records, buf) {
                    self.report.issue(ReadIssue::Decompress {
                        offset,
                        message: e.to_string(),
                    });
                    return false;
                }
                to_u64(buf.len())
            }
            other => {
                self.report.issue(ReadIssue::UnknownCompression {
                    offset,
                    compression: other.to_owned(),
                });
                return false;
            }
        };
        if actual != declared {
            self.report.issue(ReadIssue::ChunkSizeMismatch {
                offset,
                declared,
                actual,
            });
            return false;
        }
        true
    }

    /// Records inside a verified chunk; returns the messages delivered.
    fn chunk_records(
        &mut self,
        data: &[u8],
        offset: u64,
        on_message: &mut impl FnMut(MessageRef<'_>),
    ) -> u64 {
        let mut delivered = 0;
        let mut pos = 0;
        while pos < data.len() {
            let Some(&opcode) = data.get(pos) else { break };
            let Some(len) = read_u64(data, pos + 1).and_then(|l| usize::try_from(l).ok()) else {
                self.malformed(offset, op::CHUNK, "record prefix inside chunk");
                break;
            };
            let start = pos + RECORD_PREFIX;
            let Some(body) = start.checked_add(len).and_then(|e| data.get(start..e)) else {
                self.malformed(offset, op::CHUNK, "record length inside chunk");
                break;
            };
            match opcode {
                op::SCHEMA if self.schema(body).is_none() => {
                    self.malformed(offset, opcode, "schema fields");
                }
                op::CHANNEL if self.channel(body).is_none() => {
                    self.malformed(offset, opcode, "channel fields");
                }
                op::MESSAGE if self.message(body, offset, on_message) => {
                    delivered += 1;
                }
                _ => {}
            }
            pos = start + len;
        }
        delivered
    }

    /// Reads schemas and channels from the summary of a finished file, if it has one.
    fn read_summary(&mut self, bytes: &[u8]) {
        let n = bytes.len();
        if n < MAGIC.len() * 2 + FOOTER_LEN || !bytes.ends_with(MAGIC) {
            return;
        }
        let footer = n - MAGIC.len() - FOOTER_LEN;
        if bytes[footer] != op::FOOTER || read_u64(bytes, footer + 1) != Some(20) {
            return;
        }
        let Some(summary_start) =
            read_u64(bytes, footer + RECORD_PREFIX).and_then(|s| usize::try_from(s).ok())
        else {
            return;
        };
        if summary_start == 0 || summary_start >= footer {
            self.report.complete = true;
            return;
        }
        // A damaged summary channel would shadow the good one inside a verified chunk, so the
        // summary is used only when its CRC (summary start .. footer's CRC field) holds.
        let saved = bytes
            .get(footer + RECORD_PREFIX + 16..footer + RECORD_PREFIX + 20)
            .and_then(|b| b.try_into().ok())
            .map_or(0, u32::from_le_bytes);
        let covered = bytes.get(summary_start..footer + RECORD_PREFIX + 16);
        if saved != 0 && covered.is_none_or(|c| crc32fast::hash(c) != saved) {
            self.report.issue(ReadIssue::BadSummaryCrc {
                offset: to_u64(summary_start),
            });
            return;
        }
        self.report.complete = true;
        let mut pos = summary_start;
        while pos + RECORD_PREFIX <= footer {
            let opcode = bytes[pos];
            let Some(len) = read_u64(bytes, pos + 1).and_then(|l| usize::try_from(l).ok()) else {
                return;
            };
            let start = pos + RECORD_PREFIX;
            let Some(body) = start
                .checked_add(len)
                .filter(|&e| e <= footer)
                .and_then(|e| bytes.get(start..e))
            else {
                return;
            };
            match opcode {
                op::SCHEMA => {
                    let _ = self.schema(body);
                }
                op::CHANNEL => {
                    let _ = self.channel(body);
                }
                _ => {}
            }
            pos = start + len;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::RecorderOptions;
    use crate::synth::{SynthConfig, expected_stats, record_to_vec};

    fn recording() -> (Vec<u8>, u64) {
        let cfg = SynthConfig {
            vehicles: 2,
            episodes_per_vehicle: 2,
            steps_per_episode: 40,
            obs_dim: 16,
            ..SynthConfig::default()
        };
        let opts = RecorderOptions {
            chunk_messages: 40,
            ..RecorderOptions::default()
        };
        (
            record_to_vec(cfg, opts).unwrap(),
            expected_stats(&cfg).messages,
        )
    }

    fn count(bytes: &[u8]) -> (u64, ScanReport) {
        let mut n = 0;
        let r = scan(bytes, &ReadLimits::default(), |_| n += 1);
        (n, r)
    }

    #[test]
    fn clean_file_reads_every_message() {
        let (bytes, expected) = recording();
        let (n, r) = count(&bytes);
        assert_eq!(n, expected);
        assert_eq!(r.messages, expected);
        assert!(r.complete && !r.truncated);
        assert!(r.issues.is_empty(), "{:?}", r.issues);
        assert_eq!(r.chunks_skipped, 0);
        assert!(r.chunks_read > 5);
    }

    #[test]
    fn truncation_keeps_complete_chunks_and_reports_offset() {
        let (bytes, _) = recording();
        let (_, clean) = count(&bytes);
        let third = clean.chunks[3];
        // Cut in the middle of the fourth chunk.
        let cut = usize::try_from((third.offset + third.end) / 2).unwrap();
        let (n, r) = count(&bytes[..cut]);
        let before: u64 = clean.chunks[..3].iter().map(|c| c.messages).sum();
        assert_eq!(n, before);
        assert!(!r.complete && r.truncated);
        assert_eq!(r.count("truncated"), 1);
        assert!(
            matches!(r.issues.last(), Some(ReadIssue::Truncated { offset, .. }) if *offset == third.offset)
        );
    }

    #[test]
    fn bad_chunk_crc_skips_only_that_chunk() {
        let (mut bytes, expected) = recording();
        let (_, clean) = count(&bytes);
        let victim = clean.chunks[2];
        let crc_at = usize::try_from(victim.offset).unwrap() + RECORD_PREFIX + 24;
        bytes[crc_at] ^= 0xff;
        let (n, r) = count(&bytes);
        assert_eq!(n, expected - victim.messages);
        assert_eq!(r.count("bad_chunk_crc"), 1);
        assert_eq!(r.chunks_skipped, 1);
        assert!(
            matches!(r.issues[0], ReadIssue::BadChunkCrc { offset, .. } if offset == victim.offset)
        );
    }

    #[test]
    fn flipped_byte_inside_compressed_data_is_caught() {
        let (mut bytes, expected) = recording();
        let (_, clean) = count(&bytes);
        let victim = clean.chunks[1];
        let mid = usize::try_from((victim.offset + victim.end) / 2).unwrap();
        bytes[mid] ^= 0x10;
        let (n, r) = count(&bytes);
        assert_eq!(n, expected - victim.messages);
        assert_eq!(r.chunks_skipped, 1);
        assert!(
            r.count("bad_chunk_crc") + r.count("decompress") + r.count("chunk_size_mismatch") == 1
        );
    }

    #[test]
    fn damaged_chunk_length_resyncs_at_the_next_chunk() {
        let (mut bytes, expected) = recording();
        let (_, clean) = count(&bytes);
        let victim = clean.chunks[1];
        let len_at = usize::try_from(victim.offset).unwrap() + 1 + 6;
        bytes[len_at] = 0x7f;
        let (n, r) = count(&bytes);
        assert_eq!(n, expected - victim.messages);
        assert_eq!(r.count("resynced"), 1);
    }

    #[test]
    fn killed_writer_without_summary_is_read() {
        let (bytes, _) = recording();
        let (_, clean) = count(&bytes);
        // What a SIGKILL after the fifth chunk leaves: no summary, no footer.
        let end = usize::try_from(clean.chunks[4].end).unwrap();
        let (n, r) = count(&bytes[..end]);
        assert_eq!(n, clean.chunks[..5].iter().map(|c| c.messages).sum::<u64>());
        assert!(!r.complete);
        assert!(
            r.issues.is_empty(),
            "a cut at a record boundary is not damage: {:?}",
            r.issues
        );
    }

    #[test]
    fn damaged_summary_is_ignored() {
        let (mut bytes, expected) = recording();
        let n = bytes.len();
        let footer = n - MAGIC.len() - FOOTER_LEN;
        let start = usize::try_from(read_u64(&bytes, footer + RECORD_PREFIX).unwrap()).unwrap();
        bytes[start + 20] ^= 0x01;
        let (got, r) = count(&bytes);
        assert_eq!(got, expected);
        assert_eq!(r.count("bad_summary_crc"), 1);
    }

    #[test]
    fn garbage_and_tiny_inputs_do_not_panic() {
        for input in [
            &b""[..],
            b"\x89MCAP0\r\n",
            b"not an mcap file at all",
            &[0x06; 64][..],
        ] {
            let (n, _) = count(input);
            assert_eq!(n, 0);
        }
        let (_, r) = count(b"garbage!garbage!");
        assert_eq!(r.count("bad_magic"), 1);
    }

    #[test]
    fn oversized_chunk_is_refused_by_the_limits() {
        let (bytes, _) = recording();
        let limits = ReadLimits {
            max_record_len: 256 << 20,
            max_chunk_uncompressed: 16,
        };
        let mut n = 0;
        let r = scan(&bytes, &limits, |_| n += 1);
        assert_eq!(n, 0);
        assert_eq!(r.count("record_too_large"), r.chunks_skipped);
        assert!(r.chunks_skipped > 0);
    }
}
