//! The interface every learning algorithm implements, its metrics and its saved state.

use hdsac_dataset::{Batch, Dims};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::checkpoint::CheckpointError;
use crate::nn::{Activation, Adam, InputNorm, Mlp};

/// What one gradient step measured. `None` where the algorithm has no such quantity or did
/// not compute it this step (e.g. the policy loss on a critic-only step).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct UpdateMetrics {
    /// Total critic loss (both critics, all terms).
    pub critic_loss: Option<f32>,
    /// Proxy-value part of the critic loss (human + novice terms, both critics).
    pub pv_loss: Option<f32>,
    /// TD part of the critic loss (both critics).
    pub td_loss: Option<f32>,
    pub policy_loss: Option<f32>,
    pub alpha: Option<f32>,
    /// -mean(log pi) of the fresh policy samples.
    pub entropy: Option<f32>,
    /// Mean Q (critic 1) at the behaviour (human) action over intervention rows.
    pub q_human: Option<f32>,
    /// Mean Q (critic 1) at the novice action over the same rows.
    pub q_novice: Option<f32>,
    /// Mean critic std (critic 1) on the batch.
    pub mean_std: Option<f32>,
    /// Behaviour-cloning loss.
    pub bc_loss: Option<f32>,
    /// Conservative penalty (CQL).
    pub cql_penalty: Option<f32>,
}

impl UpdateMetrics {
    /// Names of [`UpdateMetrics::values`], in order (column names of metric logs).
    pub const NAMES: [&'static str; 11] = [
        "critic_loss",
        "pv_loss",
        "td_loss",
        "policy_loss",
        "alpha",
        "entropy",
        "q_human",
        "q_novice",
        "mean_std",
        "bc_loss",
        "cql_penalty",
    ];

    /// The metrics that are NaN or infinite, named, the loss terms first (`td_loss`,
    /// `pv_loss`, `cql_penalty`, `bc_loss`), then their sums and the other figures: empty
    /// after a healthy step.
    #[must_use]
    pub fn non_finite(&self) -> Vec<(&'static str, f32)> {
        [
            ("td_loss", self.td_loss),
            ("pv_loss", self.pv_loss),
            ("cql_penalty", self.cql_penalty),
            ("bc_loss", self.bc_loss),
            ("critic_loss", self.critic_loss),
            ("policy_loss", self.policy_loss),
            ("alpha", self.alpha),
            ("entropy", self.entropy),
            ("q_human", self.q_human),
            ("q_novice", self.q_novice),
            ("mean_std", self.mean_std),
        ]
        .into_iter()
        .filter_map(|(name, v)| v.filter(|x| !x.is_finite()).map(|x| (name, x)))
        .collect()
    }

    /// Every metric in the order of [`UpdateMetrics::NAMES`].
    #[must_use]
    pub fn values(&self) -> [Option<f32>; 11] {
        [
            self.critic_loss,
            self.pv_loss,
            self.td_loss,
            self.policy_loss,
            self.alpha,
            self.entropy,
            self.q_human,
            self.q_novice,
            self.mean_std,
            self.bc_loss,
            self.cql_penalty,
        ]
    }
}

/// How a policy network's output row becomes an action: what an evaluator of the `policy.*`
/// tensors outside this crate must compute to act as [`Algorithm::act_into`] does (the MetaDrive
/// bridge's onboard actor).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
#[serde(tag = "head", rename_all = "snake_case")]
pub enum PolicyHead {
    /// Output `[mean(A), log_std(A)]`, log_std clamped to `[log_std_min, log_std_max]`:
    /// deterministic `tanh(mean)`, stochastic `tanh(mean + exp(log_std) * eps)`
    /// ([`crate::dist::TanhGaussian`]).
    TanhGaussian { log_std_min: f32, log_std_max: f32 },
    /// Output `[u(A)]`: deterministic `tanh(u)`, stochastic
    /// `clamp(tanh(u) + exploration_noise * eps, -1, 1)` (TD3's exploration, PVP).
    Tanh { exploration_noise: f32 },
}

