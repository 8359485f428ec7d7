//! H-DSAC (and DSAC, the same learner with the environment reward and no proxy values).

use hdsac_dataset::{Batch, BatchSplit, Dims, ReplayBuffers};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::algo::{
    AlgoState, Algorithm, ConfigCheck, ConfigError, PolicySpec, Range, RngState, UpdateMetrics,
    fill_obs_act, show_f32,
};
use crate::checkpoint::CheckpointError;
use crate::dist::{CriticLossParams, TanhGaussian, Target, dsac_critic_term, softplus};
use crate::nn::{Activation, Adam, InputNorm, Mlp, polyak};
use crate::obs_pool::ObsPool;

/// A named starting point for [`HdsacConfig`]: the values every key not given takes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Preset {
    /// The best configuration measured in 50K-step live sessions (docs/results.md): the
    /// authors' constants plus DSAC-T's clamped variance ratios, standardised observations,
    /// pvp4real's BC term (weight 50) and the lidar min-pooled in sectors of 8.
    #[default]
    Default,
    /// Exactly the authors' published H-DSAC (their simulation constants): unbounded variance
    /// ratios, raw observations, no BC term, no pooling, and the novice proxy-value term on
    /// its own running deviation at (s, a_n) as their code computes it.
    Paper,
}

impl Preset {
    /// Every preset, in the order `--help` lists them.
    pub const ALL: [Self; 2] = [Self::Default, Self::Paper];

    /// Its name in config files and on the command line.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Self::Default => "default",
            Self::Paper => "paper",
        }
    }

    /// The full config of this preset.
    #[must_use]
    pub fn config(self) -> HdsacConfig {
        match self {
            Self::Default => HdsacConfig::default(),
            Self::Paper => HdsacConfig::paper(),
        }
    }
}

impl std::str::FromStr for Preset {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let name = s.trim().to_ascii_lowercase();
        Self::ALL
            .into_iter()
            .find(|p| p.name() == name)
            .ok_or_else(|| {
                let known: Vec<&str> = Self::ALL.iter().map(|p| p.name()).collect();
                format!("unknown preset {s:?} (known: {})", known.join(", "))
            })
    }
}

/// Every constant of H-DSAC. `Default` is [`Preset::Default`], the best measured
/// configuration; [`HdsacConfig::paper`] the authors' published one (their code, lzqw/H-DSAC).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct HdsacConfig {
    /// Which preset the values not given explicitly came from (recorded with the results).
    pub preset: Preset,
    /// Hidden layer widths of the policy and the critics: at most 16 layers, each of width
    /// [1, 16384] (none: linear networks).
    pub hidden: Vec<usize>,
    pub activation: Activation,
    /// Discount factor, in [0, 1).
    pub gamma: f32,
    /// Polyak rate of the targets, also the EMA rate of sigma_bar, in (0, 1].
    pub tau: f32,
    /// Critic learning rate, in [0, 1] (0 freezes the critics).
    pub lr_critic: f32,
    /// Policy learning rate, in [0, 1].
    pub lr_policy: f32,
    /// Temperature learning rate, in [0, 1] (0 keeps `initial_log_alpha`).
    pub lr_alpha: f32,
    /// Policy, temperature and target updates every `policy_delay` critic steps, in [1, 1e6].
    pub policy_delay: u64,
    /// log of the initial temperature alpha, in [-20, 20].
    pub initial_log_alpha: f32,
    /// `None`: -act_dim; else in [-1e4, 1e4].
    pub target_entropy: Option<f32>,
    /// Proxy value bound B (sim 5, real vehicle 1), in (0, 1e6].
    pub proxy_bound: f32,
    /// DSAC-T's `b` in `(sigma^2 + b)`, in [0, 1e6].
    pub variance_b: f32,
    /// `y_hat - mu` clipped to `+- target_clip_sigmas * sigma_bar`, in [0, 1e3].
    pub target_clip_sigmas: f32,
    /// The standard-normal sample of the target distribution is clipped to `+- eps_clip`, in
    /// [0, 1e3].
    pub eps_clip: f32,
    /// The per-sample variance ratios `(sigma_bar^2 + b) / (sigma^2 + b)` and
    /// `(sigma_bar^2 + b) / (sigma^3 + b)` of the critic loss are clamped to `[1/c, c]`: this
    /// project's variant, after DSAC-T's later revision, which clamps its ratio to [0.1, 10]
    /// in a Huber form; `0` is the published H-DSAC form, whose unbounded ratios let the critic
    /// diverge in live sessions (docs/experiments/variance-ratio-clamp.md). 0 or [1, 1e6].
    pub variance_ratio_clamp: f32,
    /// Lower bound of the policy's log std, in [-50, 20] and at most `log_std_max`.
    pub log_std_min: f32,
    /// Upper bound of the policy's log std, in [-50, 20].
    pub log_std_max: f32,
    /// Minibatch rows from the human and the novice buffer: `human + novice` in [1, 65536].
    pub batch: BatchSplit,
    /// The proxy-value terms (false: DSAC).
    pub proxy_values: bool,
    /// Add the environment reward to the TD target (true: DSAC).
    pub use_reward: bool,
    /// Mask the TD term with `1 - takeover_start` (H-DSAC) or not (DSAC).
    pub mask_takeover_start: bool,
    /// Weight of a behaviour-cloning term on the human's actions, added to the policy loss:
    /// `bc_weight * mean over takeover rows of ||tanh(mean(s)) - a_h||^2` (pvp4real's optional
    /// BC loss; 0 = the paper's H-DSAC). In [0, 1e6].
    pub bc_weight: f32,
    /// Standardise every observation feature with the mean and deviation of the data present
    /// at the first gradient step (fixed afterwards, stored as `policy.obs_shift|obs_scale`),
    /// in front of the policy and the critics. MetaDrive's features live in [0, 1] with very
    /// different spreads (heading 0.04, lidar 0.2): unscaled, lane keeping is learned slowly.
    pub normalize_obs: bool,
    /// Smallest deviation used by `normalize_obs` (caps the gain at 1/floor for a feature that
    /// hardly varied in the first data, e.g. a lidar ray that saw nothing yet), in (0, 1e6].
    pub obs_std_floor: f32,
    /// With `normalize_obs`: the last this many observation features are the rays of one
    /// lidar (MetaDrive's layout: 240) and share one mean and deviation, so an object moves the
    /// input equally on whichever ray it appears; 0 = every feature its own.
    pub obs_shared_tail: usize,
    /// Gaussian noise added to every batch observation (not the next one) before each step, in
    /// units of each feature's fitted deviation (of the raw value without `normalize_obs`): a
    /// regulariser against fitting the exact positions of a few training maps; 0 = off. In
    /// [0, 100].
    pub obs_noise: f32,
    /// The last this many observation features are the rays of one lidar (MetaDrive: 240),
    /// min-pooled in sectors of `obs_pool_width` rays before every network (the nearest object
    /// in each sector; [`crate::obs_pool::ObsPool`]), so an object a ray or two from where one
    /// stood on a training map mostly falls in the same sector; 0 = off. The statistics of
    /// `normalize_obs` are those of the pooled features.
    pub obs_pool_tail: usize,
    /// Rays per pooled sector (1 = no pooling), in [1, 65536].
    pub obs_pool_width: usize,
    /// Decoupled weight decay (AdamW) of the policy's and the critics' optimisers: each step
    /// shrinks every weight by `lr * weight_decay` of itself; 0 = plain Adam (the paper's).
    /// In [0, 1e6], with `lr_critic * weight_decay` and `lr_policy * weight_decay` at most 1.
    pub weight_decay: f32,
    /// A cost for needing the human (HACO's intervention cost, here in the reward-free TD
    /// term): the novice transition that led into a takeover gets reward `-takeover_cost`, so
    /// the critics learn which states end in a takeover and the policy learns to keep out of
    /// them before the human has to step in; 0 = off (the paper's H-DSAC). In [0, 1e6].
    pub takeover_cost: f32,
    /// Apply the proxy-value terms on a takeover's first step too. The authors' code excludes
    /// it (its `intervention` mask is takeover and not takeover_start), yet that step holds
    /// the novice action the human judged wrong and the human's answer to it; with the
    /// simulated human, whose takeovers last ~2 steps, it is about half of the human rows.
    /// false = the authors' code; the paper's indicator `I(s, a_n)` includes that step (true
    /// is closer to the paper's formula).
    pub pv_first_takeover_step: bool,
    /// The novice proxy-value term (rows `(s, a_n)`) takes its own running deviation, as the
    /// authors' code computes it (`mean_std{1,2}_novice`): per critic, an EMA (rate `tau`,
    /// initialised by the first batch, detached) of the batch-mean std at `(s, a_n)` over
    /// all rows, used in that term's loss weight `(sigma_bar^2 + b)` and its target clip
    /// `+- target_clip_sigmas * sigma_bar`. The TD and the human proxy-value terms keep the
    /// behaviour rows' sigma_bar. false: the behaviour rows' sigma_bar serves all three terms.
    /// The novice EMA is kept whenever the proxy-value terms are on (and saved in
    /// checkpoints), so this switch can be turned on in a resumed run.
    pub pv_novice_own_sigma_bar: bool,
    pub seed: u64,
}

