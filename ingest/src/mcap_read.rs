//! A robust MCAP record loop: reads what is readable, skips what is damaged, says what it
//! skipped and where.
//!
//! Our own loop rather than mcap's readers because recovery is the point: a file without
//! summary or footer (killed recorder), a truncated tail, a chunk with a bad CRC or a garbled
//! length must cost only the damaged records. Every length is checked against what is left
//! and against [`ReadLimits`] before anything is allocated.
//!
//! The file is never held whole: the loop reads it through a [`ReadAt`] source (positioned
//! reads of a file, [`FileSource`]; or bytes in memory) into a window of
//! [`DEFAULT_WINDOW`] bytes that slides forward, grown only for a record longer than the
//! window (at most [`ReadLimits::max_record_len`]). Peak memory is the window, the largest
//! record and its decompressed chunk, whatever the file's size.

use std::collections::{BTreeMap, HashMap};
use std::io;
use std::path::Path;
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
    /// The source could not be read (a disk error, or the file shrank while being read): the
    /// scan stops there. Not damage of the recording: callers that need the whole file treat
    /// it as a read error ([`ScanReport::io_error`]).
    #[error("reading at {offset} failed: {message}")]
    Io { offset: u64, message: String },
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
            ReadIssue::Io { .. } => "io",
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
    /// The read error that stopped the scan early, if any (also counted as `io`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub io_error: Option<ReadIssue>,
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

/// `n` as a length in memory, saturating (callers bound it by a source's size first).
fn to_usize(n: u64) -> usize {
    usize::try_from(n).unwrap_or(usize::MAX)
}

/// Bytes a scan reads from its source at a time: the window that slides over the file.
pub const DEFAULT_WINDOW: usize = 4 << 20;

/// A chunk's fixed fields plus the longest compression name a plausible chunk has ("zstd").
const CHUNK_HEADER_MAX: usize = CHUNK_FIXED + 4;

/// A recording's bytes, read at absolute offsets: a file ([`FileSource`]) or bytes in
/// memory (`[u8]`, `Vec<u8>`).
pub trait ReadAt {
    /// Length in bytes, fixed for one scan (a file still growing is read up to this size).
    fn size(&self) -> u64;
    /// Fills `buf` with the bytes from `offset` on (`offset + buf.len() <= size()`).
    ///
    /// # Errors
    /// The source's read error (a short read is [`io::ErrorKind::UnexpectedEof`]).
    fn read_exact_at(&self, offset: u64, buf: &mut [u8]) -> io::Result<()>;
}

impl ReadAt for [u8] {
    fn size(&self) -> u64 {
        to_u64(self.len())
    }

    fn read_exact_at(&self, offset: u64, buf: &mut [u8]) -> io::Result<()> {
        let from = usize::try_from(offset).ok();
        let bytes = from
            .and_then(|a| self.get(a..a.checked_add(buf.len())?))
            .ok_or_else(|| io::Error::from(io::ErrorKind::UnexpectedEof))?;
        buf.copy_from_slice(bytes);
        Ok(())
    }
}

impl ReadAt for Vec<u8> {
    fn size(&self) -> u64 {
        self.as_slice().size()
    }

    fn read_exact_at(&self, offset: u64, buf: &mut [u8]) -> io::Result<()> {
        self.as_slice().read_exact_at(offset, buf)
    }
}

/// A file read by positioned reads (`pread`), never mapped: only the scan's window and the
/// record in hand count in the process's memory, however large the file is.
#[derive(Debug)]
pub struct FileSource {
    file: std::fs::File,
    size: u64,
}

impl FileSource {
    /// Opens `path`. Its size now is what is read: bytes a writer appends later are not.
    ///
    /// # Errors
    /// Opening the file or reading its metadata.
    pub fn open(path: &Path) -> io::Result<Self> {
        let file = std::fs::File::open(path)?;
        let size = file.metadata()?.len();
        Ok(Self { file, size })
    }
}

impl ReadAt for FileSource {
    fn size(&self) -> u64 {
        self.size
    }

    #[cfg(unix)]
    fn read_exact_at(&self, offset: u64, buf: &mut [u8]) -> io::Result<()> {
        std::os::unix::fs::FileExt::read_exact_at(&self.file, buf, offset)
    }

