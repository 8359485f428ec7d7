//! Ingest throughput, for `hdsac bench ingest --json` (not a test).

use std::io::Cursor;
use std::time::Instant;

use hdsac_dataset::table::{self, NewRecording};

use crate::assemble::AssemblerConfig;
use crate::decode::DecoderRegistry;
use crate::ingest::{hash_bytes, provenance};
use crate::mcap_read::ReadLimits;
use crate::pipeline::read_recording;
use crate::record::{RecordError, Recorder, RecorderOptions};
use crate::synth::{SynthConfig, record_synthetic};

/// Measured figures.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct BenchReport {
    pub obs_dim: usize,
    pub transitions: u64,
    pub messages: u64,
    pub recording_bytes: u64,
    pub record_s: f64,
    /// Best of `repeats` single-threaded read + decode + assemble passes.
    pub read_s: f64,
    pub read_mb_per_s: f64,
    pub read_transitions_per_s: f64,
    /// Parquet write of the table (one core).
    pub table_write_s: f64,
    pub table_bytes: u64,
    /// read + table write.
    pub ingest_transitions_per_s: f64,
    /// Read of the same recording on every core at once (one copy per thread).
    pub threads: usize,
    pub parallel_transitions_per_s: f64,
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
    let mut read = run();
    for _ in 0..repeats.max(1) {
        let t = Instant::now();
        read = run();
        read_s = read_s.min(t.elapsed().as_secs_f64());
    }
    let n = read.columns.len() as u64;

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

    let threads = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
    let t = Instant::now();
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| run().columns.len());
        }
    });
    let parallel_s = t.elapsed().as_secs_f64();

    let mb = bytes.len() as f64 / 1e6;
    Ok(BenchReport {
        obs_dim: cfg.obs_dim,
        transitions: n,
        messages,
        recording_bytes: bytes.len() as u64,
        record_s,
        read_s,
        read_mb_per_s: mb / read_s,
        read_transitions_per_s: n as f64 / read_s,
        table_write_s,
        table_bytes,
        ingest_transitions_per_s: n as f64 / (read_s + table_write_s),
        threads,
        parallel_transitions_per_s: (n as f64 * threads as f64) / parallel_s,
    })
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
