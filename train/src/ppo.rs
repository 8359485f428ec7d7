//! PPO (Schulman et al. 2017, clipped surrogate) with GAE (Schulman et al. 2016): the
//! on-policy RL baseline. It learns from whole rollouts, not from replay minibatches: the live
//! learner collects `rollout` transitions from every vehicle, then [`OnPolicy::learn_rollout`]
//! runs `epochs` passes of shuffled minibatches over them (stable-baselines3's defaults).
//!
//! The policy is the tanh-Gaussian of the other learners (so the actors, the onboard actor and
//! the policy file work unchanged). Log-probabilities are those of the pre-tanh sample
//! `u = atanh(a)`: the tanh Jacobian is the same for the old and the new policy at one action,
//! so it cancels in the ratio; the entropy bonus is the Gaussian's. The old log-probabilities
//! and values are computed by the learner's policy when the rollout is complete, before the
//! update: the policy the vehicles drove with, up to the weights still in flight to them.

use hdsac_dataset::{Batch, BatchSplit, Dims, TransitionColumns};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::algo::{
    AlgoState, Algorithm, ConfigCheck, ConfigError, PolicySpec, Range, RngState, UpdateMetrics,
};
use crate::baselines::sizes;
use crate::checkpoint::CheckpointError;
use crate::dist::{HALF_LN_2PI, TanhGaussian};
use crate::nn::{Activation, Adam, Mlp};

/// Actions are clamped inside (-1, 1) before `atanh` (a saturated tanh gives exactly 1).
const ACTION_LIMIT: f32 = 0.999_999;

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct PpoConfig {
    /// Hidden layer widths of the policy and of the value network: at most 16 layers, each of
    /// width [1, 16384].
    pub hidden: Vec<usize>,
    pub activation: Activation,
    /// Discount factor, in [0, 1).
    pub gamma: f32,
    /// GAE's lambda, in [0, 1].
    pub gae_lambda: f32,
    /// The surrogate's ratio clip epsilon, in (0, 1].
    pub clip_range: f32,
    /// Weight of the value loss (mean squared error to the GAE returns), in [0, 1e6].
    pub value_coef: f32,
    /// Weight of the entropy bonus, in [0, 1e6].
    pub entropy_coef: f32,
    /// Adam learning rate of both networks, in [0, 1].
    pub lr: f32,
    /// Passes over each rollout, in [1, 1000].
    pub epochs: usize,
    /// Rows of one minibatch, in [1, 65536].
    pub minibatch: usize,
    /// Transitions (all vehicles together) per rollout, in [1, 10^7].
    pub rollout: usize,
    /// The global gradient norm (both networks) is clipped to this, in (0, 1e6].
    pub max_grad_norm: f32,
    /// Standardise the advantages of each minibatch.
    pub normalize_advantage: bool,
    /// Lower bound of the policy's log std, in [-50, 20] and at most `log_std_max`.
    pub log_std_min: f32,
    /// Upper bound of the policy's log std, in [-50, 20].
    pub log_std_max: f32,
    pub seed: u64,
}

impl Default for PpoConfig {
    fn default() -> Self {
        // stable-baselines3's PPO defaults, with the networks of the other learners.
        Self {
            hidden: vec![256, 256],
            activation: Activation::Gelu,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip_range: 0.2,
            value_coef: 0.5,
            entropy_coef: 0.0,
            lr: 3e-4,
            epochs: 10,
            minibatch: 64,
            rollout: 2048,
            max_grad_norm: 0.5,
            normalize_advantage: true,
            // A floor on the spread: with standardised advantages the push to narrow the
            // policy does not weaken as it narrows, and a state-dependent log std (this head;
            // SB3's is one learned constant) collapses to where the mean only random-walks.
            log_std_min: -5.0,
            log_std_max: 2.0,
            seed: 0,
        }
    }
}