impl Default for HdsacConfig {
    fn default() -> Self {
        Self {
            preset: Preset::Default,
            hidden: vec![256, 256, 256],
            activation: Activation::Gelu,
            gamma: 0.99,
            tau: 0.005,
            lr_critic: 5e-4,
            lr_policy: 5e-4,
            lr_alpha: 3e-4,
            policy_delay: 2,
            initial_log_alpha: 1.0,
            target_entropy: None,
            proxy_bound: 5.0,
            variance_b: 0.1,
            target_clip_sigmas: 3.0,
            eps_clip: 3.0,
            variance_ratio_clamp: 10.0,
            log_std_min: -20.0,
            log_std_max: 0.5,
            batch: BatchSplit::default(),
            proxy_values: true,
            use_reward: false,
            mask_takeover_start: true,
            bc_weight: 50.0,
            normalize_obs: true,
            obs_std_floor: 0.05,
            obs_shared_tail: 0,
            obs_noise: 0.0,
            obs_pool_tail: 240,
            obs_pool_width: 8,
            weight_decay: 0.0,
            takeover_cost: 0.0,
            pv_first_takeover_step: false,
            pv_novice_own_sigma_bar: false,
            seed: 0,
        }
    }
}

impl HdsacConfig {
    /// The authors' published H-DSAC with their simulation constants (lzqw/H-DSAC): 3x256
    /// GELU, lr 5e-4/5e-4/3e-4, B = 5, b = 0.1, clip 3 sigma_bar, eps clip 3, batch 128 + 128,
    /// policy delay 2, initial log alpha 1, target entropy -act_dim; the unbounded variance
    /// ratios of the published loss, raw observations, no BC term, no pooling, the novice PV
    /// term on its own sigma_bar. (A live session overlays the authors' live temperature rate,
    /// `online::session::LIVE_ALGO_DEFAULTS`.) Two numerical details differ from their code:
    /// the log-prob's tanh correction is exact (they add 1e-6 inside the log), and a tie of the
    /// twin critics' means picks critic 1 (theirs critic 2).
    #[must_use]
    pub fn paper() -> Self {
        Self {
            preset: Preset::Paper,
            variance_ratio_clamp: 0.0,
            bc_weight: 0.0,
            normalize_obs: false,
            obs_pool_tail: 0,
            obs_pool_width: 1,
            pv_novice_own_sigma_bar: true,
            ..Self::default()
        }
    }

    /// DSAC-T with the environment reward: the same critic loss without the PV terms, on the
    /// DSAC-T paper's learning rates (no BC term or pooling: no takeovers to learn from).
    #[must_use]
    pub fn dsac() -> Self {
        Self {
            lr_critic: 1e-4,
            lr_policy: 1e-4,
            proxy_values: false,
            use_reward: true,
            mask_takeover_start: false,
            bc_weight: 0.0,
            obs_pool_tail: 0,
            obs_pool_width: 1,
            ..Self::default()
        }
    }
}