/// The policy network as an outside evaluator needs it: the hidden layers' activation (the
/// output layer is linear) and the head. Layer sizes are the `policy.<l>.weight` shapes.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct PolicySpec {
    pub activation: Activation,
    /// Serialised flat: `{"activation": .., "head": "tanh_gaussian", "log_std_min": ..}`.
    #[serde(flatten)]
    pub head: PolicyHead,
    /// The observation's lidar tail min-pooled before the first layer (`obs_pool_tail` of
    /// H-DSAC), serialised as `"obs_pool": {"tail": 240, "width": 4}`; absent when none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub obs_pool: Option<ObsPoolSpec>,
}

/// The min-pooling of [`PolicySpec::obs_pool`]: the last `tail` features in sectors of `width`
/// (the last sector shorter where `width` does not divide `tail`), each replaced by its minimum.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct ObsPoolSpec {
    pub tail: usize,
    pub width: usize,
}

/// A learning algorithm on the shared buffers and networks.
pub trait Algorithm {
    /// Stable name, written into checkpoints ("hdsac", "dsac", "sac", "pvp", "bc", ...).
    fn name(&self) -> &'static str;
    fn dims(&self) -> Dims;
    /// Minibatch rows this algorithm expects (the sampler's split total).
    fn batch_split(&self) -> hdsac_dataset::BatchSplit;
    /// One gradient step on `batch` (whose dims must equal [`Algorithm::dims`]).
    fn update(&mut self, batch: &Batch) -> UpdateMetrics;
    /// Called by [`crate::train_offline`] before the first gradient step with the data there is
    /// then (the whole table offline, the warm-up transitions live): an algorithm that
    /// standardises its observations fixes the statistics here. Default: nothing.
    fn prepare(&mut self, _buffers: &hdsac_dataset::ReplayBuffers) {}
    /// The policy's action for one observation, written into `action`.
    fn act_into(&mut self, obs: &[f32], deterministic: bool, action: &mut [f32]);
    /// The stochastic action for a given standard-normal draw `eps` (`action_dim` values): what
    /// `act_into(obs, false, ..)` does with the draw it takes from its own stream.
    fn act_with_noise(&mut self, obs: &[f32], eps: &[f32], action: &mut [f32]);
    /// How the `policy.*` tensors map an observation to an action.
    fn policy_spec(&self) -> PolicySpec;
    /// Whether the policy drives by sampling while it learns live (its exploration); `false`:
    /// it drives with its mean, as HG-DAgger's and IWR's novice does (a policy fitted to the
    /// mean alone, BC's MSE, has an untrained spread). Default: samples.
    fn samples_live(&self) -> bool {
        true
    }
    /// An algorithm that learns from whole rollouts instead of replay minibatches (PPO):
    /// the live learner hands it each rollout, and [`crate::train_offline`] refuses it.
    /// Default: `None`.
    fn on_policy(&mut self) -> Option<&mut dyn crate::ppo::OnPolicy> {
        None
    }
    /// Convenience form of [`Algorithm::act_into`].
    fn act(&mut self, obs: &[f32], deterministic: bool) -> Vec<f32> {
        let mut a = vec![0.0; self.dims().action];
        self.act_into(obs, deterministic, &mut a);
        a
    }
    /// Mean action value of critic 1 at `rows` (obs, action) pairs (row-major), for algorithms
    /// with a critic; `None` for pure imitation learners.
    fn q_values(&mut self, _obs: &[f32], _act: &[f32], _rows: usize) -> Option<Vec<f32>> {
        None
    }
    /// Gradient steps taken.
    fn steps(&self) -> u64;
    /// Everything needed to continue training exactly.
    fn state(&self) -> AlgoState;
    /// Restores [`Algorithm::state`].
    ///
    /// # Errors
    /// A [`CheckpointError`] on missing tensors or mismatched shapes/config.
    fn load_state(&mut self, state: &AlgoState) -> Result<(), CheckpointError>;
}

/// An algorithm's state: named f32 tensors plus JSON scalars (config, counters, rng).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct AlgoState {
    pub algorithm: String,
    pub dims: Option<Dims>,
    pub tensors: Vec<NamedTensor>,
    pub config: serde_json::Value,
    pub scalars: serde_json::Value,
}

