//! `cargo run --release -p hdsac-ingest --example synthetic_recording -- OUT.mcap [transitions]`:
//! writes the benchmark's synthetic session (4 vehicles, 500-step episodes, 259-float
//! observations, a scene every 50 steps; about 1.07 kB of MCAP per transition) straight to a
//! file, for measuring `hdsac ingest` and `hdsac inspect` on recordings of any size (4 GB:
//! 3750000 transitions).

use hdsac_ingest::bench::bench_config;
use hdsac_ingest::record::{Recorder, RecorderOptions};
use hdsac_ingest::synth::record_synthetic;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = args
        .next()
        .ok_or("usage: synthetic_recording OUT.mcap [transitions]")?;
    let transitions: usize = args.next().map_or(Ok(100_000), |s| s.parse())?;
    let file = std::io::BufWriter::new(std::fs::File::create(&out)?);
    let mut rec = Recorder::new(file, RecorderOptions::default())?;
    let messages = record_synthetic(&mut rec, bench_config(transitions))?;
    rec.finish()?;
    println!(
        "{out}: {messages} messages, {} bytes",
        std::fs::metadata(&out)?.len()
    );
    Ok(())
}
