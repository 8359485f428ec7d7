//! Baselines on the same buffers and networks: SAC (optionally CQL), PVP (TD3 based) and
//! behaviour cloning (BC, HG-DAgger, IWR).

use hdsac_dataset::{Batch, BatchSplit, Dims};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::algo::{
    AlgoState, Algorithm, ConfigCheck, ConfigError, PolicyHead, PolicySpec, Range, RngState,
    UpdateMetrics, fill_obs_act,
};
use crate::checkpoint::CheckpointError;
use crate::dist::TanhGaussian;
use crate::nn::{Activation, Adam, Mlp, polyak};

pub(crate) fn sizes(input: usize, hidden: &[usize], out: usize) -> Vec<usize> {
    let mut s = vec![input];
    s.extend(hidden);
    s.push(out);
    s
}

fn normal(rng: &mut ChaCha8Rng, v: &mut [f32]) {
    for x in v {
        *x = rng.sample(StandardNormal);
    }
}

/// Forward of a one-output critic on `(obs, act)` rows; returns the outputs.
fn q_forward<'a>(q: &'a mut Mlp, obs: &[f32], act: &[f32], d: Dims, rows: usize) -> &'a [f32] {
    fill_obs_act(q.input_mut(rows), obs, act, d.obs, d.action);
    q.forward_filled()
}

/// Saves nets and optimisers under fixed names; shared by the baselines.
fn push_all(s: &mut AlgoState, nets: &[(&str, &Mlp)], opts: &[(&str, &Adam)]) {
    for (n, m) in nets {
        s.push_mlp(n, m);
    }
    for (n, o) in opts {
        s.push_adam(n, o);
    }
}

fn read_all(
    s: &AlgoState,
    nets: &mut [(&str, &mut Mlp)],
    opts: &mut [(&str, &mut Adam)],
) -> Result<(), CheckpointError> {
    for (n, m) in nets.iter_mut() {
        s.read_mlp(n, m)?;
    }
    for (n, o) in opts.iter_mut() {
        s.read_adam(n, o)?;
    }
    Ok(())
}

fn check_arch(a: &[usize], b: &[usize]) -> Result<(), CheckpointError> {
    if a == b {
        Ok(())
    } else {
        Err(CheckpointError::Architecture {
            expected: format!("{a:?}"),
            found: format!("{b:?}"),
        })
    }
}

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
struct BaseScalars {
    steps: u64,
    log_alpha: f32,
    opt_t: Vec<u64>,
    alpha_m: f32,
    alpha_v: f32,
    rng: RngState,
}

// ---------------------------------------------------------------------------------------
// SAC / CQL

/// SAC with MSE twin critics on the environment reward; with `cql_weight > 0` the
/// conservative penalty of CQL(H) is added (offline RL).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct SacConfig {
    /// Hidden layer widths: at most 16 layers, each of width [1, 16384].
    pub hidden: Vec<usize>,
    pub activation: Activation,
    /// Discount factor, in [0, 1).
    pub gamma: f32,
    /// Polyak rate of the target critics, in (0, 1].
    pub tau: f32,
    /// Critic learning rate, in [0, 1].
    pub lr_critic: f32,
    /// Policy learning rate, in [0, 1].
    pub lr_policy: f32,
    /// Temperature learning rate, in [0, 1].
    pub lr_alpha: f32,
    /// log of the initial temperature, in [-20, 20].
    pub initial_log_alpha: f32,
    /// `None`: -act_dim; else in [-1e4, 1e4].
    pub target_entropy: Option<f32>,
    /// Lower bound of the policy's log std, in [-50, 20] and at most `log_std_max`.
    pub log_std_min: f32,
    /// Upper bound of the policy's log std, in [-50, 20].
    pub log_std_max: f32,
    /// Minibatch rows: `human + novice` in [1, 65536].
    pub batch: BatchSplit,
    /// CQL(H) penalty weight; 0 is plain SAC. In [0, 1e6].
    pub cql_weight: f32,
    /// Uniform-random and policy actions per state in the CQL log-sum-exp, in [1, 1024].
    pub cql_samples: usize,
    pub seed: u64,
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256, 256],
            activation: Activation::Gelu,
            gamma: 0.99,
            tau: 0.005,
            lr_critic: 3e-4,
            lr_policy: 3e-4,
            lr_alpha: 3e-4,
            initial_log_alpha: 0.0,
            target_entropy: None,
            log_std_min: -20.0,
            log_std_max: 2.0,
            batch: BatchSplit::default(),
            cql_weight: 0.0,
            cql_samples: 4,
            seed: 0,
        }
    }
}

