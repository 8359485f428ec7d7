//! Checkpoints: a directory with `weights.safetensors` (every network, target and optimiser
//! moment, f32, candle-style names) and `manifest.json` (algorithm, config, dims, counters,
//! rng states, data provenance). Both are written atomically (temp file + rename); the
//! manifest is written last, so a directory with a manifest has complete weights.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use hdsac_dataset::{Dims, Sampler, SamplerState};
use safetensors::{Dtype, SafeTensors, tensor::TensorView};

use crate::algo::{AlgoState, Algorithm, NamedTensor};

/// Current manifest format.
pub const FORMAT_VERSION: u32 = 1;
pub const WEIGHTS_FILE: &str = "weights.safetensors";
pub const MANIFEST_FILE: &str = "manifest.json";

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    #[error("io error on {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("safetensors: {0}")]
    Safetensors(#[from] safetensors::SafeTensorError),
    #[error("json: {0}")]
    Json(#[from] serde_json::Error),
    #[error("checkpoint is for algorithm {found}, expected {expected}")]
    Algorithm { expected: String, found: String },
    #[error("checkpoint dims {found:?} do not match the model's {expected:?}")]
    Dims { expected: Dims, found: Option<Dims> },
    #[error("checkpoint network architecture {found} does not match the model's {expected}")]
    Architecture { expected: String, found: String },
    #[error("tensor {0} missing from checkpoint")]
    MissingTensor(String),
    #[error("tensor {name} has shape {found:?}, expected {expected:?}")]
    Shape {
        name: String,
        expected: Vec<usize>,
        found: Vec<usize>,
    },
    #[error("tensor {name} has dtype {found}, expected F32")]
    Dtype { name: String, found: String },
    #[error("manifest format version {found} is not supported (this build reads {supported})")]
    Version { found: u32, supported: u32 },
}

/// The JSON half of a checkpoint.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Manifest {
    pub format_version: u32,
    pub algorithm: String,
    pub dims: Option<Dims>,
    pub config: serde_json::Value,
    /// Step counters, optimiser steps, log_alpha, sigma_bar, algorithm rng state.
    pub state: serde_json::Value,
    /// The minibatch sampler's rng, so that resumed training draws the same batches.
    pub sampler: Option<SamplerState>,
    /// Where the training data came from (replay tables, recordings with hashes, ...).
    pub provenance: Vec<String>,
    /// Tensor names in the weights file.
    pub tensors: Vec<String>,
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.to_owned(),
        source,
    }
}

/// Writes `bytes` to `path` through a temporary file and a rename, so readers see the old file
/// or the new one, never a torn write.
///
/// # Errors
/// [`CheckpointError::Io`] naming the path that failed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).map_err(io_err(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io_err(path))
}

/// Serialises an algorithm state's tensors to safetensors bytes.
///
/// # Errors
/// A safetensors error (should not happen for well-formed shapes).
pub fn weights_bytes(
    state: &AlgoState,
    metadata: Option<HashMap<String, String>>,
) -> Result<Vec<u8>, CheckpointError> {
    let raw: Vec<(String, Vec<usize>, Vec<u8>)> = state
        .tensors
        .iter()
        .map(|t| {
            let bytes: Vec<u8> = t.data.iter().flat_map(|v| v.to_le_bytes()).collect();
            (t.name.clone(), t.shape.clone(), bytes)
        })
        .collect();
    let mut views = Vec::with_capacity(raw.len());
    for (name, shape, bytes) in &raw {
        views.push((
            name.as_str(),
            TensorView::new(Dtype::F32, shape.clone(), bytes)?,
        ));
    }
    Ok(safetensors::serialize(views, metadata)?)
}