    #[cfg(windows)]
    fn read_exact_at(&self, mut offset: u64, mut buf: &mut [u8]) -> io::Result<()> {
        use std::os::windows::fs::FileExt;
        while !buf.is_empty() {
            match self.file.seek_read(buf, offset) {
                Ok(0) => return Err(io::ErrorKind::UnexpectedEof.into()),
                Ok(n) => {
                    buf = &mut buf[n..];
                    offset += to_u64(n);
                }
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
        Ok(())
    }
}

/// A failed read of the source at `offset`.
#[derive(Debug)]
struct IoAt {
    offset: u64,
    error: io::Error,
}

/// The part of a source held in memory: `buf` holds the bytes from `start` on. It slides
/// forward as the scan asks for bytes past its end, and grows only for a longer request.
struct Window<'s, R: ?Sized> {
    src: &'s R,
    size: u64,
    start: u64,
    buf: Vec<u8>,
    read_size: usize,
}

impl<'s, R: ReadAt + ?Sized> Window<'s, R> {
    fn new(src: &'s R, read_size: usize) -> Self {
        Self {
            src,
            size: src.size(),
            start: 0,
            buf: Vec::new(),
            read_size: read_size.max(1),
        }
    }

    fn held_end(&self) -> u64 {
        self.start + to_u64(self.buf.len())
    }

    /// The `n` bytes at `at`; an error when they do not lie inside the source.
    fn get(&mut self, at: u64, n: usize) -> Result<&[u8], IoAt> {
        let end = at.checked_add(to_u64(n)).filter(|&e| e <= self.size);
        if end.is_none() {
            return Err(IoAt {
                offset: at,
                error: io::ErrorKind::UnexpectedEof.into(),
            });
        }
        if at < self.start || end.is_some_and(|e| e > self.held_end()) {
            self.fill(at, n)?;
        }
        // `at` is held now: start <= at, and at + n <= held_end.
        let from = to_usize(at - self.start);
        self.buf.get(from..from.saturating_add(n)).ok_or(IoAt {
            offset: at,
            error: io::ErrorKind::UnexpectedEof.into(),
        })
    }

    /// Whatever is held from `at` on (at least one byte, `at` inside the source): reads a
    /// window's worth first when `at` is not held.
    fn ahead(&mut self, at: u64) -> Result<&[u8], IoAt> {
        if at < self.start || at >= self.held_end() {
            let n = to_usize(self.size.saturating_sub(at)).min(self.read_size);
            self.fill(at, n)?;
        }
        let from = to_usize(at - self.start);
        Ok(self.buf.get(from..).unwrap_or(&[]))
    }