impl SacConfig {
    /// Checks every field against the range its doc comment states.
    ///
    /// # Errors
    /// [`ConfigError::OutOfRange`] for the first field outside its range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        // The name the algorithm takes (`cql` with a penalty); NaN fails the check below.
        let c = ConfigCheck {
            algorithm: if self.cql_weight > 0.0 { "cql" } else { "sac" },
        };
        c.networks_and_discount(&self.hidden, self.gamma, self.tau)?;
        c.sac_learning_rates(self.lr_critic, self.lr_policy, self.lr_alpha)?;
        c.temperature(self.initial_log_alpha, self.target_entropy)?;
        c.log_std(self.log_std_min, self.log_std_max)?;
        c.batch(self.batch)?;
        c.float("cql_weight", self.cql_weight, ConfigCheck::WEIGHT)?;
        c.int(
            "cql_samples",
            self.cql_samples as u64,
            Range::closed(1.0, 1024.0),
        )?;
        Ok(())
    }

    /// CQL(H) with weight 5 (the CQL paper's offline default for continuous control).
    #[must_use]
    pub fn cql() -> Self {
        Self {
            cql_weight: 5.0,
            ..Self::default()
        }
    }
}

#[derive(Clone, Debug)]
pub struct Sac {
    cfg: SacConfig,
    dims: Dims,
    head: TanhGaussian,
    q: [Mlp; 2],
    q_target: [Mlp; 2],
    pi: Mlp,
    q_opt: [Adam; 2],
    pi_opt: Adam,
    alpha_opt: Adam,
    log_alpha: f32,
    steps: u64,
    rng: ChaCha8Rng,
}

impl Sac {
    #[must_use]
    pub fn new(dims: Dims, cfg: SacConfig) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let qs = sizes(dims.obs + dims.action, &cfg.hidden, 1);
        let q1 = Mlp::new(&qs, cfg.activation, &mut rng);
        let q2 = Mlp::new(&qs, cfg.activation, &mut rng);
        let pi = Mlp::new(
            &sizes(dims.obs, &cfg.hidden, 2 * dims.action),
            cfg.activation,
            &mut rng,
        );
        Self {
            head: TanhGaussian {
                act_dim: dims.action,
                log_std_min: cfg.log_std_min,
                log_std_max: cfg.log_std_max,
            },
            q_opt: [
                Adam::new(q1.num_params(), cfg.lr_critic),
                Adam::new(q2.num_params(), cfg.lr_critic),
            ],
            q_target: [q1.clone(), q2.clone()],
            q: [q1, q2],
            pi_opt: Adam::new(pi.num_params(), cfg.lr_policy),
            pi,
            alpha_opt: Adam::new(1, cfg.lr_alpha),
            log_alpha: cfg.initial_log_alpha,
            steps: 0,
            rng,
            dims,
            cfg,
        }
    }

    /// Policy samples at `obs`: (action, logp, raw output, eps).
    fn sample(&mut self, obs: &[f32], n: usize) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) {
        let out = self.pi.forward(obs, n).to_vec();
        let mut eps = vec![0.0; n * self.dims.action];
        normal(&mut self.rng, &mut eps);
        let mut a = vec![0.0; n * self.dims.action];
        let mut lp = vec![0.0; n];
        self.head.sample(&out, &eps, &mut a, &mut lp);
        (a, lp, out, eps)
    }

    /// CQL(H): `w * mean_s(logsumexp_j [Q(s,a_rand_j) - log U, Q(s,a_pi_j) - log pi_j] - Q(s,a_b))`;
    /// adds its gradient (w.r.t. the critic output) to `d` for the `(s, a_b)` rows and
    /// back-propagates the sampled rows directly. Returns the penalty.
    fn cql_penalty(&mut self, k: usize, b: &Batch, q_data: &[f32]) -> f32 {
        let (n, d, ns) = (b.len, self.dims, self.cfg.cql_samples.max(1));
        let ad = d.action;
        let rows = n * 2 * ns;
        let mut obs_rep = vec![0.0; rows * d.obs];
        let mut acts = vec![0.0; rows * ad];
        let mut offset = vec![0.0; rows];
        let log_u = -(ad as f32) * 0.5f32.ln(); // -log density of U(-1,1)^A
        let (pa, plp, _, _) = {
            let mut rep = vec![0.0; n * ns * d.obs];
            for j in 0..ns {
                for r in 0..n {
                    let dst = (j * n + r) * d.obs;
                    rep[dst..dst + d.obs].copy_from_slice(&b.obs[r * d.obs..(r + 1) * d.obs]);
                }
            }
            self.sample(&rep, n * ns)
        };
        for j in 0..2 * ns {
            for r in 0..n {
                let row = j * n + r;
                obs_rep[row * d.obs..(row + 1) * d.obs]
                    .copy_from_slice(&b.obs[r * d.obs..(r + 1) * d.obs]);
                if j < ns {
                    for c in 0..ad {
                        acts[row * ad + c] = self.rng.random_range(-1.0..1.0);
                    }
                    offset[row] = -log_u;
                } else {
                    let src = (j - ns) * n + r;
                    acts[row * ad..(row + 1) * ad].copy_from_slice(&pa[src * ad..(src + 1) * ad]);
                    offset[row] = -plp[src];
                }
            }
        }
        let q = q_forward(&mut self.q[k], &obs_rep, &acts, d, rows).to_vec();
        let w = self.cfg.cql_weight / n as f32;
        let mut dq = vec![0.0; rows];
        let mut total = 0.0;
        for r in 0..n {
            let vals: Vec<f32> = (0..2 * ns)
                .map(|j| q[j * n + r] + offset[j * n + r])
                .collect();
            let mx = vals.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let z: f32 = vals.iter().map(|v| (v - mx).exp()).sum();
            total += mx + z.ln() - q_data[r];
            for (j, v) in vals.iter().enumerate() {
                dq[j * n + r] = w * (v - mx).exp() / z;
            }
        }
        self.q[k].backward(&dq, true, None);
        total * self.cfg.cql_weight / n as f32
    }
}

