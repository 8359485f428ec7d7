//! The tanh-squashed Gaussian policy head and the DSAC-T Gaussian critic loss term.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use crate::algo::{PolicyHead, PolicySpec};
use crate::nn::{Activation, Mlp};

/// `log(1 + exp(x))`, stable for large |x|.
#[inline]
#[must_use]
pub fn softplus(x: f32) -> f32 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

#[inline]
#[must_use]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// ln(sqrt(2 pi)).
pub(crate) const HALF_LN_2PI: f32 = 0.918_938_5;
const LN_2: f32 = std::f32::consts::LN_2;

/// A tanh-squashed diagonal Gaussian read from a network output row `[mean(A), log_std(A)]`.
///
/// The Jacobian correction uses the exact, numerically stable identity
/// `log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))` instead of the reference code's
/// `log(1 - tanh(u)^2 + 1e-6)`: no epsilon bias near saturation, and its derivative is simply
/// `-2 tanh(u)`. log_std is clamped (hard: zero gradient outside the range).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TanhGaussian {
    pub act_dim: usize,
    pub log_std_min: f32,
    pub log_std_max: f32,
}

impl TanhGaussian {
    /// How a policy network with this head and `activation` acts, for outside evaluators.
    #[must_use]
    pub fn policy_spec(&self, activation: Activation) -> PolicySpec {
        PolicySpec {
            activation,
            head: PolicyHead::TanhGaussian {
                log_std_min: self.log_std_min,
                log_std_max: self.log_std_max,
            },
            obs_pool: None,
        }
    }

    /// Network outputs per row.
    #[must_use]
    pub fn out_dim(&self) -> usize {
        2 * self.act_dim
    }

    /// The clamped log std of a raw output and whether the clamp passes gradients (1 or 0).
    pub(crate) fn log_std(&self, raw: f32) -> (f32, f32) {
        let c = raw.clamp(self.log_std_min, self.log_std_max);
        let live = if raw > self.log_std_min && raw < self.log_std_max {
            1.0
        } else {
            0.0
        };
        (c, live)
    }

    /// The Gaussian log-probability of pre-tanh actions `u` under one output row `out`
    /// (without the tanh Jacobian, which cancels in a ratio of two policies at one action).
    #[must_use]
    pub fn pre_tanh_log_prob(&self, out: &[f32], u: &[f32]) -> f32 {
        let ad = self.act_dim;
        (0..ad)
            .map(|j| {
                let (ls, _) = self.log_std(out[ad + j]);
                let z = (u[j] - out[j]) / ls.exp();
                -0.5 * z * z - ls - HALF_LN_2PI
            })
            .sum()
    }

    /// The action of policy network `pi` at one observation: `tanh(mean)`, or a sample with
    /// a standard-normal draw per action taken from `rng` (what [`Self::act_with_noise`] does
    /// with that draw). Every tanh-Gaussian learner acts this way.
    pub fn act(
        &self,
        pi: &mut Mlp,
        rng: &mut ChaCha8Rng,
        obs: &[f32],
        deterministic: bool,
        action: &mut [f32],
    ) {
        if deterministic {
            let out = pi.forward(obs, 1);
            self.mean_action(out, 1, action);
        } else {
            let eps: Vec<f32> = (0..self.act_dim)
                .map(|_| rng.sample(StandardNormal))
                .collect();
            self.act_with_noise(pi, obs, &eps, action);
        }
    }

    /// The stochastic action of `pi` at one observation for a given draw `eps`.
    pub fn act_with_noise(&self, pi: &mut Mlp, obs: &[f32], eps: &[f32], action: &mut [f32]) {
        let out = pi.forward(obs, 1);
        self.sample(out, eps, action, &mut [0.0]);
    }

