//! H-DSAC behaviour: masking, checkpoints and exact resume, learning on a toy problem.

// Helpers outside #[test] fns are test code too.
#![allow(clippy::unwrap_used)]

use hdsac_dataset::{Batch, BatchSplit, Dims, ReplayBuffers, Sampler, TransitionRef};
use hdsac_train::algo::Algorithm;
use hdsac_train::checkpoint::{CheckpointError, load_checkpoint, save_checkpoint};
use hdsac_train::dist::{CriticLossParams, Target, dsac_critic_term, softplus};
use hdsac_train::{Hdsac, HdsacConfig, train_offline};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

mod common;
use common::toy_row;

const D: Dims = Dims { obs: 4, action: 2 };

/// The default preset on small networks, without its BC term and lidar pooling: the toy
/// observation has 4 features and no lidar (the default's pooling of the last 240 features in
/// sectors of 8 would reduce it to their minimum), and the tests here measure the critics'
/// proxy values, which the BC term would mix with imitation. Tests of those two give them.
fn small_cfg() -> HdsacConfig {
    HdsacConfig {
        hidden: vec![32, 32],
        batch: BatchSplit {
            human: 16,
            novice: 16,
        },
        bc_weight: 0.0,
        obs_pool_tail: 0,
        obs_pool_width: 1,
        ..HdsacConfig::default()
    }
}

/// The human action is a known function of the observation; the novice acts at random.
fn expert(obs: &[f32]) -> [f32; 2] {
    [
        (obs[0] - obs[1]).tanh() * 0.8,
        (obs[2] + 0.5 * obs[3]).tanh() * 0.8,
    ]
}

fn toy_buffers(rows: usize, seed: u64, interventions: bool) -> ReplayBuffers {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut b = ReplayBuffers::new(D, rows, rows);
    for i in 0..rows {
        let obs: Vec<f32> = (0..4).map(|_| rng.random_range(-1.0..1.0)).collect();
        let next: Vec<f32> = (0..4).map(|_| rng.random_range(-1.0..1.0)).collect();
        let an = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
        let ah = expert(&obs);
        let human = interventions && i % 2 == 0;
        b.push(&TransitionRef {
            reward: rng.random_range(-1.0..1.0),
            terminated: i % 50 == 49,
            ..toy_row(&obs, &next, &an, &ah, human)
        })
        .unwrap();
    }
    b
}

fn batch_of(b: &ReplayBuffers, split: BatchSplit, seed: u64) -> Batch {
    let mut s = Sampler::new(split, seed);
    let mut batch = s.new_batch(D);
    s.sample_into(b, &mut batch).unwrap();
    batch
}

fn params(a: &Hdsac) -> Vec<f32> {
    a.state().tensors.into_iter().flat_map(|t| t.data).collect()
}

#[test]
fn no_interventions_means_no_pv_loss_and_no_pv_gradient() {
    let bufs = toy_buffers(200, 1, false);
    let cfg = small_cfg();
    let batch = batch_of(&bufs, cfg.batch, 3);
    assert!(batch.intervention.iter().all(|&x| x == 0.0));
    let mut with_pv = Hdsac::new(D, cfg.clone());
    let mut without = Hdsac::new(
        D,
        HdsacConfig {
            proxy_values: false,
            ..cfg
        },
    );
    let m = with_pv.update(&batch);
    without.update(&batch);
    assert_eq!(m.pv_loss, Some(0.0));
    assert_eq!(m.q_human, None);
    // The PV rows contribute nothing: the step equals the PV-free one up to matmul blocking.
    let (p, q) = (params(&with_pv), params(&without));
    let worst = p
        .iter()
        .zip(&q)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);
    assert!(worst < 1e-6, "{worst}");
}

#[test]
fn one_intervened_sample_moves_only_its_own_target() {
    let out: Vec<f32> = (0..8).flat_map(|r| [0.1 * r as f32, 0.2]).collect();
    let mut mask = [0.0; 8];
    mask[5] = 1.0;
    let p = CriticLossParams {
        sigma_bar: 1.0,
        b: 0.1,
        clip: 3.0,
        ratio_clamp: None,
    };
    let mut d = [0.0; 16];
    let v = dsac_critic_term(&out, Target::Constant(5.0), &mask, p, 8, &mut d);
    assert!(v != 0.0);
    for (k, g) in d.iter().enumerate() {
        assert_eq!(*g != 0.0, k / 2 == 5, "gradient entry {k} = {g}");
    }
    // The human target pushes the mean up (negative gradient on mu).
    assert!(d[10] < 0.0);
}

