//! Ingest throughput, for `hdsac bench ingest --json` (not a test).
//!
//! The recording is written to a file first and everything is read from it as `hdsac ingest`
//! reads (positioned reads through the scan's window), so the figures include the reads'
//! copies out of the page cache.

use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::time::Instant;

use hdsac_dataset::table;

use crate::assemble::AssemblerConfig;
use crate::decode::DecoderRegistry;
use crate::ingest::{IngestError, IngestOptions, hash_source, ingest_files_with};
use crate::mcap_read::{FileSource, ReadAt, ReadLimits, scan};
use crate::pipeline::{STREAM_BATCH_ROWS, read_stream};
use crate::record::{RecordError, Recorder, RecorderOptions};
use crate::synth::{SynthConfig, record_synthetic};

/// Measured figures. Read = scan + CRC + zstd + protobuf decode + transition assembly; ingest
/// = what `hdsac ingest` does with one file: hash, read, Parquet encode and write, commit.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct BenchReport {
    pub obs_dim: usize,
    pub transitions: u64,
    pub messages: u64,
    pub recording_bytes: u64,
    pub record_s: f64,
    /// Best of `repeats` single-threaded reads (wall clock), rows dropped.
    pub read_s: f64,
    /// CPU time of that thread for the best read (Linux), and the throughput it gives: on a
    /// loaded machine this is the per-core figure, wall time includes waiting for a core.
    pub read_cpu_s: Option<f64>,
    pub transitions_per_cpu_second: Option<f64>,
    /// Of `read_s`, the record layer alone: chunk zstd + CRC + framing, nothing decoded.
    pub scan_s: f64,
    /// The blake3 pass over the file (ingest hashes every file before reading it).
    pub hash_s: f64,
    /// One core: transitions assembled per second from the recording.
    pub transitions_per_second: f64,
    /// One core: MB (10^6 bytes) of MCAP read per second.
    pub megabytes_per_second: f64,
    /// Best of `repeats` ingests on one thread (the encode in the reading thread), wall.
    pub ingest_s: f64,
    /// CPU time of that thread (Linux), and the per-core throughput it gives.
    pub ingest_cpu_s: Option<f64>,
    pub ingest_transitions_per_cpu_second: Option<f64>,
    /// `ingest_transitions_per_cpu_second` over `transitions_per_cpu_second` of this run.
    pub ingest_to_read_cpu_ratio: Option<f64>,
    /// `ingest_s - read_s`: the hash, the Parquet encode and write, and the commit.
    pub table_write_s: f64,
    pub table_bytes: u64,
    /// One core, read and table write together (n / `ingest_s`).
    pub with_table_write_transitions_per_second: f64,
    /// Best of `repeats` ingests with the encode on its own thread (as `hdsac ingest` does),
    /// wall, and the process's CPU time over it (all threads; Linux, 10 ms ticks).
    pub threaded_ingest_s: f64,
    pub threaded_ingest_cpu_s: Option<f64>,
    pub threaded_ingest_transitions_per_second: f64,
    /// All cores at once, one recording per thread (how `hdsac ingest` spreads files).
    pub threads: usize,
    pub all_cores_transitions_per_second: f64,
    pub all_cores_megabytes_per_second: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Record(#[from] RecordError),
    #[error(transparent)]
    Table(#[from] table::TableError),
    #[error(transparent)]
    Ingest(#[from] IngestError),
    #[error("temporary directory: {0}")]
    Io(#[from] std::io::Error),
}

/// A synthetic session of at least `transitions` transitions: 4 vehicles interleaved, episodes
/// of 500 steps, the simulator's observation size, a scene every 50 steps.
#[must_use]
pub fn bench_config(transitions: usize) -> SynthConfig {
    let (vehicles, steps) = (4, 500);
    SynthConfig {
        vehicles,
        steps_per_episode: steps,
        episodes_per_vehicle: transitions.div_ceil(vehicles * steps).max(1),
        scene_every: 50,
        ..SynthConfig::default()
    }
}

/// Removes the bench's directory (and the lock files beside its tables) when dropped.
struct BenchDir(PathBuf);

impl Drop for BenchDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Records a synthetic session of `cfg` to a temporary file and times ingesting it.
///
/// # Errors
/// [`BenchError`] on a recorder, file or table failure.
pub fn bench_ingest(cfg: SynthConfig, repeats: usize) -> Result<BenchReport, BenchError> {
    let dir = BenchDir(std::env::temp_dir().join(format!("hdsac-bench-{}", std::process::id())));
    std::fs::create_dir_all(&dir.0)?;
    let t0 = Instant::now();
    let mut rec = Recorder::new(Cursor::new(Vec::new()), RecorderOptions::default())?;
    let messages = record_synthetic(&mut rec, cfg)?;
    let recording = dir.0.join("bench.mcap");
    std::fs::write(&recording, rec.finish()?.into_inner())?;
    let record_s = t0.elapsed().as_secs_f64();
    let file = FileSource::open(&recording)?;
    let size = file.size();

    let registry = DecoderRegistry::hdsac();
    let read = || {
        read_stream(
            &file,
            "bench.mcap",
            &registry,
            AssemblerConfig::default(),
            &ReadLimits::default(),
            STREAM_BATCH_ROWS,
            // Handed back for the next batch, as ingest and inspect do.
            &mut |rows| Some(std::hint::black_box(rows)),
        )
        .transitions
    };
    // The first pass warms the page cache and the allocator.
    let n = read();
    let (read_s, read_cpu_s) = best_of(repeats, || {
        read();
        Ok(())
    })?;
    // The record layer alone (zstd + CRC + framing), to show where the time goes.
    let t = Instant::now();
    let mut seen = 0u64;
    scan(&file, &ReadLimits::default(), |m| {
        seen += m.data.len() as u64;
    });
    let scan_s = t.elapsed().as_secs_f64();
    std::hint::black_box(seen);
    let t = Instant::now();
    std::hint::black_box(hash_source(&file)?);
    let hash_s = t.elapsed().as_secs_f64();

    let ingest = |write_thread: bool| {
        let out = dir.0.join(format!("table-{write_thread}"));
        let _ = std::fs::remove_dir_all(&out);
        let opts = IngestOptions {
            threads: 1,
            write_thread,
            ..IngestOptions::default()
        };
        ingest_files_with(std::slice::from_ref(&recording), &out, false, &opts).map(|_| ())
    };
    let (ingest_s, ingest_cpu_s) = best_of(repeats, || ingest(false))?;
    let table_bytes = dir_size(&dir.0.join("table-false"));
    let mut threaded_ingest_s = f64::INFINITY;
    let mut threaded_ingest_cpu_s: Option<f64> = None;
    for _ in 0..repeats.max(1) {
        let (t, c) = (Instant::now(), process_cpu_s());
        ingest(true)?;
        let wall = t.elapsed().as_secs_f64();
        if wall < threaded_ingest_s {
            threaded_ingest_s = wall;
            threaded_ingest_cpu_s = c.zip(process_cpu_s()).map(|(a, b)| b - a);
        }
    }

    let threads = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
    let t = Instant::now();
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(read);
        }
    });
    let parallel_s = t.elapsed().as_secs_f64();

    let nf = n as f64;
    let mb = size as f64 / 1e6;
    let all = threads as f64 / parallel_s;
    let read_rate = read_cpu_s.map(|c| nf / c);
    let ingest_rate = ingest_cpu_s.map(|c| nf / c);
    Ok(BenchReport {
        obs_dim: cfg.obs_dim,
        transitions: n,
        messages,
        recording_bytes: size,
        record_s,
        read_s,
        read_cpu_s,
        transitions_per_cpu_second: read_rate,
        scan_s,
        hash_s,
        transitions_per_second: nf / read_s,
        megabytes_per_second: mb / read_s,
        ingest_s,
        ingest_cpu_s,
        ingest_transitions_per_cpu_second: ingest_rate,
        ingest_to_read_cpu_ratio: ingest_rate.zip(read_rate).map(|(a, b)| a / b),
        table_write_s: ingest_s - read_s,
        table_bytes,
        with_table_write_transitions_per_second: nf / ingest_s,
        threaded_ingest_s,
        threaded_ingest_cpu_s,
        threaded_ingest_transitions_per_second: nf / threaded_ingest_s,
        threads,
        all_cores_transitions_per_second: nf * all,
        all_cores_megabytes_per_second: mb * all,
    })
}

