//! `hdsac schemas`: the wire schemas hdsac speaks, for programs in other languages (the
//! MetaDrive bridge builds its Python message classes from `--descriptor-set`).

use std::io::Write;
use std::path::PathBuf;

use anyhow::Context;
use hdsac_schemas::{HDSAC_V1_DESCRIPTOR_SET, Topic};

/// Print the zenoh keys and protobuf messages of hdsac.v1, or write their descriptor set.
#[derive(Debug, Clone, clap::Args)]
pub struct SchemasArgs {
    /// Write the serialized `google.protobuf.FileDescriptorSet` of `hdsac/v1/hdsac.proto` (the
    /// same bytes every MCAP channel carries as its schema) to FILE; `-` writes to stdout.
    #[arg(long, value_name = "FILE")]
    pub descriptor_set: Option<PathBuf>,
}

/// `hdsac schemas`.
///
/// # Errors
/// When FILE cannot be written.
pub fn run(args: &SchemasArgs) -> anyhow::Result<()> {
    match &args.descriptor_set {
        Some(p) if p.as_os_str() == "-" => std::io::stdout()
            .lock()
            .write_all(HDSAC_V1_DESCRIPTOR_SET)
            .context("writing the descriptor set to stdout"),
        Some(p) => {
            // Write next to the target and rename, so a reader never sees half a file.
            let tmp = p.with_extension("fds.partial");
            std::fs::write(&tmp, HDSAC_V1_DESCRIPTOR_SET)
                .and_then(|()| std::fs::rename(&tmp, p))
                .with_context(|| format!("writing the descriptor set to {}", p.display()))
        }
        None => {
            println!(
                "package {} (protobuf, zenoh encoding application/protobuf)",
                hdsac_schemas::PACKAGE
            );
            for t in Topic::ALL {
                println!(
                    "  hdsac/v1/<vehicle_id>/{:<10} {}",
                    t.suffix(),
                    t.message_name()
                );
            }
            Ok(())
        }
    }
}