impl HdsacConfig {
    /// Checks every field against the range its doc comment states.
    ///
    /// # Errors
    /// [`ConfigError::OutOfRange`] for the first field outside its range, e.g.
    /// "hdsac config: gamma = 2 is outside [0, 1)".
    pub fn validate(&self) -> Result<(), ConfigError> {
        let c = ConfigCheck {
            algorithm: if self.proxy_values { "hdsac" } else { "dsac" },
        };
        c.networks_and_discount(&self.hidden, self.gamma, self.tau)?;
        c.sac_learning_rates(self.lr_critic, self.lr_policy, self.lr_alpha)?;
        c.int("policy_delay", self.policy_delay, ConfigCheck::POLICY_DELAY)?;
        c.temperature(self.initial_log_alpha, self.target_entropy)?;
        c.float("proxy_bound", self.proxy_bound, ConfigCheck::BOUND)?;
        c.float("variance_b", self.variance_b, Range::closed(0.0, 1e6))?;
        let clip = Range::closed(0.0, 1e3);
        c.float("target_clip_sigmas", self.target_clip_sigmas, clip)?;
        c.float("eps_clip", self.eps_clip, clip)?;
        let ratio_clamp = Range::closed(1.0, 1e6);
        let r = self.variance_ratio_clamp;
        if r != 0.0 && !ratio_clamp.contains(f64::from(r)) {
            return Err(c.out_of_range(
                "variance_ratio_clamp",
                show_f32(r),
                format!("0 (off) or {ratio_clamp}"),
            ));
        }
        c.log_std(self.log_std_min, self.log_std_max)?;
        c.batch(self.batch)?;
        c.float("bc_weight", self.bc_weight, ConfigCheck::WEIGHT)?;
        c.float("obs_std_floor", self.obs_std_floor, Range::above(0.0, 1e6))?;
        c.float("obs_noise", self.obs_noise, Range::closed(0.0, 100.0))?;
        c.int(
            "obs_pool_width",
            self.obs_pool_width as u64,
            Range::closed(1.0, 65_536.0),
        )?;
        // Each step keeps `1 - lr * weight_decay` of every weight: at most all of it.
        let fastest = f64::from(self.lr_critic.max(self.lr_policy));
        // 1 / lr in 6 significant digits (5e-4 as an f32 is not quite 5e-4).
        let most = format!("{:.5e}", 1.0 / fastest).parse().unwrap_or(1e6);
        let decay = Range::closed(0.0, f64::min(most, 1e6));
        if !decay.contains(f64::from(self.weight_decay)) {
            return Err(c.out_of_range(
                "weight_decay",
                show_f32(self.weight_decay),
                format!("{decay} (lr_critic and lr_policy times weight_decay at most 1)"),
            ));
        }
        c.float("takeover_cost", self.takeover_cost, ConfigCheck::WEIGHT)?;
        Ok(())
    }
}

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
struct Scalars {
    steps: u64,
    log_alpha: f32,
    sigma_bar: [f32; 2],
    sigma_bar_init: bool,
    /// Absent in checkpoints from before `pv_novice_own_sigma_bar`: uninitialised, so the next
    /// batch initialises it.
    #[serde(default)]
    sigma_bar_novice: [f32; 2],
    #[serde(default)]
    sigma_bar_novice_init: bool,
    critic_opt_t: [u64; 2],
    policy_opt_t: u64,
    alpha_opt_t: u64,
    alpha_opt_m: f32,
    alpha_opt_v: f32,
    rng: RngState,
}

/// The standard-normal draws of one [`Algorithm::update`] of [`Hdsac`], in the order it takes
/// them from the learner's stream ([`Hdsac::peek_update_draws`]).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct UpdateDraws {
    /// The observation noise (only with `obs_noise > 0`, else empty), drawn first: rows x
    /// network observation features (pooled), row-major, in units of each feature's deviation.
    pub obs_noise: Vec<f32>,
    /// `eps` of the target policy's sample `a' = tanh(mean + std * eps)` at `s'`: rows x
    /// action, row-major.
    pub target_policy: Vec<f32>,
    /// `eps` of the target critic's sample `z' = mu' + clip(eps, +-eps_clip) * sigma'`: rows.
    pub target_z: Vec<f32>,
    /// `eps` of the policy step's sample at `s` (rows x action), drawn last; empty on a
    /// critic-only step.
    pub policy: Vec<f32>,
}

/// Reusable per-step buffers (no allocation after the first step).
#[derive(Clone, Debug, Default)]
struct Work {
    eps: Vec<f32>,
    eps_z: Vec<f32>,
    next_act: Vec<f32>,
    next_logp: Vec<f32>,
    next_mu: [Vec<f32>; 2],
    next_sigma: [Vec<f32>; 2],
    y: Vec<f32>,
    y_hat: Vec<f32>,
    td_mask: Vec<f32>,
    /// Rows the proxy-value terms apply to.
    pv_mask: Vec<f32>,
    /// Each critic's output gradient.
    d_out: [Vec<f32>; 2],
    pi_out: Vec<f32>,
    act: Vec<f32>,
    logp: Vec<f32>,
    q_pi: [Vec<f32>; 2],
    dx: [Vec<f32>; 2],
    d_act: Vec<f32>,
    d_logp: Vec<f32>,
    d_pi: Vec<f32>,
    /// The pooled observations of `act_into` and `q_mean` (with `obs_pool`).
    pooled: Vec<f32>,
}

/// H-DSAC: twin Gaussian critics with targets, a tanh-Gaussian policy with a target copy,
/// adaptive temperature, DSAC-T critic loss with proxy-value terms.
#[derive(Clone, Debug)]
pub struct Hdsac {
    cfg: HdsacConfig,
    /// The observation and action sizes of the data (raw observations).
    dims: Dims,
    /// What the networks see: `dims` with the observation pooled by `pool`.
    net_dims: Dims,
    pool: Option<ObsPool>,
    head: TanhGaussian,
    q: [Mlp; 2],
    q_target: [Mlp; 2],
    pi: Mlp,
    pi_target: Mlp,
    q_opt: [Adam; 2],
    pi_opt: Adam,
    alpha_opt: Adam,
    log_alpha: f32,
    sigma_bar: [f32; 2],
    sigma_bar_init: bool,
    /// Each critic's running deviation at the novice rows `(s, a_n)`
    /// ([`HdsacConfig::pv_novice_own_sigma_bar`]).
    sigma_bar_novice: [f32; 2],
    sigma_bar_novice_init: bool,
    /// The observation map of every network (`None`: none fitted yet, raw inputs).
    obs_norm: Option<InputNorm>,
    steps: u64,
    rng: ChaCha8Rng,
    /// The twin critics' halves of each step run on two threads (a compute setting, not part
    /// of the method: the results are bit-identical either way).
    parallel: bool,
    w: Work,
}

