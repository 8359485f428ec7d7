//! In-memory replay buffers (human / novice) and the minibatch sampler.
//!
//! Rows are stored columnar and contiguous per column so that sampling a minibatch is a
//! handful of `copy_from_slice` calls per row into a preallocated [`Batch`]: nothing is
//! allocated on the sampling path.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::transitions::{ColumnsError, Dims, TransitionColumns};

/// Errors of the replay buffers.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum BufferError {
    #[error(
        "dimension mismatch: buffer holds obs {expected_obs} / action {expected_action}, got obs {found_obs} / action {found_action}"
    )]
    Dims {
        expected_obs: usize,
        expected_action: usize,
        found_obs: usize,
        found_action: usize,
    },
    #[error("field {field} has {found} values, expected {expected}")]
    Width {
        field: &'static str,
        found: usize,
        expected: usize,
    },
    #[error(transparent)]
    Columns(#[from] ColumnsError),
    #[error("both replay buffers are empty")]
    Empty,
    #[error(
        "batch was built for {batch} rows of obs {obs}, sampler needs {needed} rows of obs {needed_obs}"
    )]
    BatchShape {
        batch: usize,
        obs: usize,
        needed: usize,
        needed_obs: usize,
    },
}

/// One live transition, borrowed (appended without building a table).
#[derive(Clone, Copy, Debug)]
pub struct TransitionRef<'a> {
    pub obs: &'a [f32],
    pub next_obs: &'a [f32],
    pub action_novice: &'a [f32],
    /// All zeros when no human action was given.
    pub action_human: &'a [f32],
    pub has_human: bool,
    pub action_behavior: &'a [f32],
    pub takeover: bool,
    pub takeover_start: bool,
    pub reward: f32,
    pub cost: f32,
    pub terminated: bool,
    pub truncated: bool,
}

impl TransitionRef<'_> {
    /// Human buffer rows: takeover or takeover_start (as in the reference implementations).
    #[must_use]
    pub fn is_human(&self) -> bool {
        self.takeover || self.takeover_start
    }
}

/// A ring buffer of transitions with a fixed capacity. Columns grow up to the capacity, then
/// the oldest row is overwritten.
#[derive(Clone, Debug)]
pub struct ReplayBuffer {
    dims: Dims,
    capacity: usize,
    len: usize,
    /// Next slot to write once full (the oldest row).
    head: usize,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    action_novice: Vec<f32>,
    action_human: Vec<f32>,
    action_behavior: Vec<f32>,
    has_human: Vec<bool>,
    takeover: Vec<bool>,
    takeover_start: Vec<bool>,
    reward: Vec<f32>,
    cost: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    /// Derived, not stored in tables: the row is the novice transition that led into a
    /// takeover (its `next_obs` is the observation a takeover started on). Marked by
    /// [`ReplayBuffers::push`] when that takeover's first row arrives, so replaying a table in
    /// its order (ingest, resume) marks the same rows as the live session did.
    precedes_takeover: Vec<bool>,
}

/// How many of the novice buffer's newest rows are searched for the predecessor of a
/// takeover's first row: room for the rows of other vehicles arriving between the two.
const PREDECESSOR_SEARCH_ROWS: usize = 64;

fn put<T: Copy>(col: &mut Vec<T>, slot: usize, width: usize, src: &[T]) {
    let start = slot * width;
    if start == col.len() {
        col.extend_from_slice(src);
    } else {
        col[start..start + width].copy_from_slice(src);
    }
}

impl ReplayBuffer {
    /// An empty buffer; `capacity` of 0 is treated as 1.
    #[must_use]
    pub fn new(dims: Dims, capacity: usize) -> Self {
        Self {
            dims,
            capacity: capacity.max(1),
            len: 0,
            head: 0,
            obs: Vec::new(),
            next_obs: Vec::new(),
            action_novice: Vec::new(),
            action_human: Vec::new(),
            action_behavior: Vec::new(),
            has_human: Vec::new(),
            takeover: Vec::new(),
            takeover_start: Vec::new(),
            reward: Vec::new(),
            cost: Vec::new(),
            terminated: Vec::new(),
            truncated: Vec::new(),
            precedes_takeover: Vec::new(),
        }
    }

