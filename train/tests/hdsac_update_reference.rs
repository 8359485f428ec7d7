//! Whole H-DSAC updates pinned against an independent float64 reference.
//!
//! `tests/fixtures/hdsac_update_reference.json` holds, for the default and the paper preset, a
//! learner's initial state (weights, seed and stream position), a 6-row batch with takeover
//! starts, interventions and terminal rows, the standard-normal draws of three updates
//! ([`Hdsac::peek_update_draws`]), and the weights, Adam moments, temperature and running
//! deviations after 1 and after 3 updates as `tests/fixtures/hdsac_update_reference.py`
//! computes them in float64 numpy from the formulas of the paper, DSAC-T and the authors' code.
//! These tests rebuild the learner from the fixture and compare; they need no Python.
//!
//! Regenerate (after a deliberate change of the method):
//! ```text
//! HDSAC_REFERENCE_INPUTS=/tmp/hdsac_update_inputs.json \
//!     cargo test -p hdsac-train --test hdsac_update_reference -- --ignored write_inputs
//! python3 train/tests/fixtures/hdsac_update_reference.py \
//!     /tmp/hdsac_update_inputs.json train/tests/fixtures/hdsac_update_reference.json
//! ```
//! (numpy: `python3 -m venv /tmp/v && /tmp/v/bin/pip install numpy`, run with `/tmp/v/bin/python`.)

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use hdsac_dataset::{Batch, BatchSplit, Dims, ReplayBuffers, TransitionRef};
use hdsac_train::algo::{AlgoState, Algorithm, NamedTensor};
use hdsac_train::hdsac::UpdateDraws;
use hdsac_train::{Hdsac, HdsacConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{Value, json};

const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/hdsac_update_reference.json"
);
const FORMAT: &str = "hdsac-update-reference/1";
const ROWS: usize = 6;
const UPDATES: usize = 3;

/// Tolerance of a learner value `x` (f32 arithmetic) against the float64 reference `r`:
/// `|x - r| <= ABS + REL * |r|` for the weights (online and target), the observation map, the
/// temperature and the running deviations; `|x - r| <= REL * |r| + MOMENT_FLOOR * max|r|` for
/// the Adam moments, `max|r|` over the same tensor.
///
/// Why these: the learner runs in f32 (unit roundoff 6e-8), the reference in f64 on the same
/// f32 inputs and constants. f32 rounding, and the f32 GELU whose `1 + tanh` cancels for
/// negative pre-activations, give the gradients errors of up to ~1e-6 of the largest entry of
/// their tensor (measured here: at most 5.8e-7), so an entry much smaller than its tensor's
/// largest can be off by 1e-4 of itself: the moments (`m` ~ g, `v` ~ g^2) are compared
/// relative to their tensor's scale, MOMENT_FLOOR 1e-5 being ~20 times the error measured.
/// Adam's first step is `lr * sign(g)`, later ones `lr * m / sqrt(v)`, so the weights (moved by
/// ~5e-4 a step) inherit absolute errors of ~1e-8, and rounding of 6e-8 of themselves
/// (measured: at most 5.6e-7 absolute, on output weights of ~7, 8e-8 relative): ABS 1e-7 and
/// REL 1e-5 (~170 f32 ulps). Worst measured, both presets, after 1 and after 3 updates: 0.10
/// of the tolerance. The moments matter: a wrong gradient scale (B off by 1%, say) moves them
/// by ~1% while Adam's scale-free step nearly hides it from the weights.
const ABS: f64 = 1e-7;
const REL: f64 = 1e-5;
const MOMENT_FLOOR: f64 = 1e-5;

fn tolerance(tensor: &str, r: f64, tensor_max: f64) -> f64 {
    if tensor.ends_with(".adam_m") || tensor.ends_with(".adam_v") {
        REL * r.abs() + MOMENT_FLOOR * tensor_max
    } else {
        ABS + REL * r.abs()
    }
}