impl Algorithm for Sac {
    fn name(&self) -> &'static str {
        if self.cfg.cql_weight > 0.0 {
            "cql"
        } else {
            "sac"
        }
    }
    fn dims(&self) -> Dims {
        self.dims
    }
    fn batch_split(&self) -> BatchSplit {
        self.cfg.batch
    }

    fn update(&mut self, b: &Batch) -> UpdateMetrics {
        let (n, d) = (b.len, self.dims);
        let alpha = self.log_alpha.exp();
        let mut m = UpdateMetrics::default();
        let (na, nlp, _, _) = self.sample(&b.next_obs, n);
        let t1 = q_forward(&mut self.q_target[0], &b.next_obs, &na, d, n).to_vec();
        let t2 = q_forward(&mut self.q_target[1], &b.next_obs, &na, d, n).to_vec();
        let y: Vec<f32> = (0..n)
            .map(|r| {
                b.reward[r]
                    + self.cfg.gamma * (1.0 - b.done[r]) * (t1[r].min(t2[r]) - alpha * nlp[r])
            })
            .collect();
        let mut critic = 0.0;
        let mut cql = 0.0;
        for k in 0..2 {
            let q = q_forward(&mut self.q[k], &b.obs, &b.action_behavior, d, n).to_vec();
            let dq: Vec<f32> = (0..n).map(|r| (q[r] - y[r]) / n as f32).collect();
            critic += 0.5 * (0..n).map(|r| (q[r] - y[r]).powi(2)).sum::<f32>() / n as f32;
            let mut dq = dq;
            if self.cfg.cql_weight > 0.0 {
                // d/dQ(s,a_b) of -w*Q(s,a_b).
                dq.iter_mut()
                    .for_each(|g| *g -= self.cfg.cql_weight / n as f32);
            }
            self.q[k].zero_grad();
            self.q[k].backward(&dq, true, None);
            if self.cfg.cql_weight > 0.0 {
                cql += self.cql_penalty(k, b, &q);
            }
            if k == 0 {
                let nh: f32 = b.has_human.iter().sum();
                if nh > 0.0 {
                    m.q_human = Some((0..n).map(|r| b.has_human[r] * q[r]).sum::<f32>() / nh);
                }
            }
        }
        // Policy: mean(alpha log pi - min Q) through the frozen critics.
        let (a, lp, out, eps) = self.sample(&b.obs, n);
        let mut dact = vec![0.0; n * d.action];
        let qs: Vec<Vec<f32>> = (0..2)
            .map(|k| q_forward(&mut self.q[k], &b.obs, &a, d, n).to_vec())
            .collect();
        let mut pl = 0.0;
        for k in 0..2 {
            let dq: Vec<f32> = (0..n)
                .map(|r| {
                    let lower = usize::from(qs[1][r] < qs[0][r]);
                    if lower == k { -1.0 / n as f32 } else { 0.0 }
                })
                .collect();
            let mut dx = vec![0.0; n * (d.obs + d.action)];
            self.q[k].backward(&dq, false, Some(&mut dx));
            for r in 0..n {
                for j in 0..d.action {
                    dact[r * d.action + j] += dx[r * (d.obs + d.action) + d.obs + j];
                }
            }
        }
        for r in 0..n {
            pl += alpha * lp[r] - qs[0][r].min(qs[1][r]);
        }
        let dlp = vec![alpha / n as f32; n];
        let mut dout = vec![0.0; out.len()];
        self.head
            .sample_backward(&out, &eps, &a, &dact, &dlp, &mut dout);
        self.pi.zero_grad();
        self.pi.forward(&b.obs, n);
        self.pi.backward(&dout, true, None);
        let mean_lp = lp.iter().sum::<f32>() / n as f32;
        let te = self.cfg.target_entropy.unwrap_or(-(d.action as f32));
        let mut la = [self.log_alpha];
        self.alpha_opt.step(&mut la, &[-(mean_lp + te)]);
        self.log_alpha = la[0];
        for k in 0..2 {
            self.q_opt[k].step(&mut self.q[k].params, &self.q[k].grads);
            polyak(&mut self.q_target[k], &self.q[k], self.cfg.tau);
        }
        self.pi_opt.step(&mut self.pi.params, &self.pi.grads);
        self.steps += 1;
        m.critic_loss = Some(critic + cql);
        m.td_loss = Some(critic);
        if self.cfg.cql_weight > 0.0 {
            m.cql_penalty = Some(cql);
        }
        m.policy_loss = Some(pl / n as f32);
        m.entropy = Some(-mean_lp);
        m.alpha = Some(self.log_alpha.exp());
        m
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
    fn q_values(&mut self, obs: &[f32], act: &[f32], rows: usize) -> Option<Vec<f32>> {
        Some(q_forward(&mut self.q[0], obs, act, self.dims, rows).to_vec())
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
        push_all(
            &mut s,
            &[
                ("q1", &self.q[0]),
                ("q2", &self.q[1]),
                ("q1_target", &self.q_target[0]),
                ("q2_target", &self.q_target[1]),
                ("policy", &self.pi),
            ],
            &[
                ("q1", &self.q_opt[0]),
                ("q2", &self.q_opt[1]),
                ("policy", &self.pi_opt),
            ],
        );
        s.scalars = serde_json::to_value(BaseScalars {
            steps: self.steps,
            log_alpha: self.log_alpha,
            opt_t: vec![
                self.q_opt[0].t,
                self.q_opt[1].t,
                self.pi_opt.t,
                self.alpha_opt.t,
            ],
            alpha_m: self.alpha_opt.m[0],
            alpha_v: self.alpha_opt.v[0],
            rng: RngState::of(&self.rng),
        })
        .unwrap_or_default();
        s
    }

    fn load_state(&mut self, s: &AlgoState) -> Result<(), CheckpointError> {
        s.check(self.name(), self.dims)?;
        let cfg: SacConfig = serde_json::from_value(s.config.clone())?;
        check_arch(&self.cfg.hidden, &cfg.hidden)?;
        let sc: BaseScalars = s.scalars_as()?;
        let [q1, q2] = &mut self.q;
        let [t1, t2] = &mut self.q_target;
        let [o1, o2] = &mut self.q_opt;
        read_all(
            s,
            &mut [
                ("q1", q1),
                ("q2", q2),
                ("q1_target", t1),
                ("q2_target", t2),
                ("policy", &mut self.pi),
            ],
            &mut [("q1", o1), ("q2", o2), ("policy", &mut self.pi_opt)],
        )?;
        if let [a, b, c, e] = sc.opt_t[..] {
            (
                self.q_opt[0].t,
                self.q_opt[1].t,
                self.pi_opt.t,
                self.alpha_opt.t,
            ) = (a, b, c, e);
        }
        self.alpha_opt.m[0] = sc.alpha_m;
        self.alpha_opt.v[0] = sc.alpha_v;
        self.log_alpha = sc.log_alpha;
        self.steps = sc.steps;
        self.rng = sc.rng.restore();
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------
// PVP (TD3 based)

/// PVP's constants (its authors' code, metadriverse/pvp).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct PvpConfig {
    /// Hidden layer widths: at most 16 layers, each of width [1, 16384].
    pub hidden: Vec<usize>,
    pub activation: Activation,
    /// Discount factor, in [0, 1).
    pub gamma: f32,
    /// Polyak rate of the targets, in (0, 1].
    pub tau: f32,
    /// Learning rate of the policy and the critics, in [0, 1].
    pub lr: f32,
    /// Policy and target updates every `policy_delay` critic steps, in [1, 1e6].
    pub policy_delay: u64,
    /// Std of TD3's target policy smoothing noise, in [0, 10].
    pub target_noise: f32,
    /// Clip of that noise, in [0, 10].
    pub target_noise_clip: f32,
    /// Proxy value bound B, in (0, 1e6].
    pub proxy_bound: f32,
    /// Minibatch rows: `human + novice` in [1, 65536].
    pub batch: BatchSplit,
    /// Exploration noise std of the stochastic `act`, in [0, 10].
    pub exploration_noise: f32,
    pub seed: u64,
}

impl PvpConfig {
    /// Checks every field against the range its doc comment states.
    ///
    /// # Errors
    /// [`ConfigError::OutOfRange`] for the first field outside its range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let c = ConfigCheck { algorithm: "pvp" };
        c.networks_and_discount(&self.hidden, self.gamma, self.tau)?;
        c.float("lr", self.lr, ConfigCheck::LR)?;
        c.int("policy_delay", self.policy_delay, ConfigCheck::POLICY_DELAY)?;
        c.float("target_noise", self.target_noise, ConfigCheck::ACTION_NOISE)?;
        c.float(
            "target_noise_clip",
            self.target_noise_clip,
            ConfigCheck::ACTION_NOISE,
        )?;
        c.float("proxy_bound", self.proxy_bound, ConfigCheck::BOUND)?;
        c.batch(self.batch)?;
        c.float(
            "exploration_noise",
            self.exploration_noise,
            ConfigCheck::ACTION_NOISE,
        )?;
        Ok(())
    }
}