impl Hdsac {
    #[must_use]
    pub fn new(dims: Dims, cfg: HdsacConfig) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let pool = ObsPool::new(dims.obs, cfg.obs_pool_tail, cfg.obs_pool_width);
        let net_dims = Dims {
            obs: pool.map_or(dims.obs, |p| p.pooled_dim()),
            action: dims.action,
        };
        let mut sizes = vec![net_dims.obs + dims.action];
        sizes.extend(&cfg.hidden);
        sizes.push(2);
        let q1 = Mlp::new(&sizes, cfg.activation, &mut rng);
        let q2 = Mlp::new(&sizes, cfg.activation, &mut rng);
        let mut psizes = vec![net_dims.obs];
        psizes.extend(&cfg.hidden);
        psizes.push(2 * dims.action);
        let pi = Mlp::new(&psizes, cfg.activation, &mut rng);
        let adam = |n, lr| Adam {
            weight_decay: cfg.weight_decay,
            ..Adam::new(n, lr)
        };
        let q_opt = [
            adam(q1.num_params(), cfg.lr_critic),
            adam(q2.num_params(), cfg.lr_critic),
        ];
        Self {
            head: TanhGaussian {
                act_dim: dims.action,
                log_std_min: cfg.log_std_min,
                log_std_max: cfg.log_std_max,
            },
            q_target: [q1.clone(), q2.clone()],
            q: [q1, q2],
            pi_target: pi.clone(),
            pi_opt: adam(pi.num_params(), cfg.lr_policy),
            pi,
            q_opt,
            alpha_opt: Adam::new(1, cfg.lr_alpha),
            log_alpha: cfg.initial_log_alpha,
            sigma_bar: [0.0; 2],
            sigma_bar_init: false,
            sigma_bar_novice: [0.0; 2],
            sigma_bar_novice_init: false,
            obs_norm: None,
            steps: 0,
            rng,
            // Two threads pay on any machine with a second core: a scoped thread's spawn and
            // join took ~40 us here, against ~20 ms for one step at the paper's sizes.
            parallel: std::thread::available_parallelism().is_ok_and(|n| n.get() >= 2),
            dims,
            net_dims,
            pool,
            cfg,
            w: Work::default(),
        }
    }

    #[must_use]
    pub fn config(&self) -> &HdsacConfig {
        &self.cfg
    }

    #[must_use]
    pub fn alpha(&self) -> f32 {
        self.log_alpha.exp()
    }

    /// Each critic's running deviation at the behaviour rows `(s, a_b)` (the TD and human
    /// proxy-value terms' sigma_bar).
    #[must_use]
    pub fn sigma_bar(&self) -> [f32; 2] {
        self.sigma_bar
    }

    /// Each critic's running deviation at the novice rows `(s, a_n)`, the novice proxy-value
    /// term's sigma_bar with [`HdsacConfig::pv_novice_own_sigma_bar`]; `None` before the first
    /// step with the proxy-value terms.
    #[must_use]
    pub fn sigma_bar_novice(&self) -> Option<[f32; 2]> {
        self.sigma_bar_novice_init.then_some(self.sigma_bar_novice)
    }

    /// The fitted observation map, if any.
    #[must_use]
    pub fn obs_norm(&self) -> Option<&InputNorm> {
        self.obs_norm.as_ref()
    }

    /// Puts `norm` in front of the policy, the critics and their targets.
    fn set_obs_norm(&mut self, norm: Option<InputNorm>) {
        let [q1, q2] = &mut self.q;
        let [t1, t2] = &mut self.q_target;
        for net in [&mut self.pi, &mut self.pi_target, q1, q2, t1, t2] {
            net.set_input_norm(norm.clone());
        }
        self.obs_norm = norm;
    }

    /// Runs the twin critics' halves of each step on two threads (`true`, the default where
    /// the machine has two cores) or one after the other.
    pub fn set_parallel(&mut self, parallel: bool) {
        self.parallel = parallel;
    }

    /// Whether the twin critics' halves run on two threads.
    #[must_use]
    pub fn parallel(&self) -> bool {
        self.parallel
    }

    /// The online critics (read-only, for inspection and tests).
    #[must_use]
    pub fn critics(&self) -> &[Mlp; 2] {
        &self.q
    }

    /// Mean of critic `k` at `(obs, act)` rows.
    pub fn q_mean(&mut self, k: usize, obs: &[f32], act: &[f32], rows: usize) -> Vec<f32> {
        let (od, ad) = (self.net_dims.obs, self.dims.action);
        let obs = pooled_obs(self.pool, &mut self.w.pooled, obs);
        fill_obs_act(self.q[k].input_mut(rows), obs, act, od, ad);
        self.q[k]
            .forward_filled()
            .chunks_exact(2)
            .map(|c| c[0])
            .collect()
    }

    #[must_use]
    pub fn policy_macs_per_row(&self) -> usize {
        self.pi.macs_per_row()
    }

    /// FLOPs of one gradient step with a policy update (`policy_step`) or without.
    #[must_use]
    pub fn step_flops(&self, rows: usize, policy_step: bool) -> u64 {
        let crit_rows = if self.cfg.proxy_values {
            2 * rows
        } else {
            rows
        };
        let q = &self.q[0];
        let mut f = self.pi.forward_flops(rows) + 2 * q.forward_flops(rows);
        f += 2 * (q.forward_flops(crit_rows) + q.backward_flops(crit_rows, true, false));
        if policy_step {
            f += self.pi.forward_flops(rows) + self.pi.backward_flops(rows, true, false);
            f += 2 * (q.forward_flops(rows) + q.backward_flops(rows, false, true));
        }
        f
    }

    fn resize_work(&mut self, n: usize) {
        let ad = self.dims.action;
        let w = &mut self.w;
        for v in [&mut w.eps, &mut w.next_act, &mut w.act, &mut w.d_act] {
            v.resize(n * ad, 0.0);
        }
        for v in [
            &mut w.eps_z,
            &mut w.next_logp,
            &mut w.y,
            &mut w.y_hat,
            &mut w.td_mask,
            &mut w.pv_mask,
            &mut w.logp,
            &mut w.d_logp,
        ] {
            v.resize(n, 0.0);
        }
        for k in 0..2 {
            w.next_mu[k].resize(n, 0.0);
            w.next_sigma[k].resize(n, 0.0);
            w.q_pi[k].resize(n, 0.0);
            w.dx[k].resize(n * (self.net_dims.obs + ad), 0.0);
            w.d_out[k].resize(2 * n * 2, 0.0);
        }
        w.pi_out.resize(n * 2 * ad, 0.0);
        w.d_pi.resize(n * 2 * ad, 0.0);
    }

    fn fill_normal(rng: &mut ChaCha8Rng, v: &mut [f32]) {
        for x in v {
            *x = rng.sample(StandardNormal);
        }
    }

    /// Whether update number `step` (counted from 0) also steps the policy, the temperature and
    /// the targets: every `policy_delay`th.
    fn is_policy_step(&self, step: u64) -> bool {
        step.is_multiple_of(self.cfg.policy_delay.max(1))
    }

    /// The standard-normal draws the next `updates` calls of [`Algorithm::update`] on
    /// `rows`-row batches will take from this learner's stream, in the order they take them,
    /// computed on a copy of the stream (this learner is left as it is). For reference tests
    /// that feed the same noise to an independent implementation
    /// (`tests/hdsac_update_reference.rs`); it must follow every change to the order in which
    /// `update` draws. Anything else that draws from the stream in between (a stochastic
    /// [`Algorithm::act_into`]) shifts the draws.
    #[must_use]
    pub fn peek_update_draws(&self, rows: usize, updates: usize) -> Vec<UpdateDraws> {
        let mut rng = self.rng.clone();
        let mut draw = |len: usize| {
            let mut v = vec![0.0; len];
            Self::fill_normal(&mut rng, &mut v);
            v
        };
        let ad = self.dims.action;
        (0..updates as u64)
            .map(|i| {
                // `with_obs_noise`, then `compute_targets`, then `policy_step`.
                let obs_noise = if self.cfg.obs_noise > 0.0 {
                    draw(rows * self.net_dims.obs)
                } else {
                    Vec::new()
                };
                let target_policy = draw(rows * ad);
                let target_z = draw(rows);
                let policy = if self.is_policy_step(self.steps + i) {
                    draw(rows * ad)
                } else {
                    Vec::new()
                };
                UpdateDraws {
                    obs_noise,
                    target_policy,
                    target_z,
                    policy,
                }
            })
            .collect()
    }

    /// Targets y (mean) and y_hat (sampled) from the target policy and the target critic with
    /// the lower mean.
    fn compute_targets(&mut self, b: &Batch) {
        let n = b.len;
        let (od, ad) = (self.net_dims.obs, self.dims.action);
        let alpha = self.alpha();
        let out = self.pi_target.forward(&b.next_obs, n);
        Self::fill_normal(&mut self.rng, &mut self.w.eps);
        self.head.sample(
            out,
            &self.w.eps,
            &mut self.w.next_act,
            &mut self.w.next_logp,
        );
        let next_act = &self.w.next_act;
        let target_critic = |q: &mut Mlp, mu: &mut [f32], sigma: &mut [f32]| {
            fill_obs_act(q.input_mut(n), &b.next_obs, next_act, od, ad);
            let o = q.forward_filled();
            for r in 0..n {
                mu[r] = o[2 * r];
                sigma[r] = softplus(o[2 * r + 1]);
            }
        };
        let [t0, t1] = &mut self.q_target;
        let [mu0, mu1] = &mut self.w.next_mu;
        let [s0, s1] = &mut self.w.next_sigma;
        both(
            self.parallel,
            || target_critic(t0, mu0, s0),
            || target_critic(t1, mu1, s1),
        );
        Self::fill_normal(&mut self.rng, &mut self.w.eps_z);
        let c = self.cfg.eps_clip;
        for r in 0..n {
            let k = usize::from(self.w.next_mu[1][r] < self.w.next_mu[0][r]);
            let mu = self.w.next_mu[k][r];
            let z = mu + self.w.eps_z[r].clamp(-c, c) * self.w.next_sigma[k][r];
            let disc = self.cfg.gamma * (1.0 - b.done[r]);
            let env_reward = if self.cfg.use_reward {
                b.reward[r]
            } else {
                0.0
            };
            let rew = env_reward - self.cfg.takeover_cost * b.precedes_takeover[r];
            let ent = alpha * self.w.next_logp[r];
            self.w.y[r] = rew + disc * (mu - ent);
            self.w.y_hat[r] = rew + disc * (z - ent);
            self.w.td_mask[r] = if self.cfg.mask_takeover_start {
                1.0 - b.takeover_start[r]
            } else {
                1.0
            };
            // `intervention` is takeover without its first step; with it, every takeover row.
            self.w.pv_mask[r] = if self.cfg.pv_first_takeover_step {
                b.takeover[r]
            } else {
                b.intervention[r]
            };
        }
    }

    /// `b` with `obs_noise` deviations of Gaussian noise on its observations.
    pub fn with_obs_noise(&mut self, b: &Batch) -> Batch {
        let mut noisy = b.clone();
        let od = self.net_dims.obs;
        // The fitted map multiplies by 1/deviation: noise of one deviation is 1/scale.
        let scale = self.obs_norm.as_ref().map(|n| n.scale.as_slice());
        let dev: Vec<f32> = (0..od)
            .map(|j| scale.and_then(|s| s.get(j)).map_or(1.0, |&k| 1.0 / k))
            .collect();
        for row in noisy.obs.chunks_exact_mut(od) {
            for (x, &d) in row.iter_mut().zip(&dev) {
                let e: f32 = self.rng.sample(StandardNormal);
                *x += self.cfg.obs_noise * d * e;
            }
        }
        noisy
    }

    /// Both critics' losses on the batch (each on its own thread when `parallel`); leaves
    /// their gradients in `q[k].grads` and their metrics in `m` (the first critic's (`q1`)
    /// batch statistics, both critics' losses summed).
    fn critic_steps(&mut self, b: &Batch, m: &mut UpdateMetrics) {
        let shared = SharedCriticInputs {
            cfg: &self.cfg,
            dims: self.net_dims,
            sigma_bar_init: self.sigma_bar_init,
            sigma_bar_novice_init: self.sigma_bar_novice_init,
            y: &self.w.y,
            y_hat: &self.w.y_hat,
            td_mask: &self.w.td_mask,
            pv_mask: &self.w.pv_mask,
        };
        let [q0, q1] = &mut self.q;
        let [sb0, sb1] = &mut self.sigma_bar;
        let [sn0, sn1] = &mut self.sigma_bar_novice;
        let [d0, d1] = &mut self.w.d_out;
        let (first, second) = both(
            self.parallel,
            || critic_step(q0, [sb0, sn0], d0, b, &shared),
            || critic_step(q1, [sb1, sn1], d1, b, &shared),
        );
        if self.cfg.proxy_values {
            self.sigma_bar_novice_init = true;
        }
        m.mean_std = Some(first.mean_std);
        m.q_human = first.q_human;
        m.q_novice = first.q_novice;
        for out in [first, second] {
            *m.td_loss.get_or_insert(0.0) += out.td;
            if self.cfg.proxy_values {
                *m.pv_loss.get_or_insert(0.0) += out.pv;
            }
            *m.critic_loss.get_or_insert(0.0) += out.td + out.pv;
        }
    }

    /// Policy loss `mean(alpha log pi - min(mu1, mu2))` with critics frozen; leaves the
    /// policy gradient in `pi.grads` and returns mean log pi.
    fn policy_step(&mut self, b: &Batch, m: &mut UpdateMetrics) -> f32 {
        let n = b.len;
        let (od, ad) = (self.net_dims.obs, self.dims.action);
        let alpha = self.alpha();
        let out = self.pi.forward(&b.obs, n);
        self.w.pi_out.copy_from_slice(out);
        Self::fill_normal(&mut self.rng, &mut self.w.eps);
        self.head.sample(
            &self.w.pi_out,
            &self.w.eps,
            &mut self.w.act,
            &mut self.w.logp,
        );
        let act = &self.w.act;
        let q_of_policy_action = |q: &mut Mlp, q_pi: &mut [f32]| {
            fill_obs_act(q.input_mut(n), &b.obs, act, od, ad);
            let o = q.forward_filled();
            for r in 0..n {
                q_pi[r] = o[2 * r];
            }
        };
        let [q0, q1] = &mut self.q;
        let [qp0, qp1] = &mut self.w.q_pi;
        both(
            self.parallel,
            || q_of_policy_action(q0, qp0),
            || q_of_policy_action(q1, qp1),
        );
        let inv = 1.0 / n as f32;
        // dQ/da through the critic with the lower mean at each row (critic k gets -1/n there).
        let q_pi = &self.w.q_pi;
        let grad_through = |k: usize, q: &mut Mlp, d: &mut [f32], dx: &mut [f32]| {
            let d = &mut d[..2 * n];
            for r in 0..n {
                let lower = usize::from(q_pi[1][r] < q_pi[0][r]);
                d[2 * r] = if lower == k { -inv } else { 0.0 };
                d[2 * r + 1] = 0.0;
            }
            q.backward(d, false, Some(dx));
        };
        let [d0, d1] = &mut self.w.d_out;
        let [dx0, dx1] = &mut self.w.dx;
        both(
            self.parallel,
            || grad_through(0, q0, d0, dx0),
            || grad_through(1, q1, d1, dx1),
        );
        let mut loss = 0.0f64;
        for r in 0..n {
            let q = self.w.q_pi[0][r].min(self.w.q_pi[1][r]);
            loss += f64::from(alpha * self.w.logp[r] - q);
            for j in 0..ad {
                let c = r * (od + ad) + od + j;
                self.w.d_act[r * ad + j] = self.w.dx[0][c] + self.w.dx[1][c];
            }
            self.w.d_logp[r] = alpha * inv;
        }
        self.head.sample_backward(
            &self.w.pi_out,
            &self.w.eps,
            &self.w.act,
            &self.w.d_act,
            &self.w.d_logp,
            &mut self.w.d_pi,
        );
        if self.cfg.bc_weight > 0.0 {
            let rows: f32 = (0..n).map(|r| b.takeover[r] * b.has_human[r]).sum();
            let w: Vec<f32> = (0..n)
                .map(|r| b.takeover[r] * b.has_human[r] * self.cfg.bc_weight / rows.max(1.0))
                .collect();
            let bc = self
                .head
                .mean_mse(&self.w.pi_out, &b.action_human, &w, &mut self.w.d_pi);
            m.bc_loss = Some(bc / self.cfg.bc_weight);
            loss += f64::from(bc) * n as f64;
        }
        self.pi.zero_grad();
        self.pi.backward(&self.w.d_pi, true, None);
        let mean_logp = self.w.logp.iter().sum::<f32>() * inv;
        m.policy_loss = Some((loss / n as f64) as f32);
        m.entropy = Some(-mean_logp);
        mean_logp
    }
}

