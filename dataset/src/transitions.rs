//! Transitions in columnar form: the one shape that flows from the transition assembler
//! (`ingest`), through replay tables on disk, into the in-memory replay buffers and minibatches.

/// Sizes of one transition's vectors.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Dims {
    pub obs: usize,
    pub action: usize,
}

/// A set of transitions, one entry per row in every column. Vectors are row-major:
/// `obs[i * dims.obs .. (i + 1) * dims.obs]` is row `i`'s observation.
///
/// `action_human` is all zeros and `has_human[i] == false` where no human action was given.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TransitionColumns {
    pub obs_dim: usize,
    pub action_dim: usize,
    pub episode_id: Vec<u64>,
    pub step: Vec<u32>,
    pub stamp_ns: Vec<i64>,
    pub vehicle_id: Vec<String>,
    /// Where the row came from (recording name or "live").
    pub source: Vec<String>,
    pub obs: Vec<f32>,
    pub next_obs: Vec<f32>,
    /// a_n: the novice (policy) action.
    pub action_novice: Vec<f32>,
    /// a_h: the human action, valid where `has_human`.
    pub action_human: Vec<f32>,
    pub has_human: Vec<bool>,
    /// a_b: the executed (behaviour) action.
    pub action_behavior: Vec<f32>,
    pub takeover: Vec<bool>,
    pub takeover_start: Vec<bool>,
    pub reward: Vec<f32>,
    pub cost: Vec<f32>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    pub policy_version: Vec<u64>,
}

impl TransitionColumns {
    /// An empty set for the given dimensions.
    #[must_use]
    pub fn new(dims: Dims) -> Self {
        Self {
            obs_dim: dims.obs,
            action_dim: dims.action,
            ..Self::default()
        }
    }

    /// An empty set with room for `rows` rows (no reallocation while it fills to that).
    #[must_use]
    pub fn with_capacity(dims: Dims, rows: usize) -> Self {
        let (o, k) = (
            rows.saturating_mul(dims.obs),
            rows.saturating_mul(dims.action),
        );
        Self {
            obs_dim: dims.obs,
            action_dim: dims.action,
            episode_id: Vec::with_capacity(rows),
            step: Vec::with_capacity(rows),
            stamp_ns: Vec::with_capacity(rows),
            vehicle_id: Vec::with_capacity(rows),
            source: Vec::with_capacity(rows),
            obs: Vec::with_capacity(o),
            next_obs: Vec::with_capacity(o),
            action_novice: Vec::with_capacity(k),
            action_human: Vec::with_capacity(k),
            has_human: Vec::with_capacity(rows),
            action_behavior: Vec::with_capacity(k),
            takeover: Vec::with_capacity(rows),
            takeover_start: Vec::with_capacity(rows),
            reward: Vec::with_capacity(rows),
            cost: Vec::with_capacity(rows),
            terminated: Vec::with_capacity(rows),
            truncated: Vec::with_capacity(rows),
            policy_version: Vec::with_capacity(rows),
        }
    }

    #[must_use]
    pub fn dims(&self) -> Dims {
        Dims {
            obs: self.obs_dim,
            action: self.action_dim,
        }
    }