    /// Makes the window start at `at` holding at least `n` bytes (the caller checked that
    /// they lie inside the source), normally `read_size`.
    fn fill(&mut self, at: u64, n: usize) -> Result<(), IoAt> {
        // Bytes already held from `at` on are kept (moved to the front); the rest is read.
        let keep = if at >= self.start && at < self.held_end() {
            let from = to_usize(at - self.start);
            self.buf.copy_within(from.., 0);
            self.buf.len() - from
        } else {
            0
        };
        self.buf.truncate(keep);
        let want = n
            .max(self.read_size)
            .min(to_usize(self.size.saturating_sub(at)));
        // A window grown for one long record does not stay that large.
        if self.buf.capacity() > want.max(self.read_size).saturating_mul(2) {
            self.buf.shrink_to(want.max(self.read_size));
        }
        self.start = at;
        self.buf.resize(want.max(keep), 0);
        let offset = at + to_u64(keep);
        if let Err(error) = self.src.read_exact_at(offset, &mut self.buf[keep..]) {
            self.buf.clear();
            return Err(IoAt { offset, error });
        }
        Ok(())
    }
}

/// Scans an MCAP file, calling `on_message` for every readable message in file order. The
/// source is read through a window of [`DEFAULT_WINDOW`] bytes, never whole.
pub fn scan<R: ReadAt + ?Sized>(
    src: &R,
    limits: &ReadLimits,
    on_message: impl FnMut(MessageRef<'_>),
) -> ScanReport {
    scan_windowed(src, limits, DEFAULT_WINDOW, on_message)
}

/// [`scan`] with a window of `window` bytes (at least one). The report does not depend on
/// the window's size; tests use small ones to put damage across the window's edges.
pub fn scan_windowed<R: ReadAt + ?Sized>(
    src: &R,
    limits: &ReadLimits,
    window: usize,
    mut on_message: impl FnMut(MessageRef<'_>),
) -> ScanReport {
    let mut w = Window::new(src, window);
    let mut scanner = Scanner {
        limits: *limits,
        schemas: HashMap::new(),
        channels: HashMap::new(),
        report: ScanReport {
            bytes: src.size(),
            ..ScanReport::default()
        },
        decompressor: None,
        buf: Vec::new(),
    };
    if let Err(e) = scanner.run(&mut w, &mut on_message) {
        let issue = ReadIssue::Io {
            offset: e.offset,
            message: e.error.to_string(),
        };
        scanner.report.issue(issue.clone());
        scanner.report.io_error = Some(issue);
    }
    let mut report = scanner.report;
    report.truncated =
        !report.complete || report.count("truncated") > 0 || report.io_error.is_some();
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
    Next(u64),
    Stop,
}

impl Scanner {
    fn run<R: ReadAt + ?Sized>(
        &mut self,
        w: &mut Window<'_, R>,
        on_message: &mut impl FnMut(MessageRef<'_>),
    ) -> Result<(), IoAt> {
        // Channels defined only in a finished file's summary still name earlier messages
        // whose own channel record sat in a lost chunk.
        self.read_summary(w)?;
        let magic = to_u64(MAGIC.len());
        let mut pos = if w.size >= magic && w.get(0, MAGIC.len())? == MAGIC.as_slice() {
            magic
        } else {
            self.report.issue(ReadIssue::BadMagic);
            match self.resync(w, 0)? {
                Some(p) => p,
                None => return Ok(()),
            }
        };
        while pos < w.size {
            match self.record(w, pos, on_message)? {
                Step::Next(p) => pos = p,
                Step::Stop => break,
            }
        }
        Ok(())
    }

    /// Handles the record at `pos`, returning where the next one starts.
    fn record<R: ReadAt + ?Sized>(
        &mut self,
        w: &mut Window<'_, R>,
        pos: u64,
        on_message: &mut impl FnMut(MessageRef<'_>),
    ) -> Result<Step, IoAt> {
        let left = w.size - pos;
        let offset = pos;
        let prefix_len = to_u64(RECORD_PREFIX);
        if left < prefix_len {
            // The trailing magic, or a record cut inside its prefix.
            if w.get(pos, to_usize(left))? != MAGIC.as_slice() {
                self.report.issue(ReadIssue::Truncated {
                    offset,
                    needed: prefix_len,
                    available: left,
                });
            }
            return Ok(Step::Stop);
        }
        let prefix = w.get(pos, RECORD_PREFIX)?;
        let opcode = prefix[0];
        let len = read_u64(prefix, 1).unwrap_or(u64::MAX);
        let body_start = pos + prefix_len;
        let available = left - prefix_len;
        if len > self.limits.max_record_len || len > available || usize::try_from(len).is_err() {
            // A length that does not fit is either a cut file or a damaged length; a later
            // intact chunk tells the two apart.
            if let Some(next) = self.resync(w, pos + 1)? {
                if len > self.limits.max_record_len {
                    self.report.issue(ReadIssue::RecordTooLarge {
                        offset,
                        opcode,
                        len,
                        max: self.limits.max_record_len,
                    });
                }
                return Ok(Step::Next(next));
            }
            self.report.issue(ReadIssue::Truncated {
                offset,
                needed: len.saturating_add(prefix_len),
                available: left,
            });
            return Ok(Step::Stop);
        }
        let end = body_start + len;
        match opcode {
            op::FOOTER => return Ok(Step::Stop),
            // Summary records follow; read_summary already took what they offer.
            op::DATA_END => return Ok(Step::Stop),
            op::SCHEMA | op::CHANNEL | op::MESSAGE | op::CHUNK => {}
            // Nothing else is used: stepped over unread.
            _ => return Ok(Step::Next(end)),
        }
        let body = w.get(body_start, to_usize(len))?;
        match opcode {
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
            _ => {}
        }
        Ok(Step::Next(end))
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
    fn resync<R: ReadAt + ?Sized>(
        &mut self,
        w: &mut Window<'_, R>,
        from: u64,
    ) -> Result<Option<u64>, IoAt> {
        let mut p = from;
        while p < w.size {
            let held = w.ahead(p)?;
            let Some(rel) = held.iter().position(|&b| b == op::CHUNK) else {
                p += to_u64(held.len().max(1));
                continue;
            };
            let at = p + to_u64(rel);
            if self.plausible_chunk(w, at)? {
                self.report.issue(ReadIssue::Resynced {
                    offset: from,
                    skipped: at - from,
                });
                return Ok(Some(at));
            }
            p = at + 1;
        }
        Ok(None)
    }

    fn plausible_chunk<R: ReadAt + ?Sized>(
        &self,
        w: &mut Window<'_, R>,
        at: u64,
    ) -> Result<bool, IoAt> {
        let body_start = at + to_u64(RECORD_PREFIX);
        if body_start > w.size {
            return Ok(false);
        }
        let Some(len) = read_u64(w.get(at + 1, 8)?, 0) else {
            return Ok(false);
        };
        let available = w.size - body_start;
        if len > available || len > self.limits.max_record_len || len < to_u64(CHUNK_FIXED) {
            return Ok(false);
        }
        // Only the fixed fields are looked at: a plausible chunk's end in them at most
        // CHUNK_HEADER_MAX bytes in.
        let head = w.get(body_start, to_usize(len.min(to_u64(CHUNK_HEADER_MAX))))?;
        let mut c = Cursor::new(head);
        let fields = (|| {
            let start = c.u64()?;
            let end = c.u64()?;
            let _size = c.u64()?;
            let _crc = c.u32()?;
            let compression = c.str()?;
            let records_len = c.u64()?;
            Some((start, end, compression, records_len))
        })();
        Ok(match fields {
            Some((start, end, compression, records_len)) => {
                start <= end
                    && matches!(compression, "" | "zstd" | "lz4")
                    && to_u64(c.pos).checked_add(records_len) == Some(len)
            }
            None => false,
        })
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
        end: u64,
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
                    end,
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
    fn read_summary<R: ReadAt + ?Sized>(&mut self, w: &mut Window<'_, R>) -> Result<(), IoAt> {
        let n = w.size;
        let tail = FOOTER_LEN + MAGIC.len();
        if n < to_u64(MAGIC.len() * 2 + FOOTER_LEN) {
            return Ok(());
        }
        let footer = n - to_u64(tail);
        let fields = w.get(footer, tail)?;
        if fields.get(FOOTER_LEN..) != Some(MAGIC.as_slice()) {
            return Ok(());
        }
        if fields[0] != op::FOOTER || read_u64(fields, 1) != Some(20) {
            return Ok(());
        }
        let Some(summary_start) = read_u64(fields, RECORD_PREFIX) else {
            return Ok(());
        };
        // A damaged summary channel would shadow the good one inside a verified chunk, so the
        // summary is used only when its CRC (summary start .. footer's CRC field) holds.
        let saved = fields
            .get(RECORD_PREFIX + 16..RECORD_PREFIX + 20)
            .and_then(|b| b.try_into().ok())
            .map_or(0, u32::from_le_bytes);
        if summary_start == 0 || summary_start >= footer {
            self.report.complete = true;
            return Ok(());
        }
        if saved != 0 {
            let covered_end = footer + to_u64(RECORD_PREFIX + 16);
            let mut crc = crc32fast::Hasher::new();
            let mut p = summary_start;
            while p < covered_end {
                let k = to_usize(covered_end - p).min(w.read_size);
                crc.update(w.get(p, k)?);
                p += to_u64(k);
            }
            if crc.finalize() != saved {
                self.report.issue(ReadIssue::BadSummaryCrc {
                    offset: summary_start,
                });
                return Ok(());
            }
        }
        self.report.complete = true;
        let mut pos = summary_start;
        let prefix_len = to_u64(RECORD_PREFIX);
        while pos + prefix_len <= footer {
            let prefix = w.get(pos, RECORD_PREFIX)?;
            let opcode = prefix[0];
            let Some(len) = read_u64(prefix, 1) else {
                return Ok(());
            };
            let start = pos + prefix_len;
            let Some(end) = start.checked_add(len).filter(|&e| e <= footer) else {
                return Ok(());
            };
            if matches!(opcode, op::SCHEMA | op::CHANNEL) {
                // Within the limits, like every record read: memory stays bounded.
                if len > self.limits.max_record_len {
                    return Ok(());
                }
                let body = w.get(start, to_usize(len))?;
                if opcode == op::SCHEMA {
                    let _ = self.schema(body);
                } else {
                    let _ = self.channel(body);
                }
            }
            pos = end;
        }
        Ok(())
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

    /// Everything a scan delivers, for comparing scans: the messages (offset, channel,
    /// sequence, bytes) and the report.
    type Delivered = Vec<(u64, u16, u32, Vec<u8>)>;

    fn delivered(src: &[u8], window: usize) -> (Delivered, ScanReport) {
        let mut got = Vec::new();
        let r = scan_windowed(src, &ReadLimits::default(), window, |m| {
            got.push((m.offset, m.channel.id, m.sequence, m.data.to_vec()));
        });
        (got, r)
    }

    /// The damaged files of the tests above, and a few more.
    fn damaged_variants() -> Vec<(&'static str, Vec<u8>)> {
        let (bytes, _) = recording();
        let (_, clean) = count(&bytes);
        let at = |i: usize| usize::try_from(clean.chunks[i].offset).unwrap();
        let end = |i: usize| usize::try_from(clean.chunks[i].end).unwrap();
        let mut v = vec![("clean", bytes.clone())];
        v.push(("cut mid chunk", bytes[..(at(3) + end(3)) / 2].to_vec()));
        v.push(("killed writer", bytes[..end(4)].to_vec()));
        let mut b = bytes.clone();
        b[at(2) + RECORD_PREFIX + 24] ^= 0xff;
        v.push(("bad crc", b));
        let mut b = bytes.clone();
        b[(at(1) + end(1)) / 2] ^= 0x10;
        v.push(("flipped byte", b));
        let mut b = bytes.clone();
        b[at(1) + 7] = 0x7f;
        v.push(("damaged length", b));
        let mut b = bytes.clone();
        let footer = b.len() - MAGIC.len() - FOOTER_LEN;
        let start = usize::try_from(read_u64(&b, footer + RECORD_PREFIX).unwrap()).unwrap();
        b[start + 20] ^= 0x01;
        v.push(("damaged summary", b));
        let mut b = bytes.clone();
        b[3] ^= 0x55;
        v.push(("bad magic", b));
        let mut b = bytes.clone();
        garble(&mut b[at(2) - 5..end(4) + 3], 3);
        v.push(("garbled chunks 2..4", b));
        v
    }

    /// Overwrites `region` with pseudo-random bytes (every value, 0x06 included).
    fn garble(region: &mut [u8], seed: u64) {
        let mut z = seed;
        for b in region {
            z = z
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            *b = (z >> 56) as u8;
        }
    }

    #[test]
    fn the_window_size_changes_nothing_a_scan_reports() {
        // The default window holds these files whole: what the reader did when it was given
        // the whole file. Smaller windows put every record, chunk and damaged region across
        // window edges.
        for (what, bytes) in damaged_variants() {
            let whole = delivered(&bytes, DEFAULT_WINDOW);
            assert!(bytes.len() < DEFAULT_WINDOW);
            for window in [1, 7, 64, 333, 4096, 40_000] {
                let small = delivered(&bytes, window);
                assert_eq!(small.1, whole.1, "{what}, window {window}");
                assert!(
                    small.0 == whole.0,
                    "{what}, window {window}: other messages"
                );
            }
        }
    }

    #[test]
    fn a_damaged_region_across_many_windows_is_resynced() {
        let (mut bytes, expected) = recording();
        let (_, clean) = count(&bytes);
        // Garbage from inside chunk 2 to inside chunk 5: chunks 2..=5 are lost, chunk 6 is
        // found again.
        let (c2, c5, c6) = (clean.chunks[2], clean.chunks[5], clean.chunks[6]);
        let from = usize::try_from(c2.offset).unwrap() + 30;
        let to = usize::try_from(c5.end).unwrap() - 10;
        garble(&mut bytes[from..to], 11);
        let lost: u64 = clean.chunks[2..=5].iter().map(|c| c.messages).sum();
        let window = 256;
        assert!(to - from > 8 * window, "the damage spans many windows");
        let (got, r) = delivered(&bytes, window);
        assert_eq!(got.len() as u64, expected - lost);
        assert_eq!(r.messages, expected - lost);
        assert_eq!(r.count("resynced"), 1, "{:?}", r.issues);
        let resynced = r.issues.iter().find_map(|i| match i {
            ReadIssue::Resynced { offset, skipped } => Some(offset + skipped),
            _ => None,
        });
        assert_eq!(resynced, Some(c6.offset));
        assert_eq!(
            r.chunks.first().map(|c| c.offset),
            Some(clean.chunks[0].offset)
        );
        assert!(r.chunks.iter().any(|c| c.offset == c6.offset));
        assert!(r.complete && !r.truncated);
    }

    /// A source with one unreadable byte at `bad`, like a bad sector.
    struct Failing {
        bytes: Vec<u8>,
        bad: u64,
    }

    impl ReadAt for Failing {
        fn size(&self) -> u64 {
            self.bytes.size()
        }
        fn read_exact_at(&self, offset: u64, buf: &mut [u8]) -> io::Result<()> {
            if (offset..offset + buf.len() as u64).contains(&self.bad) {
                return Err(io::Error::other("injected read error"));
            }
            self.bytes.read_exact_at(offset, buf)
        }
    }

    #[test]
    fn a_read_error_stops_the_scan_and_is_reported_as_such() {
        let (bytes, _) = recording();
        let (_, clean) = count(&bytes);
        let bad = (clean.chunks[3].offset + clean.chunks[3].end) / 2;
        let src = Failing {
            bytes: bytes.clone(),
            bad,
        };
        // A window of one byte reads exactly what each record needs: every chunk before the
        // bad byte is delivered, then the scan stops.
        let mut n = 0;
        let r = scan_windowed(&src, &ReadLimits::default(), 1, |_| n += 1);
        let before: u64 = clean.chunks[..3].iter().map(|c| c.messages).sum();
        assert_eq!(n, before);
        assert!(r.complete && r.truncated);
        assert_eq!(r.count("io"), 1);
        assert!(
            matches!(&r.io_error, Some(ReadIssue::Io { offset, message })
                if *offset <= bad && message.contains("injected")),
            "{:?}",
            r.io_error
        );
        // An unreadable summary stops the scan before any chunk.
        let footer = bytes.len() - MAGIC.len() - FOOTER_LEN;
        let src = Failing {
            bytes,
            bad: footer as u64 - 3,
        };
        let mut n = 0;
        let r = scan_windowed(&src, &ReadLimits::default(), 1000, |_| n += 1);
        assert_eq!(n, 0);
        assert!(r.io_error.is_some() && r.truncated);
    }

    #[test]
    fn a_file_is_read_as_its_bytes_are() {
        let (bytes, expected) = recording();
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("r.mcap");
        std::fs::write(&path, &bytes).unwrap();
        let file = FileSource::open(&path).unwrap();
        assert_eq!(file.size(), bytes.len() as u64);
        let mut from_file = Vec::new();
        let r = scan_windowed(&file, &ReadLimits::default(), 500, |m| {
            from_file.push((m.offset, m.channel.id, m.sequence, m.data.to_vec()));
        });
        let (in_memory, r2) = delivered(&bytes, DEFAULT_WINDOW);
        assert_eq!(r, r2);
        assert_eq!(from_file.len() as u64, expected);
        assert!(from_file == in_memory);
    }

    #[test]
    fn the_window_grows_for_a_long_record_and_shrinks_back() {
        let bytes: Vec<u8> = (0..100_000u32).map(|i| (i % 251) as u8).collect();
        let mut w = Window::new(bytes.as_slice(), 1000);
        assert_eq!(w.get(10, 5).unwrap(), &bytes[10..15]);
        assert_eq!(w.buf.len(), 1000);
        // Across the window's end: the held tail is kept, the rest read.
        assert_eq!(w.get(990, 20).unwrap(), &bytes[990..1010]);
        assert_eq!(w.get(0, 50_000).unwrap(), &bytes[..50_000]);
        assert!(w.buf.capacity() >= 50_000);
        assert_eq!(w.get(60_000, 10).unwrap(), &bytes[60_000..60_010]);
        assert!(w.buf.capacity() <= 2 * 1000, "{}", w.buf.capacity());
        // Never past the end.
        assert_eq!(w.get(99_990, 10).unwrap(), &bytes[99_990..]);
        assert!(w.get(99_995, 10).is_err());
        assert_eq!(w.ahead(99_999).unwrap(), &bytes[99_999..]);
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
