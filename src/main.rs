//! The `hdsac` command.

// Not yet called by a command: the lead wires `render` into the CLI.
#[allow(dead_code)]
mod render;

fn main() -> anyhow::Result<()> {
    println!("hdsac: under construction");
    Ok(())
}