#[test]
fn resume_is_bit_exact() {
    resume_is_bit_exact_with(small_cfg());
}

#[test]
fn weight_decay_changes_training_and_resumes_from_the_checkpoints_config() {
    // lr 5e-4 x 50: each step keeps 0.975 of every weight, ~22% off in 10 steps.
    let cfg = HdsacConfig {
        weight_decay: 50.0,
        ..small_cfg()
    };
    let bufs = toy_buffers(300, 2, true);
    let run = |cfg: &HdsacConfig| {
        let mut a = Hdsac::new(D, cfg.clone());
        train_offline(&mut a, &bufs, 10, 9, |_, _| {}).unwrap();
        params(&a)
    };
    let (decayed, plain) = (run(&cfg), run(&small_cfg()));
    assert_ne!(decayed, plain);
    // Decay pulls the weights toward 0: their total size is smaller.
    let size = |p: &[f32]| p.iter().map(|x| f64::from(x * x)).sum::<f64>();
    assert!(
        size(&decayed) < size(&plain),
        "{} {}",
        size(&decayed),
        size(&plain)
    );
    // The resumed learner is built without decay; the checkpoint's config brings it back.
    resume_is_bit_exact_with(cfg);
}

fn resume_is_bit_exact_with(cfg: HdsacConfig) {
    let bufs = toy_buffers(300, 2, true);
    let mut straight = Hdsac::new(D, cfg.clone());
    let mut straight_metrics = Vec::new();
    train_offline(&mut straight, &bufs, 25, 9, |t, m| {
        straight_metrics.push((t, m.clone()))
    })
    .unwrap();

    let dir = tempfile::tempdir().unwrap();
    let mut first = Hdsac::new(D, cfg.clone());
    // 11 steps: odd, so the resumed run starts on a critic-only step (delay 2).
    train_offline(&mut first, &bufs, 11, 9, |_, _| {}).unwrap();
    save_checkpoint(dir.path(), &first, None, &["toy".into()]).unwrap();
    let mut resumed = Hdsac::new(
        D,
        HdsacConfig {
            seed: 12345,
            weight_decay: 0.0,
            ..cfg
        },
    );
    let manifest = load_checkpoint(dir.path(), &mut resumed, None).unwrap();
    assert_eq!(manifest.provenance, vec!["toy".to_owned()]);
    assert_eq!(resumed.steps(), 11);
    let mut resumed_metrics = Vec::new();
    train_offline(&mut resumed, &bufs, 14, 9, |t, m| {
        resumed_metrics.push((t, m.clone()))
    })
    .unwrap();
    assert_eq!(params(&resumed), params(&straight));
    assert_eq!(resumed_metrics, straight_metrics[11..].to_vec());
    assert_eq!(resumed.sigma_bar(), straight.sigma_bar());
    assert_eq!(resumed.sigma_bar_novice(), straight.sigma_bar_novice());
    assert_eq!(resumed.alpha(), straight.alpha());
}

#[test]
fn twin_critics_on_two_threads_match_one_thread_bit_for_bit() {
    let bufs = toy_buffers(300, 4, true);
    let cfg = HdsacConfig {
        bc_weight: 5.0,
        ..small_cfg()
    };
    let mut runs = Vec::new();
    for parallel in [false, true] {
        let mut a = Hdsac::new(D, cfg.clone());
        a.set_parallel(parallel);
        let mut metrics = Vec::new();
        train_offline(&mut a, &bufs, 13, 5, |t, m| metrics.push((t, m.clone()))).unwrap();
        runs.push((params(&a), metrics, a.sigma_bar(), a.alpha()));
    }
    let (serial, parallel) = (&runs[0], &runs[1]);
    // The runs moved the networks (so equality below is not two untouched copies).
    assert_ne!(serial.0, params(&Hdsac::new(D, cfg)));
    assert!(
        serial
            .1
            .iter()
            .all(|(_, m)| m.td_loss.is_some() && m.pv_loss.is_some())
    );
    assert_eq!(parallel.0, serial.0);
    assert_eq!(parallel.1, serial.1);
    assert_eq!(parallel.2, serial.2);
    assert_eq!(parallel.3, serial.3);
}