impl PpoConfig {
    /// Checks every field against the range its doc comment states.
    ///
    /// # Errors
    /// [`ConfigError::OutOfRange`] for the first field outside its range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let c = ConfigCheck { algorithm: "ppo" };
        c.hidden(&self.hidden)?;
        c.float("gamma", self.gamma, ConfigCheck::GAMMA)?;
        c.float("gae_lambda", self.gae_lambda, Range::closed(0.0, 1.0))?;
        c.float("clip_range", self.clip_range, Range::above(0.0, 1.0))?;
        c.float("value_coef", self.value_coef, ConfigCheck::WEIGHT)?;
        c.float("entropy_coef", self.entropy_coef, ConfigCheck::WEIGHT)?;
        c.float("lr", self.lr, ConfigCheck::LR)?;
        c.int("epochs", self.epochs as u64, Range::closed(1.0, 1000.0))?;
        c.int("minibatch", self.minibatch as u64, ConfigCheck::BATCH_ROWS)?;
        c.int("rollout", self.rollout as u64, Range::closed(1.0, 1e7))?;
        c.float("max_grad_norm", self.max_grad_norm, ConfigCheck::BOUND)?;
        c.log_std(self.log_std_min, self.log_std_max)?;
        Ok(())
    }

    fn loss_params(&self) -> PpoLossParams {
        PpoLossParams {
            clip_range: self.clip_range,
            value_coef: self.value_coef,
            entropy_coef: self.entropy_coef,
        }
    }
}

/// Generalised advantage estimates and the value targets (returns) of rows in time order
/// within segments: `segment_end[i]` says no row of the same trajectory follows row `i` in the
/// rollout (its episode ended, or the rollout cut it). A terminated row does not bootstrap;
/// any other row, a segment's last included, bootstraps from `next_value`.
///
/// `delta_i = r_i + gamma (1 - term_i) V(s'_i) - V(s_i)`,
/// `A_i = delta_i + gamma lambda (1 - term_i) (1 - end_i) A_{i+1}`, `R_i = A_i + V(s_i)`.
#[must_use]
pub fn gae(
    reward: &[f32],
    value: &[f32],
    next_value: &[f32],
    terminated: &[bool],
    segment_end: &[bool],
    gamma: f32,
    lambda: f32,
) -> (Vec<f32>, Vec<f32>) {
    let n = reward.len();
    let mut adv = vec![0.0; n];
    let mut next_adv = 0.0;
    for i in (0..n).rev() {
        let live = if terminated[i] { 0.0 } else { 1.0 };
        if segment_end[i] || terminated[i] {
            next_adv = 0.0;
        }
        let delta = reward[i] + gamma * live * next_value[i] - value[i];
        adv[i] = delta + gamma * lambda * live * next_adv;
        next_adv = adv[i];
    }
    let ret = adv.iter().zip(value).map(|(a, v)| a + v).collect();
    (adv, ret)
}

/// The loss weights of [`ppo_loss`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PpoLossParams {
    pub clip_range: f32,
    pub value_coef: f32,
    pub entropy_coef: f32,
}

/// The terms of one minibatch's loss (`total = policy + value_coef * value -
/// entropy_coef * entropy`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PpoTerms {
    /// `-mean(min(ratio A, clip(ratio, 1 - eps, 1 + eps) A))`.
    pub policy: f32,
    /// `mean((V - R)^2)`.
    pub value: f32,
    /// Mean Gaussian entropy of the pre-tanh action.
    pub entropy: f32,
    pub total: f32,
    /// Rows whose ratio was outside `1 +- eps` (the clipped term was the minimum).
    pub clip_fraction: f32,
    /// `mean(old_logp - new_logp)`.
    pub approx_kl: f32,
}