    /// Reparameterised samples `a = tanh(mean + std * eps)` and their log-probabilities.
    pub fn sample(&self, out: &[f32], eps: &[f32], action: &mut [f32], logp: &mut [f32]) {
        let ad = self.act_dim;
        for (r, lp) in logp.iter_mut().enumerate() {
            let o = &out[r * 2 * ad..(r + 1) * 2 * ad];
            let mut acc = 0.0;
            for j in 0..ad {
                let (ls, _) = self.log_std(o[ad + j]);
                let e = eps[r * ad + j];
                let u = o[j] + ls.exp() * e;
                action[r * ad + j] = u.tanh();
                acc += -0.5 * e * e - ls - HALF_LN_2PI - log1m_tanh2(u);
            }
            *lp = acc;
        }
    }

    /// Deterministic action `tanh(mean)`.
    pub fn mean_action(&self, out: &[f32], rows: usize, action: &mut [f32]) {
        let ad = self.act_dim;
        for r in 0..rows {
            for j in 0..ad {
                action[r * ad + j] = out[r * 2 * ad + j].tanh();
            }
        }
    }

    /// Backward of [`TanhGaussian::sample`]: from dL/da and dL/dlogp per row to dL/d(output).
    pub fn sample_backward(
        &self,
        out: &[f32],
        eps: &[f32],
        action: &[f32],
        d_action: &[f32],
        d_logp: &[f32],
        d_out: &mut [f32],
    ) {
        let ad = self.act_dim;
        for (r, &dl) in d_logp.iter().enumerate() {
            for j in 0..ad {
                let (ls, live) = self.log_std(out[r * 2 * ad + ad + j]);
                let std = ls.exp();
                let a = action[r * ad + j];
                let e = eps[r * ad + j];
                // d logp / du = -d/du log(1 - tanh(u)^2) = 2 tanh(u).
                let du = d_action[r * ad + j] * (1.0 - a * a) + dl * 2.0 * a;
                d_out[r * 2 * ad + j] = du;
                d_out[r * 2 * ad + ad + j] = live * (du * std * e - dl);
            }
        }
    }

    /// `sum_r w_r * ||tanh(mean_r) - target_r||^2` (behaviour cloning of the deterministic
    /// action), adding its gradient w.r.t. the output's mean half to `d_out`.
    pub fn mean_mse(&self, out: &[f32], target: &[f32], weight: &[f32], d_out: &mut [f32]) -> f32 {
        let ad = self.act_dim;
        let mut total = 0.0;
        for (r, &w) in weight.iter().enumerate() {
            if w == 0.0 {
                continue;
            }
            for j in 0..ad {
                let a = out[r * 2 * ad + j].tanh();
                let e = a - target[r * ad + j];
                total += w * e * e;
                d_out[r * 2 * ad + j] += w * 2.0 * e * (1.0 - a * a);
            }
        }
        total
    }

    /// Log-probability of given actions in (-1, 1) (for behaviour cloning by likelihood), and
    /// with `d_out` the gradient of `sum(weight * -logp)` w.r.t. the output.
    pub fn neg_log_prob(
        &self,
        out: &[f32],
        action: &[f32],
        weight: &[f32],
        d_out: &mut [f32],
    ) -> f32 {
        let ad = self.act_dim;
        let mut total = 0.0;
        for (r, &w) in weight.iter().enumerate() {
            for j in 0..ad {
                let a = action[r * ad + j].clamp(-0.999_999, 0.999_999);
                let u = a.atanh();
                let m = out[r * 2 * ad + j];
                let (ls, live) = self.log_std(out[r * 2 * ad + ad + j]);
                let z = (u - m) / ls.exp();
                total += w * (0.5 * z * z + ls + HALF_LN_2PI + log1m_tanh2(u));
                d_out[r * 2 * ad + j] = -w * z / ls.exp();
                d_out[r * 2 * ad + ad + j] = w * live * (1.0 - z * z);
            }
        }
        total
    }
}

/// `log(1 - tanh(u)^2)`, stable form.
#[inline]
#[must_use]
pub fn log1m_tanh2(u: f32) -> f32 {
    2.0 * (LN_2 - u - softplus(-2.0 * u))
}