/// `obs` (raw observations, row-major) as the networks see them: pooled into `buf` when
/// `pool` is set, else `obs` itself.
fn pooled_obs<'a>(pool: Option<ObsPool>, buf: &'a mut Vec<f32>, obs: &'a [f32]) -> &'a [f32] {
    match pool {
        Some(p) => {
            buf.resize(obs.len() / p.raw_dim() * p.pooled_dim(), 0.0);
            p.pool_into(obs, buf);
            buf
        }
        None => obs,
    }
}

/// What both critics' steps read: the targets from `compute_targets` and the constants.
struct SharedCriticInputs<'a> {
    cfg: &'a HdsacConfig,
    dims: Dims,
    sigma_bar_init: bool,
    sigma_bar_novice_init: bool,
    y: &'a [f32],
    y_hat: &'a [f32],
    td_mask: &'a [f32],
    pv_mask: &'a [f32],
}

/// One critic's losses and batch statistics from [`critic_step`].
struct CriticStepOut {
    td: f32,
    pv: f32,
    mean_std: f32,
    q_human: Option<f32>,
    q_novice: Option<f32>,
}

/// Critic `q`'s loss on the batch; leaves its gradient in `q.grads` and updates its running
/// deviations `[behaviour, novice]` (the novice one only with the proxy-value terms). Rows
/// `0..n` hold `(s, a_b)` (TD and PV human), rows `n..2n` `(s, a_n)` (PV novice); `d_out` is
/// this critic's own output-gradient buffer (`4n` long).
fn critic_step(
    q: &mut Mlp,
    [sigma_bar, sigma_bar_novice]: [&mut f32; 2],
    d_out: &mut [f32],
    b: &Batch,
    s: &SharedCriticInputs<'_>,
) -> CriticStepOut {
    let n = b.len;
    let (od, ad) = (s.dims.obs, s.dims.action);
    let cfg = s.cfg;
    let pv = cfg.proxy_values;
    let rows = if pv { 2 * n } else { n };
    {
        let inp = q.input_mut(rows);
        let w = od + ad;
        fill_obs_act(&mut inp[..n * w], &b.obs, &b.action_behavior, od, ad);
        if pv {
            fill_obs_act(&mut inp[n * w..], &b.obs, &b.action_novice, od, ad);
        }
    }
    let out = q.forward_filled();
    // Batch-mean std of rows `first..first + n`.
    let mean_std_of = |first: usize| {
        (first..first + n)
            .map(|r| f64::from(softplus(out[2 * r + 1])))
            .sum::<f64>() as f32
            / n as f32
    };
    // sigma_bar: EMA of the batch-mean std (detached), initialised by the first batch.
    let ema = |bar: &mut f32, init: bool, mean: f32| {
        *bar = if init {
            (1.0 - cfg.tau) * *bar + cfg.tau * mean
        } else {
            mean
        };
    };
    let mean_std = mean_std_of(0);
    ema(sigma_bar, s.sigma_bar_init, mean_std);
    if pv {
        ema(sigma_bar_novice, s.sigma_bar_novice_init, mean_std_of(n));
    }
    let params = |sigma_bar: f32| CriticLossParams {
        sigma_bar,
        b: cfg.variance_b,
        clip: cfg.target_clip_sigmas,
        ratio_clamp: (cfg.variance_ratio_clamp > 0.0).then(|| {
            let c = cfg.variance_ratio_clamp.max(1.0);
            (1.0 / c, c)
        }),
    };
    let p = params(*sigma_bar);
    let p_novice = if cfg.pv_novice_own_sigma_bar {
        params(*sigma_bar_novice)
    } else {
        p
    };
    let d_out = &mut d_out[..rows * 2];
    d_out.iter_mut().for_each(|g| *g = 0.0);
    // The one critic loss, applied per (action rows, target, mask).
    let td = dsac_critic_term(
        &out[..2 * n],
        Target::Samples {
            mean: s.y,
            sample: s.y_hat,
        },
        s.td_mask,
        p,
        n,
        &mut d_out[..2 * n],
    );
    let mut result = CriticStepOut {
        td,
        pv: 0.0,
        mean_std,
        q_human: None,
        q_novice: None,
    };
    if pv {
        let bound = cfg.proxy_bound;
        let (d_h, d_n) = d_out.split_at_mut(2 * n);
        result.pv += dsac_critic_term(&out[..2 * n], Target::Constant(bound), s.pv_mask, p, n, d_h);
        result.pv += dsac_critic_term(
            &out[2 * n..],
            Target::Constant(-bound),
            s.pv_mask,
            p_novice,
            n,
            d_n,
        );
        let n_int: f32 = s.pv_mask.iter().sum();
        if n_int > 0.0 {
            let qh: f32 = (0..n).map(|r| s.pv_mask[r] * out[2 * r]).sum();
            let qn: f32 = (0..n).map(|r| s.pv_mask[r] * out[2 * (n + r)]).sum();
            result.q_human = Some(qh / n_int);
            result.q_novice = Some(qn / n_int);
        }
    }
    q.zero_grad();
    q.backward(d_out, true, None);
    result
}