#[derive(Clone, Debug, PartialEq)]
pub struct NamedTensor {
    pub name: String,
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

impl AlgoState {
    /// Adds a network as candle-style `{prefix}.{layer}.weight [out, in]` / `.bias [out]`.
    pub fn push_mlp(&mut self, prefix: &str, net: &Mlp) {
        for (l, s) in net.layers().iter().enumerate() {
            self.tensors.push(NamedTensor {
                name: format!("{prefix}.{l}.weight"),
                shape: vec![s.outputs, s.inputs],
                data: net.params[s.weight..s.bias].to_vec(),
            });
            self.tensors.push(NamedTensor {
                name: format!("{prefix}.{l}.bias"),
                shape: vec![s.outputs],
                data: net.params[s.bias..s.bias + s.outputs].to_vec(),
            });
        }
    }

    /// Adds an observation map as `{prefix}.obs_shift` / `{prefix}.obs_scale` `[cols]`.
    pub fn push_input_norm(&mut self, prefix: &str, norm: &InputNorm) {
        for (suffix, v) in [("obs_shift", &norm.shift), ("obs_scale", &norm.scale)] {
            self.tensors.push(NamedTensor {
                name: format!("{prefix}.{suffix}"),
                shape: vec![v.len()],
                data: v.clone(),
            });
        }
    }

    /// Reads a map written by [`AlgoState::push_input_norm`]; `None` when the state has none.
    ///
    /// # Errors
    /// Only one of the two tensors, or another shape.
    pub fn read_input_norm(
        &self,
        prefix: &str,
        cols: usize,
    ) -> Result<Option<InputNorm>, CheckpointError> {
        let (shift_name, scale_name) =
            (format!("{prefix}.obs_shift"), format!("{prefix}.obs_scale"));
        let has = |n: &str| self.tensors.iter().any(|t| t.name == n);
        if !has(&shift_name) && !has(&scale_name) {
            return Ok(None);
        }
        Ok(Some(InputNorm {
            shift: self.tensor(&shift_name, &[cols])?.to_vec(),
            scale: self.tensor(&scale_name, &[cols])?.to_vec(),
        }))
    }

    /// Adds Adam moments as flat `{prefix}.adam_m` / `.adam_v`; the step count goes into the
    /// scalars by the caller.
    pub fn push_adam(&mut self, prefix: &str, opt: &Adam) {
        for (suffix, v) in [("adam_m", &opt.m), ("adam_v", &opt.v)] {
            self.tensors.push(NamedTensor {
                name: format!("{prefix}.{suffix}"),
                shape: vec![v.len()],
                data: v.clone(),
            });
        }
    }

    fn tensor(&self, name: &str, shape: &[usize]) -> Result<&[f32], CheckpointError> {
        let t = self
            .tensors
            .iter()
            .find(|t| t.name == name)
            .ok_or_else(|| CheckpointError::MissingTensor(name.to_owned()))?;
        if t.shape != shape {
            return Err(CheckpointError::Shape {
                name: name.to_owned(),
                expected: shape.to_vec(),
                found: t.shape.clone(),
            });
        }
        Ok(&t.data)
    }

    /// Reads a network written by [`AlgoState::push_mlp`] into `net` (same sizes).
    ///
    /// # Errors
    /// Missing tensor or other shape.
    pub fn read_mlp(&self, prefix: &str, net: &mut Mlp) -> Result<(), CheckpointError> {
        for (l, s) in net.layers().to_vec().iter().enumerate() {
            let w = self.tensor(&format!("{prefix}.{l}.weight"), &[s.outputs, s.inputs])?;
            net.params[s.weight..s.bias].copy_from_slice(w);
            let b = self.tensor(&format!("{prefix}.{l}.bias"), &[s.outputs])?;
            net.params[s.bias..s.bias + s.outputs].copy_from_slice(b);
        }
        Ok(())
    }

    /// Reads Adam moments written by [`AlgoState::push_adam`].
    ///
    /// # Errors
    /// Missing tensor or other shape.
    pub fn read_adam(&self, prefix: &str, opt: &mut Adam) -> Result<(), CheckpointError> {
        let n = opt.m.len();
        opt.m
            .copy_from_slice(self.tensor(&format!("{prefix}.adam_m"), &[n])?);
        opt.v
            .copy_from_slice(self.tensor(&format!("{prefix}.adam_v"), &[n])?);
        Ok(())
    }

