//! `cargo run --release -p hdsac-train --example bench_train`
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let r = hdsac_train::bench::bench_train(&hdsac_train::bench::BenchOptions::default())?;
    println!("{}", r.formula);
    println!("{}", serde_json::to_string_pretty(&r)?);
    Ok(())
}
