//! Loss values and gradients against independent float64 numpy computations
//! (`tests/fixtures/losses.py`, output pinned in `tests/fixtures/losses.out`).

use hdsac_train::dist::{CriticLossParams, TanhGaussian, Target, dsac_critic_term, log1m_tanh2};

const MU: [f32; 5] = [0.3, -1.2, 2.5, 0.0, 4.0];
const RAW: [f32; 5] = [0.1, -0.5, 1.3, -2.0, 0.7];
const Y: [f32; 5] = [0.8, -0.4, 1.0, 0.2, -3.0];
const Y_HAT: [f32; 5] = [1.1, -0.9, 0.2, 0.5, -2.5];
const MASK: [f32; 5] = [1.0, 1.0, 0.0, 1.0, 1.0];
const P: CriticLossParams = CriticLossParams {
    sigma_bar: 0.7,
    b: 0.1,
    clip: 3.0,
    ratio_clamp: None,
};

fn out() -> Vec<f32> {
    MU.iter().zip(RAW).flat_map(|(&m, r)| [m, r]).collect()
}

fn close(a: f32, b: f64, tol: f64) {
    assert!(
        (f64::from(a) - b).abs() <= tol * (1.0 + b.abs()),
        "{a} vs {b}"
    );
}

#[test]
fn critic_td_term_matches_numpy() {
    let mut d = vec![0.0; 10];
    let v = dsac_critic_term(
        &out(),
        Target::Samples {
            mean: &Y,
            sample: &Y_HAT,
        },
        &MASK,
        P,
        5,
        &mut d,
    );
    close(v, 2.529_781_748_249_743_3, 1e-5);
    let g_mu = [
        -0.090_196_636_498_497,
        -0.290_686_049_224_073_5,
        0.0,
        -0.203_254_273_184_907_13,
        0.627_173_725_260_418_5,
    ];
    let g_raw = [
        -0.010_380_029_151_730_006,
        0.029_063_611_925_280_102,
        0.0,
        -0.032_239_471_532_906_856,
        -0.174_514_376_502_869_16,
    ];
    for r in 0..5 {
        close(d[2 * r], g_mu[r], 1e-5);
        close(d[2 * r + 1], g_raw[r], 1e-5);
    }
}

#[test]
fn critic_proxy_term_matches_numpy_and_accumulates() {
    // Start from a non-zero gradient: the term must add, not overwrite.
    let mut d = vec![1.0; 10];
    let v = dsac_critic_term(&out(), Target::Constant(5.0), &MASK, P, 5, &mut d);
    close(v, -0.329_089_365_479_187_7, 1e-5);
    let g_mu = [
        -0.847_848_383_085_871_8,
        -2.252_816_881_486_57,
        0.0,
        -5.081_356_829_622_678,
        -0.089_596_246_465_774_08,
    ];
    let g_raw = [
        -0.466_081_248_371_952_25,
        -0.902_704_458_309_498_1,
        0.0,
        -0.605_656_951_674_041_9,
        0.011_861_336_136_747_5,
    ];
    for r in 0..5 {
        close(d[2 * r] - 1.0, g_mu[r], 1e-5);
        close(d[2 * r + 1] - 1.0, g_raw[r], 1e-5);
    }
}

#[test]
fn all_zero_mask_gives_zero_loss_and_gradient() {
    let mut d = vec![0.0; 10];
    let v = dsac_critic_term(&out(), Target::Constant(5.0), &[0.0; 5], P, 5, &mut d);
    assert_eq!(v, 0.0);
    assert!(d.iter().all(|&g| g == 0.0));
}

const HEAD: TanhGaussian = TanhGaussian {
    act_dim: 2,
    log_std_min: -20.0,
    log_std_max: 0.5,
};
// Rows of [mean(2), log_std(2)].
const PI_OUT: [f32; 8] = [0.2, -0.7, -0.3, 0.4, 1.5, 0.0, -1.0, -5.0];
const EPS: [f32; 4] = [0.5, -1.2, 2.0, 0.3];

