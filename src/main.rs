//! The `hdsac` command.

fn main() -> anyhow::Result<()> {
    println!("hdsac: under construction");
    Ok(())
}
