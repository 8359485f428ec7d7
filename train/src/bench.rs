//! Training-speed benchmark (not a timed test): gradient steps/s of H-DSAC at the paper's
//! configuration, analytic FLOPs per step, the FLOP rate of a plain large f32 matmul measured
//! in the same run, and one-observation policy inference latency.

use std::time::Instant;

use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, Par};
use hdsac_dataset::{Dims, ReplayBuffers, TransitionRef};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::algo::Algorithm;
use crate::driver::{TrainError, train_offline};
use crate::hdsac::{Hdsac, HdsacConfig};

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BenchOptions {
    pub obs_dim: usize,
    pub act_dim: usize,
    pub warmup_steps: u64,
    pub steps: u64,
    /// Side of the square reference matmul.
    pub matmul_n: usize,
    pub inference_reps: u32,
}

impl Default for BenchOptions {
    fn default() -> Self {
        Self {
            obs_dim: 259,
            act_dim: 2,
            warmup_steps: 10,
            steps: 100,
            matmul_n: 1024,
            inference_reps: 2000,
        }
    }
}

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BenchReport {
    /// Mean over every timed step.
    pub grad_steps_per_second: f64,
    /// Achieved FLOP rate of the H-DSAC step in its best round (GFLOP/s).
    pub step_gflops: f64,
    /// FLOP rate of one single-threaded `n x n x n` f32 matmul in its best round (GFLOP/s),
    /// measured between the step rounds.
    pub matmul_gflops: f64,
    /// Deterministic policy action for one observation, microseconds (mean).
    pub inference_us: f64,
    /// Mean analytic FLOPs per step (critic steps every step, policy every `policy_delay`).
    pub flops_per_step: f64,
    /// step_gflops / matmul_gflops.
    pub fraction_of_matmul: f64,
    /// Whether `grad_steps_per_second` ran the twin critics on two threads (the learner's
    /// default where the machine has two cores).
    pub parallel_critics: bool,
    /// The same step with the twin critics one after the other, measured in the same
    /// interleaved rounds (the single-thread baseline).
    pub serial_grad_steps_per_second: f64,
    /// grad_steps_per_second / serial_grad_steps_per_second.
    pub parallel_speedup: f64,
    pub formula: String,
}

/// Synthetic buffers: random observations, a quarter of the rows human with interventions.
#[must_use]
pub fn synthetic_buffers(dims: Dims, rows: usize, seed: u64) -> ReplayBuffers {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut b = ReplayBuffers::new(dims, rows, rows);
    let mut obs = vec![0.0; dims.obs];
    let mut next = vec![0.0; dims.obs];
    let mut an = vec![0.0; dims.action];
    let mut ah = vec![0.0; dims.action];
    for i in 0..rows {
        obs.iter_mut().for_each(|v| *v = rng.random_range(0.0..1.0));
        next.iter_mut()
            .for_each(|v| *v = rng.random_range(0.0..1.0));
        an.iter_mut().for_each(|v| *v = rng.random_range(-1.0..1.0));
        ah.iter_mut().for_each(|v| *v = rng.random_range(-1.0..1.0));
        let human = i % 4 == 0;
        let t = TransitionRef {
            obs: &obs,
            next_obs: &next,
            action_novice: &an,
            action_human: &ah,
            has_human: human,
            action_behavior: if human { &ah } else { &an },
            takeover: human,
            takeover_start: false,
            reward: 0.0,
            cost: 0.0,
            terminated: false,
            truncated: false,
        };
        // Both buffers are sized for every row, so pushing cannot fail on width.
        let _ = b.push(&t);
    }
    b
}

/// Measures the single-threaded f32 matmul rate (best of 3).
#[must_use]
pub fn matmul_gflops(n: usize) -> f64 {
    let a = Mat::<f32>::from_fn(n, n, |i, j| ((i * 7 + j * 3) % 11) as f32 * 0.1);
    let b = Mat::<f32>::from_fn(n, n, |i, j| ((i * 5 + j) % 13) as f32 * 0.1);
    let mut c = Mat::<f32>::zeros(n, n);
    let mut best = f64::INFINITY;
    for _ in 0..4 {
        let t = Instant::now();
        matmul(
            c.as_mut(),
            Accum::Replace,
            a.as_ref(),
            b.as_ref(),
            1.0f32,
            Par::Seq,
        );
        best = best.min(t.elapsed().as_secs_f64());
    }
    2.0 * (n as f64).powi(3) / best / 1e9
}

