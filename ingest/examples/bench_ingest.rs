//! `cargo run --release -p hdsac-ingest --example bench_ingest [transitions]`: prints the
//! ingest benchmark as JSON.

use hdsac_ingest::bench::bench_ingest;
use hdsac_ingest::synth::SynthConfig;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let transitions: usize = std::env::args().nth(1).map_or(Ok(100_000), |s| s.parse())?;
    let vehicles = 4;
    let steps = 500;
    let cfg = SynthConfig {
        vehicles,
        steps_per_episode: steps,
        episodes_per_vehicle: (transitions / (vehicles * steps)).max(1),
        scene_every: 50,
        ..SynthConfig::default()
    };
    let report = bench_ingest(cfg, 3)?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
