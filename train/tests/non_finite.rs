//! Training that meets a non-finite loss stops with an error naming the step and the term.

// Helpers outside #[test] fns are test code too.
#![allow(clippy::unwrap_used)]

use hdsac_dataset::{BatchSplit, Dims, ReplayBuffers, TransitionRef};
use hdsac_train::{AlgoKind, TrainError, build, train_offline};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

mod common;
use common::toy_row;

const D: Dims = Dims { obs: 4, action: 2 };

/// Rows with interventions on every other one; `reward` and `obs_scale` poison them.
fn buffers(rows: usize, reward: f32, obs_scale: f32) -> ReplayBuffers {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut b = ReplayBuffers::new(D, rows, rows);
    for i in 0..rows {
        let obs: Vec<f32> = (0..4)
            .map(|_| rng.random_range(-1.0f32..1.0) * obs_scale)
            .collect();
        let next: Vec<f32> = (0..4)
            .map(|_| rng.random_range(-1.0f32..1.0) * obs_scale)
            .collect();
        let an = [rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)];
        let ah = [0.5, -0.5];
        let human = i % 2 == 0;
        b.push(&TransitionRef {
            reward,
            ..toy_row(&obs, &next, &an, &ah, human)
        })
        .unwrap();
    }
    b
}

fn small(kind: AlgoKind) -> serde_json::Value {
    let mut cfg = kind.default_config();
    cfg["hidden"] = serde_json::json!([16, 16]);
    cfg["batch"] = serde_json::to_value(BatchSplit {
        human: 8,
        novice: 8,
    })
    .unwrap();
    if kind == AlgoKind::Hdsac {
        cfg["obs_pool_tail"] = serde_json::json!(0);
        cfg["normalize_obs"] = serde_json::json!(false);
    }
    cfg
}

#[test]
fn a_non_finite_loss_stops_training_at_that_step_naming_the_term() {
    let good = buffers(64, 0.5, 1.0);
    // Rewards of inf (the algorithms that learn from the reward) and observations near f32's
    // limit (every algorithm) make the next step's losses non-finite.
    let cases = [
        (AlgoKind::Dsac, buffers(64, f32::INFINITY, 1.0)),
        (AlgoKind::Sac, buffers(64, f32::INFINITY, 1.0)),
        (AlgoKind::Cql, buffers(64, f32::INFINITY, 1.0)),
        (AlgoKind::Pvp, buffers(64, 0.5, 1e30)),
        (AlgoKind::Bc, buffers(64, 0.5, f32::MAX)),
        (AlgoKind::Hdsac, buffers(64, 0.5, f32::MAX)),
    ];
    for (kind, poisoned) in cases {
        let mut algo = build(kind, D, &small(kind)).unwrap();
        let mut seen = Vec::new();
        train_offline(algo.as_mut(), &good, 3, 1, |t, _| seen.push(t)).unwrap();
        let err = train_offline(algo.as_mut(), &poisoned, 5, 1, |t, _| seen.push(t)).unwrap_err();
        let TrainError::NonFinite { step, terms } = &err else {
            panic!("{kind}: {err}");
        };
        assert_eq!(*step, 3, "{kind}: {err}");
        assert!(!terms.is_empty() && terms.iter().all(|(_, v)| !v.is_finite()));
        // The bad step's metrics never reach the caller's log.
        assert_eq!(seen, [0, 1, 2], "{kind}");
        let msg = err.to_string();
        assert!(
            msg.starts_with("training stopped at step 3: ") && msg.contains(terms[0].0),
            "{kind}: {msg}"
        );
    }
}

#[test]
fn reward_terms_are_named_first() {
    let mut algo = build(AlgoKind::Dsac, D, &small(AlgoKind::Dsac)).unwrap();
    let err = train_offline(
        algo.as_mut(),
        &buffers(64, f32::INFINITY, 1.0),
        2,
        0,
        |_, _| {},
    )
    .unwrap_err();
    let TrainError::NonFinite { step: 0, terms } = &err else {
        panic!("{err}");
    };
    assert_eq!(terms[0].0, "td_loss", "{err}");
    assert!(terms.iter().any(|(n, _)| *n == "critic_loss"), "{err}");
}

/// A critic that has diverged to NaN (here: infinite observations) makes sigma_bar, and so the
/// target clip's bound, NaN; the step must report the non-finite loss, not panic in the clip.
#[test]
fn a_nan_critic_is_an_error_not_a_panic() {
    let mut algo = build(AlgoKind::Hdsac, D, &small(AlgoKind::Hdsac)).unwrap();
    let err = train_offline(
        algo.as_mut(),
        &buffers(64, 0.5, f32::INFINITY),
        3,
        0,
        |_, _| {},
    )
    .unwrap_err();
    assert!(
        matches!(err, TrainError::NonFinite { step: 0, .. }),
        "{err}"
    );
}