impl Default for PvpConfig {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256],
            activation: Activation::Relu,
            gamma: 0.99,
            tau: 0.005,
            lr: 1e-4,
            policy_delay: 2,
            target_noise: 0.2,
            target_noise_clip: 0.5,
            proxy_bound: 1.0,
            batch: BatchSplit {
                human: 64,
                novice: 64,
            },
            exploration_noise: 0.1,
            seed: 0,
        }
    }
}

/// PVP: TD3 with a reward-free TD loss and per-sample masked proxy-value terms
/// `0.5 MSE(Q(s,a_b), y) + mean(I (Q(s,a_b) - B)^2) + mean(I (Q(s,a_n) + B)^2)` (the mask is
/// applied per sample, as fixed in pvp4real).
#[derive(Clone, Debug)]
pub struct Pvp {
    cfg: PvpConfig,
    dims: Dims,
    q: [Mlp; 2],
    q_target: [Mlp; 2],
    pi: Mlp,
    pi_target: Mlp,
    q_opt: [Adam; 2],
    pi_opt: Adam,
    steps: u64,
    rng: ChaCha8Rng,
}

impl Pvp {
    #[must_use]
    pub fn new(dims: Dims, cfg: PvpConfig) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let qs = sizes(dims.obs + dims.action, &cfg.hidden, 1);
        let q1 = Mlp::new(&qs, cfg.activation, &mut rng);
        let q2 = Mlp::new(&qs, cfg.activation, &mut rng);
        let pi = Mlp::new(
            &sizes(dims.obs, &cfg.hidden, dims.action),
            cfg.activation,
            &mut rng,
        );
        Self {
            q_opt: [
                Adam::new(q1.num_params(), cfg.lr),
                Adam::new(q2.num_params(), cfg.lr),
            ],
            q_target: [q1.clone(), q2.clone()],
            q: [q1, q2],
            pi_target: pi.clone(),
            pi_opt: Adam::new(pi.num_params(), cfg.lr),
            pi,
            steps: 0,
            rng,
            dims,
            cfg,
        }
    }
}