/// The fixture's two learners: the presets with small networks and a 3 + 3 batch.
fn case_config(name: &str) -> (Dims, HdsacConfig) {
    let preset = match name {
        "default" => HdsacConfig::default(),
        "paper" => HdsacConfig::paper(),
        _ => panic!("unknown case {name}"),
    };
    // The default preset's pooling (the last 240 features in sectors of 8) on an observation
    // with MetaDrive's layout: 5 features, then 240 lidar rays (35 network inputs). The paper
    // preset does not pool: 5 features.
    let obs = if name == "default" { 5 + 240 } else { 5 };
    let cfg = HdsacConfig {
        hidden: vec![8, 8],
        batch: BatchSplit {
            human: 3,
            novice: 3,
        },
        ..preset
    };
    (Dims { obs, action: 2 }, cfg)
}

/// One transition of the fixture's batch, owned.
struct Row {
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    action_novice: Vec<f32>,
    action_human: Vec<f32>,
    has_human: bool,
    takeover: bool,
    takeover_start: bool,
    reward: f32,
    terminated: bool,
}

impl Row {
    fn behaviour(&self) -> &[f32] {
        if self.takeover {
            &self.action_human
        } else {
            &self.action_novice
        }
    }
}

/// Rows 0-2 from the human buffer (0 starts a takeover: no TD or PV term, but BC; 1 and 2 are
/// interventions, 2 terminal), rows 3-5 from the novice buffer (4 terminal). Observations:
/// 5 features on different scales, then (default case) 240 rays, 1 = nothing seen, the first
/// 32 rays (4 sectors) seeing nothing in every row so their deviation is the floor.
fn rows(dims: Dims) -> Vec<Row> {
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let scales = [1.0f32, 0.1, 3.0, 0.5, 2.0];
    let observation = |rng: &mut ChaCha8Rng| -> Vec<f32> {
        (0..dims.obs)
            .map(|j| {
                if j < 5 {
                    scales[j] * rng.random_range(-1.0f32..1.0)
                } else if j < 5 + 32 || rng.random_range(0.0f32..1.0) < 0.6 {
                    1.0
                } else {
                    rng.random_range(0.05f32..1.0)
                }
            })
            .collect()
    };
    (0..ROWS)
        .map(|r| {
            let human = r < 3;
            let obs = observation(&mut rng);
            let next_obs = observation(&mut rng);
            let action_novice = vec![rng.random_range(-1.0f32..1.0), rng.random_range(-1.0..1.0)];
            let action_human = if human {
                vec![rng.random_range(-0.9f32..0.9), rng.random_range(-0.9..0.9)]
            } else {
                vec![0.0; 2]
            };
            Row {
                obs,
                next_obs,
                action_novice,
                action_human,
                has_human: human,
                takeover: human,
                takeover_start: r == 0,
                reward: rng.random_range(-1.0f32..1.0),
                terminated: r == 2 || r == 4,
            }
        })
        .collect()
}

/// The batch as the sampler would fill it from the rows in this order.
fn batch_of(rows: &[Row], dims: Dims) -> Batch {
    let mut b = Batch::new(dims, rows.len());
    let f = |x: bool| if x { 1.0 } else { 0.0 };
    let (o, a) = (dims.obs, dims.action);
    for (j, r) in rows.iter().enumerate() {
        b.obs[j * o..(j + 1) * o].copy_from_slice(&r.obs);
        b.next_obs[j * o..(j + 1) * o].copy_from_slice(&r.next_obs);
        b.action_novice[j * a..(j + 1) * a].copy_from_slice(&r.action_novice);
        b.action_human[j * a..(j + 1) * a].copy_from_slice(&r.action_human);
        b.action_behavior[j * a..(j + 1) * a].copy_from_slice(r.behaviour());
        b.has_human[j] = f(r.has_human);
        b.takeover[j] = f(r.takeover);
        b.takeover_start[j] = f(r.takeover_start);
        b.intervention[j] = f(r.takeover && !r.takeover_start);
        b.reward[j] = r.reward;
        b.done[j] = f(r.terminated);
        b.from_human[j] = f(r.takeover || r.takeover_start);
    }
    b
}

fn buffers_of(rows: &[Row], dims: Dims) -> ReplayBuffers {
    let mut bufs = ReplayBuffers::new(dims, 16, 16);
    for r in rows {
        bufs.push(&TransitionRef {
            obs: &r.obs,
            next_obs: &r.next_obs,
            action_novice: &r.action_novice,
            action_human: &r.action_human,
            has_human: r.has_human,
            action_behavior: r.behaviour(),
            takeover: r.takeover,
            takeover_start: r.takeover_start,
            reward: r.reward,
            cost: 0.0,
            terminated: r.terminated,
            truncated: false,
        })
        .unwrap();
    }
    bufs
}

