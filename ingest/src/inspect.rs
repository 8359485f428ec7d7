//! Summaries of a recording or a replay table: the library side of `hdsac inspect`.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use hdsac_dataset::TransitionColumns;
use hdsac_dataset::table::{self, TableError};

use crate::assemble::AssemblerConfig;
use crate::decode::DecoderRegistry;
use crate::ingest::{is_mcap, provenance};
use crate::mcap_read::ReadLimits;
use crate::pipeline::read_recording;

/// What a recording or table holds, in the terms of learning.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Summary {
    /// "recording" or "table".
    pub kind: &'static str,
    pub path: PathBuf,
    pub vehicles: Vec<String>,
    pub episodes: u64,
    pub transitions: u64,
    pub human_transitions: u64,
    pub takeover_starts: u64,
    /// Fraction of transitions under human control.
    pub takeover_rate: f64,
    pub total_cost: f64,
    pub total_reward: f64,
    pub successes: u64,
    pub success_rate: f64,
    /// First and last transition stamp (ns).
    pub time_span_ns: Option<(i64, i64)>,
    pub duration_s: f64,
    /// Messages read (recordings).
    pub messages: Option<u64>,
    /// Problems skipped while reading (recordings).
    pub issues: Option<u64>,
    pub recordings: Option<u64>,
}

#[derive(Debug, thiserror::Error)]
pub enum InspectError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Table(#[from] TableError),
    /// The file has no MCAP magic (at its start or its end): not a recording.
    #[error("{} is not an MCAP file (no MCAP magic)", path.display())]
    NotMcap { path: PathBuf },
}

fn ratio(a: u64, b: u64) -> f64 {
    if b == 0 { 0.0 } else { a as f64 / b as f64 }
}

/// Figures computed from rows alone.
fn from_columns(kind: &'static str, path: &Path, c: &TransitionColumns, successes: u64) -> Summary {
    let vehicles: BTreeSet<&str> = c.vehicle_id.iter().map(String::as_str).collect();
    let episodes: BTreeSet<(&str, u64)> = c
        .vehicle_id
        .iter()
        .map(String::as_str)
        .zip(c.episode_id.iter().copied())
        .collect();
    let human = c.human_rows() as u64;
    let n = c.len() as u64;
    let span = c.stamp_ns.iter().fold(None, |acc: Option<(i64, i64)>, &t| {
        Some(acc.map_or((t, t), |(a, b)| (a.min(t), b.max(t))))
    });
    Summary {
        kind,
        path: path.to_owned(),
        vehicles: vehicles.into_iter().map(str::to_owned).collect(),
        episodes: episodes.len() as u64,
        transitions: n,
        human_transitions: human,
        takeover_starts: c.takeover_start.iter().filter(|&&b| b).count() as u64,
        takeover_rate: ratio(human, n),
        total_cost: c.cost.iter().map(|&x| f64::from(x)).sum(),
        total_reward: c.reward.iter().map(|&x| f64::from(x)).sum(),
        successes,
        success_rate: ratio(successes, episodes.len() as u64),
        time_span_ns: span,
        duration_s: span.map_or(0.0, |(a, b)| (b - a) as f64 * 1e-9),
        messages: None,
        issues: None,
        recordings: None,
    }
}

/// Summarises an MCAP file (a file) or a replay table (a directory).
///
/// # Errors
/// [`InspectError`] when the path cannot be read or is not an MCAP file
/// ([`InspectError::NotMcap`]); damage inside a recording is counted in `issues`.
pub fn inspect_path(path: &Path) -> Result<Summary, InspectError> {
    if path.is_dir() {
        let (info, columns) = table::read_table(path)?;
        let mut s = from_columns("table", path, &columns, info.counts.successes);
        s.recordings = Some(info.counts.recordings);
        return Ok(s);
    }
    let bytes = std::fs::read(path).map_err(|source| InspectError::Read {
        path: path.to_owned(),
        source,
    })?;
    if !is_mcap(&bytes) {
        return Err(InspectError::NotMcap {
            path: path.to_owned(),
        });
    }
    let source = path
        .file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    let read = read_recording(
        &bytes,
        &source,
        &DecoderRegistry::hdsac(),
        AssemblerConfig::default(),
        &ReadLimits::default(),
    );
    let p = provenance(path, &bytes, "", &read);
    let mut s = from_columns("recording", path, &read.columns, p.successes);
    s.messages = Some(read.scan.messages);
    s.issues = Some(p.issues);
    Ok(s)
}