/// The PPO loss of one minibatch of `n = old_logp.len()` rows and its gradient: with respect
/// to the policy network's outputs `out` (`[mean(A), raw log_std(A)]` per row, written into
/// `d_out`) and to the values `value` (into `d_value`). `pre_tanh` are the actions as `atanh`
/// of the executed ones; `adv` the (already standardised, if so configured) advantages.
#[allow(clippy::too_many_arguments)] // one value per input array of the loss
pub fn ppo_loss(
    head: &TanhGaussian,
    params: PpoLossParams,
    out: &[f32],
    pre_tanh: &[f32],
    old_logp: &[f32],
    adv: &[f32],
    value: &[f32],
    ret: &[f32],
    d_out: &mut [f32],
    d_value: &mut [f32],
) -> PpoTerms {
    let ad = head.act_dim;
    let n = old_logp.len();
    let inv = 1.0 / n.max(1) as f32;
    let (lo, hi) = (1.0 - params.clip_range, 1.0 + params.clip_range);
    let mut t = PpoTerms::default();
    for r in 0..n {
        let o = &out[r * 2 * ad..(r + 1) * 2 * ad];
        let logp = head.pre_tanh_log_prob(o, &pre_tanh[r * ad..(r + 1) * ad]);
        let entropy: f32 = (0..ad)
            .map(|j| head.log_std(o[ad + j]).0 + 0.5 + HALF_LN_2PI)
            .sum();
        let ratio = (logp - old_logp[r]).exp();
        let a = adv[r];
        let unclipped = ratio * a;
        let clipped = ratio.clamp(lo, hi) * a;
        // The gradient flows through the unclipped term when it is the minimum (always
        // inside the clip range, where the two are equal).
        let through = unclipped <= clipped;
        t.policy -= unclipped.min(clipped) * inv;
        t.entropy += entropy * inv;
        t.approx_kl += (old_logp[r] - logp) * inv;
        if !(lo..=hi).contains(&ratio) {
            t.clip_fraction += inv;
        }
        let d_logp = if through { -a * ratio * inv } else { 0.0 };
        for j in 0..ad {
            let (ls, live) = head.log_std(o[ad + j]);
            let std = ls.exp();
            let z = (pre_tanh[r * ad + j] - o[j]) / std;
            // d logp / d mean = z / std, d logp / d log_std = z^2 - 1; the entropy bonus
            // adds -entropy_coef / n per log_std.
            d_out[r * 2 * ad + j] = d_logp * z / std;
            d_out[r * 2 * ad + ad + j] =
                live * (d_logp * (z * z - 1.0) - params.entropy_coef * inv);
        }
        let e = value[r] - ret[r];
        t.value += e * e * inv;
        d_value[r] = params.value_coef * 2.0 * e * inv;
    }
    t.total = t.policy + params.value_coef * t.value - params.entropy_coef * t.entropy;
    t
}

/// Standardises `adv` in place (mean 0, std 1 with the n - 1 std of stable-baselines3); a
/// single row is left as it is.
pub fn standardise(adv: &mut [f32]) {
    let n = adv.len();
    if n < 2 {
        return;
    }
    let mean = adv.iter().sum::<f32>() / n as f32;
    let var = adv.iter().map(|a| (a - mean).powi(2)).sum::<f32>() / (n - 1) as f32;
    let scale = 1.0 / (var.sqrt() + 1e-8);
    for a in adv {
        *a = (*a - mean) * scale;
    }
}

/// An algorithm that learns from whole rollouts ([`Algorithm::on_policy`]).
pub trait OnPolicy {
    /// Transitions per rollout.
    fn rollout_len(&self) -> usize;
    /// Learns from one rollout: its rows in any order of vehicles and episodes (each
    /// trajectory is put in step order). Returns the mean metrics and the gradient steps taken.
    fn learn_rollout(&mut self, rows: &TransitionColumns) -> (UpdateMetrics, u64);
}

/// A rollout's rows grouped by trajectory (vehicle, episode) in the order each first appears,
/// each in step order; and where each trajectory's part in the rollout ends.
#[must_use]
pub fn trajectory_order(rows: &TransitionColumns) -> (Vec<usize>, Vec<bool>) {
    let mut first: std::collections::HashMap<(&str, u64), usize> = std::collections::HashMap::new();
    let mut groups: Vec<Vec<usize>> = Vec::new();
    for i in 0..rows.len() {
        let key = (rows.vehicle_id[i].as_str(), rows.episode_id[i]);
        let g = *first.entry(key).or_insert_with(|| {
            groups.push(Vec::new());
            groups.len() - 1
        });
        groups[g].push(i);
    }
    let mut order = Vec::with_capacity(rows.len());
    let mut end = Vec::with_capacity(rows.len());
    for mut g in groups {
        g.sort_by_key(|&i| rows.step[i]);
        let last = g.len().saturating_sub(1);
        for (k, &i) in g.iter().enumerate() {
            order.push(i);
            end.push(k == last || rows.terminated[i] || rows.truncated[i]);
        }
    }
    (order, end)
}

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
struct PpoScalars {
    steps: u64,
    opt_t: Vec<u64>,
    rng: RngState,
}