impl Algorithm for Pvp {
    fn name(&self) -> &'static str {
        "pvp"
    }
    fn dims(&self) -> Dims {
        self.dims
    }
    fn batch_split(&self) -> BatchSplit {
        self.cfg.batch
    }

    fn update(&mut self, b: &Batch) -> UpdateMetrics {
        let (n, d) = (b.len, self.dims);
        let ad = d.action;
        let inv = 1.0 / n as f32;
        let mut m = UpdateMetrics::default();
        let mut na: Vec<f32> = self.pi_target.forward(&b.next_obs, n).to_vec();
        let c = self.cfg.target_noise_clip;
        for a in &mut na {
            let e: f32 = self.rng.sample(StandardNormal);
            *a = (a.tanh() + (e * self.cfg.target_noise).clamp(-c, c)).clamp(-1.0, 1.0);
        }
        let t1 = q_forward(&mut self.q_target[0], &b.next_obs, &na, d, n).to_vec();
        let t2 = q_forward(&mut self.q_target[1], &b.next_obs, &na, d, n).to_vec();
        let y: Vec<f32> = (0..n)
            .map(|r| self.cfg.gamma * (1.0 - b.done[r]) * t1[r].min(t2[r]))
            .collect();
        let bound = self.cfg.proxy_bound;
        let (mut td, mut pv) = (0.0, 0.0);
        for k in 0..2 {
            // Rows 0..n: (s, a_b); rows n..2n: (s, a_n).
            {
                let inp = self.q[k].input_mut(2 * n);
                let w = d.obs + ad;
                fill_obs_act(&mut inp[..n * w], &b.obs, &b.action_behavior, d.obs, ad);
                fill_obs_act(&mut inp[n * w..], &b.obs, &b.action_novice, d.obs, ad);
            }
            let q = self.q[k].forward_filled().to_vec();
            let mut dq = vec![0.0; 2 * n];
            for r in 0..n {
                let i = b.intervention[r];
                let (qb, qn) = (q[r], q[n + r]);
                td += 0.5 * (qb - y[r]).powi(2) * inv;
                pv += i * ((qb - bound).powi(2) + (qn + bound).powi(2)) * inv;
                dq[r] = ((qb - y[r]) + 2.0 * i * (qb - bound)) * inv;
                dq[n + r] = 2.0 * i * (qn + bound) * inv;
            }
            if k == 0 {
                let ni: f32 = b.intervention.iter().sum();
                if ni > 0.0 {
                    m.q_human = Some((0..n).map(|r| b.intervention[r] * q[r]).sum::<f32>() / ni);
                    m.q_novice =
                        Some((0..n).map(|r| b.intervention[r] * q[n + r]).sum::<f32>() / ni);
                }
            }
            self.q[k].zero_grad();
            self.q[k].backward(&dq, true, None);
        }
        let policy = self.steps.is_multiple_of(self.cfg.policy_delay.max(1));
        if policy {
            let raw = self.pi.forward(&b.obs, n).to_vec();
            let a: Vec<f32> = raw.iter().map(|v| v.tanh()).collect();
            let q = q_forward(&mut self.q[0], &b.obs, &a, d, n).to_vec();
            let mut dx = vec![0.0; n * (d.obs + ad)];
            self.q[0].backward(&vec![-inv; n], false, Some(&mut dx));
            let mut draw = vec![0.0; n * ad];
            for r in 0..n {
                for j in 0..ad {
                    let t = a[r * ad + j];
                    draw[r * ad + j] = dx[r * (d.obs + ad) + d.obs + j] * (1.0 - t * t);
                }
            }
            self.pi.zero_grad();
            self.pi.forward(&b.obs, n);
            self.pi.backward(&draw, true, None);
            m.policy_loss = Some(-q.iter().sum::<f32>() * inv);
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
        self.steps += 1;
        m.td_loss = Some(td);
        m.pv_loss = Some(pv);
        m.critic_loss = Some(td + pv);
        m
    }

    fn act_into(&mut self, obs: &[f32], deterministic: bool, action: &mut [f32]) {
        if deterministic {
            let out = self.pi.forward(obs, 1);
            for (a, o) in action.iter_mut().zip(out) {
                *a = o.tanh();
            }
        } else {
            let mut eps = vec![0.0; self.dims.action];
            normal(&mut self.rng, &mut eps);
            self.act_with_noise(obs, &eps, action);
        }
    }
    fn act_with_noise(&mut self, obs: &[f32], eps: &[f32], action: &mut [f32]) {
        let out = self.pi.forward(obs, 1);
        for ((a, o), e) in action.iter_mut().zip(out).zip(eps) {
            *a = (o.tanh() + e * self.cfg.exploration_noise).clamp(-1.0, 1.0);
        }
    }
    fn policy_spec(&self) -> PolicySpec {
        PolicySpec {
            activation: self.cfg.activation,
            head: PolicyHead::Tanh {
                exploration_noise: self.cfg.exploration_noise,
            },
            obs_pool: None,
        }
    }
    fn q_values(&mut self, obs: &[f32], act: &[f32], rows: usize) -> Option<Vec<f32>> {
        Some(q_forward(&mut self.q[0], obs, act, self.dims, rows).to_vec())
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
        push_all(
            &mut s,
            &[
                ("q1", &self.q[0]),
                ("q2", &self.q[1]),
                ("q1_target", &self.q_target[0]),
                ("q2_target", &self.q_target[1]),
                ("policy", &self.pi),
                ("policy_target", &self.pi_target),
            ],
            &[
                ("q1", &self.q_opt[0]),
                ("q2", &self.q_opt[1]),
                ("policy", &self.pi_opt),
            ],
        );
        s.scalars = serde_json::to_value(BaseScalars {
            steps: self.steps,
            log_alpha: 0.0,
            opt_t: vec![self.q_opt[0].t, self.q_opt[1].t, self.pi_opt.t],
            alpha_m: 0.0,
            alpha_v: 0.0,
            rng: RngState::of(&self.rng),
        })
        .unwrap_or_default();
        s
    }

    fn load_state(&mut self, s: &AlgoState) -> Result<(), CheckpointError> {
        s.check(self.name(), self.dims)?;
        let cfg: PvpConfig = serde_json::from_value(s.config.clone())?;
        check_arch(&self.cfg.hidden, &cfg.hidden)?;
        let sc: BaseScalars = s.scalars_as()?;
        let [q1, q2] = &mut self.q;
        let [t1, t2] = &mut self.q_target;
        let [o1, o2] = &mut self.q_opt;
        read_all(
            s,
            &mut [
                ("q1", q1),
                ("q2", q2),
                ("q1_target", t1),
                ("q2_target", t2),
                ("policy", &mut self.pi),
                ("policy_target", &mut self.pi_target),
            ],
            &mut [("q1", o1), ("q2", o2), ("policy", &mut self.pi_opt)],
        )?;
        if let [a, b, c] = sc.opt_t[..] {
            (self.q_opt[0].t, self.q_opt[1].t, self.pi_opt.t) = (a, b, c);
        }
        self.steps = sc.steps;
        self.rng = sc.rng.restore();
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------
// Behaviour cloning, HG-DAgger, IWR

/// What the policy imitates.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BcTarget {
    /// Human actions only, on rows that have one (HG-DAgger: aggregated takeover data).
    Human,
    /// Every executed action; intervention rows weighted by `intervention_weight` (BC: 1,
    /// IWR: > 1).
    Behavior,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BcLoss {
    /// MSE of tanh(mean) against the target action.
    Mse,
    /// Negative log-likelihood of the target under the tanh-Gaussian.
    Nll,
}

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct BcConfig {
    /// Hidden layer widths: at most 16 layers, each of width [1, 16384].
    pub hidden: Vec<usize>,
    pub activation: Activation,
    /// Learning rate, in [0, 1].
    pub lr: f32,
    pub target: BcTarget,
    pub loss: BcLoss,
    /// Weight of intervention rows with [`BcTarget::Behavior`]; `None` = IWR's automatic
    /// weight (rows / intervention rows in the batch); else in [0, 1e6].
    pub intervention_weight: Option<f32>,
    /// Lower bound of the policy's log std, in [-50, 20] and at most `log_std_max`.
    pub log_std_min: f32,
    /// Upper bound of the policy's log std, in [-50, 20].
    pub log_std_max: f32,
    /// Minibatch rows: `human + novice` in [1, 65536].
    pub batch: BatchSplit,
    pub seed: u64,
}

impl Default for BcConfig {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256, 256],
            activation: Activation::Gelu,
            lr: 1e-4,
            target: BcTarget::Behavior,
            loss: BcLoss::Mse,
            intervention_weight: Some(1.0),
            log_std_min: -20.0,
            log_std_max: 2.0,
            batch: BatchSplit::default(),
            seed: 0,
        }
    }
}

