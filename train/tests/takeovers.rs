//! Each baseline takes a takeover the way its paper does, on constructed batches whose
//! minimiser is known by hand: the learned values or actions are compared with it.
//!
//! - PVP (Peng et al. 2023): critic loss `0.5*(Q(s,a_b) - y)^2 + I*(Q(s,a_h) - B)^2 +
//!   I*(Q(s,a_n) + B)^2`, reward discarded, `y = gamma*(1-d)*min Q'`. On a terminal row
//!   (`y = 0`) with `I = 1` and `a_b = a_h`, `Q(s,a_h)` minimises `0.5 q^2 + (q - B)^2`:
//!   `q = 2B/3`; `Q(s,a_n)` goes to `-B`. Without intervention nothing pushes `Q(s,a_n)`
//!   below the TD target 0.
//! - HG-DAgger (Kelly et al. 2019): imitates the human's rows only, so on one state seen with a
//!   human action and a novice action its policy's mean goes to the human's.
//! - IWR (Mandlekar et al. 2020): regression on every executed action, intervention rows
//!   weighted by rows / intervention rows of the batch: with 1 intervention row (action `h`)
//!   and 3 others (action `n`) of one state, weights 4 and 1, the weighted-MSE minimiser of
//!   the mean action is `(4h + 3n) / 7`; plain BC's (weights 1) is `(h + 3n) / 4`.
//! - SAC on the environment's reward: a terminal row's critic goes to its reward.

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used)]

use hdsac_dataset::{Batch, BatchSplit, Dims};
use hdsac_train::algo::Algorithm;
use hdsac_train::{Bc, BcConfig, Pvp, PvpConfig, Sac, SacConfig};

const D: Dims = Dims { obs: 3, action: 2 };
const STATE: [f32; 3] = [0.3, -0.2, 0.5];
const HUMAN: [f32; 2] = [0.6, -0.2];
const NOVICE: [f32; 2] = [-0.6, 0.4];

/// A batch of `rows` copies of [`STATE`]; `row(i, batch)` sets the rest.
fn batch(rows: usize, row: impl Fn(usize, &mut Batch)) -> Batch {
    let mut b = Batch::new(D, rows);
    for i in 0..rows {
        b.obs[i * 3..i * 3 + 3].copy_from_slice(&STATE);
        b.next_obs[i * 3..i * 3 + 3].copy_from_slice(&STATE);
        b.done[i] = 1.0;
        row(i, &mut b);
    }
    b
}

fn set(v: &mut [f32], i: usize, a: [f32; 2]) {
    v[i * 2..i * 2 + 2].copy_from_slice(&a);
}

/// A takeover row (not its first step): the human acted, the novice proposed `NOVICE`.
fn takeover(i: usize, b: &mut Batch) {
    set(&mut b.action_human, i, HUMAN);
    set(&mut b.action_novice, i, NOVICE);
    set(&mut b.action_behavior, i, HUMAN);
    b.has_human[i] = 1.0;
    b.takeover[i] = 1.0;
    b.intervention[i] = 1.0;
    b.from_human[i] = 1.0;
}

/// A row the novice drove alone.
fn novice(i: usize, b: &mut Batch) {
    set(&mut b.action_novice, i, NOVICE);
    set(&mut b.action_behavior, i, NOVICE);
}

fn train(algo: &mut dyn Algorithm, b: &Batch, steps: usize) {
    for _ in 0..steps {
        algo.update(b);
    }
}

fn q(algo: &mut dyn Algorithm, action: [f32; 2]) -> f32 {
    algo.q_values(&STATE, &action, 1).unwrap()[0]
}

fn mean_action(algo: &mut dyn Algorithm) -> Vec<f32> {
    algo.act(&STATE, true)
}

fn close(got: &[f32], want: &[f32], tol: f32) -> bool {
    got.iter().zip(want).all(|(g, w)| (g - w).abs() <= tol)
}