/// Reads f32 tensors from safetensors bytes (the inverse of [`weights_bytes`]): the tensors
/// named in `names`, in that order, or with `None` every tensor, sorted by name.
///
/// # Errors
/// Malformed bytes, a missing tensor, or a dtype other than F32.
pub fn weights_from_bytes(
    bytes: &[u8],
    names: Option<&[String]>,
) -> Result<Vec<NamedTensor>, CheckpointError> {
    let st = SafeTensors::deserialize(bytes)?;
    let all: Vec<String>;
    let names = match names {
        Some(n) => n,
        None => {
            let mut n: Vec<String> = st.names().into_iter().map(str::to_owned).collect();
            n.sort_unstable();
            all = n;
            &all
        }
    };
    let mut tensors = Vec::with_capacity(names.len());
    for name in names {
        let v = st.tensor(name)?;
        if v.dtype() != Dtype::F32 {
            return Err(CheckpointError::Dtype {
                name: name.clone(),
                found: format!("{:?}", v.dtype()),
            });
        }
        let data = v
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        tensors.push(NamedTensor {
            name: name.clone(),
            shape: v.shape().to_vec(),
            data,
        });
    }
    Ok(tensors)
}

/// The `__metadata__` of safetensors bytes (empty when they have none).
///
/// # Errors
/// Malformed bytes.
pub fn weights_metadata(bytes: &[u8]) -> Result<HashMap<String, String>, CheckpointError> {
    let (_, meta) = SafeTensors::read_metadata(bytes)?;
    Ok(meta.metadata().clone().unwrap_or_default())
}

/// Writes `algo` (and optionally the sampler) to checkpoint directory `dir`.
///
/// # Errors
/// IO or serialisation errors.
pub fn save_checkpoint(
    dir: &Path,
    algo: &dyn Algorithm,
    sampler: Option<&Sampler>,
    provenance: &[String],
) -> Result<Manifest, CheckpointError> {
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let state = algo.state();
    let meta = HashMap::from([("algorithm".to_owned(), state.algorithm.clone())]);
    let bytes = weights_bytes(&state, Some(meta))?;
    write_atomic(&dir.join(WEIGHTS_FILE), &bytes)?;
    let manifest = Manifest {
        format_version: FORMAT_VERSION,
        algorithm: state.algorithm.clone(),
        dims: state.dims,
        config: state.config.clone(),
        state: state.scalars.clone(),
        sampler: sampler.map(Sampler::state),
        provenance: provenance.to_vec(),
        tensors: state.tensors.iter().map(|t| t.name.clone()).collect(),
    };
    let json = serde_json::to_vec_pretty(&manifest)?;
    write_atomic(&dir.join(MANIFEST_FILE), &json)?;
    Ok(manifest)
}

/// Reads a checkpoint directory into an [`AlgoState`] plus its manifest.
///
/// # Errors
/// IO, format, or dtype errors.
pub fn read_checkpoint(dir: &Path) -> Result<(AlgoState, Manifest), CheckpointError> {
    let mpath = dir.join(MANIFEST_FILE);
    let manifest: Manifest =
        serde_json::from_slice(&std::fs::read(&mpath).map_err(io_err(&mpath))?)?;
    if manifest.format_version != FORMAT_VERSION {
        return Err(CheckpointError::Version {
            found: manifest.format_version,
            supported: FORMAT_VERSION,
        });
    }
    let wpath = dir.join(WEIGHTS_FILE);
    let bytes = std::fs::read(&wpath).map_err(io_err(&wpath))?;
    let tensors = weights_from_bytes(&bytes, Some(&manifest.tensors))?;
    let state = AlgoState {
        algorithm: manifest.algorithm.clone(),
        dims: manifest.dims,
        tensors,
        config: manifest.config.clone(),
        scalars: manifest.state.clone(),
    };
    Ok((state, manifest))
}

/// Loads a checkpoint into `algo` (refusing other algorithms, dims or architectures) and
/// restores the sampler's stream when both are given.
///
/// # Errors
/// See [`read_checkpoint`] and [`Algorithm::load_state`].
pub fn load_checkpoint(
    dir: &Path,
    algo: &mut dyn Algorithm,
    sampler: Option<&mut Sampler>,
) -> Result<Manifest, CheckpointError> {
    let (state, manifest) = read_checkpoint(dir)?;
    algo.load_state(&state)?;
    if let (Some(s), Some(st)) = (sampler, manifest.sampler.as_ref()) {
        s.set_state(st);
    }
    Ok(manifest)
}