#[test]
fn load_refuses_other_dims_algorithm_and_architecture() {
    let dir = tempfile::tempdir().unwrap();
    let a = Hdsac::new(D, small_cfg());
    save_checkpoint(dir.path(), &a, None, &[]).unwrap();
    let mut other_dims = Hdsac::new(Dims { obs: 5, action: 2 }, small_cfg());
    let e = load_checkpoint(dir.path(), &mut other_dims, None).unwrap_err();
    assert!(matches!(e, CheckpointError::Dims { .. }), "{e}");
    assert!(e.to_string().contains("obs: 4"), "{e}");
    let mut dsac = Hdsac::new(D, HdsacConfig::dsac());
    assert!(matches!(
        load_checkpoint(dir.path(), &mut dsac, None),
        Err(CheckpointError::Algorithm { .. })
    ));
    let mut wide = Hdsac::new(
        D,
        HdsacConfig {
            hidden: vec![64, 32],
            ..small_cfg()
        },
    );
    assert!(matches!(
        load_checkpoint(dir.path(), &mut wide, None),
        Err(CheckpointError::Architecture { .. })
    ));
    // No temp files are left behind.
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert!(names.iter().all(|n| !n.ends_with(".tmp")), "{names:?}");
}

#[test]
fn checkpoint_weights_are_plain_safetensors_with_candle_names() {
    let dir = tempfile::tempdir().unwrap();
    let a = Hdsac::new(D, small_cfg());
    save_checkpoint(dir.path(), &a, None, &[]).unwrap();
    let bytes = std::fs::read(dir.path().join("weights.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let w = st.tensor("policy.0.weight").unwrap();
    assert_eq!(w.shape(), &[32, 4]);
    assert_eq!(st.tensor("q1.2.weight").unwrap().shape(), &[2, 32]);
    assert_eq!(st.tensor("policy.2.bias").unwrap().shape(), &[4]);
}

/// H-DSAC on data where the human action is a known function of the observation: after a
/// few hundred steps the critic prefers human actions to novice ones on fresh states, and the
/// deterministic policy is closer to the human than a random policy. Measured (800 steps):
/// Q(human) 3.685, Q(novice) 0.415, policy mse 0.030 vs random 0.987.
#[test]
fn learns_to_prefer_human_actions() {
    let bufs = toy_buffers(2000, 4, true);
    let cfg = HdsacConfig {
        hidden: vec![64, 64],
        batch: BatchSplit {
            human: 64,
            novice: 64,
        },
        // Proxy values alone (the numbers above were measured so), on the 4 raw features.
        bc_weight: 0.0,
        obs_pool_tail: 0,
        obs_pool_width: 1,
        ..HdsacConfig::default()
    };
    let mut a = Hdsac::new(D, cfg);
    let mut last = None;
    train_offline(&mut a, &bufs, 800, 5, |_, m| last = Some(m.clone())).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let n = 256;
    let obs: Vec<f32> = (0..n * 4).map(|_| rng.random_range(-1.0..1.0)).collect();
    let ah: Vec<f32> = obs.chunks(4).flat_map(expert).collect();
    let an: Vec<f32> = (0..n * 2).map(|_| rng.random_range(-1.0..1.0)).collect();
    let qh: f32 = a.q_mean(0, &obs, &ah, n).iter().sum::<f32>() / n as f32;
    let qn: f32 = a.q_mean(0, &obs, &an, n).iter().sum::<f32>() / n as f32;
    let mut mse_pi = 0.0;
    let mut mse_rand = 0.0;
    for r in 0..n {
        let act = a.act(&obs[r * 4..(r + 1) * 4], true);
        for j in 0..2 {
            mse_pi += (act[j] - ah[r * 2 + j]).powi(2);
            mse_rand += (an[r * 2 + j] - ah[r * 2 + j]).powi(2);
        }
    }
    let last = last.unwrap();
    eprintln!(
        "toy: Q(human) {qh:.3}, Q(novice) {qn:.3}, policy mse {:.4}, random mse {:.4}, last {last:?}",
        mse_pi / n as f32,
        mse_rand / n as f32
    );
    assert!(qh > qn + 1.0, "Q(human) {qh} vs Q(novice) {qn}");
    assert!(mse_pi < 0.25 * mse_rand, "{mse_pi} vs {mse_rand}");
}

/// The optional BC term (pvp4real's) pulls the deterministic policy to the human's actions
/// faster than the proxy values alone, and is reported only when it is on.
#[test]
fn bc_weight_pulls_the_policy_toward_the_human() {
    let bufs = toy_buffers(1000, 6, true);
    let mse_after = |bc_weight: f32| {
        let mut a = Hdsac::new(
            D,
            HdsacConfig {
                bc_weight,
                ..small_cfg()
            },
        );
        let mut bc = Vec::new();
        train_offline(&mut a, &bufs, 300, 3, |_, m| bc.push(m.bc_loss)).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let mut mse = 0.0;
        for _ in 0..200 {
            let obs: Vec<f32> = (0..4).map(|_| rng.random_range(-1.0..1.0)).collect();
            let act = a.act(&obs, true);
            let ah = expert(&obs);
            mse += (act[0] - ah[0]).powi(2) + (act[1] - ah[1]).powi(2);
        }
        (mse / 200.0, bc)
    };
    let (without, bc0) = mse_after(0.0);
    let (with, bc1) = mse_after(5.0);
    assert!(bc0.iter().all(Option::is_none));
    let logged: Vec<f32> = bc1.iter().flatten().copied().collect();
    assert!(!logged.is_empty(), "policy steps log the BC loss");
    assert!(logged.last().unwrap() < logged.first().unwrap());
    assert!(with < 0.5 * without, "with BC {with}, without {without}");
}

#[test]
fn the_observation_map_is_fitted_once_from_the_first_data() {
    let bufs = toy_buffers(300, 5, true);
    let mut a = Hdsac::new(D, small_cfg());
    assert!(a.obs_norm().is_none(), "nothing fitted before training");
    train_offline(&mut a, &bufs, 1, 0, |_, _| {}).unwrap();
    // Independently: per-column mean and population deviation of every stored observation.
    let rows: Vec<Vec<f32>> = [&bufs.human, &bufs.novice]
        .iter()
        .flat_map(|b| (0..b.len()).map(|i| b.row(i).unwrap().obs.to_vec()))
        .collect();
    assert_eq!(rows.len(), 300);
    let norm = a.obs_norm().unwrap().clone();
    for c in 0..4 {
        let mean = rows.iter().map(|r| f64::from(r[c])).sum::<f64>() / 300.0;
        let var = rows
            .iter()
            .map(|r| (f64::from(r[c]) - mean).powi(2))
            .sum::<f64>()
            / 300.0;
        assert!((f64::from(norm.shift[c]) - mean).abs() < 1e-5, "column {c}");
        // uniform(-1, 1): deviation ~0.577, well above the floor
        assert!(
            (f64::from(norm.scale[c]) - 1.0 / var.sqrt()).abs() < 1e-4,
            "column {c}"
        );
    }
    // Later data does not move it: it is part of the function the critics have learned.
    let other = toy_buffers(300, 6, true);
    train_offline(&mut a, &other, 3, 0, |_, _| {}).unwrap();
    assert_eq!(a.obs_norm(), Some(&norm));
    // And it can be switched off.
    let mut raw = Hdsac::new(
        D,
        HdsacConfig {
            normalize_obs: false,
            ..small_cfg()
        },
    );
    train_offline(&mut raw, &bufs, 1, 0, |_, _| {}).unwrap();
    assert!(raw.obs_norm().is_none());
    assert!(
        !raw.state()
            .tensors
            .iter()
            .any(|t| t.name.starts_with("policy.obs_"))
    );
}

#[test]
fn the_observation_map_travels_with_the_policy_tensors() {
    let bufs = toy_buffers(300, 7, true);
    let mut a = Hdsac::new(D, small_cfg());
    train_offline(&mut a, &bufs, 20, 0, |_, _| {}).unwrap();
    let state = a.state();
    let shift = state
        .tensors
        .iter()
        .find(|t| t.name == "policy.obs_shift")
        .unwrap();
    assert_eq!(shift.data, a.obs_norm().unwrap().shift);
    // A fresh algorithm (an actor) loading the state acts exactly as the learner.
    let mut actor = Hdsac::new(D, small_cfg());
    actor.load_state(&state).unwrap();
    let obs = [0.3, -0.7, 0.9, 0.1];
    assert_eq!(actor.act(&obs, true), a.act(&obs, true));
    // Without the map the same weights act otherwise (the map is not the identity here).
    let mut stripped = state.clone();
    stripped
        .tensors
        .retain(|t| !t.name.starts_with("policy.obs_"));
    let mut old = Hdsac::new(D, small_cfg());
    old.load_state(&stripped).unwrap();
    assert!(
        old.obs_norm().is_none(),
        "a checkpoint without a map takes raw inputs"
    );
    let (x, y) = (old.act(&obs, true), a.act(&obs, true));
    assert!(
        (x[0] - y[0]).abs() + (x[1] - y[1]).abs() > 1e-4,
        "{x:?} {y:?}"
    );
    // Only one of the pair is a broken checkpoint.
    let mut half = state;
    half.tensors.retain(|t| t.name != "policy.obs_scale");
    assert!(matches!(
        Hdsac::new(D, small_cfg()).load_state(&half),
        Err(CheckpointError::MissingTensor(n)) if n == "policy.obs_scale"
    ));
}

#[test]
fn shared_tail_columns_get_one_mean_and_deviation() {
    let bufs = toy_buffers(300, 5, true);
    let mut a = Hdsac::new(
        D,
        HdsacConfig {
            obs_shared_tail: 2,
            ..small_cfg()
        },
    );
    train_offline(&mut a, &bufs, 1, 0, |_, _| {}).unwrap();
    // Independently: columns 2 and 3 as one column of 600 values.
    let values: Vec<f64> = [&bufs.human, &bufs.novice]
        .iter()
        .flat_map(|b| (0..b.len()).map(|i| b.row(i).unwrap().obs.to_vec()))
        .flat_map(|r| [f64::from(r[2]), f64::from(r[3])])
        .collect();
    assert_eq!(values.len(), 600);
    let mean = values.iter().sum::<f64>() / 600.0;
    let dev = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 600.0).sqrt();
    let norm = a.obs_norm().unwrap();
    for c in 2..4 {
        assert!((f64::from(norm.shift[c]) - mean).abs() < 1e-5, "{norm:?}");
        assert!(
            (f64::from(norm.scale[c]) - 1.0 / dev).abs() < 1e-4,
            "{norm:?}"
        );
    }
    // The leading columns keep their own.
    let mut own = Hdsac::new(D, small_cfg());
    train_offline(&mut own, &bufs, 1, 0, |_, _| {}).unwrap();
    let plain = own.obs_norm().unwrap();
    assert_eq!(norm.shift[..2], plain.shift[..2]);
    assert_eq!(norm.scale[..2], plain.scale[..2]);
    assert_ne!(norm.shift[2..], plain.shift[2..]);
}

#[test]
fn obs_noise_perturbs_observations_by_their_fitted_deviation() {
    let bufs = toy_buffers(300, 5, true);
    let cfg = HdsacConfig {
        obs_noise: 0.3,
        ..small_cfg()
    };
    let mut a = Hdsac::new(D, cfg.clone());
    train_offline(&mut a, &bufs, 1, 0, |_, _| {}).unwrap();
    let scale = a.obs_norm().unwrap().scale.clone();
    let batch = batch_of(
        &bufs,
        BatchSplit {
            human: 150,
            novice: 150,
        },
        3,
    );
    let noisy = a.with_obs_noise(&batch);
    assert_eq!(
        noisy.next_obs, batch.next_obs,
        "next observations stay clean"
    );
    assert_eq!(noisy.action_human, batch.action_human);
    // Per column, the noise in deviations of that column: mean ~0, deviation ~0.3 (300 draws:
    // the bounds are ~3.5 standard errors, 0.06 against 0.3/sqrt(300) = 0.017 for the mean and
    // 15% against 1/sqrt(600) = 4.1% for the deviation; the draws are seeded).
    for c in 0..4 {
        let z: Vec<f64> = noisy
            .obs
            .chunks_exact(4)
            .zip(batch.obs.chunks_exact(4))
            .map(|(n, o)| f64::from((n[c] - o[c]) * scale[c]))
            .collect();
        let mean = z.iter().sum::<f64>() / z.len() as f64;
        let dev = (z.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / z.len() as f64).sqrt();
        assert!(mean.abs() < 0.06, "column {c}: mean {mean}");
        assert!((dev - 0.3).abs() < 0.045, "column {c}: deviation {dev}");
    }
    // Training with it differs from training without, and repeats exactly from a seed.
    let run = |cfg: &HdsacConfig| {
        let mut a = Hdsac::new(D, cfg.clone());
        train_offline(&mut a, &bufs, 5, 0, |_, _| {}).unwrap();
        params(&a)
    };
    assert_eq!(run(&cfg), run(&cfg));
    assert_ne!(run(&cfg), run(&small_cfg()));
}

/// `bufs` with observation columns 2 and 3 replaced by their minimum, computed here by hand.
fn min_pooled_by_hand(bufs: &ReplayBuffers) -> ReplayBuffers {
    let pooled = Dims { obs: 3, action: 2 };
    let mut out = ReplayBuffers::new(pooled, bufs.human.len(), bufs.novice.len());
    for b in [&bufs.human, &bufs.novice] {
        for i in 0..b.len() {
            let t = b.row(i).unwrap();
            let pool = |o: &[f32]| [o[0], o[1], if o[2] < o[3] { o[2] } else { o[3] }];
            let (obs, next) = (pool(t.obs), pool(t.next_obs));
            out.push(&TransitionRef {
                obs: &obs,
                next_obs: &next,
                ..t
            })
            .unwrap();
        }
    }
    out
}

#[test]
fn pooled_lidar_tail_trains_as_the_network_on_pooled_inputs_would() {
    let bufs = toy_buffers(300, 5, true);
    let cfg = HdsacConfig {
        obs_pool_tail: 2,
        obs_pool_width: 2,
        ..small_cfg()
    };
    let mut pooled = Hdsac::new(D, cfg.clone());
    assert_eq!(pooled.dims(), D, "the data keeps its raw observations");
    // The same networks (same sizes, same seed) given the minimum of columns 2 and 3 by hand.
    let by_hand_bufs = min_pooled_by_hand(&bufs);
    let mut by_hand = Hdsac::new(Dims { obs: 3, action: 2 }, small_cfg());
    train_offline(&mut pooled, &bufs, 5, 0, |_, _| {}).unwrap();
    train_offline(&mut by_hand, &by_hand_bufs, 5, 0, |_, _| {}).unwrap();
    assert_eq!(params(&pooled), params(&by_hand));
    let obs = [0.3, -0.2, 0.9, 0.1];
    assert_eq!(pooled.act(&obs, true), by_hand.act(&[0.3, -0.2, 0.1], true));
    assert_eq!(
        pooled.q_values(&obs, &[0.5, -0.5], 1),
        by_hand.q_values(&[0.3, -0.2, 0.1], &[0.5, -0.5], 1)
    );
    // And differs from the network on all four columns.
    let mut plain = Hdsac::new(D, small_cfg());
    train_offline(&mut plain, &bufs, 5, 0, |_, _| {}).unwrap();
    assert_ne!(pooled.act(&obs, true), plain.act(&obs, true));
    // A checkpoint of a pooled network loads only into a pooled one.
    let state = pooled.state();
    let mut again = Hdsac::new(D, cfg);
    again.load_state(&state).unwrap();
    assert_eq!(again.act(&obs, true), pooled.act(&obs, true));
    assert!(matches!(
        Hdsac::new(D, small_cfg()).load_state(&state),
        Err(CheckpointError::Architecture { .. })
    ));
    // Nor into another pool of the same width (3 columns in sectors of 2: 1 + 2 inputs too).
    let other_pool = HdsacConfig {
        obs_pool_tail: 3,
        obs_pool_width: 2,
        ..small_cfg()
    };
    assert!(matches!(
        Hdsac::new(D, other_pool).load_state(&state),
        Err(CheckpointError::Architecture { .. })
    ));
}

/// The takeover cost is the TD reward `-takeover_cost` on the rows that led into a takeover and
/// nothing else: training on them equals, bit for bit, H-DSAC told to add an environment
/// reward that is `-takeover_cost` on exactly those rows and 0 elsewhere.
#[test]
fn takeover_cost_is_a_negative_td_reward_on_the_rows_that_led_into_a_takeover() {
    let bufs = toy_buffers(200, 6, true);
    let cfg = small_cfg();
    let mut marked = batch_of(&bufs, cfg.batch, 8);
    for r in (0..marked.len).filter(|r| r % 3 == 0 && marked.from_human[*r] == 0.0) {
        marked.precedes_takeover[r] = 1.0;
    }
    assert!(marked.precedes_takeover.contains(&1.0));
    let cost = 2.0;
    let mut with_cost = Hdsac::new(
        D,
        HdsacConfig {
            takeover_cost: cost,
            ..cfg.clone()
        },
    );
    let mut as_reward = Hdsac::new(
        D,
        HdsacConfig {
            use_reward: true,
            ..cfg.clone()
        },
    );
    let mut rewarded = marked.clone();
    for r in 0..rewarded.len {
        rewarded.reward[r] = -cost * marked.precedes_takeover[r];
    }
    let mut without = Hdsac::new(D, cfg);
    for _ in 0..4 {
        with_cost.update(&marked);
        as_reward.update(&rewarded);
        without.update(&marked);
    }
    assert_eq!(params(&with_cost), params(&as_reward));
    assert_ne!(params(&with_cost), params(&without));
    // The cost lowers the critics' values of the marked rows' actions relative to the others.
    let q = |a: &mut Hdsac| a.q_mean(0, &marked.obs, &marked.action_behavior, marked.len);
    let (qc, q0) = (q(&mut with_cost), q(&mut without));
    let drop = |flag: f32| {
        let rows: Vec<usize> = (0..marked.len)
            .filter(|&r| marked.precedes_takeover[r] == flag && marked.from_human[r] == 0.0)
            .collect();
        rows.iter().map(|&r| q0[r] - qc[r]).sum::<f32>() / rows.len() as f32
    };
    assert!(drop(1.0) > drop(0.0), "{} vs {}", drop(1.0), drop(0.0));
}

/// `pv_first_takeover_step` applies the proxy-value terms on every human row of a takeover,
/// its first step included: the same training, bit for bit, as the reference's mask on a batch
/// whose `intervention` column holds those rows.
#[test]
fn pv_on_the_first_takeover_step_widens_the_proxy_value_mask_to_it() {
    let bufs = toy_buffers(200, 7, true);
    let cfg = small_cfg();
    let mut batch = batch_of(&bufs, cfg.batch, 9);
    // Half the human rows start their takeover (toy_buffers has none).
    let mut starts = 0;
    for r in (0..batch.len).filter(|&r| batch.takeover[r] == 1.0 && r % 2 == 0) {
        batch.takeover_start[r] = 1.0;
        batch.intervention[r] = 0.0;
        starts += 1;
    }
    assert!(starts > 0);
    let mut widened = batch.clone();
    for r in 0..widened.len {
        widened.intervention[r] = widened.takeover[r];
    }
    assert_ne!(widened.intervention, batch.intervention);
    let mut first_step = Hdsac::new(
        D,
        HdsacConfig {
            pv_first_takeover_step: true,
            ..cfg.clone()
        },
    );
    let mut reference_on_widened = Hdsac::new(D, cfg.clone());
    let mut reference = Hdsac::new(D, cfg);
    for _ in 0..4 {
        first_step.update(&batch);
        reference_on_widened.update(&widened);
        reference.update(&batch);
    }
    assert_eq!(params(&first_step), params(&reference_on_widened));
    assert_ne!(params(&first_step), params(&reference));
}

/// Batch-mean std (`softplus` of the raw output) of each critic at the rows `(obs, act)`,
/// computed here on copies of the critics (raw observations: no map, no pooling).
fn mean_std_by_hand(a: &Hdsac, b: &Batch, act: &[f32]) -> [f64; 2] {
    let (od, ad) = (D.obs, D.action);
    let input: Vec<f32> = (0..b.len)
        .flat_map(|r| {
            b.obs[r * od..(r + 1) * od]
                .iter()
                .chain(&act[r * ad..(r + 1) * ad])
                .copied()
        })
        .collect();
    let mut out = [0.0; 2];
    for (k, o) in out.iter_mut().enumerate() {
        let mut q = a.critics()[k].clone();
        let y = q.forward(&input, b.len);
        *o = (0..b.len)
            .map(|r| f64::from(softplus(y[2 * r + 1])))
            .sum::<f64>()
            / b.len as f64;
    }
    out
}

/// `pv_novice_own_sigma_bar`: each critic keeps a second running deviation, the EMA (rate
/// tau, initialised by the first batch) of its batch-mean std at `(s, a_n)`, apart from the
/// behaviour rows' one; it is kept with the switch off too, and only the switch makes the
/// novice proxy-value term use it.
#[test]
fn the_novice_proxy_value_term_keeps_its_own_running_deviation() {
    let bufs = toy_buffers(200, 3, true);
    let cfg = HdsacConfig {
        pv_novice_own_sigma_bar: true,
        ..raw_cfg()
    };
    let (b1, b2) = (batch_of(&bufs, cfg.batch, 1), batch_of(&bufs, cfg.batch, 2));
    assert!(b1.intervention.contains(&1.0) && b2.intervention.contains(&1.0));
    let mut a = Hdsac::new(D, cfg.clone());
    assert_eq!(a.sigma_bar_novice(), None);
    let (n1, s1) = (
        mean_std_by_hand(&a, &b1, &b1.action_novice),
        mean_std_by_hand(&a, &b1, &b1.action_behavior),
    );
    a.update(&b1);
    let (n2, s2) = (
        mean_std_by_hand(&a, &b2, &b2.action_novice),
        mean_std_by_hand(&a, &b2, &b2.action_behavior),
    );
    let after_1 = a.sigma_bar_novice().unwrap();
    a.update(&b2);
    let after_2 = a.sigma_bar_novice().unwrap();
    let tau = f64::from(cfg.tau);
    for k in 0..2 {
        // First batch: the batch mean itself; then (1 - tau) * old + tau * new.
        assert!(
            (f64::from(after_1[k]) - n1[k]).abs() < 1e-6,
            "{after_1:?} {n1:?}"
        );
        let ema = (1.0 - tau) * n1[k] + tau * n2[k];
        assert!(
            (f64::from(after_2[k]) - ema).abs() < 1e-6,
            "{after_2:?} {ema}"
        );
        let behaviour = (1.0 - tau) * s1[k] + tau * s2[k];
        assert!((f64::from(a.sigma_bar()[k]) - behaviour).abs() < 1e-6);
        // The novice actions differ from the behaviour ones on the human rows.
        assert!(
            (after_2[k] - a.sigma_bar()[k]).abs() > 1e-4,
            "novice {after_2:?} behaviour {:?}",
            a.sigma_bar()
        );
    }
    // Off, the same deviation is kept, but the novice term takes the behaviour one.
    let mut off = Hdsac::new(D, raw_cfg());
    off.update(&b1);
    assert_eq!(off.sigma_bar_novice(), Some(after_1));
    off.update(&b2);
    assert_ne!(params(&off), params(&a));
    // Without the proxy-value terms there are no novice rows.
    let mut dsac = Hdsac::new(D, HdsacConfig::dsac());
    dsac.update(&b1);
    assert_eq!(dsac.sigma_bar_novice(), None);
}

/// Raw observations, no pooling, no BC: the configuration the hand computations here assume.
fn raw_cfg() -> HdsacConfig {
    HdsacConfig {
        normalize_obs: false,
        ..small_cfg()
    }
}

#[test]
fn resume_is_bit_exact_with_the_paper_preset() {
    resume_is_bit_exact_with(HdsacConfig {
        hidden: vec![32, 32],
        batch: BatchSplit {
            human: 16,
            novice: 16,
        },
        ..HdsacConfig::paper()
    });
}

/// A checkpoint written before the novice deviation existed has no such scalars: it loads,
/// and the next batch initialises the deviation (as the first batch of a fresh run does).
#[test]
fn checkpoints_without_the_novice_deviation_load_and_initialise_it() {
    let bufs = toy_buffers(200, 3, true);
    let cfg = HdsacConfig {
        pv_novice_own_sigma_bar: true,
        ..raw_cfg()
    };
    let mut a = Hdsac::new(D, cfg.clone());
    train_offline(&mut a, &bufs, 3, 1, |_, _| {}).unwrap();
    let mut old = a.state();
    let scalars = old.scalars.as_object_mut().unwrap();
    assert!(scalars.remove("sigma_bar_novice").is_some());
    assert!(scalars.remove("sigma_bar_novice_init").is_some());
    let mut b = Hdsac::new(D, cfg.clone());
    b.load_state(&old).unwrap();
    assert_eq!(b.sigma_bar_novice(), None);
    assert_eq!(b.sigma_bar(), a.sigma_bar());
    let batch = batch_of(&bufs, cfg.batch, 5);
    let want = mean_std_by_hand(&b, &batch, &batch.action_novice);
    b.update(&batch);
    let got = b.sigma_bar_novice().unwrap();
    for k in 0..2 {
        assert!(
            (f64::from(got[k]) - want[k]).abs() < 1e-6,
            "{got:?} {want:?}"
        );
    }
}