/// PPO: a tanh-Gaussian policy and a value network, each with its Adam.
#[derive(Clone, Debug)]
pub struct Ppo {
    cfg: PpoConfig,
    dims: Dims,
    head: TanhGaussian,
    pi: Mlp,
    v: Mlp,
    pi_opt: Adam,
    v_opt: Adam,
    steps: u64,
    rng: ChaCha8Rng,
}

/// Rows `idx` of a row-major matrix with `cols` columns.
fn gather(src: &[f32], cols: usize, idx: &[usize]) -> Vec<f32> {
    let mut out = Vec::with_capacity(idx.len() * cols);
    for &i in idx {
        out.extend_from_slice(&src[i * cols..(i + 1) * cols]);
    }
    out
}

impl Ppo {
    #[must_use]
    pub fn new(dims: Dims, cfg: PpoConfig) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let pi = Mlp::new(
            &sizes(dims.obs, &cfg.hidden, 2 * dims.action),
            cfg.activation,
            &mut rng,
        );
        let v = Mlp::new(&sizes(dims.obs, &cfg.hidden, 1), cfg.activation, &mut rng);
        Self {
            head: TanhGaussian {
                act_dim: dims.action,
                log_std_min: cfg.log_std_min,
                log_std_max: cfg.log_std_max,
            },
            pi_opt: Adam::new(pi.num_params(), cfg.lr),
            v_opt: Adam::new(v.num_params(), cfg.lr),
            pi,
            v,
            steps: 0,
            rng,
            dims,
            cfg,
        }
    }

    /// The value network at `obs` (`rows` rows), in chunks so the activations stay small.
    fn values(&mut self, obs: &[f32], rows: usize) -> Vec<f32> {
        const CHUNK: usize = 4096;
        let d = self.dims.obs;
        let mut out = Vec::with_capacity(rows);
        let mut a = 0;
        while a < rows {
            let b = (a + CHUNK).min(rows);
            out.extend_from_slice(self.v.forward(&obs[a * d..b * d], b - a));
            a = b;
        }
        out
    }

    /// Gaussian log-probabilities of `pre_tanh` under the current policy at `obs`.
    fn log_probs(&mut self, obs: &[f32], pre_tanh: &[f32], rows: usize) -> Vec<f32> {
        const CHUNK: usize = 4096;
        let (d, ad) = (self.dims.obs, self.dims.action);
        let mut lp = Vec::with_capacity(rows);
        let mut a = 0;
        while a < rows {
            let b = (a + CHUNK).min(rows);
            let out = self.pi.forward(&obs[a * d..b * d], b - a);
            for r in 0..b - a {
                let o = &out[r * 2 * ad..(r + 1) * 2 * ad];
                let u = &pre_tanh[(a + r) * ad..(a + r + 1) * ad];
                lp.push(self.head.pre_tanh_log_prob(o, u));
            }
            a = b;
        }
        lp
    }

    /// One gradient step on minibatch rows `idx` of the prepared rollout.
    #[allow(clippy::too_many_arguments)] // the rollout's prepared arrays
    fn step(
        &mut self,
        idx: &[usize],
        obs: &[f32],
        pre_tanh: &[f32],
        old_logp: &[f32],
        adv: &[f32],
        ret: &[f32],
    ) -> PpoTerms {
        let (d, ad, n) = (self.dims.obs, self.dims.action, idx.len());
        let obs_b = gather(obs, d, idx);
        let u_b = gather(pre_tanh, ad, idx);
        let lp_b = gather(old_logp, 1, idx);
        let mut adv_b = gather(adv, 1, idx);
        if self.cfg.normalize_advantage {
            standardise(&mut adv_b);
        }
        let ret_b = gather(ret, 1, idx);
        let out = self.pi.forward(&obs_b, n).to_vec();
        let value = self.v.forward(&obs_b, n).to_vec();
        let mut d_out = vec![0.0; n * 2 * ad];
        let mut d_value = vec![0.0; n];
        let terms = ppo_loss(
            &self.head,
            self.cfg.loss_params(),
            &out,
            &u_b,
            &lp_b,
            &adv_b,
            &value,
            &ret_b,
            &mut d_out,
            &mut d_value,
        );
        self.pi.zero_grad();
        self.pi.backward(&d_out, true, None);
        self.v.zero_grad();
        self.v.backward(&d_value, true, None);
        // The global norm over both networks, clipped as one (one optimiser in SB3).
        let norm = self
            .pi
            .grads
            .iter()
            .chain(&self.v.grads)
            .map(|g| g * g)
            .sum::<f32>()
            .sqrt();
        if norm > self.cfg.max_grad_norm {
            let s = self.cfg.max_grad_norm / (norm + 1e-6);
            self.pi.grads.iter_mut().for_each(|g| *g *= s);
            self.v.grads.iter_mut().for_each(|g| *g *= s);
        }
        self.pi_opt.step(&mut self.pi.params, &self.pi.grads);
        self.v_opt.step(&mut self.v.params, &self.v.grads);
        self.steps += 1;
        terms
    }
}