#[test]
fn tanh_gaussian_log_prob_matches_closed_form() {
    let mut a = [0.0; 4];
    let mut lp = [0.0; 2];
    HEAD.sample(&PI_OUT, &EPS, &mut a, &mut lp);
    close(lp[0], 1.134_020_441_315_731, 1e-5);
    close(lp[1], 5.225_080_675_723_074, 1e-5);
    let want = [
        0.515_659_667_260_956,
        -0.986_350_877_550_307_9,
        0.977_398_425_577_402_1,
        0.002_021_381_346_609_255_2,
    ];
    for j in 0..4 {
        close(a[j], want[j], 1e-6);
    }
    // The stable correction equals the naive form where the naive one is accurate.
    for u in [-3.0f32, -0.5, 0.0, 0.7, 2.0] {
        let naive = (1.0 - u.tanh() * u.tanh()).ln();
        assert!((log1m_tanh2(u) - naive).abs() < 1e-5, "{u}");
    }
}

#[test]
fn tanh_gaussian_reparameterised_gradient_matches_numpy_finite_differences() {
    let mut a = [0.0; 4];
    let mut lp = [0.0; 2];
    HEAD.sample(&PI_OUT, &EPS, &mut a, &mut lp);
    let d_a = [0.3, -0.8, 1.1, 0.5];
    let d_lp = [0.7, -0.2];
    let mut d = [0.0; 8];
    HEAD.sample_backward(&PI_OUT, &EPS, &a, &d_a, &d_lp, &mut d);
    let d_mean = [
        0.942_152_066_363_277_6,
        -1.402_580_786_180_607_2,
        -0.341_797_820_602_174_34,
        0.499_189_404_479_238_9,
    ];
    let d_log_std = [
        -0.351_018_291_211_424_6,
        1.810_885_589_037_525_3,
        -0.051_480_782_303_769_956,
        0.201_009_053_513_168_1,
    ];
    for r in 0..2 {
        for j in 0..2 {
            close(d[r * 4 + j], d_mean[r * 2 + j], 1e-4);
            close(d[r * 4 + 2 + j], d_log_std[r * 2 + j], 1e-4);
        }
    }
}

#[test]
fn clamped_log_std_has_zero_gradient() {
    let out = [0.1, 0.1, 3.0, -30.0];
    let mut a = [0.0; 2];
    let mut lp = [0.0; 1];
    let eps = [0.4, -0.4];
    HEAD.sample(&out, &eps, &mut a, &mut lp);
    let mut d = [0.0; 4];
    HEAD.sample_backward(&out, &eps, &a, &[1.0, 1.0], &[1.0], &mut d);
    assert_eq!(&d[2..], &[0.0, 0.0]);
    assert!(d[0] != 0.0);
}

/// The documented DSAC-T surrogate in f64 with every stop-gradient quantity frozen at `base`
/// (the point the gradient is taken at), as a function of the live `(mu, raw)`.
fn frozen_surrogate(base: &[f64], live: &[f64], y: &[f64], y_hat: &[f64], mask: &[f64]) -> f64 {
    let (sb, b, clip) = (f64::from(P.sigma_bar), f64::from(P.b), f64::from(P.clip));
    let softplus = |x: f64| x.exp().ln_1p();
    let n = y.len() as f64;
    let mut sum = 0.0;
    for r in 0..y.len() {
        let (mu0, sd0) = (base[2 * r], softplus(base[2 * r + 1]));
        let (mu, sigma) = (live[2 * r], softplus(live[2 * r + 1]));
        let y_b = mu0 + (y_hat[r] - mu0).clamp(-clip * sb, clip * sb);
        sum += mask[r]
            * (-(y[r] - mu0) / (sd0 * sd0 + b) * mu
                - ((mu0 - y_b).powi(2) - sd0 * sd0) / (sd0.powi(3) + b) * sigma);
    }
    (sb * sb + b) * sum / n
}