impl BcConfig {
    /// The name of the algorithm this config builds: `hg_dagger` (human targets), `bc`
    /// (behaviour targets, intervention weight 1) or `iwr`.
    #[must_use]
    pub fn algorithm(&self) -> &'static str {
        match (self.target, self.intervention_weight) {
            (BcTarget::Human, _) => "hg_dagger",
            (BcTarget::Behavior, Some(1.0)) => "bc",
            (BcTarget::Behavior, _) => "iwr",
        }
    }

    /// Checks every field against the range its doc comment states.
    ///
    /// # Errors
    /// [`ConfigError::OutOfRange`] for the first field outside its range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let c = ConfigCheck {
            algorithm: self.algorithm(),
        };
        c.hidden(&self.hidden)?;
        c.float("lr", self.lr, ConfigCheck::LR)?;
        c.opt_float(
            "intervention_weight",
            self.intervention_weight,
            ConfigCheck::WEIGHT,
        )?;
        c.log_std(self.log_std_min, self.log_std_max)?;
        c.batch(self.batch)?;
        Ok(())
    }

    #[must_use]
    pub fn hg_dagger() -> Self {
        Self {
            target: BcTarget::Human,
            ..Self::default()
        }
    }
    #[must_use]
    pub fn iwr() -> Self {
        Self {
            intervention_weight: None,
            ..Self::default()
        }
    }
}