    /// Checks that this state was written by `algorithm` with `dims`.
    ///
    /// # Errors
    /// [`CheckpointError::Algorithm`] / [`CheckpointError::Dims`].
    pub fn check(&self, algorithm: &str, dims: Dims) -> Result<(), CheckpointError> {
        if self.algorithm != algorithm {
            return Err(CheckpointError::Algorithm {
                expected: algorithm.to_owned(),
                found: self.algorithm.clone(),
            });
        }
        if self.dims != Some(dims) {
            return Err(CheckpointError::Dims {
                expected: dims,
                found: self.dims,
            });
        }
        Ok(())
    }

    /// Deserialises the scalars.
    ///
    /// # Errors
    /// [`CheckpointError::Json`] when they do not fit `T`.
    pub fn scalars_as<T: serde::de::DeserializeOwned>(&self) -> Result<T, CheckpointError> {
        serde_json::from_value(self.scalars.clone()).map_err(CheckpointError::Json)
    }
}

/// The full state of a ChaCha random stream, for exact resumption.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct RngState {
    pub seed: [u8; 32],
    pub stream: u64,
    pub word_pos: u128,
}

impl RngState {
    #[must_use]
    pub fn of(rng: &ChaCha8Rng) -> Self {
        Self {
            seed: rng.get_seed(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos(),
        }
    }

    #[must_use]
    pub fn restore(&self) -> ChaCha8Rng {
        let mut rng = ChaCha8Rng::from_seed(self.seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(self.word_pos);
        rng
    }
}

/// A configuration value outside the range its algorithm accepts, found when the algorithm is
/// built ([`crate::registry::build`], [`crate::registry::resolve_config`]).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ConfigError {
    /// `field` holds `value`, which is not in `range` (e.g. `[0, 1)`, `(0, 1]`, `0 or [1, 1e6]`).
    #[error("{algorithm} config: {field} = {value} is outside {range}")]
    OutOfRange {
        /// The algorithm's name ([`Algorithm::name`] of what the config builds).
        algorithm: &'static str,
        field: String,
        /// The value as the user would write it (`2`, `1e30`, `NaN`, `inf`, `[256, 0]`).
        value: String,
        range: String,
    },
}

/// A number as a user would write it in a config file, in the shorter of its plain and its
/// exponent form: `2`, `0.5`, `1e3`, `16384`, `1e-4`, `1e30`, `NaN`, `inf`.
pub(crate) fn show_number(x: f64) -> String {
    shorter(format!("{x}"), format!("{x:e}"))
}

/// A user's f32 value in its own shortest digits (`1.1`, not `1.100000023841858`), plain
/// unless that takes more than 8 characters (`5000`, `-0.001`, `1e30`, `1e-9`).
pub(crate) fn show_f32(x: f32) -> String {
    let plain = format!("{x}");
    if plain.len() <= 8 {
        plain
    } else {
        shorter(plain, format!("{x:e}"))
    }
}

fn shorter(plain: String, exp: String) -> String {
    if exp.len() < plain.len() { exp } else { plain }
}

/// The accepted values of one numeric config field: an interval, closed or open at each end.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Range {
    lo: f64,
    lo_open: bool,
    hi: f64,
    hi_open: bool,
}

impl Range {
    /// `[lo, hi]`.
    pub(crate) const fn closed(lo: f64, hi: f64) -> Self {
        Self {
            lo,
            lo_open: false,
            hi,
            hi_open: false,
        }
    }
    /// `[lo, hi)`.
    pub(crate) const fn below(lo: f64, hi: f64) -> Self {
        Self {
            hi_open: true,
            ..Self::closed(lo, hi)
        }
    }
    /// `(lo, hi]`.
    pub(crate) const fn above(lo: f64, hi: f64) -> Self {
        Self {
            lo_open: true,
            ..Self::closed(lo, hi)
        }
    }

    /// Whether `x` lies inside (never for NaN).
    pub(crate) fn contains(&self, x: f64) -> bool {
        let lo = if self.lo_open {
            x > self.lo
        } else {
            x >= self.lo
        };
        let hi = if self.hi_open {
            x < self.hi
        } else {
            x <= self.hi
        };
        lo && hi
    }
}

impl std::fmt::Display for Range {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}{}, {}{}",
            if self.lo_open { "(" } else { "[" },
            show_number(self.lo),
            show_number(self.hi),
            if self.hi_open { ")" } else { "]" }
        )
    }
}

