//! Recordings in, replay table out: the library side of `hdsac ingest`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use hdsac_dataset::table::{self, NewRecording, RecordingProvenance, TableError, TableInfo};
use hdsac_dataset::{Dims, TransitionColumns};

use crate::assemble::{AssemblerConfig, AssemblyReport};
use crate::decode::DecoderRegistry;
use crate::mcap_read::{ReadLimits, ScanReport};
use crate::pipeline::{DecodeReport, RecordingRead, read_recording};

/// Ingest settings.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct IngestOptions {
    pub assembler: AssemblerConfig,
    pub limits: ReadLimits,
    /// Files read in parallel (1: one core).
    pub threads: usize,
}

impl Default for IngestOptions {
    fn default() -> Self {
        Self {
            assembler: AssemblerConfig::default(),
            limits: ReadLimits::default(),
            threads: std::thread::available_parallelism().map_or(1, std::num::NonZero::get),
        }
    }
}

/// What happened to one input file.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct FileReport {
    pub path: PathBuf,
    pub size_bytes: u64,
    pub blake3: String,
    /// Already in the table (append): not read.
    pub skipped_duplicate: bool,
    pub transitions: u64,
    pub scan: Option<ScanReport>,
    pub decode: Option<DecodeReport>,
    pub assembly: Option<AssemblyReport>,
}

/// What an ingest did.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct IngestReport {
    pub files: Vec<FileReport>,
    pub transitions_added: u64,
    pub table: TableInfo,
    pub elapsed_s: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum IngestError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: vectors of {found:?}, the other inputs have {expected:?}")]
    DimsMismatch {
        path: PathBuf,
        expected: Dims,
        found: Dims,
    },
    #[error("no input has any transition, so the table's dimensions are unknown")]
    NoDims,
    #[error(transparent)]
    Table(#[from] TableError),
}

/// Provenance of one recording from what was read.
#[must_use]
pub fn provenance(
    path: &Path,
    bytes: &[u8],
    hash: &str,
    read: &RecordingRead,
) -> RecordingProvenance {
    let a = &read.assembly;
    RecordingProvenance {
        file_name: path
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned()),
        size_bytes: bytes.len() as u64,
        blake3: hash.to_owned(),
        messages: read.scan.messages,
        transitions: read.columns.len() as u64,
        episodes: a.episodes.values().filter(|e| e.transitions > 0).count() as u64,
        successes: a
            .episodes
            .values()
            .filter(|e| e.transitions > 0 && e.success == Some(true))
            .count() as u64,
        issues: read.scan.issue_counts.values().sum::<u64>()
            + read.decode.malformed.values().sum::<u64>()
            + a.rejected_total()
            + a.gap_count,
    }
}

/// blake3 of a file's bytes, hex.
#[must_use]
pub fn hash_bytes(bytes: &[u8]) -> String {
    blake3::hash(bytes).to_hex().to_string()
}

struct Loaded {
    path: PathBuf,
    bytes_len: u64,
    hash: String,
    read: Option<(RecordingProvenance, RecordingRead)>,
}

fn load(
    path: &Path,
    skip: &dyn Fn(&str) -> bool,
    opts: &IngestOptions,
) -> Result<Loaded, IngestError> {
    let bytes = std::fs::read(path).map_err(|source| IngestError::Read {
        path: path.to_owned(),
        source,
    })?;
    let hash = hash_bytes(&bytes);
    let read = if skip(&hash) {
        None
    } else {
        let source = path
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        let r = read_recording(
            &bytes,
            &source,
            &DecoderRegistry::hdsac(),
            opts.assembler,
            &opts.limits,
        );
        Some((provenance(path, &bytes, &hash, &r), r))
    };
    Ok(Loaded {
        path: path.to_owned(),
        bytes_len: bytes.len() as u64,
        hash,
        read,
    })
}

/// Ingests `paths` into the table at `out_dir`: a new table, or with `append` added to the
/// existing one (recordings already in it are skipped by hash).
///
/// # Errors
/// See [`IngestError`]. Damage inside a recording is not an error: it is in the report.
pub fn ingest_files(
    paths: &[PathBuf],
    out_dir: &Path,
    append: bool,
) -> Result<IngestReport, IngestError> {
    ingest_files_with(paths, out_dir, append, &IngestOptions::default())
}