/// Runs the benchmark at the paper's configuration (batch 128 + 128, 3 x 256 GELU, twin
/// critics, policy delay 2).
///
/// # Errors
/// Only if the synthetic buffers were rejected (should not happen).
pub fn bench_train(opt: &BenchOptions) -> Result<BenchReport, TrainError> {
    let dims = Dims {
        obs: opt.obs_dim,
        action: opt.act_dim,
    };
    let cfg = HdsacConfig::default();
    let rows = cfg.batch.total();
    let delay = cfg.policy_delay.max(1) as f64;
    let buffers = synthetic_buffers(dims, 4096, 1);
    let mut algo = Hdsac::new(dims, cfg);
    train_offline(&mut algo, &buffers, opt.warmup_steps, 7, |_, _| {})?;
    // The learner's own default (two threads where there are two cores) against serial.
    let parallel = algo.parallel();
    let mut serial = algo.clone();
    serial.set_parallel(false);
    // The machine is shared: the step and the matmul baseline are measured in interleaved
    // rounds, and each rate is its best round, so both see the same conditions.
    let rounds = 5_u64.min(opt.steps.max(1));
    let per_round = opt.steps.div_ceil(rounds).max(1);
    let (mut total_steps, mut total_secs, mut serial_secs) = (0_u64, 0.0_f64, 0.0_f64);
    let (mut best_sps, mut mm) = (0.0_f64, 0.0_f64);
    for _ in 0..rounds {
        mm = mm.max(matmul_gflops(opt.matmul_n));
        let t = Instant::now();
        train_offline(&mut algo, &buffers, per_round, 7, |_, _| {})?;
        let secs = t.elapsed().as_secs_f64();
        best_sps = best_sps.max(per_round as f64 / secs);
        total_steps += per_round;
        total_secs += secs;
        let t = Instant::now();
        train_offline(&mut serial, &buffers, per_round, 7, |_, _| {})?;
        serial_secs += t.elapsed().as_secs_f64();
    }
    let sps = total_steps as f64 / total_secs;
    let serial_sps = total_steps as f64 / serial_secs;
    let f_crit = algo.step_flops(rows, false) as f64;
    let f_pol = algo.step_flops(rows, true) as f64;
    let flops = f_crit + (f_pol - f_crit) / delay;
    let obs: Vec<f32> = (0..dims.obs).map(|i| (i % 10) as f32 * 0.1).collect();
    let mut act = vec![0.0; dims.action];
    for _ in 0..50 {
        algo.act_into(&obs, true, &mut act);
    }
    let t = Instant::now();
    for _ in 0..opt.inference_reps {
        algo.act_into(&obs, true, &mut act);
    }
    let inference_us = t.elapsed().as_secs_f64() * 1e6 / f64::from(opt.inference_reps);
    let step_gflops = flops * best_sps / 1e9;
    let formula = format!(
        "B = {rows} rows, C = critic MACs/row = {cm}, P = policy MACs/row = {pm}; \
         every step: target policy fwd 2BP + 2 target critics fwd 2*2BC + 2 critics on 2B rows \
         (a_b and a_n) fwd+dW+dX(no input) 2*(2*2B*C + 2*2B*C + 2*2B*(C - C0)) with C0 = first-layer \
         MACs {c0}; every {delay}nd step also policy fwd+dW+dX 2BP+2BP+2B(P-P0) and 2 critics \
         fwd + dX 2*(2BC + 2BC) => {f_crit:.3e} / {f_pol:.3e} FLOP, mean {flops:.3e}",
        cm = algo.critics()[0].macs_per_row(),
        pm = algo.policy_macs_per_row(),
        c0 = algo.critics()[0].layers()[0].inputs * algo.critics()[0].layers()[0].outputs,
    );
    Ok(BenchReport {
        grad_steps_per_second: sps,
        step_gflops,
        matmul_gflops: mm,
        inference_us,
        flops_per_step: flops,
        fraction_of_matmul: step_gflops / mm,
        parallel_critics: parallel,
        serial_grad_steps_per_second: serial_sps,
        parallel_speedup: sps / serial_sps,
        formula,
    })
}