/// Best wall time of `repeats` runs of `f` and that run's CPU time on this thread.
fn best_of(
    repeats: usize,
    mut f: impl FnMut() -> Result<(), IngestError>,
) -> Result<(f64, Option<f64>), IngestError> {
    let mut best = (f64::INFINITY, None);
    for _ in 0..repeats.max(1) {
        let (t, c) = (Instant::now(), thread_cpu_s());
        f()?;
        let wall = t.elapsed().as_secs_f64();
        if wall < best.0 {
            best = (wall, c.zip(thread_cpu_s()).map(|(a, b)| b - a));
        }
    }
    Ok(best)
}

/// CPU time of the calling thread in seconds (Linux `schedstat`: ns on the CPU).
fn thread_cpu_s() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: u64 = s.split_whitespace().next()?.parse().ok()?;
    Some(ns as f64 * 1e-9)
}

/// CPU time of the whole process (all threads, user + system) in seconds: Linux
/// `/proc/self/stat`, in clock ticks of 1/100 s (`USER_HZ`, fixed by the kernel ABI).
fn process_cpu_s() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name in parentheses: state is field 3, utime 14, stime 15.
    let rest = s.get(s.rfind(')')? + 1..)?;
    let mut fields = rest.split_whitespace().skip(11);
    let utime: u64 = fields.next()?.parse().ok()?;
    let stime: u64 = fields.next()?.parse().ok()?;
    Some((utime + stime) as f64 / 100.0)
}

fn dir_size(dir: &Path) -> u64 {
    let mut total = 0;
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in entries.flatten() {
            match e.metadata() {
                Ok(m) if m.is_dir() => stack.push(e.path()),
                Ok(m) => total += m.len(),
                Err(_) => {}
            }
        }
    }
    total
}