/// Range checks of one algorithm's config, each failure naming the field, its value and the
/// accepted range. The ranges every algorithm shares are its associated constants.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ConfigCheck {
    pub(crate) algorithm: &'static str,
}

impl ConfigCheck {
    /// Discount factor: below 1 so that the values of an endless drive stay finite.
    pub(crate) const GAMMA: Range = Range::below(0.0, 1.0);
    /// Polyak / EMA rate: 0 would freeze the targets, above 1 overshoots (and diverges).
    pub(crate) const TAU: Range = Range::above(0.0, 1.0);
    /// Adam learning rates (0 freezes that part; Adam's steps are about `lr` per weight, so
    /// above 1 only diverges).
    pub(crate) const LR: Range = Range::closed(0.0, 1.0);
    /// Initial log temperature (`exp(20)` is about 5e8).
    pub(crate) const LOG_ALPHA: Range = Range::closed(-20.0, 20.0);
    /// Target entropy (nats; the default is `-action_dim`).
    pub(crate) const TARGET_ENTROPY: Range = Range::closed(-1e4, 1e4);
    /// Bounds of the policy's log standard deviation.
    pub(crate) const LOG_STD: Range = Range::closed(-50.0, 20.0);
    /// Width of one hidden layer.
    pub(crate) const WIDTH: Range = Range::closed(1.0, 16_384.0);
    /// Hidden layers (0: a linear network).
    pub(crate) const MAX_LAYERS: usize = 16;
    /// Rows of one minibatch (human + novice).
    pub(crate) const BATCH_ROWS: Range = Range::closed(1.0, 65_536.0);
    /// Critic steps per policy step.
    pub(crate) const POLICY_DELAY: Range = Range::closed(1.0, 1e6);
    /// Loss weights and costs (0 turns the term off).
    pub(crate) const WEIGHT: Range = Range::closed(0.0, 1e6);
    /// Proxy-value bounds B.
    pub(crate) const BOUND: Range = Range::above(0.0, 1e6);
    /// Noise standard deviations and clips on actions in [-1, 1].
    pub(crate) const ACTION_NOISE: Range = Range::closed(0.0, 10.0);

    /// The error for `field` holding `value` outside `range`.
    pub(crate) fn out_of_range(
        &self,
        field: &str,
        value: String,
        range: impl ToString,
    ) -> ConfigError {
        ConfigError::OutOfRange {
            algorithm: self.algorithm,
            field: field.to_owned(),
            value,
            range: range.to_string(),
        }
    }

    /// `value` (an f32 field) must lie in `range`; NaN never does.
    pub(crate) fn float(&self, field: &str, value: f32, range: Range) -> Result<(), ConfigError> {
        if range.contains(f64::from(value)) {
            Ok(())
        } else {
            Err(self.out_of_range(field, show_f32(value), range))
        }
    }

    /// An optional f32 field: absent, or in `range`.
    pub(crate) fn opt_float(
        &self,
        field: &str,
        value: Option<f32>,
        range: Range,
    ) -> Result<(), ConfigError> {
        value.map_or(Ok(()), |v| self.float(field, v, range))
    }

    /// An integer field in `range`.
    pub(crate) fn int(&self, field: &str, value: u64, range: Range) -> Result<(), ConfigError> {
        if range.contains(value as f64) {
            Ok(())
        } else {
            Err(self.out_of_range(field, value.to_string(), range))
        }
    }

    /// Hidden layer sizes: at most [`Self::MAX_LAYERS`], each in [`Self::WIDTH`].
    pub(crate) fn hidden(&self, hidden: &[usize]) -> Result<(), ConfigError> {
        if hidden.len() > Self::MAX_LAYERS {
            return Err(self.out_of_range(
                "hidden",
                format!("{hidden:?} ({} layers)", hidden.len()),
                format!("at most {} layers", Self::MAX_LAYERS),
            ));
        }
        for (i, &w) in hidden.iter().enumerate() {
            self.int(&format!("hidden[{i}]"), w as u64, Self::WIDTH)?;
        }
        Ok(())
    }