    #[must_use]
    pub fn dims(&self) -> Dims {
        self.dims
    }
    #[must_use]
    pub fn capacity(&self) -> usize {
        self.capacity
    }
    #[must_use]
    pub fn len(&self) -> usize {
        self.len
    }
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Appends one transition, overwriting the oldest when full.
    ///
    /// # Errors
    /// [`BufferError::Width`] when a vector has the wrong length.
    pub fn push(&mut self, t: &TransitionRef<'_>) -> Result<(), BufferError> {
        let (o, a) = (self.dims.obs, self.dims.action);
        for (field, found, expected) in [
            ("obs", t.obs.len(), o),
            ("next_obs", t.next_obs.len(), o),
            ("action_novice", t.action_novice.len(), a),
            ("action_human", t.action_human.len(), a),
            ("action_behavior", t.action_behavior.len(), a),
        ] {
            if found != expected {
                return Err(BufferError::Width {
                    field,
                    found,
                    expected,
                });
            }
        }
        let slot = if self.len < self.capacity {
            self.len
        } else {
            self.head
        };
        put(&mut self.obs, slot, o, t.obs);
        put(&mut self.next_obs, slot, o, t.next_obs);
        put(&mut self.action_novice, slot, a, t.action_novice);
        put(&mut self.action_human, slot, a, t.action_human);
        put(&mut self.action_behavior, slot, a, t.action_behavior);
        put(&mut self.has_human, slot, 1, &[t.has_human]);
        put(&mut self.takeover, slot, 1, &[t.takeover]);
        put(&mut self.takeover_start, slot, 1, &[t.takeover_start]);
        put(&mut self.reward, slot, 1, &[t.reward]);
        put(&mut self.cost, slot, 1, &[t.cost]);
        put(&mut self.terminated, slot, 1, &[t.terminated]);
        put(&mut self.truncated, slot, 1, &[t.truncated]);
        put(&mut self.precedes_takeover, slot, 1, &[false]);
        if self.len < self.capacity {
            self.len += 1;
        } else {
            self.head = (self.head + 1) % self.capacity;
        }
        Ok(())
    }

    /// Row `i` in storage order (not age order), borrowed.
    #[must_use]
    pub fn row(&self, i: usize) -> Option<TransitionRef<'_>> {
        if i >= self.len {
            return None;
        }
        let (o, a) = (self.dims.obs, self.dims.action);
        Some(TransitionRef {
            obs: &self.obs[i * o..(i + 1) * o],
            next_obs: &self.next_obs[i * o..(i + 1) * o],
            action_novice: &self.action_novice[i * a..(i + 1) * a],
            action_human: &self.action_human[i * a..(i + 1) * a],
            has_human: self.has_human[i],
            action_behavior: &self.action_behavior[i * a..(i + 1) * a],
            takeover: self.takeover[i],
            takeover_start: self.takeover_start[i],
            reward: self.reward[i],
            cost: self.cost[i],
            terminated: self.terminated[i],
            truncated: self.truncated[i],
        })
    }

    /// Whether row `i` (storage order) led into a takeover (see [`ReplayBuffers::push`]).
    #[must_use]
    pub fn precedes_takeover(&self, i: usize) -> bool {
        self.precedes_takeover.get(i).copied().unwrap_or(false)
    }

    /// Storage slot of the `k`-th newest row (0 = the last pushed), if there are that many.
    fn newest_slot(&self, k: usize) -> Option<usize> {
        if k >= self.len {
            return None;
        }
        let next = if self.len < self.capacity {
            self.len
        } else {
            self.head
        };
        Some((next + self.capacity - 1 - k) % self.capacity)
    }

    /// Marks the newest non-terminal row among the last [`PREDECESSOR_SEARCH_ROWS`] whose
    /// `next_obs` equals `obs` as leading into a takeover (none found: nothing marked). The
    /// observation itself identifies the predecessor, so rows of other vehicles interleaved
    /// in between, and an episode's first step (no row ends on a reset's observation), mark
    /// nothing wrongly.
    fn mark_predecessor(&mut self, obs: &[f32]) {
        let o = self.dims.obs;
        let found = (0..PREDECESSOR_SEARCH_ROWS)
            .map_while(|k| self.newest_slot(k))
            .find(|&i| !self.terminated[i] && self.next_obs[i * o..(i + 1) * o] == *obs);
        if let Some(i) = found {
            self.precedes_takeover[i] = true;
        }
    }

    /// Copies row `i` into batch row `j`.
    fn copy_row(&self, i: usize, batch: &mut Batch, j: usize, from_human: bool) {
        let (o, a) = (self.dims.obs, self.dims.action);
        let f = |b: bool| if b { 1.0 } else { 0.0 };
        batch.obs[j * o..(j + 1) * o].copy_from_slice(&self.obs[i * o..(i + 1) * o]);
        batch.next_obs[j * o..(j + 1) * o].copy_from_slice(&self.next_obs[i * o..(i + 1) * o]);
        batch.action_novice[j * a..(j + 1) * a]
            .copy_from_slice(&self.action_novice[i * a..(i + 1) * a]);
        batch.action_human[j * a..(j + 1) * a]
            .copy_from_slice(&self.action_human[i * a..(i + 1) * a]);
        batch.action_behavior[j * a..(j + 1) * a]
            .copy_from_slice(&self.action_behavior[i * a..(i + 1) * a]);
        batch.has_human[j] = f(self.has_human[i]);
        batch.takeover[j] = f(self.takeover[i]);
        batch.takeover_start[j] = f(self.takeover_start[i]);
        // The first step of a takeover is excluded from the proxy-value terms (the authors' code).
        batch.intervention[j] = f(self.takeover[i] && !self.takeover_start[i]);
        batch.reward[j] = self.reward[i];
        batch.cost[j] = self.cost[i];
        batch.done[j] = f(self.terminated[i]);
        batch.from_human[j] = f(from_human);
        batch.precedes_takeover[j] = f(self.precedes_takeover[i]);
    }
}