#[test]
fn critic_gradient_matches_central_finite_differences_of_the_surrogate() {
    let base: Vec<f64> = out().iter().map(|&v| f64::from(v)).collect();
    let f64s = |a: &[f32]| a.iter().map(|&v| f64::from(v)).collect::<Vec<_>>();
    let (y, y_hat, mask) = (f64s(&Y), f64s(&Y_HAT), f64s(&MASK));
    for (name, target, y_mean, y_sample) in [
        (
            "td",
            Target::Samples {
                mean: &Y,
                sample: &Y_HAT,
            },
            y.clone(),
            y_hat.clone(),
        ),
        ("proxy", Target::Constant(1.0), vec![1.0; 5], vec![1.0; 5]),
    ] {
        let mut d = vec![0.0; 10];
        dsac_critic_term(&out(), target, &MASK, P, 5, &mut d);
        let h = 1e-5;
        for k in 0..10 {
            let (mut up, mut down) = (base.clone(), base.clone());
            up[k] += h;
            down[k] -= h;
            let fd = (frozen_surrogate(&base, &up, &y_mean, &y_sample, &mask)
                - frozen_surrogate(&base, &down, &y_mean, &y_sample, &mask))
                / (2.0 * h);
            assert!(
                (f64::from(d[k]) - fd).abs() <= 1e-4 * (1.0 + fd.abs()),
                "{name}: d[{k}] = {} but finite differences give {fd}",
                d[k]
            );
        }
        // The masked row (index 2) gets no gradient at all.
        assert_eq!((d[4], d[5]), (0.0, 0.0), "{name}");
    }
}

#[test]
fn mean_action_mse_matches_hand_values_and_central_differences() {
    // Two rows, act_dim 2: out = [m0, m1, ls0, ls1] per row. Hand value of row 0:
    // (tanh(0.5) - 0.2)^2 + (tanh(-1) + 0.5)^2 = 0.262117^2 + (-0.261594)^2 = 0.137137;
    // row 1 has weight 0 and must not count.
    let out = [0.5f32, -1.0, 0.3, -0.2, 2.0, 2.0, 0.0, 0.0];
    let target = [0.2f32, -0.5, -1.0, -1.0];
    let weight = [0.5f32, 0.0];
    let mut d = [0.25f32; 8];
    let loss = HEAD.mean_mse(&out, &target, &weight, &mut d);
    close(loss, 0.5 * 0.137_137, 1e-5);
    // accumulates into d: the std half and the zero-weight row keep their 0.25
    assert_eq!([d[2], d[3], d[4], d[5], d[6], d[7]], [0.25; 6]);
    let f = |o: &[f64]| {
        (0..2)
            .map(|j| (o[j].tanh() - f64::from(target[j])).powi(2))
            .sum::<f64>()
            * 0.5
    };
    for j in 0..2 {
        let h = 1e-4;
        let mut p: Vec<f64> = out.iter().map(|&x| f64::from(x)).collect();
        let mut m = p.clone();
        p[j] += h;
        m[j] -= h;
        close(d[j] - 0.25, (f(&p) - f(&m)) / (2.0 * h), 1e-3);
    }
}

/// With sb = 3 (so sb^2 + b = 9.1), a row whose std collapsed (raw -8: sd = 3.35e-4) has the
/// mean ratio 9.1 / (sd^2 + 0.1) = 91; the clamp caps it at 10. A wide row (raw 3:
/// sd = softplus(3) = 3.0486) has 9.1 / 9.394 = 0.969, inside the clamp. Target 1, mu 0, n 2:
/// d_mu = -(1 - 0) * ratio / 2.
#[test]
fn ratio_clamp_bounds_the_per_row_weights() {
    let out = [0.0f32, -8.0, 0.0, 3.0];
    let p = CriticLossParams {
        ratio_clamp: Some((0.1, 10.0)),
        sigma_bar: 3.0,
        ..P
    };
    // sb = 3: num = 9.1; row 0 ratio 9.1/0.1 = 91 -> 10; row 1 ratio 9.1/9.394 = 0.9687.
    let mut d = vec![0.0; 4];
    dsac_critic_term(&out, Target::Constant(1.0), &[1.0, 1.0], p, 2, &mut d);
    close(d[0], -10.0 / 2.0, 1e-5);
    let sd1 = (3.0f64).exp().ln_1p();
    close(d[2], -(9.1 / (sd1 * sd1 + 0.1)) / 2.0, 1e-4);
    // without the clamp row 0 takes the full 91
    let mut d = vec![0.0; 4];
    dsac_critic_term(
        &out,
        Target::Constant(1.0),
        &[1.0, 1.0],
        CriticLossParams {
            ratio_clamp: None,
            ..p
        },
        2,
        &mut d,
    );
    close(d[0], -91.0 / 2.0, 1e-3);
}
