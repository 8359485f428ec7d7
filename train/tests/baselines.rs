//! Baselines: exact resume for each, and learning sanity where it is cheap and robust.

// Helpers outside #[test] fns are test code too.
#![allow(clippy::unwrap_used)]

use hdsac_dataset::{BatchSplit, Dims, ReplayBuffers, TransitionRef};
use hdsac_train::algo::Algorithm;
use hdsac_train::checkpoint::{load_checkpoint, save_checkpoint};
use hdsac_train::{
    Bc, BcConfig, BcLoss, Hdsac, HdsacConfig, Pvp, PvpConfig, Sac, SacConfig, train_offline,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

mod common;
use common::toy_row;

const D: Dims = Dims { obs: 4, action: 2 };
const SPLIT: BatchSplit = BatchSplit {
    human: 16,
    novice: 16,
};

fn expert(obs: &[f32]) -> [f32; 2] {
    [
        (obs[0] - obs[1]).tanh() * 0.8,
        (obs[2] + 0.5 * obs[3]).tanh() * 0.8,
    ]
}

fn toy(rows: usize, seed: u64) -> ReplayBuffers {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut b = ReplayBuffers::new(D, rows, rows);
    for i in 0..rows {
        let obs: Vec<f32> = (0..4).map(|_| rng.random_range(-1.0..1.0)).collect();
        let next: Vec<f32> = (0..4).map(|_| rng.random_range(-1.0..1.0)).collect();
        let an = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
        let ah = expert(&obs);
        let human = i % 2 == 0;
        b.push(&TransitionRef {
            takeover_start: i % 10 == 0,
            reward: -(an[0] - ah[0]).abs(),
            terminated: i % 50 == 49,
            ..toy_row(&obs, &next, &an, &ah, human)
        })
        .unwrap();
    }
    b
}

fn flat(a: &dyn Algorithm) -> Vec<f32> {
    a.state().tensors.into_iter().flat_map(|t| t.data).collect()
}

fn check_resume(make: &dyn Fn(u64) -> Box<dyn Algorithm>) {
    let bufs = toy(300, 1);
    let mut straight = make(0);
    train_offline(straight.as_mut(), &bufs, 9, 4, |_, _| {}).unwrap();
    let mut first = make(0);
    train_offline(first.as_mut(), &bufs, 5, 4, |_, _| {}).unwrap();
    let dir = tempfile::tempdir().unwrap();
    save_checkpoint(dir.path(), first.as_ref(), None, &[]).unwrap();
    let mut resumed = make(99);
    load_checkpoint(dir.path(), resumed.as_mut(), None).unwrap();
    train_offline(resumed.as_mut(), &bufs, 4, 4, |_, _| {}).unwrap();
    assert_eq!(
        flat(resumed.as_ref()),
        flat(straight.as_ref()),
        "{}",
        straight.name()
    );
}

#[test]
fn every_algorithm_resumes_bit_exactly() {
    let h = vec![16, 16];
    check_resume(&|seed| {
        Box::new(Hdsac::new(
            D,
            HdsacConfig {
                hidden: h.clone(),
                batch: SPLIT,
                seed,
                ..HdsacConfig::dsac()
            },
        ))
    });
    check_resume(&|seed| {
        Box::new(Sac::new(
            D,
            SacConfig {
                hidden: h.clone(),
                batch: SPLIT,
                seed,
                ..SacConfig::default()
            },
        ))
    });
    check_resume(&|seed| {
        Box::new(Sac::new(
            D,
            SacConfig {
                hidden: h.clone(),
                batch: SPLIT,
                seed,
                ..SacConfig::cql()
            },
        ))
    });
    check_resume(&|seed| {
        Box::new(Pvp::new(
            D,
            PvpConfig {
                hidden: h.clone(),
                batch: SPLIT,
                seed,
                ..PvpConfig::default()
            },
        ))
    });
    for cfg in [BcConfig::default(), BcConfig::hg_dagger(), BcConfig::iwr()] {
        check_resume(&|seed| {
            Box::new(Bc::new(
                D,
                BcConfig {
                    hidden: h.clone(),
                    batch: SPLIT,
                    seed,
                    loss: BcLoss::Nll,
                    ..cfg.clone()
                },
            ))
        });
    }
}

fn policy_mse(a: &mut dyn Algorithm) -> f32 {
    let mut rng = ChaCha8Rng::seed_from_u64(123);
    let mut e = 0.0;
    for _ in 0..200 {
        let obs: Vec<f32> = (0..4).map(|_| rng.random_range(-1.0..1.0)).collect();
        let act = a.act(&obs, true);
        let h = expert(&obs);
        e += (act[0] - h[0]).powi(2) + (act[1] - h[1]).powi(2);
    }
    e / 200.0
}

/// HG-DAgger (imitating human rows only) and PVP both approach the human policy on the toy
/// problem; the untrained policies are the reference.
#[test]
fn imitation_and_pvp_learn_the_human_policy() {
    let bufs = toy(2000, 2);
    let split = BatchSplit {
        human: 64,
        novice: 64,
    };
    let mut bc = Bc::new(
        D,
        BcConfig {
            hidden: vec![64, 64],
            batch: split,
            lr: 1e-3,
            ..BcConfig::hg_dagger()
        },
    );
    let before = policy_mse(&mut bc);
    train_offline(&mut bc, &bufs, 500, 1, |_, _| {}).unwrap();
    let after = policy_mse(&mut bc);
    eprintln!("hg_dagger mse {before:.4} -> {after:.4}");
    assert!(after < 0.1 * before, "{before} -> {after}");

    let mut pvp = Pvp::new(
        D,
        PvpConfig {
            hidden: vec![64, 64],
            batch: split,
            lr: 1e-3,
            ..PvpConfig::default()
        },
    );
    let before = policy_mse(&mut pvp);
    let mut last = None;
    train_offline(&mut pvp, &bufs, 800, 1, |_, m| last = Some(m.clone())).unwrap();
    let after = policy_mse(&mut pvp);
    let last = last.unwrap();
    eprintln!("pvp mse {before:.4} -> {after:.4}, last {last:?}");
    assert!(last.q_human.unwrap() > last.q_novice.unwrap() + 0.5);
    assert!(after < 0.5 * before, "{before} -> {after}");
}