    /// A minibatch split: `human + novice` rows in [`Self::BATCH_ROWS`].
    pub(crate) fn batch(&self, batch: hdsac_dataset::BatchSplit) -> Result<(), ConfigError> {
        let total = batch.human.saturating_add(batch.novice) as u64;
        if Self::BATCH_ROWS.contains(total as f64) {
            Ok(())
        } else {
            Err(self.out_of_range(
                "batch.human + batch.novice",
                format!("{} + {} = {total}", batch.human, batch.novice),
                Self::BATCH_ROWS,
            ))
        }
    }

    /// What every actor-critic here checks first: its networks ([`Self::hidden`]), `gamma`
    /// and `tau`.
    pub(crate) fn networks_and_discount(
        &self,
        hidden: &[usize],
        gamma: f32,
        tau: f32,
    ) -> Result<(), ConfigError> {
        self.hidden(hidden)?;
        self.float("gamma", gamma, Self::GAMMA)?;
        self.float("tau", tau, Self::TAU)
    }

    /// SAC's three learning rates, `lr_critic`, `lr_policy` and `lr_alpha`, in [`Self::LR`].
    pub(crate) fn sac_learning_rates(
        &self,
        lr_critic: f32,
        lr_policy: f32,
        lr_alpha: f32,
    ) -> Result<(), ConfigError> {
        self.float("lr_critic", lr_critic, Self::LR)?;
        self.float("lr_policy", lr_policy, Self::LR)?;
        self.float("lr_alpha", lr_alpha, Self::LR)
    }

    /// SAC's temperature: `initial_log_alpha` in [`Self::LOG_ALPHA`], `target_entropy` absent
    /// or in [`Self::TARGET_ENTROPY`].
    pub(crate) fn temperature(
        &self,
        initial_log_alpha: f32,
        target_entropy: Option<f32>,
    ) -> Result<(), ConfigError> {
        self.float("initial_log_alpha", initial_log_alpha, Self::LOG_ALPHA)?;
        self.opt_float("target_entropy", target_entropy, Self::TARGET_ENTROPY)
    }

    /// `log_std_min <= log_std_max`, both in [`Self::LOG_STD`].
    pub(crate) fn log_std(&self, min: f32, max: f32) -> Result<(), ConfigError> {
        self.float("log_std_min", min, Self::LOG_STD)?;
        self.float("log_std_max", max, Self::LOG_STD)?;
        if min <= max {
            Ok(())
        } else {
            Err(self.out_of_range(
                "log_std_min",
                show_f32(min),
                format!(
                    "[{}, log_std_max = {}]",
                    show_number(Self::LOG_STD.lo),
                    show_f32(max)
                ),
            ))
        }
    }
}

/// Writes `[obs_row, act_row]` rows into a critic's input buffer.
pub(crate) fn fill_obs_act(dst: &mut [f32], obs: &[f32], act: &[f32], od: usize, ad: usize) {
    let w = od + ad;
    for (r, row) in dst.chunks_exact_mut(w).enumerate() {
        row[..od].copy_from_slice(&obs[r * od..(r + 1) * od]);
        row[od..].copy_from_slice(&act[r * ad..(r + 1) * ad]);
    }
}

#[cfg(test)]
mod metric_names_tests {
    use super::UpdateMetrics;

    #[test]
    fn names_follow_the_struct_fields() {
        // Serialising gives the real field names in declaration order; a field added to the
        // struct but not to NAMES/values fails here.
        let json = serde_json::to_value(UpdateMetrics::default()).unwrap();
        let keys: Vec<&str> = json
            .as_object()
            .unwrap()
            .keys()
            .map(String::as_str)
            .collect();
        let mut names = UpdateMetrics::NAMES.to_vec();
        let mut sorted_keys = keys.clone();
        names.sort_unstable();
        sorted_keys.sort_unstable();
        assert_eq!(names, sorted_keys);
        let m = UpdateMetrics {
            alpha: Some(2.0),
            q_novice: Some(-1.0),
            ..Default::default()
        };
        let v = m.values();
        let at = |n: &str| UpdateMetrics::NAMES.iter().position(|x| *x == n).unwrap();
        assert_eq!(v[at("alpha")], Some(2.0));
        assert_eq!(v[at("q_novice")], Some(-1.0));
        assert_eq!(v.iter().flatten().count(), 2);
    }
}