impl OnPolicy for Ppo {
    fn rollout_len(&self) -> usize {
        self.cfg.rollout
    }

    fn learn_rollout(&mut self, rows: &TransitionColumns) -> (UpdateMetrics, u64) {
        let n = rows.len();
        if n == 0 || rows.dims() != self.dims {
            return (UpdateMetrics::default(), 0);
        }
        let (d, ad) = (self.dims.obs, self.dims.action);
        let (order, end) = trajectory_order(rows);
        let obs = gather(&rows.obs, d, &order);
        let next_obs = gather(&rows.next_obs, d, &order);
        let pre_tanh: Vec<f32> = gather(&rows.action_behavior, ad, &order)
            .into_iter()
            .map(|a| a.clamp(-ACTION_LIMIT, ACTION_LIMIT).atanh())
            .collect();
        let reward: Vec<f32> = order.iter().map(|&i| rows.reward[i]).collect();
        let terminated: Vec<bool> = order.iter().map(|&i| rows.terminated[i]).collect();
        let value = self.values(&obs, n);
        let next_value = self.values(&next_obs, n);
        let old_logp = self.log_probs(&obs, &pre_tanh, n);
        let (adv, ret) = gae(
            &reward,
            &value,
            &next_value,
            &terminated,
            &end,
            self.cfg.gamma,
            self.cfg.gae_lambda,
        );
        let mut perm: Vec<usize> = (0..n).collect();
        let mb = self.cfg.minibatch.max(1);
        let (mut sum, mut count) = (PpoTerms::default(), 0u64);
        for _ in 0..self.cfg.epochs {
            perm.shuffle(&mut self.rng);
            for idx in perm.chunks(mb) {
                let t = self.step(idx, &obs, &pre_tanh, &old_logp, &adv, &ret);
                sum.policy += t.policy;
                sum.value += t.value;
                sum.entropy += t.entropy;
                sum.total += t.total;
                count += 1;
            }
        }
        let k = 1.0 / count.max(1) as f32;
        let m = UpdateMetrics {
            critic_loss: Some(sum.value * k),
            policy_loss: Some(sum.policy * k),
            entropy: Some(sum.entropy * k),
            ..UpdateMetrics::default()
        };
        (m, count)
    }
}