fn batch_json(b: &Batch) -> Value {
    json!({
        "len": b.len,
        "obs": b.obs, "next_obs": b.next_obs,
        "action_novice": b.action_novice, "action_human": b.action_human,
        "action_behavior": b.action_behavior,
        "has_human": b.has_human, "takeover": b.takeover, "takeover_start": b.takeover_start,
        "intervention": b.intervention, "reward": b.reward, "cost": b.cost, "done": b.done,
        "from_human": b.from_human, "precedes_takeover": b.precedes_takeover,
    })
}

fn batch_from_json(v: &Value, dims: Dims) -> Batch {
    let col = |k: &str| -> Vec<f32> { serde_json::from_value(v[k].clone()).unwrap() };
    let len = v["len"].as_u64().unwrap() as usize;
    let mut b = Batch::new(dims, len);
    b.obs = col("obs");
    b.next_obs = col("next_obs");
    b.action_novice = col("action_novice");
    b.action_human = col("action_human");
    b.action_behavior = col("action_behavior");
    b.has_human = col("has_human");
    b.takeover = col("takeover");
    b.takeover_start = col("takeover_start");
    b.intervention = col("intervention");
    b.reward = col("reward");
    b.cost = col("cost");
    b.done = col("done");
    b.from_human = col("from_human");
    b.precedes_takeover = col("precedes_takeover");
    b
}

/// Multiplies rows `rows` of layer `layer`'s `[out, in]` weight by `k` and adds `add` to the
/// same rows of its bias, in `state`.
fn scale_rows(state: &mut AlgoState, layer: &str, rows: std::ops::Range<usize>, k: f32, add: f32) {
    let find = |state: &mut AlgoState, n: &str| -> usize {
        state.tensors.iter().position(|t| t.name == n).unwrap()
    };
    let w = find(state, &format!("{layer}.weight"));
    let cols = state.tensors[w].shape[1];
    for r in rows.clone() {
        for x in &mut state.tensors[w].data[r * cols..(r + 1) * cols] {
            *x *= k;
        }
    }
    let b = find(state, &format!("{layer}.bias"));
    for r in rows {
        state.tensors[b].data[r] += add;
    }
}

/// The learner the fixture starts from: the preset's networks from `seed`, with output layers
/// spread so that the fixture reaches the clamps (critic stds over more than a decade, so that
/// some variance ratios pass 10; some policy log-stds past 0.5, the offset chosen per case
/// for that) and every target network differs from its online network.
fn initial_learner(name: &str, seed: u64) -> Hdsac {
    let (dims, cfg) = case_config(name);
    let mut a = Hdsac::new(dims, HdsacConfig { seed, ..cfg });
    let mut s = a.state();
    for q in ["q1", "q2"] {
        scale_rows(&mut s, &format!("{q}.2"), 1..2, 24.0, 0.3);
        scale_rows(&mut s, &format!("{q}_target.2"), 1..2, 18.0, 0.2);
        scale_rows(&mut s, &format!("{q}_target.2"), 0..1, 1.5, 0.1);
    }
    let log_std_offset = if name == "paper" { 1.0 } else { 0.2 };
    scale_rows(&mut s, "policy.2", 2..4, 3.0, log_std_offset);
    scale_rows(&mut s, "policy_target.2", 0..2, 0.8, 0.0);
    scale_rows(&mut s, "policy_target.2", 2..4, 2.0, 0.1);
    a.load_state(&s).unwrap();
    a
}

fn draws_json(d: &[UpdateDraws]) -> Value {
    serde_json::to_value(d).unwrap()
}

