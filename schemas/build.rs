//! Compiles the .proto files with protox (pure Rust, no system protoc) and generates the prost
//! types. The FileDescriptorSets are written to OUT_DIR too: they are the MCAP schemas.

use std::path::PathBuf;

use prost::Message as _;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=proto");
    let out = PathBuf::from(std::env::var("OUT_DIR")?);

    let hdsac = protox::compile(["hdsac/v1/hdsac.proto"], ["proto"])?;
    let foxglove = protox::compile(["foxglove/SceneUpdate.proto"], ["proto"])?;
    std::fs::write(out.join("hdsac_v1.fds"), hdsac.encode_to_vec())?;
    std::fs::write(out.join("foxglove.fds"), foxglove.encode_to_vec())?;

    let mut all = hdsac;
    all.file.extend(foxglove.file);
    prost_build::Config::new()
        // google.protobuf types come from prost-types' well-known types.
        .compile_well_known_types()
        .compile_fds(all)?;
    Ok(())
}
