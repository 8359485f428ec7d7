//! PPO's minibatch loss, its gradient and GAE against the float64 reference of
//! `fixtures/ppo_reference.py` (written from the papers; gradients by finite differences).

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used)]

use hdsac_train::dist::TanhGaussian;
use hdsac_train::ppo::{PpoLossParams, gae, ppo_loss};

fn fixture() -> serde_json::Value {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/ppo_reference.json"
    ))
    .unwrap();
    serde_json::from_str(&text).unwrap()
}

fn floats(v: &serde_json::Value) -> Vec<f32> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap() as f32)
        .collect()
}

fn bools(v: &serde_json::Value) -> Vec<bool> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_bool().unwrap())
        .collect()
}

fn f(v: &serde_json::Value) -> f32 {
    v.as_f64().unwrap() as f32
}

fn assert_close(what: &str, got: &[f32], want: &[f32]) {
    assert_eq!(got.len(), want.len(), "{what}");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        // f32 against float64 (finite differences good to ~1e-9).
        let tol = 2e-5 + 2e-5 * w.abs();
        assert!((g - w).abs() <= tol, "{what}[{i}]: {g} vs {w}");
    }
}

#[test]
fn the_clipped_surrogate_value_and_entropy_terms_and_their_gradient_match_float64() {
    let fx = fixture();
    let l = &fx["loss"];
    let p = &l["params"];
    let rows = l["rows"].as_u64().unwrap() as usize;
    let ad = l["action_dim"].as_u64().unwrap() as usize;
    let head = TanhGaussian {
        act_dim: ad,
        log_std_min: f(&p["log_std_min"]),
        log_std_max: f(&p["log_std_max"]),
    };
    let params = PpoLossParams {
        clip_range: f(&p["clip_range"]),
        value_coef: f(&p["value_coef"]),
        entropy_coef: f(&p["entropy_coef"]),
    };
    let mut d_out = vec![0.0; rows * 2 * ad];
    let mut d_value = vec![0.0; rows];
    let t = ppo_loss(
        &head,
        params,
        &floats(&l["out"]),
        &floats(&l["pre_tanh"]),
        &floats(&l["old_logp"]),
        &floats(&l["adv"]),
        &floats(&l["value"]),
        &floats(&l["ret"]),
        &mut d_out,
        &mut d_value,
    );
    let e = &l["expected"];
    assert_close(
        "terms",
        &[t.policy, t.value, t.entropy, t.total, t.clip_fraction],
        &[
            f(&e["policy"]),
            f(&e["value"]),
            f(&e["entropy"]),
            f(&e["total"]),
            f(&e["clip_fraction"]),
        ],
    );
    assert!(t.clip_fraction > 0.0 && t.clip_fraction < 1.0, "both cases");
    assert_close("d_out", &d_out, &floats(&e["d_out"]));
    assert_close("d_value", &d_value, &floats(&e["d_value"]));
}

#[test]
fn gae_matches_the_forward_sum_over_each_segment() {
    let fx = fixture();
    let g = &fx["gae"];
    let (adv, ret) = gae(
        &floats(&g["reward"]),
        &floats(&g["value"]),
        &floats(&g["next_value"]),
        &bools(&g["terminated"]),
        &bools(&g["segment_end"]),
        f(&g["gamma"]),
        f(&g["lambda"]),
    );
    assert_close("advantages", &adv, &floats(&g["expected_adv"]));
    assert_close("returns", &ret, &floats(&g["expected_ret"]));
}

/// A one-step bandit: reward `-(a - target)^2`, every step terminal. PPO's rollouts of its own
/// stochastic policy move its mean action to the target, and its steps are epochs x
/// minibatches per rollout.
#[test]
fn ppo_learns_a_bandit_from_rollouts_of_its_own_policy() {
    use hdsac_dataset::{Dims, TransitionColumns, TransitionRow};
    use hdsac_train::{Algorithm, OnPolicy, Ppo, PpoConfig};

    let dims = Dims { obs: 2, action: 1 };
    let obs = [0.5_f32, -0.3];
    let target = 0.5_f32;
    let mut ppo = Ppo::new(
        dims,
        PpoConfig {
            hidden: vec![32, 32],
            lr: 1e-3,
            rollout: 256,
            minibatch: 64,
            epochs: 4,
            ..PpoConfig::default()
        },
    );
    let start = ppo.act(&obs, true)[0];
    for round in 0..40_u64 {
        let mut rows = TransitionColumns::new(dims);
        for k in 0..256_u32 {
            let a = ppo.act(&obs, false);
            rows.push(&TransitionRow {
                episode_id: round * 1000 + u64::from(k),
                step: 0,
                stamp_ns: 0,
                vehicle_id: "v",
                source: "bandit",
                obs: &obs,
                next_obs: &obs,
                action_novice: &a,
                action_human: None,
                action_behavior: &a,
                takeover: false,
                takeover_start: false,
                reward: -(a[0] - target).powi(2),
                cost: 0.0,
                terminated: true,
                truncated: false,
                policy_version: 0,
            });
        }
        let (m, steps) = ppo.learn_rollout(&rows);
        assert_eq!(steps, 4 * 4, "epochs x minibatches");
        assert!(m.policy_loss.unwrap().is_finite());
    }
    let end = ppo.act(&obs, true)[0];
    eprintln!("bandit: mean action {start:.3} -> {end:.3} (target {target})");
    assert!((end - target).abs() < 0.03, "{start} -> {end}");
    assert_eq!(ppo.steps(), 40 * 16);
}
