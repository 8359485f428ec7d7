//! Ingest throughput, for `hdsac bench ingest --json` (not a test).

use std::io::Cursor;
use std::time::Instant;

use hdsac_dataset::table::{self, NewRecording};

use crate::assemble::AssemblerConfig;
use crate::decode::DecoderRegistry;
use crate::ingest::{hash_bytes, provenance};
use crate::mcap_read::{ReadLimits, scan};
use crate::pipeline::read_recording;
use crate::record::{RecordError, Recorder, RecorderOptions};
use crate::synth::{SynthConfig, record_synthetic};

/// Measured figures. Read = scan + CRC + zstd + protobuf decode + transition assembly.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct BenchReport {
    pub obs_dim: usize,
    pub transitions: u64,
    pub messages: u64,
    pub recording_bytes: u64,
    pub record_s: f64,
    /// Best of `repeats` single-threaded reads (wall clock).
    pub read_s: f64,
    /// CPU time of that thread for the best read (Linux), and the throughput it gives: on a
    /// loaded machine this is the per-core figure, wall time includes waiting for a core.
    pub read_cpu_s: Option<f64>,
    pub transitions_per_cpu_second: Option<f64>,
    /// Of `read_s`, the record layer alone: chunk zstd + CRC + framing, nothing decoded.
    pub scan_s: f64,
    /// One core: transitions assembled per second from the recording in memory.
    pub transitions_per_second: f64,
    /// One core: MB (10^6 bytes) of MCAP read per second.
    pub megabytes_per_second: f64,
    /// Parquet (zstd) write of the table, one core.
    pub table_write_s: f64,
    pub table_bytes: u64,
    /// One core, read and table write together (what `hdsac ingest` does for one file).
    pub with_table_write_transitions_per_second: f64,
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

/// Records a synthetic session of `cfg` in memory and times ingesting it.
///
/// # Errors
/// [`BenchError`] on a recorder or table failure.
pub fn bench_ingest(cfg: SynthConfig, repeats: usize) -> Result<BenchReport, BenchError> {
    let t0 = Instant::now();
    let mut rec = Recorder::new(Cursor::new(Vec::new()), RecorderOptions::default())?;
    let messages = record_synthetic(&mut rec, cfg)?;
    let bytes = rec.finish()?.into_inner();
    let record_s = t0.elapsed().as_secs_f64();

    let registry = DecoderRegistry::hdsac();
    let run = || {
        read_recording(
            &bytes,
            "bench.mcap",
            &registry,
            AssemblerConfig::default(),
            &ReadLimits::default(),
        )
    };
    let mut read_s = f64::INFINITY;
    let mut read_cpu_s = f64::INFINITY;
    let mut read = run();
    for _ in 0..repeats.max(1) {
        // The first pass above warmed caches and the allocator.
        let (t, c) = (Instant::now(), thread_cpu_s());
        read = run();
        read_s = read_s.min(t.elapsed().as_secs_f64());
        if let (Some(a), Some(b)) = (c, thread_cpu_s()) {
            read_cpu_s = read_cpu_s.min(b - a);
        }
    }
    let n = read.columns.len() as u64;
    // The record layer alone (zstd + CRC + framing), to show where the time goes.
    let t = Instant::now();
    let mut seen = 0u64;
    scan(&bytes, &ReadLimits::default(), |m| {
        seen += m.data.len() as u64
    });
    let scan_s = t.elapsed().as_secs_f64();
    std::hint::black_box(seen);

    let dir = std::env::temp_dir().join(format!("hdsac-bench-{}", std::process::id()));
    let t = Instant::now();
    let p = provenance(
        std::path::Path::new("bench.mcap"),
        &bytes,
        &hash_bytes(&bytes),
        &read,
    );
    table::write_table(
        &dir,
        read.columns.dims(),
        &[NewRecording {
            provenance: &p,
            columns: &read.columns,
        }],
    )?;
    let table_write_s = t.elapsed().as_secs_f64();
    let table_bytes = dir_size(&dir);
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_file(table::lock_path(&dir));

    let threads = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
    let t = Instant::now();
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| run().columns.len());
        }
    });
    let parallel_s = t.elapsed().as_secs_f64();

    let mb = bytes.len() as f64 / 1e6;
    let all = threads as f64 / parallel_s;
    Ok(BenchReport {
        obs_dim: cfg.obs_dim,
        transitions: n,
        messages,
        recording_bytes: bytes.len() as u64,
        record_s,
        read_s,
        read_cpu_s: read_cpu_s.is_finite().then_some(read_cpu_s),
        transitions_per_cpu_second: read_cpu_s.is_finite().then(|| n as f64 / read_cpu_s),
        scan_s,
        transitions_per_second: n as f64 / read_s,
        megabytes_per_second: mb / read_s,
        table_write_s,
        table_bytes,
        with_table_write_transitions_per_second: n as f64 / (read_s + table_write_s),
        threads,
        all_cores_transitions_per_second: n as f64 * all,
        all_cores_megabytes_per_second: mb * all,
    })
}

/// CPU time of the calling thread in seconds (Linux `schedstat`: ns on the CPU).
fn thread_cpu_s() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: u64 = s.split_whitespace().next()?.parse().ok()?;
    Some(ns as f64 * 1e-9)
}

fn dir_size(dir: &std::path::Path) -> u64 {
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