/// [`ingest_files`] with explicit options.
///
/// # Errors
/// See [`IngestError`].
pub fn ingest_files_with(
    paths: &[PathBuf],
    out_dir: &Path,
    append: bool,
    opts: &IngestOptions,
) -> Result<IngestReport, IngestError> {
    let started = Instant::now();
    let existing = if append && out_dir.join(table::INFO_FILE).exists() {
        Some(table::read_info(out_dir)?)
    } else {
        None
    };
    let skip = |hash: &str| existing.as_ref().is_some_and(|i| i.has_recording(hash));
    let loaded = load_all(paths, &skip, opts)?;

    let mut dims = existing.as_ref().map(|i| i.dims).or(opts.assembler.dims);
    for l in &loaded {
        if let Some((_, r)) = &l.read {
            if r.columns.is_empty() {
                continue;
            }
            let found = r.columns.dims();
            match dims {
                None => dims = Some(found),
                Some(expected) if expected != found => {
                    return Err(IngestError::DimsMismatch {
                        path: l.path.clone(),
                        expected,
                        found,
                    });
                }
                Some(_) => {}
            }
        }
    }
    let Some(dims) = dims else {
        return Err(IngestError::NoDims);
    };
    // Files with no rows carry dims (0, 0); give them the table's so they can be recorded.
    let empty = TransitionColumns::new(dims);
    let new: Vec<NewRecording<'_>> = loaded
        .iter()
        .filter_map(|l| l.read.as_ref())
        .map(|(p, r)| NewRecording {
            provenance: p,
            columns: if r.columns.is_empty() {
                &empty
            } else {
                &r.columns
            },
        })
        .collect();
    let outcome = if append {
        table::append_table(out_dir, dims, &new)?
    } else {
        table::write_table(out_dir, dims, &new)?
    };
    let added: std::collections::HashSet<&String> = outcome.added.iter().collect();
    let mut transitions_added = 0;
    let files = loaded
        .into_iter()
        .map(|l| {
            let (transitions, scan, decode, assembly) = match l.read {
                Some((p, r)) => {
                    if added.contains(&p.blake3) {
                        transitions_added += p.transitions;
                    }
                    (
                        p.transitions,
                        Some(r.scan),
                        Some(r.decode),
                        Some(r.assembly),
                    )
                }
                None => (0, None, None, None),
            };
            FileReport {
                skipped_duplicate: scan.is_none() || !added.contains(&l.hash),
                path: l.path,
                size_bytes: l.bytes_len,
                blake3: l.hash,
                transitions,
                scan,
                decode,
                assembly,
            }
        })
        .collect();
    Ok(IngestReport {
        files,
        transitions_added,
        table: outcome.info,
        elapsed_s: started.elapsed().as_secs_f64(),
    })
}

fn load_all(
    paths: &[PathBuf],
    skip: &(dyn Fn(&str) -> bool + Sync),
    opts: &IngestOptions,
) -> Result<Vec<Loaded>, IngestError> {
    let threads = opts.threads.clamp(1, paths.len().max(1));
    if threads == 1 {
        return paths.iter().map(|p| load(p, skip, opts)).collect();
    }
    // One file per task, results kept in input order so the table is deterministic.
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut slots: Vec<Option<Result<Loaded, IngestError>>> =
        (0..paths.len()).map(|_| None).collect();
    let results = std::sync::Mutex::new(&mut slots);
    std::thread::scope(|s| {
        for _ in 0..threads {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(p) = paths.get(i) else { break };
                    let r = load(p, skip, opts);
                    if let Ok(mut g) = results.lock() {
                        g[i] = Some(r);
                    }
                }
            });
        }
    });
    slots
        .into_iter()
        .zip(paths)
        .map(|(r, p)| {
            r.unwrap_or_else(|| {
                Err(IngestError::Read {
                    path: p.clone(),
                    source: std::io::Error::other("reader thread failed"),
                })
            })
        })
        .collect()
}
