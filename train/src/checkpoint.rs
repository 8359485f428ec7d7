//! Checkpoints: a directory with `weights.safetensors` (every network, target and optimiser
//! moment, f32, candle-style names) and `manifest.json` (algorithm, config, dims, counters,
//! rng states, data provenance, and the blake3 and size of the weights file).
//!
//! A save commits as one step: the new weights are written to a temporary file and fsynced,
//! the weights they replace are kept as `weights.prev.safetensors`, the new ones renamed into
//! place, then the manifest naming their hash is written the same way, last, and the
//! directory fsynced; the previous weights are then removed. The manifest is the commit
//! point: a save killed before it leaves the old manifest, whose hash names the previous
//! weights, and a read falls back to them. Reads verify the hash, so weights that do not
//! match their manifest (flipped bytes, files from two saves) are refused.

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
    /// The weights file is not the one the manifest was written with (damaged, or from
    /// another save), and no kept previous weights match it either.
    #[error(
        "checkpoint {dir}: weights do not match the manifest's blake3 ({found_bytes} bytes \
         with blake3 {found}, the manifest names {expected_bytes} bytes with blake3 {expected}); \
         the checkpoint is damaged or mixed from two saves"
    )]
    WeightsMismatch {
        dir: PathBuf,
        expected: String,
        expected_bytes: u64,
        found: String,
        found_bytes: u64,
    },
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
    /// blake3 (hex) of the weights file this manifest commits. Absent in checkpoints written
    /// before it existed: those still load, unverified.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights_blake3: Option<String>,
    /// Size in bytes of that weights file (absent with `weights_blake3`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights_bytes: Option<u64>,
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> CheckpointError + '_ {
    move |source| CheckpointError::Io {
        path: path.to_owned(),
        source,
    }
}

/// The weights a save replaces, kept until its manifest is committed.
pub const PREVIOUS_WEIGHTS_FILE: &str = "weights.prev.safetensors";

fn tmp_path(path: &Path) -> PathBuf {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    PathBuf::from(tmp)
}

/// Writes `bytes` to `path`'s temporary sibling and fsyncs it; returns the temporary path.
fn write_synced_tmp(path: &Path, bytes: &[u8]) -> Result<PathBuf, CheckpointError> {
    use std::io::Write as _;
    let tmp = tmp_path(path);
    let mut f = std::fs::File::create(&tmp).map_err(io_err(&tmp))?;
    f.write_all(bytes).map_err(io_err(&tmp))?;
    f.sync_all().map_err(io_err(&tmp))?;
    Ok(tmp)
}

/// fsyncs the directory holding `path`, so that renames in it survive a power cut.
fn sync_parent(path: &Path) -> Result<(), CheckpointError> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    // Directories cannot be opened for syncing everywhere (Windows): there the rename is what
    // the platform offers.
    match std::fs::File::open(dir).and_then(|d| d.sync_all()) {
        Err(e) if cfg!(unix) => Err(io_err(dir)(e)),
        _ => Ok(()),
    }
}

/// Removes `path`; one that is not there is no error.
fn remove_if_present(path: &Path) -> Result<(), CheckpointError> {
    match std::fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(io_err(path)(e)),
        _ => Ok(()),
    }
}

/// Writes `bytes` to `path` through a temporary file and a rename, so readers see the old file
/// or the new one, never a torn write; the file and its directory are fsynced, so the new file
/// is on disk when this returns.
///
/// # Errors
/// [`CheckpointError::Io`] naming the path that failed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), CheckpointError> {
    let tmp = write_synced_tmp(path, bytes)?;
    std::fs::rename(&tmp, path).map_err(io_err(path))?;
    sync_parent(path)
}

/// `(blake3 hex, size)` of some bytes, as a manifest names its weights.
fn fingerprint(bytes: &[u8]) -> (String, u64) {
    (blake3::hash(bytes).to_hex().to_string(), bytes.len() as u64)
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

/// Writes `algo` (and optionally the sampler) to checkpoint directory `dir`, committing weights
/// and manifest as one step (see the module docs): a save killed at any point leaves either
/// the previous checkpoint or the new one readable, never a mix of the two.
///
/// # Errors
/// IO or serialisation errors.
pub fn save_checkpoint(
    dir: &Path,
    algo: &dyn Algorithm,
    sampler: Option<&Sampler>,
    provenance: &[String],
) -> Result<Manifest, CheckpointError> {
    save_checkpoint_stopping_at(dir, algo, sampler, provenance, None)
}

/// Points inside [`save_checkpoint`] where crash-safety tests stop a save, as a kill would.
#[doc(hidden)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SaveStop {
    /// The new weights are in place, the manifest is still the previous save's.
    AfterWeightsRenamed,
}