/// Writes the fixture's inputs to `$HDSAC_REFERENCE_INPUTS` (see the module docs).
#[test]
#[ignore = "regenerates the fixture's inputs; needs HDSAC_REFERENCE_INPUTS"]
fn write_inputs() {
    let path = std::env::var("HDSAC_REFERENCE_INPUTS").expect("HDSAC_REFERENCE_INPUTS");
    let mut cases = Vec::new();
    for name in ["default", "paper"] {
        let (dims, _) = case_config(name);
        // The first seed whose draws clip a target sample at +-eps_clip in the three updates.
        let (seed, learner) = (0..10_000u64)
            .map(|seed| (seed, initial_learner(name, seed)))
            .find(|(_, a)| {
                let clip = a.config().eps_clip;
                a.peek_update_draws(ROWS, UPDATES)
                    .iter()
                    .any(|d| d.target_z.iter().any(|z| z.abs() > clip))
            })
            .unwrap();
        let rows = rows(dims);
        let batch = batch_of(&rows, dims);
        let bufs = buffers_of(&rows, dims);
        let buffer_obs: Vec<f32> = [&bufs.human, &bufs.novice]
            .iter()
            .flat_map(|b| (0..b.len()).flat_map(|i| b.row(i).unwrap().obs.to_vec()))
            .collect();
        let s = learner.state();
        let tensors: Vec<Value> = s
            .tensors
            .iter()
            .map(|t| json!({"name": t.name, "shape": t.shape, "data": t.data}))
            .collect();
        cases.push(json!({
            "name": name,
            "seed": seed,
            "dims": dims,
            "config": s.config,
            "initial": {"tensors": tensors, "scalars": s.scalars},
            "buffer_obs": buffer_obs,
            "batch": batch_json(&batch),
            "draws": draws_json(&learner.peek_update_draws(ROWS, UPDATES)),
        }));
    }
    let out = json!({"format": FORMAT, "cases": cases});
    std::fs::write(&path, serde_json::to_string(&out).unwrap()).unwrap();
    eprintln!("wrote {path}");
}

struct Fixture {
    cases: Vec<Value>,
}

fn fixture() -> Fixture {
    let text = std::fs::read_to_string(FIXTURE).unwrap();
    let v: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["format"], FORMAT);
    Fixture {
        cases: v["cases"].as_array().unwrap().clone(),
    }
}

fn case<'a>(f: &'a Fixture, name: &str) -> &'a Value {
    f.cases.iter().find(|c| c["name"] == name).unwrap()
}

/// The fixture's learner, rebuilt from its initial state (with `edit` applied to the config the
/// state carries: the state's config is the one the learner then runs).
fn rebuild(case: &Value, edit: &dyn Fn(&mut HdsacConfig)) -> (Hdsac, Batch, ReplayBuffers) {
    let dims: Dims = serde_json::from_value(case["dims"].clone()).unwrap();
    let mut cfg: HdsacConfig = serde_json::from_value(case["config"].clone()).unwrap();
    edit(&mut cfg);
    let tensors = case["initial"]["tensors"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| NamedTensor {
            name: t["name"].as_str().unwrap().to_owned(),
            shape: serde_json::from_value(t["shape"].clone()).unwrap(),
            data: serde_json::from_value(t["data"].clone()).unwrap(),
        })
        .collect();
    let state = AlgoState {
        algorithm: "hdsac".into(),
        dims: Some(dims),
        tensors,
        config: serde_json::to_value(&cfg).unwrap(),
        scalars: case["initial"]["scalars"].clone(),
    };
    // Built from another seed: everything must come from the state.
    let mut a = Hdsac::new(dims, HdsacConfig { seed: 999, ..cfg });
    a.load_state(&state).unwrap();
    let batch = batch_from_json(&case["batch"], dims);
    let obs: Vec<f32> = serde_json::from_value(case["buffer_obs"].clone()).unwrap();
    // The buffer holds exactly the batch's rows (human rows first): rebuild it from them.
    let mut bufs = ReplayBuffers::new(dims, 16, 16);
    let (o, ad) = (dims.obs, dims.action);
    for j in 0..batch.len {
        let r = |v: &[f32], w: usize| v[j * w..(j + 1) * w].to_vec();
        let is = |v: &[f32]| v[j] == 1.0;
        bufs.push(&TransitionRef {
            obs: &r(&batch.obs, o),
            next_obs: &r(&batch.next_obs, o),
            action_novice: &r(&batch.action_novice, ad),
            action_human: &r(&batch.action_human, ad),
            has_human: is(&batch.has_human),
            action_behavior: &r(&batch.action_behavior, ad),
            takeover: is(&batch.takeover),
            takeover_start: is(&batch.takeover_start),
            reward: batch.reward[j],
            cost: batch.cost[j],
            terminated: is(&batch.done),
            truncated: false,
        })
        .unwrap();
    }
    let stored: Vec<f32> = [&bufs.human, &bufs.novice]
        .iter()
        .flat_map(|b| (0..b.len()).flat_map(|i| b.row(i).unwrap().obs.to_vec()))
        .collect();
    assert_eq!(stored, obs, "the fixture's buffer is the batch's rows");
    (a, batch, bufs)
}

