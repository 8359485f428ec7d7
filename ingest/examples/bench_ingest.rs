//! `cargo run --release -p hdsac-ingest --example bench_ingest [transitions]`: prints the
//! ingest benchmark as JSON (the same figures as `hdsac bench ingest --json`).

use hdsac_ingest::bench::{bench_config, bench_ingest};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let transitions: usize = std::env::args().nth(1).map_or(Ok(100_000), |s| s.parse())?;
    let report = bench_ingest(bench_config(transitions), 3)?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
