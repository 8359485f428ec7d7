//! Min-pooling of an observation's lidar tail into angular sectors, in front of the networks.
//!
//! MetaDrive's observation ends in 240 lidar rays (distance fractions, 1 = nothing within
//! range). [`ObsPool`] keeps the leading features as they are and replaces each run of `width`
//! consecutive rays by its minimum, the nearest object in that sector: an object a ray or two
//! to the left or right of where one stood on a training map then mostly gives the same input.

use hdsac_dataset::Batch;

use crate::algo::ObsPoolSpec;

/// Which tail of an observation is pooled, and over how many features per sector.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ObsPool {
    /// Features before the pooled tail (kept as they are).
    head: usize,
    /// Features in the tail.
    tail: usize,
    width: usize,
}

impl ObsPool {
    /// Pools the last `tail` of `obs_dim` features (all of them if fewer) in sectors of `width`
    /// (the last sector shorter where `width` does not divide the tail). `None` where nothing
    /// changes: `tail` 0 or `width` at most 1.
    #[must_use]
    pub fn new(obs_dim: usize, tail: usize, width: usize) -> Option<Self> {
        let tail = tail.min(obs_dim);
        (tail > 0 && width > 1).then_some(Self {
            head: obs_dim - tail,
            tail,
            width,
        })
    }

    /// How an outside evaluator pools (the policy file's `obs_pool`).
    #[must_use]
    pub fn spec(&self) -> ObsPoolSpec {
        ObsPoolSpec {
            tail: self.tail,
            width: self.width,
        }
    }

    /// Features of a raw observation.
    #[must_use]
    pub fn raw_dim(&self) -> usize {
        self.head + self.tail
    }

    /// Features of a pooled observation (the networks' input).
    #[must_use]
    pub fn pooled_dim(&self) -> usize {
        self.head + self.tail.div_ceil(self.width)
    }

    /// Pools `rows` raw observations (row-major) into `dst` (`rows * pooled_dim` long).
    pub fn pool_into(&self, raw: &[f32], dst: &mut [f32]) {
        for (src, out) in raw
            .chunks_exact(self.raw_dim())
            .zip(dst.chunks_exact_mut(self.pooled_dim()))
        {
            out[..self.head].copy_from_slice(&src[..self.head]);
            for (o, sector) in out[self.head..]
                .iter_mut()
                .zip(src[self.head..].chunks(self.width))
            {
                *o = sector.iter().copied().fold(f32::INFINITY, f32::min);
            }
        }
    }

    /// The pooled form of `rows` raw observations.
    #[must_use]
    pub fn pool(&self, raw: &[f32]) -> Vec<f32> {
        let rows = raw.len() / self.raw_dim();
        let mut out = vec![0.0; rows * self.pooled_dim()];
        self.pool_into(raw, &mut out);
        out
    }

    /// `b` with its observations and next observations pooled (everything else as it is).
    #[must_use]
    pub fn pool_batch(&self, b: &Batch) -> Batch {
        Batch {
            dims: hdsac_dataset::Dims {
                obs: self.pooled_dim(),
                action: b.dims.action,
            },
            obs: self.pool(&b.obs),
            next_obs: self.pool(&b.next_obs),
            ..b.clone()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::ObsPool;

    #[test]
    fn keeps_the_head_and_takes_each_sectors_minimum() {
        // 2 kept features, 7 rays in sectors of 3: [0.9 0.2 0.5] [1 1 0.7] [0.4].
        let p = ObsPool::new(9, 7, 3).unwrap();
        assert_eq!((p.raw_dim(), p.pooled_dim()), (9, 5));
        let raw = [
            5.0, -1.0, 0.9, 0.2, 0.5, 1.0, 1.0, 0.7, 0.4, //
            0.0, 2.0, 1.0, 1.0, 1.0, 0.3, 0.6, 0.9, 1.0,
        ];
        assert_eq!(
            p.pool(&raw),
            vec![5.0, -1.0, 0.2, 0.7, 0.4, 0.0, 2.0, 1.0, 0.3, 1.0]
        );
    }

    #[test]
    fn nothing_to_pool_is_none_and_a_long_tail_is_the_whole_observation() {
        assert_eq!(ObsPool::new(259, 0, 4), None);
        assert_eq!(ObsPool::new(259, 240, 1), None);
        let all = ObsPool::new(4, 240, 2).unwrap();
        assert_eq!(all.pooled_dim(), 2);
        assert_eq!(all.pool(&[0.5, 0.25, 1.0, 0.75]), vec![0.25, 0.75]);
        assert_eq!(ObsPool::new(259, 240, 4).unwrap().pooled_dim(), 19 + 60);
    }

    #[test]
    fn a_batch_pools_both_observations_and_keeps_the_rest() {
        let dims = hdsac_dataset::Dims { obs: 3, action: 1 };
        let mut b = hdsac_dataset::Batch::new(dims, 2);
        b.obs = vec![1.0, 0.5, 0.2, 2.0, 0.1, 0.9];
        b.next_obs = vec![3.0, 0.8, 0.6, 4.0, 1.0, 1.0];
        b.action_behavior = vec![0.25, -0.5];
        let p = ObsPool::new(3, 2, 2).unwrap();
        let pooled = p.pool_batch(&b);
        assert_eq!(pooled.dims.obs, 2);
        assert_eq!(pooled.obs, vec![1.0, 0.2, 2.0, 0.1]);
        assert_eq!(pooled.next_obs, vec![3.0, 0.6, 4.0, 1.0]);
        assert_eq!(pooled.action_behavior, b.action_behavior);
    }
}
