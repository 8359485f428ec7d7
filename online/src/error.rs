//! Errors of the online crate.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum OnlineError {
    #[error("zenoh: {what}: {message}")]
    Zenoh { what: String, message: String },
    #[error(transparent)]
    Sim(#[from] hdsac_sim::SimError),
    #[error(transparent)]
    Record(#[from] hdsac_ingest::RecordError),
    #[error(transparent)]
    Registry(#[from] hdsac_train::RegistryError),
    #[error(transparent)]
    Checkpoint(#[from] hdsac_train::CheckpointError),
    #[error(transparent)]
    Train(#[from] hdsac_train::TrainError),
    #[error(transparent)]
    Buffer(#[from] hdsac_dataset::BufferError),
    #[error(transparent)]
    Columns(#[from] hdsac_dataset::ColumnsError),
    #[error(transparent)]
    VehicleId(#[from] hdsac_schemas::VehicleIdError),
    #[error(transparent)]
    Security(#[from] crate::security::SecurityError),
    #[error("cannot create {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("the {0} thread panicked")]
    Panicked(&'static str),
    #[error("invalid session config: {0}")]
    Config(String),
    /// The vehicles did not announce themselves, or announced what the session cannot drive.
    #[error("vehicle handshake: {0}")]
    Handshake(String),
    /// The algorithm (a checkpoint, a resumed run) and the vehicles disagree on sizes.
    #[error(
        "{origin} has obs {} action {}, but the vehicles announce obs {} action {} (layout {layout:?});          no action was sent",
        algo.obs, algo.action, vehicle.obs, vehicle.action
    )]
    DimsMismatch {
        origin: String,
        algo: hdsac_dataset::Dims,
        vehicle: hdsac_dataset::Dims,
        layout: String,
    },
    #[error("live view: {0}")]
    View(String),
}

impl OnlineError {
    /// Wraps a zenoh error (a boxed `dyn Error`, which thiserror cannot take as a source).
    pub fn zenoh(what: impl Into<String>, e: impl std::fmt::Display) -> Self {
        Self::Zenoh {
            what: what.into(),
            message: e.to_string(),
        }
    }
}