/// Largest normalised error (`|x - r| / tolerance`, > 1 fails) and where, and the largest
/// absolute errors (and errors over their tensor's largest reference magnitude) of the weights
/// and scalars and of the Adam moments, over every tensor and scalar of `expected`.
#[derive(Debug, Default)]
struct Report {
    worst: f64,
    worst_at: String,
    max_abs: f64,
    max_scaled: f64,
    moments_max_abs: f64,
    moments_max_scaled: f64,
    failures: Vec<String>,
    failed: usize,
    /// Of `failed`, those outside the Adam moments.
    weights_failed: usize,
    compared: usize,
}

impl Report {
    /// Entry `index` of `tensor` (a scalar: no index), whose largest reference magnitude is
    /// `tensor_max`.
    fn check(&mut self, tensor: &str, index: Option<usize>, x: f64, r: f64, tensor_max: f64) {
        let name = match index {
            Some(i) => format!("{tensor}[{i}]"),
            None => tensor.to_owned(),
        };
        let err = (x - r).abs();
        let norm = err / tolerance(tensor, r, tensor_max);
        self.compared += 1;
        let (max_abs, max_scaled) = if tensor.contains(".adam_") {
            (&mut self.moments_max_abs, &mut self.moments_max_scaled)
        } else {
            (&mut self.max_abs, &mut self.max_scaled)
        };
        *max_abs = max_abs.max(err);
        *max_scaled = max_scaled.max(err / tensor_max.max(1e-30));
        if norm > self.worst {
            self.worst = norm;
            self.worst_at = format!("{name}: learner {x} reference {r}");
        }
        if norm > 1.0 {
            self.failed += 1;
            self.weights_failed += usize::from(!tensor.contains(".adam_"));
            if self.failures.len() < 20 {
                self.failures
                    .push(format!("{name}: learner {x} reference {r}"));
            }
        }
    }

    fn summary(&self) -> String {
        format!(
            "{} values, {} outside the tolerance ({} not Adam moments); worst {:.3} of it ({}); weights, map and \
             scalars: max abs error {:.2e}, max error / tensor max {:.2e}; Adam moments: max \
             abs error {:.2e}, max error / tensor max {:.2e}",
            self.compared,
            self.failed,
            self.weights_failed,
            self.worst,
            self.worst_at,
            self.max_abs,
            self.max_scaled,
            self.moments_max_abs,
            self.moments_max_scaled
        )
    }
}

fn compare(a: &Hdsac, expected: &Value) -> Report {
    let mut rep = Report::default();
    let state = a.state();
    let tensors = expected["tensors"].as_object().unwrap();
    // Every tensor of the learner's state is pinned (nothing the learner keeps goes unchecked).
    let mut have: Vec<&str> = state.tensors.iter().map(|t| t.name.as_str()).collect();
    have.sort_unstable();
    let mut want: Vec<&str> = tensors.keys().map(String::as_str).collect();
    want.sort_unstable();
    assert_eq!(have, want);
    for t in &state.tensors {
        let r: Vec<f64> = serde_json::from_value(tensors[&t.name].clone()).unwrap();
        assert_eq!(r.len(), t.data.len(), "{}", t.name);
        let tensor_max = r.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for (i, (&x, &r)) in t.data.iter().zip(&r).enumerate() {
            rep.check(&t.name, Some(i), f64::from(x), r, tensor_max);
        }
    }
    let sc = &state.scalars;
    let want = &expected["scalars"];
    for key in ["steps", "critic_opt_t", "policy_opt_t", "alpha_opt_t"] {
        assert_eq!(sc[key], want[key], "{key}");
    }
    let num = |v: &Value| v.as_f64().unwrap();
    // The temperature's Adam moments are single values: compared as the weights are.
    for key in ["log_alpha", "alpha_opt_m", "alpha_opt_v"] {
        let r = num(&want[key]);
        rep.check(key, None, num(&sc[key]), r, r.abs());
    }
    let novice = a.sigma_bar_novice();
    for k in 0..2 {
        let r = num(&want["sigma_bar"][k]);
        rep.check("sigma_bar", Some(k), f64::from(a.sigma_bar()[k]), r, r);
        match (&novice, &want["sigma_bar_novice"]) {
            (Some(n), Value::Array(w)) => {
                let r = num(&w[k]);
                rep.check("sigma_bar_novice", Some(k), f64::from(n[k]), r, r);
            }
            (None, Value::Null) => {}
            (n, w) => panic!("sigma_bar_novice: learner {n:?}, reference {w}"),
        }
    }
    rep
}