#[derive(Clone, Debug)]
pub struct Bc {
    cfg: BcConfig,
    dims: Dims,
    head: TanhGaussian,
    pi: Mlp,
    opt: Adam,
    steps: u64,
    rng: ChaCha8Rng,
}

impl Bc {
    #[must_use]
    pub fn new(dims: Dims, cfg: BcConfig) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let pi = Mlp::new(
            &sizes(dims.obs, &cfg.hidden, 2 * dims.action),
            cfg.activation,
            &mut rng,
        );
        Self {
            head: TanhGaussian {
                act_dim: dims.action,
                log_std_min: cfg.log_std_min,
                log_std_max: cfg.log_std_max,
            },
            opt: Adam::new(pi.num_params(), cfg.lr),
            pi,
            steps: 0,
            rng,
            dims,
            cfg,
        }
    }

    /// Per-row weights and the target actions of `b`.
    fn weights<'b>(&self, b: &'b Batch) -> (Vec<f32>, &'b [f32]) {
        match self.cfg.target {
            BcTarget::Human => (b.has_human.clone(), &b.action_human),
            BcTarget::Behavior => {
                let ni: f32 = b.intervention.iter().sum();
                let w = match self.cfg.intervention_weight {
                    Some(w) => w,
                    None if ni > 0.0 => b.len as f32 / ni,
                    None => 1.0,
                };
                let ws = b
                    .intervention
                    .iter()
                    .map(|&i| if i > 0.0 { w } else { 1.0 })
                    .collect();
                (ws, &b.action_behavior)
            }
        }
    }
}

