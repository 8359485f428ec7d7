//! Summaries of a recording or a replay table: the library side of `hdsac inspect`. Both are
//! read a batch of rows at a time (a recording through the scan's window, a table a record
//! batch at a time), so a file or table of any size fits in memory.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use hdsac_dataset::TransitionColumns;
use hdsac_dataset::table::{self, TableError};

use crate::assemble::AssemblerConfig;
use crate::decode::DecoderRegistry;
use crate::ingest::{is_mcap_source, provenance};
use crate::mcap_read::{FileSource, ReadAt, ReadLimits};
use crate::pipeline::{STREAM_BATCH_ROWS, read_stream_with};
use crate::ros2_bag::{Ros2BagConfig, Ros2BagReport};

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
    /// A ROS 2 bag's topics (type, messages, use) and drive (ticks, episodes, refusals).
    pub ros2: Option<Ros2BagReport>,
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

/// Figures computed from rows alone, a batch at a time.
#[derive(Debug, Default)]
struct Tally {
    /// Episode ids per vehicle.
    episodes: BTreeMap<String, BTreeSet<u64>>,
    transitions: u64,
    human: u64,
    takeover_starts: u64,
    cost: f64,
    reward: f64,
    span: Option<(i64, i64)>,
}

impl Tally {
    fn add(&mut self, c: &TransitionColumns) {
        for (v, &e) in c.vehicle_id.iter().zip(&c.episode_id) {
            match self.episodes.get_mut(v) {
                Some(ids) => {
                    ids.insert(e);
                }
                None => {
                    self.episodes.insert(v.clone(), BTreeSet::from([e]));
                }
            }
        }
        self.transitions += c.len() as u64;
        self.human += c.human_rows() as u64;
        self.takeover_starts += c.takeover_start.iter().filter(|&&b| b).count() as u64;
        // Summed one by one in row order: the same figure as one pass over the whole table.
        for &x in &c.cost {
            self.cost += f64::from(x);
        }
        for &x in &c.reward {
            self.reward += f64::from(x);
        }
        for &t in &c.stamp_ns {
            self.span = Some(self.span.map_or((t, t), |(a, b)| (a.min(t), b.max(t))));
        }
    }

    fn summary(self, kind: &'static str, path: &Path, successes: u64) -> Summary {
        let episodes: u64 = self.episodes.values().map(|ids| ids.len() as u64).sum();
        let n = self.transitions;
        Summary {
            kind,
            path: path.to_owned(),
            vehicles: self.episodes.into_keys().collect(),
            episodes,
            transitions: n,
            human_transitions: self.human,
            takeover_starts: self.takeover_starts,
            takeover_rate: ratio(self.human, n),
            total_cost: self.cost,
            total_reward: self.reward,
            successes,
            success_rate: ratio(successes, episodes),
            time_span_ns: self.span,
            duration_s: self.span.map_or(0.0, |(a, b)| (b - a) as f64 * 1e-9),
            messages: None,
            issues: None,
            recordings: None,
            ros2: None,
        }
    }
}

/// Summarises an MCAP file (a file) or a replay table (a directory); a ROS 2 bag is read with
/// the default [`Ros2BagConfig`].
///
/// # Errors
/// [`InspectError`] when the path cannot be read or is not an MCAP file
/// ([`InspectError::NotMcap`]); damage inside a recording is counted in `issues`.
pub fn inspect_path(path: &Path) -> Result<Summary, InspectError> {
    inspect_path_with(path, &Ros2BagConfig::default())
}

/// [`inspect_path`] reading a ROS 2 bag with `ros2`.
///
/// # Errors
/// See [`inspect_path`].
pub fn inspect_path_with(path: &Path, ros2: &Ros2BagConfig) -> Result<Summary, InspectError> {
    let mut tally = Tally::default();
    if path.is_dir() {
        let info = table::for_each_batch(path, &mut |c| tally.add(&c))?;
        let mut s = tally.summary("table", path, info.counts.successes);
        s.recordings = Some(info.counts.recordings);
        return Ok(s);
    }
    let read_err = |source| InspectError::Read {
        path: path.to_owned(),
        source,
    };
    let src = FileSource::open(path).map_err(read_err)?;
    if !is_mcap_source(&src).map_err(read_err)? {
        return Err(InspectError::NotMcap {
            path: path.to_owned(),
        });
    }
    let source = path
        .file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    let read = read_stream_with(
        &src,
        &source,
        &DecoderRegistry::hdsac(),
        AssemblerConfig::default(),
        &ReadLimits::default(),
        ros2,
        STREAM_BATCH_ROWS,
        &mut |c| {
            tally.add(&c);
            Some(c)
        },
    );
    if let Some(issue) = &read.scan.io_error {
        return Err(read_err(std::io::Error::other(issue.to_string())));
    }
    let p = provenance(path, src.size(), "", &read);
    let mut s = tally.summary("recording", path, p.successes);
    s.messages = Some(read.scan.messages);
    s.issues = Some(p.issues);
    s.ros2 = read.ros2;
    Ok(s)
}