/// Runs `a` and `b`, `b` on a second thread when `parallel`. The twin critics' work is two
/// independent halves of every step; each half runs the same arithmetic on its own buffers
/// either way, so the results are bit-identical to running them one after the other.
fn both<A: Send, B: Send>(
    parallel: bool,
    a: impl FnOnce() -> A + Send,
    b: impl FnOnce() -> B + Send,
) -> (A, B) {
    if !parallel {
        return (a(), b());
    }
    std::thread::scope(|scope| {
        let second = scope.spawn(b);
        let first = a();
        match second.join() {
            Ok(second) => (first, second),
            // A panic in `b` (a bug) is re-raised here as it would be without the thread.
            Err(panic) => std::panic::resume_unwind(panic),
        }
    })
}

impl Algorithm for Hdsac {
    fn name(&self) -> &'static str {
        if self.cfg.proxy_values {
            "hdsac"
        } else {
            "dsac"
        }
    }

    fn dims(&self) -> Dims {
        self.dims
    }

    fn batch_split(&self) -> BatchSplit {
        self.cfg.batch
    }

    fn update(&mut self, b: &Batch) -> UpdateMetrics {
        let pooled;
        let b = match self.pool {
            Some(p) => {
                pooled = p.pool_batch(b);
                &pooled
            }
            None => b,
        };
        let noisy;
        let b = if self.cfg.obs_noise > 0.0 {
            noisy = self.with_obs_noise(b);
            &noisy
        } else {
            b
        };
        let mut m = UpdateMetrics::default();
        self.resize_work(b.len);
        self.compute_targets(b);
        self.critic_steps(b, &mut m);
        self.sigma_bar_init = true;
        let policy = self.is_policy_step(self.steps);
        if policy {
            let mean_logp = self.policy_step(b, &mut m);
            let target_entropy = self
                .cfg
                .target_entropy
                .unwrap_or(-(self.dims.action as f32));
            // d/dlog_alpha of -log_alpha * mean(log pi + target_entropy).
            let g = [-(mean_logp + target_entropy)];
            let mut la = [self.log_alpha];
            self.alpha_opt.step(&mut la, &g);
            self.log_alpha = la[0];
        }
        for k in 0..2 {
            self.q_opt[k].step(&mut self.q[k].params, &self.q[k].grads);
        }
        if policy {
            self.pi_opt.step(&mut self.pi.params, &self.pi.grads);
            for k in 0..2 {
                polyak(&mut self.q_target[k], &self.q[k], self.cfg.tau);
            }
            polyak(&mut self.pi_target, &self.pi, self.cfg.tau);
        }
        m.alpha = Some(self.alpha());
        self.steps += 1;
        m
    }

    fn prepare(&mut self, buffers: &ReplayBuffers) {
        if !self.cfg.normalize_obs || self.steps > 0 {
            return;
        }
        let od = self.net_dims.obs;
        let rows = [&buffers.human, &buffers.novice]
            .into_iter()
            .flat_map(|b| (0..b.len()).filter_map(|i| b.row(i)))
            .map(|t| t.obs);
        let (floor, shared) = (self.cfg.obs_std_floor, self.cfg.obs_shared_tail);
        let norm = match self.pool {
            Some(p) => {
                let pooled: Vec<Vec<f32>> = rows.map(|o| p.pool(o)).collect();
                InputNorm::fit_sharing_tail(pooled.iter().map(Vec::as_slice), od, floor, shared)
            }
            None => InputNorm::fit_sharing_tail(rows, od, floor, shared),
        };
        self.set_obs_norm(Some(norm));
    }

    fn act_into(&mut self, obs: &[f32], deterministic: bool, action: &mut [f32]) {
        let ad = self.dims.action;
        if deterministic {
            let obs = pooled_obs(self.pool, &mut self.w.pooled, obs);
            let out = self.pi.forward(obs, 1);
            self.head.mean_action(out, 1, action);
        } else {
            // Small action spaces (the usual case) avoid a heap allocation.
            let mut buf = [0.0f32; 16];
            let mut heap = Vec::new();
            let eps: &mut [f32] = if ad <= buf.len() {
                &mut buf[..ad]
            } else {
                heap.resize(ad, 0.0);
                &mut heap
            };
            Self::fill_normal(&mut self.rng, eps);
            self.act_with_noise(obs, eps, action);
        }
    }

    fn act_with_noise(&mut self, obs: &[f32], eps: &[f32], action: &mut [f32]) {
        let obs = pooled_obs(self.pool, &mut self.w.pooled, obs);
        let out = self.pi.forward(obs, 1);
        let mut lp = [0.0];
        self.head.sample(out, eps, action, &mut lp);
    }

    fn policy_spec(&self) -> PolicySpec {
        PolicySpec {
            obs_pool: self.pool.map(|p| p.spec()),
            ..self.head.policy_spec(self.cfg.activation)
        }
    }

    fn q_values(&mut self, obs: &[f32], act: &[f32], rows: usize) -> Option<Vec<f32>> {
        Some(self.q_mean(0, obs, act, rows))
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
        s.push_mlp("q1", &self.q[0]);
        s.push_mlp("q2", &self.q[1]);
        s.push_mlp("q1_target", &self.q_target[0]);
        s.push_mlp("q2_target", &self.q_target[1]);
        s.push_mlp("policy", &self.pi);
        if self.cfg.normalize_obs {
            let identity;
            let norm = match &self.obs_norm {
                Some(n) => n,
                None => {
                    identity = InputNorm::identity(self.net_dims.obs);
                    &identity
                }
            };
            s.push_input_norm("policy", norm);
        }
        s.push_mlp("policy_target", &self.pi_target);
        s.push_adam("q1", &self.q_opt[0]);
        s.push_adam("q2", &self.q_opt[1]);
        s.push_adam("policy", &self.pi_opt);
        s.scalars = serde_json::to_value(Scalars {
            steps: self.steps,
            log_alpha: self.log_alpha,
            sigma_bar: self.sigma_bar,
            sigma_bar_init: self.sigma_bar_init,
            sigma_bar_novice: self.sigma_bar_novice,
            sigma_bar_novice_init: self.sigma_bar_novice_init,
            critic_opt_t: [self.q_opt[0].t, self.q_opt[1].t],
            policy_opt_t: self.pi_opt.t,
            alpha_opt_t: self.alpha_opt.t,
            alpha_opt_m: self.alpha_opt.m[0],
            alpha_opt_v: self.alpha_opt.v[0],
            rng: RngState::of(&self.rng),
        })
        .unwrap_or_default();
        s
    }

    fn load_state(&mut self, s: &AlgoState) -> Result<(), CheckpointError> {
        s.check(self.name(), self.dims)?;
        let cfg: HdsacConfig =
            serde_json::from_value(s.config.clone()).map_err(CheckpointError::Json)?;
        // Layer sizes, activation and the pooling in front of them: the same pooled width can
        // come from different pools, so the pools themselves are compared.
        let architecture = |c: &HdsacConfig| {
            (
                c.hidden.clone(),
                c.activation,
                ObsPool::new(self.dims.obs, c.obs_pool_tail, c.obs_pool_width),
            )
        };
        let (expected, found) = (architecture(&self.cfg), architecture(&cfg));
        if expected != found {
            let say = |(hidden, activation, pool): (Vec<usize>, Activation, Option<ObsPool>)| {
                let pool = pool.map_or("no pooling".to_owned(), |p| format!("{:?}", p.spec()));
                format!("{hidden:?} {activation:?} {pool}")
            };
            return Err(CheckpointError::Architecture {
                expected: say(expected),
                found: say(found),
            });
        }
        let sc: Scalars = s.scalars_as()?;
        s.read_mlp("q1", &mut self.q[0])?;
        s.read_mlp("q2", &mut self.q[1])?;
        s.read_mlp("q1_target", &mut self.q_target[0])?;
        s.read_mlp("q2_target", &mut self.q_target[1])?;
        s.read_mlp("policy", &mut self.pi)?;
        s.read_mlp("policy_target", &mut self.pi_target)?;
        // Checkpoints from before `normalize_obs` have no map: their networks take raw inputs.
        let norm = if cfg.normalize_obs {
            s.read_input_norm("policy", self.net_dims.obs)?
        } else {
            None
        };
        self.set_obs_norm(norm);
        s.read_adam("q1", &mut self.q_opt[0])?;
        s.read_adam("q2", &mut self.q_opt[1])?;
        s.read_adam("policy", &mut self.pi_opt)?;
        // The checkpoint's constants win, so that resumed training continues exactly.
        self.q_opt[0].lr = cfg.lr_critic;
        self.q_opt[1].lr = cfg.lr_critic;
        self.pi_opt.lr = cfg.lr_policy;
        let [q1_opt, q2_opt] = &mut self.q_opt;
        for opt in [q1_opt, q2_opt, &mut self.pi_opt] {
            opt.weight_decay = cfg.weight_decay;
        }
        self.alpha_opt.lr = cfg.lr_alpha;
        self.head.log_std_min = cfg.log_std_min;
        self.head.log_std_max = cfg.log_std_max;
        self.cfg = cfg;
        self.q_opt[0].t = sc.critic_opt_t[0];
        self.q_opt[1].t = sc.critic_opt_t[1];
        self.pi_opt.t = sc.policy_opt_t;
        self.alpha_opt.t = sc.alpha_opt_t;
        self.alpha_opt.m[0] = sc.alpha_opt_m;
        self.alpha_opt.v[0] = sc.alpha_opt_v;
        self.steps = sc.steps;
        self.log_alpha = sc.log_alpha;
        self.sigma_bar = sc.sigma_bar;
        self.sigma_bar_init = sc.sigma_bar_init;
        self.sigma_bar_novice = sc.sigma_bar_novice;
        self.sigma_bar_novice_init = sc.sigma_bar_novice_init;
        self.rng = sc.rng.restore();
        Ok(())
    }
}
