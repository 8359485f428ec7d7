//! `hdsac bench ingest`: ingest throughput on a synthetic recording (one core and all cores).

use crate::report::Summary;
use hdsac_ingest::bench::{BenchReport, bench_config, bench_ingest};

#[derive(Debug, Clone, clap::Args)]
pub struct BenchIngestArgs {
    /// Transitions in the synthetic recording (4 vehicles, 500-step episodes, 259-float
    /// observations, every topic a vehicle publishes plus a scene view).
    #[arg(long, default_value_t = 100_000, value_parser = clap::value_parser!(u64).range(1000..))]
    pub transitions: u64,
    /// Timed single-core passes; the best one is reported.
    #[arg(long, default_value_t = 3)]
    pub repeats: usize,
    /// Print one JSON object (keys include transitions_per_second, megabytes_per_second).
    #[arg(long)]
    pub json: bool,
}

/// # Errors
/// Recorder or table failures.
pub fn run(args: &BenchIngestArgs) -> anyhow::Result<BenchReport> {
    let n = usize::try_from(args.transitions)?;
    Ok(bench_ingest(bench_config(n), args.repeats)?)
}

/// # Errors
/// JSON serialisation.
pub fn print(b: &BenchReport, json: bool) -> anyhow::Result<()> {
    if json {
        println!("{}", serde_json::to_string(b)?);
        return Ok(());
    }
    let mut t = Summary::new(format!(
        "ingest: {} transitions, {:.1} MB MCAP -> {:.1} MB table{}",
        b.transitions,
        b.recording_bytes as f64 / 1e6,
        b.table_bytes as f64 / 1e6,
        if cfg!(debug_assertions) {
            " (debug build)"
        } else {
            ""
        }
    ));
    t.float("transitions/s, 1 core", b.transitions_per_second)
        .float("MB/s, 1 core", b.megabytes_per_second);
    if let Some(cpu) = b.transitions_per_cpu_second {
        // Wall time on a shared machine includes waiting for a core; CPU time does not.
        t.float("transitions per CPU-second, 1 core", cpu);
    }
    t.float("record layer alone (zstd + CRC), s", b.scan_s)
        .float("blake3 of the file, s", b.hash_s)
        .float(
            "transitions/s, 1 core, with Parquet write",
            b.with_table_write_transitions_per_second,
        );
    if let Some(cpu) = b.ingest_transitions_per_cpu_second {
        t.float(
            "transitions per CPU-second, 1 core, with Parquet write",
            cpu,
        );
    }
    if let Some(r) = b.ingest_to_read_cpu_ratio {
        // Both from this run: the ratio holds on a shared machine where the figures move.
        t.float("  of the decode-only figure", r);
    }
    t.float(
        "transitions/s, encode on its own thread",
        b.threaded_ingest_transitions_per_second,
    );
    if let Some(cpu) = b.threaded_ingest_cpu_s {
        t.float(
            "  transitions per CPU-second, both threads",
            b.transitions as f64 / cpu,
        );
    }
    t.float(
        format!("transitions/s, {} threads (decode)", b.threads),
        b.all_cores_transitions_per_second,
    )
    .float(
        format!("MB/s, {} threads (decode)", b.threads),
        b.all_cores_megabytes_per_second,
    );
    println!("{}", t.render());
    Ok(())
}