/// The target of one critic loss term.
#[derive(Clone, Copy, Debug)]
pub enum Target<'a> {
    /// Per-row mean target `y` (for the mean gradient) and sampled target `y_hat` (for the std
    /// gradient): DSAC-T's expected-value substitution.
    Samples { mean: &'a [f32], sample: &'a [f32] },
    /// A fixed value for every row (the proxy values +B / -B).
    Constant(f32),
}

/// Constants of the DSAC-T critic loss.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CriticLossParams {
    /// EMA of the batch-mean critic std.
    pub sigma_bar: f32,
    /// The `b` in `(sigma^2 + b)` (0.1).
    pub b: f32,
    /// `y_hat - mu` is clipped to `+- clip * sigma_bar` (3).
    pub clip: f32,
    /// DSAC-T's later revision: the per-sample variance ratios `(sb^2 + b)/(sd^2 + b)` (mean)
    /// and `(sb^2 + b)/(sd^3 + b)` (std) are clamped to `[lo, hi]`, so a few rows whose std
    /// collapsed cannot take steps hundreds of times larger than the rest. `None`: the
    /// published H-DSAC form (ratios unbounded).
    pub ratio_clamp: Option<(f32, f32)>,
}

/// One term of the DSAC-T critic loss on rows whose network output is `out = [mu, raw]`
/// (std = softplus(raw)), normalised by `n` (the batch size: masks multiply per sample inside
/// the mean):
///
/// `(sb^2 + b) * sum(mask * [-sg(y - mu)/(sd^2 + b) * mu
///                           - ((sg(mu) - y_b)^2 - sd^2)/(sd^3 + b) * sigma]) / n`
/// with `y_b = mu + clip(y_hat - mu, +-clip*sb)`, `sd = sg(sigma)`; with `ratio_clamp` the two
/// ratios `(sb^2 + b)/(sd^2 + b)` and `(sb^2 + b)/(sd^3 + b)` are clamped per row.
///
/// Adds the gradient w.r.t. `(mu, raw)` into `d_out` and returns the term's value.
pub fn dsac_critic_term(
    out: &[f32],
    target: Target<'_>,
    mask: &[f32],
    p: CriticLossParams,
    n: usize,
    d_out: &mut [f32],
) -> f32 {
    let inv_n = 1.0 / n as f32;
    let bound = p.clip * p.sigma_bar;
    let mut total = 0.0f64;
    for (r, &m) in mask.iter().enumerate() {
        if m == 0.0 {
            continue;
        }
        let (y, y_hat) = match target {
            Target::Samples { mean, sample } => (mean[r], sample[r]),
            Target::Constant(c) => (c, c),
        };
        let mu = out[2 * r];
        let raw = out[2 * r + 1];
        let sigma = softplus(raw);
        // f32::clamp panics on a NaN bound (a diverged critic's sigma_bar): the NaN goes on
        // into the loss instead, where training stops with an error naming the term.
        let diff = if bound >= 0.0 {
            (y_hat - mu).clamp(-bound, bound)
        } else {
            f32::NAN
        };
        let num = p.sigma_bar * p.sigma_bar + p.b;
        let (mut w_mu, mut w_sigma) = (
            num / (sigma * sigma + p.b),
            num / (sigma * sigma * sigma + p.b),
        );
        if let Some((lo, hi)) = p.ratio_clamp {
            w_mu = w_mu.clamp(lo, hi);
            w_sigma = w_sigma.clamp(lo, hi);
        }
        // Per-row gradients of the term w.r.t. mu and sigma (before the 1/n of the mean).
        let g_mu = -(y - mu) * w_mu;
        let g_sigma = -(diff * diff - sigma * sigma) * w_sigma;
        total += f64::from(m * (g_mu * mu + g_sigma * sigma));
        d_out[2 * r] += inv_n * m * g_mu;
        d_out[2 * r + 1] += inv_n * m * g_sigma * sigmoid(raw);
    }
    (total * f64::from(inv_n)) as f32
}