/// The human and the novice buffer.
#[derive(Clone, Debug)]
pub struct ReplayBuffers {
    pub human: ReplayBuffer,
    pub novice: ReplayBuffer,
}

impl ReplayBuffers {
    /// Paper default capacities: 100k each.
    #[must_use]
    pub fn new(dims: Dims, human_capacity: usize, novice_capacity: usize) -> Self {
        Self {
            human: ReplayBuffer::new(dims, human_capacity),
            novice: ReplayBuffer::new(dims, novice_capacity),
        }
    }

    #[must_use]
    pub fn dims(&self) -> Dims {
        self.human.dims
    }

    #[must_use]
    pub fn len(&self) -> usize {
        self.human.len + self.novice.len
    }

    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Routes one live transition to its buffer. A takeover's first row also marks the
    /// novice row that led into it ([`ReplayBuffer::precedes_takeover`]).
    ///
    /// # Errors
    /// [`BufferError::Width`] on a wrongly sized vector.
    pub fn push(&mut self, t: &TransitionRef<'_>) -> Result<(), BufferError> {
        if t.is_human() {
            self.human.push(t)?;
            if t.takeover_start {
                self.novice.mark_predecessor(t.obs);
            }
            Ok(())
        } else {
            self.novice.push(t)
        }
    }

    /// Routes every row of a table to its buffer.
    ///
    /// # Errors
    /// [`BufferError::Columns`] on a ragged table, [`BufferError::Dims`] on other dimensions.
    pub fn extend_from_columns(&mut self, cols: &TransitionColumns) -> Result<(), BufferError> {
        cols.validate()?;
        let d = self.dims();
        if cols.dims() != d {
            return Err(BufferError::Dims {
                expected_obs: d.obs,
                expected_action: d.action,
                found_obs: cols.obs_dim,
                found_action: cols.action_dim,
            });
        }
        let (o, a) = (d.obs, d.action);
        for i in 0..cols.len() {
            let t = TransitionRef {
                obs: &cols.obs[i * o..(i + 1) * o],
                next_obs: &cols.next_obs[i * o..(i + 1) * o],
                action_novice: &cols.action_novice[i * a..(i + 1) * a],
                action_human: &cols.action_human[i * a..(i + 1) * a],
                has_human: cols.has_human[i],
                action_behavior: &cols.action_behavior[i * a..(i + 1) * a],
                takeover: cols.takeover[i],
                takeover_start: cols.takeover_start[i],
                reward: cols.reward[i],
                cost: cols.cost[i],
                terminated: cols.terminated[i],
                truncated: cols.truncated[i],
            };
            self.push(&t)?;
        }
        Ok(())
    }
}