    /// Number of rows.
    #[must_use]
    pub fn len(&self) -> usize {
        self.episode_id.len()
    }

    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.episode_id.is_empty()
    }

    /// Whether row `i` belongs in the human buffer (takeover or takeover_start), as in the
    /// reference implementations.
    #[must_use]
    pub fn is_human_row(&self, i: usize) -> bool {
        self.takeover.get(i).copied().unwrap_or(false)
            || self.takeover_start.get(i).copied().unwrap_or(false)
    }

    /// Appends one row. Vector lengths are the caller's to check (the assembler validates
    /// them); [`Self::validate`] finds any mismatch afterwards.
    pub fn push(&mut self, row: &TransitionRow<'_>) {
        self.episode_id.push(row.episode_id);
        self.step.push(row.step);
        self.stamp_ns.push(row.stamp_ns);
        self.vehicle_id.push(row.vehicle_id.to_owned());
        self.source.push(row.source.to_owned());
        self.obs.extend_from_slice(row.obs);
        self.next_obs.extend_from_slice(row.next_obs);
        self.action_novice.extend_from_slice(row.action_novice);
        match row.action_human {
            Some(a) => {
                self.action_human.extend_from_slice(a);
                self.has_human.push(true);
            }
            None => {
                self.action_human
                    .extend(std::iter::repeat_n(0.0, self.action_dim));
                self.has_human.push(false);
            }
        }
        self.action_behavior.extend_from_slice(row.action_behavior);
        self.takeover.push(row.takeover);
        self.takeover_start.push(row.takeover_start);
        self.reward.push(row.reward);
        self.cost.push(row.cost);
        self.terminated.push(row.terminated);
        self.truncated.push(row.truncated);
        self.policy_version.push(row.policy_version);
    }

    /// Appends all rows of `other`.
    ///
    /// # Errors
    /// [`ColumnsError::DimsMismatch`] when the vector sizes differ.
    pub fn extend_from(&mut self, other: &TransitionColumns) -> Result<(), ColumnsError> {
        self.extend_from_range(other, 0..other.len())
    }

    /// Appends rows `rows` of `other`.
    ///
    /// # Errors
    /// [`ColumnsError::DimsMismatch`] when the vector sizes differ, [`ColumnsError::Ragged`]
    /// when `rows` goes past `other`'s rows (nothing is appended then).
    pub fn extend_from_range(
        &mut self,
        other: &TransitionColumns,
        rows: std::ops::Range<usize>,
    ) -> Result<(), ColumnsError> {
        if other.dims() != self.dims() {
            return Err(ColumnsError::DimsMismatch {
                expected: self.dims(),
                found: other.dims(),
            });
        }
        if rows.start > rows.end || rows.end > other.len() {
            return Err(ColumnsError::Ragged {
                column: "rows",
                found: other.len(),
                expected: rows.end,
            });
        }
        let (a, b) = (rows.start, rows.end);
        let (o, k) = (self.obs_dim, self.action_dim);
        self.episode_id.extend_from_slice(&other.episode_id[a..b]);
        self.step.extend_from_slice(&other.step[a..b]);
        self.stamp_ns.extend_from_slice(&other.stamp_ns[a..b]);
        self.vehicle_id.extend_from_slice(&other.vehicle_id[a..b]);
        self.source.extend_from_slice(&other.source[a..b]);
        self.obs.extend_from_slice(&other.obs[a * o..b * o]);
        self.next_obs
            .extend_from_slice(&other.next_obs[a * o..b * o]);
        self.action_novice
            .extend_from_slice(&other.action_novice[a * k..b * k]);
        self.action_human
            .extend_from_slice(&other.action_human[a * k..b * k]);
        self.has_human.extend_from_slice(&other.has_human[a..b]);
        self.action_behavior
            .extend_from_slice(&other.action_behavior[a * k..b * k]);
        self.takeover.extend_from_slice(&other.takeover[a..b]);
        self.takeover_start
            .extend_from_slice(&other.takeover_start[a..b]);
        self.reward.extend_from_slice(&other.reward[a..b]);
        self.cost.extend_from_slice(&other.cost[a..b]);
        self.terminated.extend_from_slice(&other.terminated[a..b]);
        self.truncated.extend_from_slice(&other.truncated[a..b]);
        self.policy_version
            .extend_from_slice(&other.policy_version[a..b]);
        Ok(())
    }

    /// Removes every row; the vectors keep their capacity (a buffer refilled many times).
    pub fn clear(&mut self) {
        self.episode_id.clear();
        self.step.clear();
        self.stamp_ns.clear();
        self.vehicle_id.clear();
        self.source.clear();
        self.obs.clear();
        self.next_obs.clear();
        self.action_novice.clear();
        self.action_human.clear();
        self.has_human.clear();
        self.action_behavior.clear();
        self.takeover.clear();
        self.takeover_start.clear();
        self.reward.clear();
        self.cost.clear();
        self.terminated.clear();
        self.truncated.clear();
        self.policy_version.clear();
    }

    /// Row `i` as borrowed slices (`None` when out of range).
    #[must_use]
    pub fn row(&self, i: usize) -> Option<TransitionRow<'_>> {
        if i >= self.len() {
            return None;
        }
        let (o, a) = (self.obs_dim, self.action_dim);
        Some(TransitionRow {
            episode_id: self.episode_id[i],
            step: self.step[i],
            stamp_ns: self.stamp_ns[i],
            vehicle_id: &self.vehicle_id[i],
            source: &self.source[i],
            obs: &self.obs[i * o..(i + 1) * o],
            next_obs: &self.next_obs[i * o..(i + 1) * o],
            action_novice: &self.action_novice[i * a..(i + 1) * a],
            action_human: self.has_human[i].then(|| &self.action_human[i * a..(i + 1) * a]),
            action_behavior: &self.action_behavior[i * a..(i + 1) * a],
            takeover: self.takeover[i],
            takeover_start: self.takeover_start[i],
            reward: self.reward[i],
            cost: self.cost[i],
            terminated: self.terminated[i],
            truncated: self.truncated[i],
            policy_version: self.policy_version[i],
        })
    }

    /// The rows for which `keep(i)` holds, in order.
    #[must_use]
    pub fn select(&self, mut keep: impl FnMut(usize) -> bool) -> Self {
        let mut out = Self::new(self.dims());
        for i in 0..self.len() {
            if keep(i)
                && let Some(row) = self.row(i)
            {
                out.push(&row);
            }
        }
        out
    }

    /// Number of rows that belong in the human buffer.
    #[must_use]
    pub fn human_rows(&self) -> usize {
        (0..self.len()).filter(|&i| self.is_human_row(i)).count()
    }

    /// Checks that every column has `len()` rows of the right width.
    ///
    /// # Errors
    /// [`ColumnsError::Ragged`] naming the first column that disagrees.
    pub fn validate(&self) -> Result<(), ColumnsError> {
        let n = self.len();
        let checks: [(&'static str, usize, usize); 17] = [
            ("step", self.step.len(), n),
            ("stamp_ns", self.stamp_ns.len(), n),
            ("vehicle_id", self.vehicle_id.len(), n),
            ("source", self.source.len(), n),
            ("obs", self.obs.len(), n * self.obs_dim),
            ("next_obs", self.next_obs.len(), n * self.obs_dim),
            (
                "action_novice",
                self.action_novice.len(),
                n * self.action_dim,
            ),
            ("action_human", self.action_human.len(), n * self.action_dim),
            ("has_human", self.has_human.len(), n),
            (
                "action_behavior",
                self.action_behavior.len(),
                n * self.action_dim,
            ),
            ("takeover", self.takeover.len(), n),
            ("takeover_start", self.takeover_start.len(), n),
            ("reward", self.reward.len(), n),
            ("cost", self.cost.len(), n),
            ("terminated", self.terminated.len(), n),
            ("truncated", self.truncated.len(), n),
            ("policy_version", self.policy_version.len(), n),
        ];
        for (column, found, expected) in checks {
            if found != expected {
                return Err(ColumnsError::Ragged {
                    column,
                    found,
                    expected,
                });
            }
        }
        Ok(())
    }
}