fn pvp() -> Pvp {
    Pvp::new(
        D,
        PvpConfig {
            hidden: vec![32, 32],
            lr: 1e-3,
            batch: BatchSplit {
                human: 1,
                novice: 1,
            },
            ..PvpConfig::default()
        },
    )
}

#[test]
fn pvp_gives_the_human_action_plus_b_and_the_novice_action_minus_b_at_a_takeover() {
    let b_bound = PvpConfig::default().proxy_bound;
    let mut algo = pvp();
    train(&mut algo, &batch(2, takeover), 3000);
    let (qh, qn) = (q(&mut algo, HUMAN), q(&mut algo, NOVICE));
    eprintln!("pvp at a takeover: Q(s,a_h) {qh:.4} Q(s,a_n) {qn:.4}");
    assert!((qh - 2.0 * b_bound / 3.0).abs() < 0.03, "Q(s,a_h) {qh}");
    assert!((qn + b_bound).abs() < 0.03, "Q(s,a_n) {qn}");

    // The novice driving alone: only the TD term (target 0 on a terminal row), no proxy value.
    let mut alone = pvp();
    train(&mut alone, &batch(2, novice), 3000);
    let qn = q(&mut alone, NOVICE);
    assert!(qn.abs() < 0.03, "Q(s,a_n) without takeover {qn}");
}

fn bc(config: BcConfig) -> Bc {
    Bc::new(
        D,
        BcConfig {
            hidden: vec![32, 32],
            lr: 1e-3,
            batch: BatchSplit {
                human: 2,
                novice: 2,
            },
            ..config
        },
    )
}

#[test]
fn hg_dagger_imitates_the_human_rows_only() {
    // Two rows of one state: the human's action at a takeover, the novice's alone.
    let rows = batch(2, |i, b| if i == 0 { takeover(i, b) } else { novice(i, b) });
    let mut algo = bc(BcConfig::hg_dagger());
    assert!(
        !algo.samples_live(),
        "HG-DAgger's novice drives with its mean"
    );
    train(&mut algo, &rows, 2000);
    let a = mean_action(&mut algo);
    assert!(close(&a, &HUMAN, 0.02), "{a:?}, the human's {HUMAN:?}");
    // BC on the executed actions averages the two.
    let mut plain = bc(BcConfig::default());
    train(&mut plain, &rows, 2000);
    let a = mean_action(&mut plain);
    assert!(close(&a, &[0.0, 0.1], 0.02), "{a:?}");
}

#[test]
fn iwr_weights_the_intervention_rows_by_rows_over_interventions() {
    let rows = batch(4, |i, b| if i == 0 { takeover(i, b) } else { novice(i, b) });
    let weighted = |w_h: f32, w_n: f32| -> Vec<f32> {
        (0..2)
            .map(|k| (w_h * HUMAN[k] + w_n * NOVICE[k]) / (w_h + w_n))
            .collect()
    };
    let mut iwr = bc(BcConfig::iwr());
    train(&mut iwr, &rows, 3000);
    let a = mean_action(&mut iwr);
    let want = weighted(4.0, 3.0);
    assert!(close(&a, &want, 0.02), "iwr {a:?}, want {want:?}");
    let mut plain = bc(BcConfig::default());
    train(&mut plain, &rows, 3000);
    let a = mean_action(&mut plain);
    let want = weighted(1.0, 3.0);
    assert!(close(&a, &want, 0.02), "bc {a:?}, want {want:?}");
}

#[test]
fn sac_learns_the_environments_reward() {
    let mut algo = Sac::new(
        D,
        SacConfig {
            hidden: vec![32, 32],
            lr_critic: 1e-3,
            batch: BatchSplit {
                human: 1,
                novice: 1,
            },
            ..SacConfig::default()
        },
    );
    let rows = batch(2, |i, b| {
        novice(i, b);
        b.reward[i] = 0.7;
    });
    train(&mut algo, &rows, 3000);
    let qn = q(&mut algo, NOVICE);
    assert!(
        (qn - 0.7).abs() < 0.03,
        "Q(s,a) {qn}, reward 0.7 on a terminal row"
    );
}
