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