impl Algorithm for Bc {
    fn name(&self) -> &'static str {
        self.cfg.algorithm()
    }
    fn dims(&self) -> Dims {
        self.dims
    }
    fn batch_split(&self) -> BatchSplit {
        self.cfg.batch
    }

    fn update(&mut self, b: &Batch) -> UpdateMetrics {
        let n = b.len;
        let (w, target) = self.weights(b);
        let norm = w.iter().sum::<f32>().max(1.0);
        let wn: Vec<f32> = w.iter().map(|x| x / norm).collect();
        let out = self.pi.forward(&b.obs, n).to_vec();
        let mut d = vec![0.0; out.len()];
        let loss = match self.cfg.loss {
            BcLoss::Mse => self.head.mean_mse(&out, target, &wn, &mut d),
            BcLoss::Nll => self.head.neg_log_prob(&out, target, &wn, &mut d),
        };
        self.pi.zero_grad();
        self.pi.backward(&d, true, None);
        self.opt.step(&mut self.pi.params, &self.pi.grads);
        self.steps += 1;
        UpdateMetrics {
            bc_loss: Some(loss),
            policy_loss: Some(loss),
            ..UpdateMetrics::default()
        }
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
    fn samples_live(&self) -> bool {
        self.cfg.loss == BcLoss::Nll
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
        push_all(&mut s, &[("policy", &self.pi)], &[("policy", &self.opt)]);
        s.scalars = serde_json::to_value(BaseScalars {
            steps: self.steps,
            log_alpha: 0.0,
            opt_t: vec![self.opt.t],
            alpha_m: 0.0,
            alpha_v: 0.0,
            rng: RngState::of(&self.rng),
        })
        .unwrap_or_default();
        s
    }

    fn load_state(&mut self, s: &AlgoState) -> Result<(), CheckpointError> {
        s.check(self.name(), self.dims)?;
        let cfg: BcConfig = serde_json::from_value(s.config.clone())?;
        check_arch(&self.cfg.hidden, &cfg.hidden)?;
        let sc: BaseScalars = s.scalars_as()?;
        read_all(
            s,
            &mut [("policy", &mut self.pi)],
            &mut [("policy", &mut self.opt)],
        )?;
        if let [t] = sc.opt_t[..] {
            self.opt.t = t;
        }
        self.steps = sc.steps;
        self.rng = sc.rng.restore();
        Ok(())
    }
}