/// Runs the fixture's three updates on the rebuilt learner; the reports after 1 and after 3.
fn run(case: &Value, edit: &dyn Fn(&mut HdsacConfig)) -> [Report; 2] {
    let (mut a, batch, bufs) = rebuild(case, edit);
    let want: Vec<UpdateDraws> = serde_json::from_value(case["draws"].clone()).unwrap();
    assert_eq!(
        a.peek_update_draws(ROWS, UPDATES),
        want,
        "the rebuilt learner draws the fixture's noise"
    );
    a.prepare(&bufs);
    a.update(&batch);
    let after_1 = compare(&a, &case["expected"]["1"]);
    a.update(&batch);
    a.update(&batch);
    let after_3 = compare(&a, &case["expected"]["3"]);
    [after_1, after_3]
}

fn assert_matches(name: &str) {
    let f = fixture();
    let c = case(&f, name);
    // The fixture reaches what it is meant to pin (counted by the reference).
    let diag = &c["reference_diagnostics"];
    eprintln!("{name}: reference diagnostics {diag}");
    assert!(diag["eps_clipped"].as_u64().unwrap() > 0, "{diag}");
    assert!(diag["log_std_clamped"].as_u64().unwrap() > 0, "{diag}");
    assert!(diag["td_clipped_rows"].as_u64().unwrap() > 0, "{diag}");
    if c["config"]["variance_ratio_clamp"].as_f64().unwrap() > 0.0 {
        assert!(diag["ratio_clamped_rows"].as_u64().unwrap() > 0, "{diag}");
    }
    for (when, rep) in ["after 1 update", "after 3 updates"]
        .iter()
        .zip(run(c, &|_| {}))
    {
        eprintln!("{name} {when}: {}", rep.summary());
        assert!(
            rep.failures.is_empty(),
            "{name} {when}: {:#?}",
            rep.failures
        );
    }
}

#[test]
fn default_preset_update_matches_the_float64_reference() {
    assert_matches("default");
}

#[test]
fn paper_preset_update_matches_the_float64_reference() {
    assert_matches("paper");
}

/// The comparison is sharp enough to catch small changes of the method: the proxy-value bound
/// B off by 1% (in the Adam moments after one update, in the weights too after three), the
/// paper preset's novice term back on the behaviour rows' sigma_bar, the default preset's
/// ratio clamp off.
#[test]
fn the_reference_comparison_fails_on_a_perturbed_learner() {
    let f = fixture();
    let fails = |name: &str, what: &str, edit: &dyn Fn(&mut HdsacConfig)| {
        let [one, three] = run(case(&f, name), edit);
        for (when, rep) in [("1", &one), ("3", &three)] {
            eprintln!("{name}, {what}, after {when}: {}", rep.summary());
            assert!(rep.failed > 0, "{name}: {what} still matches after {when}");
        }
        three
    };
    for name in ["default", "paper"] {
        let three = fails(name, "B * 1.01", &|c| c.proxy_bound *= 1.01);
        assert!(
            three.weights_failed > 0,
            "{name}: B * 1.01 is seen in the weights"
        );
    }
    fails("paper", "shared sigma_bar", &|c| {
        c.pv_novice_own_sigma_bar = false
    });
    fails("default", "no ratio clamp", &|c| {
        c.variance_ratio_clamp = 0.0
    });
}