/// One transition, borrowed, for [`TransitionColumns::push`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TransitionRow<'a> {
    pub episode_id: u64,
    pub step: u32,
    pub stamp_ns: i64,
    pub vehicle_id: &'a str,
    pub source: &'a str,
    pub obs: &'a [f32],
    pub next_obs: &'a [f32],
    pub action_novice: &'a [f32],
    /// `None` where no human action was given.
    pub action_human: Option<&'a [f32]>,
    pub action_behavior: &'a [f32],
    pub takeover: bool,
    pub takeover_start: bool,
    pub reward: f32,
    pub cost: f32,
    pub terminated: bool,
    pub truncated: bool,
    pub policy_version: u64,
}

/// Errors about the shape of a [`TransitionColumns`].
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ColumnsError {
    #[error("column {column} has {found} values, expected {expected}")]
    Ragged {
        column: &'static str,
        found: usize,
        expected: usize,
    },
    #[error("dimensions {found:?} differ from {expected:?}")]
    DimsMismatch { expected: Dims, found: Dims },
}

#[cfg(test)]
mod select_tests {
    use super::*;

    #[test]
    fn select_keeps_rows_whole_and_in_order() {
        let mut cols = TransitionColumns::new(Dims { obs: 2, action: 1 });
        for i in 0..5u8 {
            let v = f32::from(i);
            let human = [v * 10.0];
            cols.push(&TransitionRow {
                episode_id: u64::from(i),
                step: u32::from(i),
                stamp_ns: 0,
                vehicle_id: "v",
                source: "s",
                obs: &[v, v],
                next_obs: &[v + 1.0, v + 1.0],
                action_novice: &[-v],
                action_human: (i % 2 == 0).then_some(&human[..]),
                action_behavior: &[v],
                takeover: i % 2 == 0,
                takeover_start: false,
                reward: v,
                cost: 0.0,
                terminated: false,
                truncated: false,
                policy_version: 0,
            });
        }
        let odd = cols.select(|i| i % 2 == 1);
        odd.validate().unwrap();
        assert_eq!(odd.episode_id, vec![1, 3]);
        assert_eq!(odd.obs, vec![1.0, 1.0, 3.0, 3.0]);
        assert_eq!(odd.has_human, vec![false, false]);
        let even = cols.select(|i| i % 2 == 0);
        assert_eq!(even.action_human, vec![0.0, 20.0, 40.0]);
        assert!(cols.row(5).is_none());
        // A range of rows: the rows select gives; past the end, nothing.
        let mut middle = TransitionColumns::new(cols.dims());
        middle.extend_from_range(&cols, 1..4).unwrap();
        assert_eq!(middle, cols.select(|i| (1..4).contains(&i)));
        assert!(middle.extend_from_range(&cols, 3..6).is_err());
        assert_eq!(middle.len(), 3);
        middle.clear();
        assert!(middle.is_empty() && middle.validate().is_ok());
        assert_eq!(middle.dims(), cols.dims());
    }
}