/// A minibatch in contiguous row-major f32 columns. Masks are 0.0 / 1.0 so that the losses
/// multiply them in directly.
#[derive(Clone, Debug, PartialEq)]
pub struct Batch {
    pub dims: Dims,
    pub len: usize,
    pub obs: Vec<f32>,
    pub next_obs: Vec<f32>,
    pub action_novice: Vec<f32>,
    pub action_human: Vec<f32>,
    pub action_behavior: Vec<f32>,
    pub has_human: Vec<f32>,
    pub takeover: Vec<f32>,
    pub takeover_start: Vec<f32>,
    /// takeover and not takeover_start: the rows the proxy-value terms apply to.
    pub intervention: Vec<f32>,
    pub reward: Vec<f32>,
    pub cost: Vec<f32>,
    /// terminated (truncation is not a terminal state for bootstrapping).
    pub done: Vec<f32>,
    /// 1.0 where the row was drawn from the human buffer.
    pub from_human: Vec<f32>,
    /// 1.0 where the row is the novice transition that led into a takeover.
    pub precedes_takeover: Vec<f32>,
}

impl Batch {
    /// A zeroed batch of `len` rows.
    #[must_use]
    pub fn new(dims: Dims, len: usize) -> Self {
        let (o, a) = (dims.obs, dims.action);
        Self {
            dims,
            len,
            obs: vec![0.0; len * o],
            next_obs: vec![0.0; len * o],
            action_novice: vec![0.0; len * a],
            action_human: vec![0.0; len * a],
            action_behavior: vec![0.0; len * a],
            has_human: vec![0.0; len],
            takeover: vec![0.0; len],
            takeover_start: vec![0.0; len],
            intervention: vec![0.0; len],
            reward: vec![0.0; len],
            cost: vec![0.0; len],
            done: vec![0.0; len],
            from_human: vec![0.0; len],
            precedes_takeover: vec![0.0; len],
        }
    }
}

/// How many rows of a minibatch come from each buffer (paper: 128 + 128).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct BatchSplit {
    pub human: usize,
    pub novice: usize,
}

impl Default for BatchSplit {
    fn default() -> Self {
        Self {
            human: 128,
            novice: 128,
        }
    }
}

impl BatchSplit {
    #[must_use]
    pub fn total(&self) -> usize {
        self.human + self.novice
    }
}

/// Seeded uniform sampler (with replacement) of minibatches.
///
/// A buffer holding fewer rows than its share is "too small": while one is too small the
/// whole batch comes from the other; while both are, rows are drawn uniformly from their
/// union. The rng state can be saved ([`Sampler::state`]) for exact resumption.
#[derive(Clone, Debug)]
pub struct Sampler {
    split: BatchSplit,
    rng: ChaCha8Rng,
}

/// The full state of a [`Sampler`]'s random stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SamplerState {
    pub seed: [u8; 32],
    pub stream: u64,
    /// ChaCha word position (serde_json writes u128 as a plain integer).
    pub word_pos: u128,
}