impl Algorithm for Ppo {
    fn name(&self) -> &'static str {
        "ppo"
    }
    fn dims(&self) -> Dims {
        self.dims
    }
    fn batch_split(&self) -> BatchSplit {
        BatchSplit {
            human: 0,
            novice: self.cfg.minibatch,
        }
    }
    /// PPO does not learn from replay minibatches ([`crate::train_offline`] refuses it): a
    /// no-op.
    fn update(&mut self, _batch: &Batch) -> UpdateMetrics {
        UpdateMetrics::default()
    }
    fn on_policy(&mut self) -> Option<&mut dyn OnPolicy> {
        Some(self)
    }
    fn act_into(&mut self, obs: &[f32], deterministic: bool, action: &mut [f32]) {
        self.head
            .act(&mut self.pi, &mut self.rng, obs, deterministic, action);
    }
    fn act_with_noise(&mut self, obs: &[f32], eps: &[f32], action: &mut [f32]) {
        self.head.act_with_noise(&mut self.pi, obs, eps, action);
    }
    fn policy_spec(&self) -> PolicySpec {
        self.head.policy_spec(self.cfg.activation)
    }
    fn steps(&self) -> u64 {
        self.steps
    }

    fn state(&self) -> AlgoState {
        let mut s = AlgoState {
            algorithm: self.name().to_owned(),
            dims: Some(self.dims),
            config: serde_json::to_value(&self.cfg).unwrap_or_default(),
            ..AlgoState::default()
        };
        s.push_mlp("policy", &self.pi);
        s.push_mlp("value", &self.v);
        s.push_adam("policy", &self.pi_opt);
        s.push_adam("value", &self.v_opt);
        s.scalars = serde_json::to_value(PpoScalars {
            steps: self.steps,
            opt_t: vec![self.pi_opt.t, self.v_opt.t],
            rng: RngState::of(&self.rng),
        })
        .unwrap_or_default();
        s
    }

    fn load_state(&mut self, s: &AlgoState) -> Result<(), CheckpointError> {
        s.check(self.name(), self.dims)?;
        let cfg: PpoConfig = serde_json::from_value(s.config.clone())?;
        if cfg.hidden != self.cfg.hidden {
            return Err(CheckpointError::Architecture {
                expected: format!("{:?}", self.cfg.hidden),
                found: format!("{:?}", cfg.hidden),
            });
        }
        let sc: PpoScalars = s.scalars_as()?;
        s.read_mlp("policy", &mut self.pi)?;
        s.read_mlp("value", &mut self.v)?;
        s.read_adam("policy", &mut self.pi_opt)?;
        s.read_adam("value", &mut self.v_opt)?;
        if let [a, b] = sc.opt_t[..] {
            (self.pi_opt.t, self.v_opt.t) = (a, b);
        }
        self.steps = sc.steps;
        self.rng = sc.rng.restore();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gae_cuts_at_segment_ends_and_does_not_bootstrap_a_terminal_row() {
        // Two segments: rows 0-1 (the rollout cut it after row 1), rows 2-3 (terminated).
        let r = [1.0, 0.0, 0.5, 1.0];
        let v = [0.2, 0.4, 0.1, 0.3];
        let nv = [0.4, 0.9, 0.3, 7.0];
        let term = [false, false, false, true];
        let end = [false, true, false, true];
        let (g, l) = (0.9_f32, 0.5_f32);
        let (adv, ret) = gae(&r, &v, &nv, &term, &end, g, l);
        // By hand: row 1 bootstraps V(s') = 0.9 and has no successor; row 3 is terminal.
        let d1 = 0.0 + g * 0.9 - 0.4;
        let d0 = 1.0 + g * 0.4 - 0.2;
        let d3 = 1.0 - 0.3;
        let d2 = 0.5 + g * 0.3 - 0.1;
        let want = [d0 + g * l * d1, d1, d2 + g * l * d3, d3];
        for (a, w) in adv.iter().zip(want) {
            assert!((a - w).abs() < 1e-6, "{adv:?} vs {want:?}");
        }
        for i in 0..4 {
            assert!((ret[i] - (adv[i] + v[i])).abs() < 1e-6);
        }
    }

    #[test]
    fn rollout_rows_are_put_in_trajectory_and_step_order() {
        let dims = Dims { obs: 1, action: 1 };
        let mut c = TransitionColumns::new(dims);
        // Two vehicles interleaved, one out of step order; vehicle b's episode 7 ends.
        for (v, ep, step, done) in [
            ("a", 1, 0, false),
            ("b", 7, 0, false),
            ("a", 1, 2, false),
            ("a", 1, 1, false),
            ("b", 7, 1, true),
            ("b", 8, 0, false),
        ] {
            c.push(&hdsac_dataset::TransitionRow {
                episode_id: ep,
                step,
                stamp_ns: 0,
                vehicle_id: v,
                source: "t",
                obs: &[0.0],
                next_obs: &[0.0],
                action_novice: &[0.0],
                action_human: None,
                action_behavior: &[0.0],
                takeover: false,
                takeover_start: false,
                reward: 0.0,
                cost: 0.0,
                terminated: done,
                truncated: false,
                policy_version: 0,
            });
        }
        let (order, end) = trajectory_order(&c);
        assert_eq!(order, vec![0, 3, 2, 1, 4, 5]);
        assert_eq!(end, vec![false, false, true, false, true, true]);
    }
}