/// [`save_checkpoint`] that returns early at `stop`, leaving the directory as a kill there
/// would; for crash-safety tests.
///
/// # Errors
/// As [`save_checkpoint`].
#[doc(hidden)]
pub fn save_checkpoint_stopping_at(
    dir: &Path,
    algo: &dyn Algorithm,
    sampler: Option<&Sampler>,
    provenance: &[String],
    stop: Option<SaveStop>,
) -> Result<Manifest, CheckpointError> {
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let state = algo.state();
    let meta = HashMap::from([("algorithm".to_owned(), state.algorithm.clone())]);
    let bytes = weights_bytes(&state, Some(meta))?;
    let (hash, size) = fingerprint(&bytes);
    let wpath = dir.join(WEIGHTS_FILE);
    let tmp = write_synced_tmp(&wpath, &bytes)?;
    keep_committed_weights(dir)?;
    std::fs::rename(&tmp, &wpath).map_err(io_err(&wpath))?;
    sync_parent(&wpath)?;
    let manifest = Manifest {
        format_version: FORMAT_VERSION,
        algorithm: state.algorithm.clone(),
        dims: state.dims,
        config: state.config.clone(),
        state: state.scalars.clone(),
        sampler: sampler.map(Sampler::state),
        provenance: provenance.to_vec(),
        tensors: state.tensors.iter().map(|t| t.name.clone()).collect(),
        weights_blake3: Some(hash),
        weights_bytes: Some(size),
    };
    if stop == Some(SaveStop::AfterWeightsRenamed) {
        return Ok(manifest);
    }
    let json = serde_json::to_vec_pretty(&manifest)?;
    write_atomic(&dir.join(MANIFEST_FILE), &json)?;
    // Committed: the previous weights are no longer named by anything.
    remove_if_present(&dir.join(PREVIOUS_WEIGHTS_FILE))?;
    Ok(manifest)
}

/// Before a save replaces `weights.safetensors`: makes sure the weights the current manifest
/// commits stay readable as `weights.prev.safetensors` until the new manifest is written.
/// Those are `weights.safetensors` itself (given a second name: a hard link, or a copy where
/// links are not available), or, after an earlier save was interrupted before its manifest,
/// the previous weights already kept (left as they are).
fn keep_committed_weights(dir: &Path) -> Result<(), CheckpointError> {
    let (wpath, prev) = (dir.join(WEIGHTS_FILE), dir.join(PREVIOUS_WEIGHTS_FILE));
    let Ok(current) = std::fs::read(&wpath) else {
        return Ok(());
    };
    let committed_hash = std::fs::read(dir.join(MANIFEST_FILE))
        .ok()
        .and_then(|m| serde_json::from_slice::<Manifest>(&m).ok())
        .and_then(|m| m.weights_blake3);
    if let Some(hash) = committed_hash
        && fingerprint(&current).0 != hash
    {
        // Not what the manifest commits: the kept previous weights are (or nothing is).
        return Ok(());
    }
    remove_if_present(&prev)?;
    if std::fs::hard_link(&wpath, &prev).is_err() {
        std::fs::write(&prev, &current).map_err(io_err(&prev))?;
    }
    Ok(())
}

/// The weights bytes `manifest` commits: `weights.safetensors` when it matches the manifest's
/// hash, else the previous weights a save interrupted before its manifest left beside it.
/// A manifest without a hash (written before there was one) takes the weights unverified.
fn committed_weights(dir: &Path, manifest: &Manifest) -> Result<Vec<u8>, CheckpointError> {
    let wpath = dir.join(WEIGHTS_FILE);
    let bytes = std::fs::read(&wpath).map_err(io_err(&wpath))?;
    let Some(expected) = &manifest.weights_blake3 else {
        return Ok(bytes);
    };
    let expected_bytes = manifest.weights_bytes;
    let matches = |b: &[u8]| {
        let (hash, size) = fingerprint(b);
        &hash == expected && expected_bytes.is_none_or(|n| n == size)
    };
    if matches(&bytes) {
        return Ok(bytes);
    }
    if let Ok(old) = std::fs::read(dir.join(PREVIOUS_WEIGHTS_FILE))
        && matches(&old)
    {
        return Ok(old);
    }
    let (found, found_bytes) = fingerprint(&bytes);
    Err(CheckpointError::WeightsMismatch {
        dir: dir.to_owned(),
        expected: expected.clone(),
        expected_bytes: expected_bytes.unwrap_or_default(),
        found,
        found_bytes,
    })
}

/// Reads a checkpoint directory into an [`AlgoState`] plus its manifest, after checking that
/// the weights are the ones the manifest commits (its blake3 and size).
///
/// # Errors
/// IO, format, or dtype errors; [`CheckpointError::WeightsMismatch`] when the weights are not
/// the manifest's.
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
    let bytes = committed_weights(dir, &manifest)?;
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