impl Sampler {
    #[must_use]
    pub fn new(split: BatchSplit, seed: u64) -> Self {
        Self {
            split,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    #[must_use]
    pub fn split(&self) -> BatchSplit {
        self.split
    }

    #[must_use]
    pub fn state(&self) -> SamplerState {
        SamplerState {
            seed: self.rng.get_seed(),
            stream: self.rng.get_stream(),
            word_pos: self.rng.get_word_pos(),
        }
    }

    /// Re-seeds the stream as a pure function of `(seed, step)`: an offline run that does this
    /// before every step draws the same batches whether or not it was interrupted and resumed.
    pub fn reseed_for_step(&mut self, seed: u64, step: u64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(step);
        self.rng = rng;
    }

    /// Restores a state taken with [`Sampler::state`].
    pub fn set_state(&mut self, s: &SamplerState) {
        let mut rng = ChaCha8Rng::from_seed(s.seed);
        rng.set_stream(s.stream);
        rng.set_word_pos(s.word_pos);
        self.rng = rng;
    }

    /// A batch of the right shape for this sampler.
    #[must_use]
    pub fn new_batch(&self, dims: Dims) -> Batch {
        Batch::new(dims, self.split.total())
    }

    /// Fills `batch` with a fresh minibatch; returns how many rows came from the human buffer.
    ///
    /// # Errors
    /// [`BufferError::Empty`] when both buffers are empty, [`BufferError::BatchShape`] when
    /// `batch` was not made for this sampler and these buffers.
    pub fn sample_into(
        &mut self,
        buffers: &ReplayBuffers,
        batch: &mut Batch,
    ) -> Result<usize, BufferError> {
        let total = self.split.total();
        let dims = buffers.dims();
        if batch.len != total || batch.dims != dims {
            return Err(BufferError::BatchShape {
                batch: batch.len,
                obs: batch.dims.obs,
                needed: total,
                needed_obs: dims.obs,
            });
        }
        let (h, n) = (&buffers.human, &buffers.novice);
        if h.is_empty() && n.is_empty() {
            return Err(BufferError::Empty);
        }
        let h_ok = h.len >= self.split.human && !h.is_empty();
        let n_ok = n.len >= self.split.novice && !n.is_empty();
        let n_human = match (h_ok, n_ok) {
            (true, true) => self.split.human,
            (true, false) => total,
            (false, true) => 0,
            (false, false) => {
                // Both too small: draw each row from the union.
                let union = h.len + n.len;
                let mut from_h = 0;
                for j in 0..total {
                    let k = self.rng.random_range(0..union);
                    if k < h.len {
                        h.copy_row(k, batch, j, true);
                        from_h += 1;
                    } else {
                        n.copy_row(k - h.len, batch, j, false);
                    }
                }
                return Ok(from_h);
            }
        };
        for j in 0..n_human {
            let k = self.rng.random_range(0..h.len);
            h.copy_row(k, batch, j, true);
        }
        for j in n_human..total {
            let k = self.rng.random_range(0..n.len);
            n.copy_row(k, batch, j, false);
        }
        Ok(n_human)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const D: Dims = Dims { obs: 3, action: 2 };

    /// Pushes a row whose every observation feature is `from`, next-observation feature `to`
    /// and action entry `action`.
    fn push_row(
        b: &mut ReplayBuffers,
        (from, to, action): (f32, f32, f32),
        takeover: bool,
        start: bool,
        reward: f32,
        terminated: bool,
    ) {
        let (o, no, a) = (vec![from; 3], vec![to; 3], vec![action; 2]);
        b.push(&TransitionRef {
            obs: &o,
            next_obs: &no,
            action_novice: &a,
            action_human: &a,
            has_human: takeover,
            action_behavior: &a,
            takeover,
            takeover_start: start,
            reward,
            cost: 0.0,
            terminated,
            truncated: false,
        })
        .unwrap();
    }

    fn push(b: &mut ReplayBuffers, v: f32, takeover: bool, start: bool) {
        push_row(b, (v, v + 0.5, v), takeover, start, v, false);
    }

    fn table(flags: &[(bool, bool)]) -> TransitionColumns {
        let mut c = TransitionColumns::new(D);
        for (i, &(t, s)) in flags.iter().enumerate() {
            let v = i as f32;
            c.episode_id.push(0);
            c.step.push(i as u32);
            c.stamp_ns.push(0);
            c.vehicle_id.push("v".into());
            c.source.push("test".into());
            c.obs.extend([v; 3]);
            c.next_obs.extend([v + 0.5; 3]);
            c.action_novice.extend([v; 2]);
            c.action_human.extend([-v; 2]);
            c.has_human.push(t);
            c.action_behavior.extend([v; 2]);
            c.takeover.push(t);
            c.takeover_start.push(s);
            c.reward.push(v);
            c.cost.push(0.0);
            c.terminated.push(i % 2 == 0);
            c.truncated.push(false);
            c.policy_version.push(0);
        }
        c
    }

    #[test]
    fn routes_rows_by_takeover_or_start() {
        let mut b = ReplayBuffers::new(D, 10, 10);
        b.extend_from_columns(&table(&[
            (false, false),
            (true, true),
            (true, false),
            (false, true),
            (false, false),
        ]))
        .unwrap();
        assert_eq!(b.human.len(), 3);
        assert_eq!(b.novice.len(), 2);
        let rewards: Vec<f32> = (0..3).map(|i| b.human.row(i).unwrap().reward).collect();
        assert_eq!(rewards, vec![1.0, 2.0, 3.0]);
        let r = b.human.row(1).unwrap();
        assert_eq!(r.action_human, &[-2.0, -2.0]);
        assert_eq!(r.next_obs, &[2.5; 3]);
        assert!(r.terminated);
    }

    #[test]
    fn rejects_other_dims_and_ragged_tables() {
        let mut b = ReplayBuffers::new(Dims { obs: 4, action: 2 }, 10, 10);
        assert!(matches!(
            b.extend_from_columns(&table(&[(false, false)])),
            Err(BufferError::Dims { .. })
        ));
        let mut t = table(&[(false, false)]);
        t.reward.clear();
        assert!(matches!(
            b.extend_from_columns(&t),
            Err(BufferError::Columns(_))
        ));
    }

    #[test]
    fn ring_overwrites_the_oldest_row() {
        let mut b = ReplayBuffers::new(D, 2, 3);
        for v in 0..5 {
            push(&mut b, v as f32, false, false);
        }
        assert_eq!(b.novice.len(), 3);
        let mut r: Vec<f32> = (0..3).map(|i| b.novice.row(i).unwrap().reward).collect();
        r.sort_by(f32::total_cmp);
        assert_eq!(r, vec![2.0, 3.0, 4.0]);
        // Slot 0 held row 0, then row 3.
        assert_eq!(b.novice.row(0).unwrap().obs, &[3.0; 3]);
    }

    #[test]
    fn split_and_fallback() {
        let split = BatchSplit {
            human: 4,
            novice: 4,
        };
        let mut s = Sampler::new(split, 7);
        let mut b = ReplayBuffers::new(D, 100, 100);
        let mut batch = s.new_batch(D);
        assert_eq!(s.sample_into(&b, &mut batch), Err(BufferError::Empty));
        for v in 0..10 {
            push(&mut b, v as f32, false, false);
        }
        // No human rows: the whole batch is novice.
        assert_eq!(s.sample_into(&b, &mut batch).unwrap(), 0);
        assert!(batch.from_human.iter().all(|&x| x == 0.0));
        // Two human rows < share 4: still all novice.
        push(&mut b, 100.0, true, false);
        push(&mut b, 101.0, true, true);
        assert_eq!(s.sample_into(&b, &mut batch).unwrap(), 0);
        push(&mut b, 102.0, true, false);
        push(&mut b, 103.0, true, false);
        assert_eq!(s.sample_into(&b, &mut batch).unwrap(), 4);
        for j in 0..8 {
            let human = j < 4;
            assert_eq!(batch.from_human[j], if human { 1.0 } else { 0.0 });
            assert_eq!(batch.reward[j] >= 100.0, human);
            // intervention = takeover and not takeover_start.
            let expect = if batch.reward[j] >= 100.0 && batch.reward[j] != 101.0 {
                1.0
            } else {
                0.0
            };
            assert_eq!(batch.intervention[j], expect);
            assert_eq!(batch.obs[j * 3], batch.reward[j]);
        }
    }

    #[test]
    fn both_small_draws_from_union() {
        let split = BatchSplit {
            human: 64,
            novice: 64,
        };
        let mut s = Sampler::new(split, 1);
        let mut b = ReplayBuffers::new(D, 100, 100);
        push(&mut b, 1.0, true, false);
        push(&mut b, 2.0, false, false);
        let mut batch = s.new_batch(D);
        let h = s.sample_into(&b, &mut batch).unwrap();
        assert!(h > 0 && h < 128, "{h}");
        let n = batch.from_human.iter().filter(|&&x| x == 1.0).count();
        assert_eq!(n, h);
    }

    #[test]
    fn sampling_is_deterministic_and_resumable() {
        let mut b = ReplayBuffers::new(D, 100, 100);
        for v in 0..50 {
            push(&mut b, v as f32, v % 3 == 0, false);
        }
        let split = BatchSplit {
            human: 8,
            novice: 8,
        };
        let mut s1 = Sampler::new(split, 42);
        let mut s2 = Sampler::new(split, 42);
        let mut b1 = s1.new_batch(D);
        let mut b2 = s2.new_batch(D);
        s1.sample_into(&b, &mut b1).unwrap();
        s2.sample_into(&b, &mut b2).unwrap();
        assert_eq!(b1, b2);
        let state = s1.state();
        s1.sample_into(&b, &mut b1).unwrap();
        let mut s3 = Sampler::new(split, 0);
        s3.set_state(&state);
        s3.sample_into(&b, &mut b2).unwrap();
        assert_eq!(b1, b2);
        let mut s4 = Sampler::new(split, 43);
        s4.sample_into(&b, &mut b2).unwrap();
        assert_ne!(b1.reward, b2.reward);
    }

    /// One step of a drive: observation `from` to `to`; every human row starts its takeover.
    fn step(b: &mut ReplayBuffers, from: f32, to: f32, takeover: bool, terminated: bool) {
        push_row(b, (from, to, 0.0), takeover, takeover, 0.0, terminated);
    }

    fn marked(b: &ReplayBuffer) -> Vec<bool> {
        (0..b.len()).map(|i| b.precedes_takeover(i)).collect()
    }

    #[test]
    fn a_takeovers_first_row_marks_the_novice_row_that_led_into_it() {
        let mut b = ReplayBuffers::new(D, 100, 100);
        step(&mut b, 0.0, 1.0, false, false);
        step(&mut b, 1.0, 2.0, false, false);
        // A second vehicle's row arrives in between.
        step(&mut b, 50.0, 51.0, false, false);
        // The first vehicle's human takes over on observation 2.
        step(&mut b, 2.0, 3.0, true, false);
        assert_eq!(marked(&b.novice), [false, true, false]);
        assert!(!b.human.precedes_takeover(0));
        // A takeover at an episode's start has no predecessor: nothing more is marked.
        step(&mut b, 9.0, 10.0, true, false);
        assert_eq!(marked(&b.novice), [false, true, false]);
        // Nor is a terminal row whose next observation happens to match.
        step(&mut b, 20.0, 21.0, false, true);
        step(&mut b, 21.0, 22.0, true, false);
        assert_eq!(marked(&b.novice), [false, true, false, false]);
        // The mark reaches the batch, for that row only.
        let split = BatchSplit {
            human: 1,
            novice: 4,
        };
        let mut s = Sampler::new(split, 5);
        let mut batch = s.new_batch(D);
        let mut seen = 0;
        for _ in 0..20 {
            s.sample_into(&b, &mut batch).unwrap();
            for j in 0..5 {
                let is_marked_row = batch.obs[j * 3] == 1.0 && batch.from_human[j] == 0.0;
                assert_eq!(batch.precedes_takeover[j] == 1.0, is_marked_row);
                seen += usize::from(is_marked_row);
            }
        }
        assert!(seen > 0);
    }

    #[test]
    fn an_overwritten_slot_loses_its_mark_and_the_newest_row_is_found_past_the_head() {
        let mut b = ReplayBuffers::new(D, 10, 2);
        step(&mut b, 0.0, 1.0, false, false);
        step(&mut b, 1.0, 2.0, true, false);
        assert_eq!(marked(&b.novice), [true]);
        step(&mut b, 5.0, 6.0, false, false);
        step(&mut b, 6.0, 7.0, false, false);
        // The ring wrapped: slot 0 now holds 6 -> 7, unmarked; the newest is found past the head.
        assert_eq!(marked(&b.novice), [false, false]);
        step(&mut b, 7.0, 8.0, true, false);
        assert_eq!(marked(&b.novice), [true, false]);
        assert_eq!(b.novice.row(0).unwrap().obs[0], 6.0);
    }
}
