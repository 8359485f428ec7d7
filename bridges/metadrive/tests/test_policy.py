"""The onboard actor's policy, the extension module's `hdsac_native.Policy`, against the Rust
actor: `hdsac policy init` writes the weights a session starts with, `hdsac policy act` computes
the Rust actor's actions from them; and the PolicyUpdates, observations and files the module
refuses (the Rust actor's rules: train/src/policy_file.rs)."""

import json
import subprocess

import numpy as np
import pytest

from hdsac_metadrive import native
from hdsac_metadrive.policy import PolicyError, load
from policy_files import FORMAT, policy_metadata, read_safetensors, write_safetensors

OBS_DIM = 259


@pytest.fixture(scope="module")
def module(hdsac_bin):
    return native.load_module(hdsac_bin)


def rust_policy(hdsac_bin, tmp_path, name, algo="hdsac", toml=""):
    cfg = tmp_path / f"{name}.toml"
    cfg.write_text(toml)
    out = tmp_path / f"{name}.safetensors"
    subprocess.run([hdsac_bin, "policy", "init", "-o", str(out), "--config", str(cfg), "--algo", algo],
                   check=True, capture_output=True, timeout=120)
    return out


def rust_actions(hdsac_bin, tmp_path, policy_file, obs, eps):
    o, e = tmp_path / "obs.json", tmp_path / "eps.json"
    # repr of a float32 value as a Python float is exact, so Rust reads the same f32
    o.write_text(json.dumps([[float(x) for x in row] for row in obs]))
    e.write_text(json.dumps([[float(x) for x in row] for row in eps]))
    out = subprocess.run([hdsac_bin, "policy", "act", "--policy", str(policy_file), "--obs", str(o), "--eps", str(e)],
                         check=True, capture_output=True, text=True, timeout=120)
    v = json.loads(out.stdout)
    return np.array(v["deterministic"], np.float32), np.array(v["stochastic"], np.float32)


def observations(n=24, seed=0):
    rng = np.random.default_rng(seed)
    obs = rng.uniform(0.0, 1.0, (n, OBS_DIM)).astype(np.float32)
    # large inputs saturate tanh and push log_std against its clamps
    obs[n // 2 :] *= np.float32(40.0)
    eps = rng.standard_normal((n, 2)).astype(np.float32)
    eps[0] = [3.5, -3.5]
    return obs, eps


CASES = [
    # (name, algorithm, session-file text): the session's default H-DSAC (256 x 3, GELU, lidar
    # pooled, observations standardised), a small ReLU one with a narrow log_std range (its
    # clamps are hit), one pooling its lidar in sectors of 7 rays (the last of the 35 has 2),
    # PVP's tanh head, SAC's Gaussian
    ("hdsac-default", "hdsac", ""),
    ("hdsac-relu", "hdsac",
     '[algo]\nhidden = [32, 16]\nactivation = "relu"\nlog_std_min = -0.3\nlog_std_max = 0.1\nseed = 7\n'),
    ("hdsac-pooled", "hdsac", "[algo]\nhidden = [32, 32]\nobs_pool_tail = 240\nobs_pool_width = 7\n"),
    ("pvp", "pvp", "[algo]\nhidden = [32, 32]\nexploration_noise = 0.3\n"),
    ("sac", "sac", "[algo]\nhidden = [24]\n"),
]


def module_actions(pol, obs, eps):
    det = np.array([pol.act(o, True) for o in obs], np.float32)
    sto = np.array([pol.act_with_noise(o, e) for o, e in zip(obs, eps)], np.float32)
    return det, sto


@pytest.mark.parametrize("name,algo,toml", CASES, ids=[c[0] for c in CASES])
def test_the_module_acts_as_the_rust_actor(module, hdsac_bin, tmp_path, name, algo, toml):
    f = rust_policy(hdsac_bin, tmp_path, name, algo, toml)
    pol = module.Policy(f.read_bytes(), 0)
    assert (pol.obs_dim, pol.action_dim, pol.version, pol.algorithm) == (OBS_DIM, 2, 0, algo)
    spec = json.loads(pol.spec)
    assert spec["head"] == ("tanh" if algo == "pvp" else "tanh_gaussian")
    obs, eps = observations()
    want_det, want_sto = rust_actions(hdsac_bin, tmp_path, f, obs, eps)
    det, sto = module_actions(pol, obs, eps)
    print(f"{name}: max |module - hdsac policy act| {np.abs(det - want_det).max():.2e} (mean), "
          f"{np.abs(sto - want_sto).max():.2e} (sampled)")
    # One implementation: the same code on the same f32 inputs gives the same bits.
    assert np.array_equal(det, want_det) and np.array_equal(sto, want_sto)
    # The cases say something: actions away from 0, the noise matters, some saturate.
    assert np.abs(det).max() > 0.05 and np.abs(det - sto).max() > 1e-3
    assert np.abs(sto).max() > 0.99
    # A list, a float32 array and a float64 array of the same values act alike.
    o = obs[3]
    assert pol.act(o.tolist(), True) == pol.act(o, True) == pol.act(o.astype(np.float64), True)


def test_the_narrow_log_std_range_is_clamped_at_both_ends(module, hdsac_bin, tmp_path):
    # The ReLU case's std, recovered from its actions (tanh(m + std * eps) against tanh(m)), sits
    # at both clamps for some observations of this scale: a comparison on them goes through both.
    f = rust_policy(hdsac_bin, tmp_path, "relu", "hdsac", CASES[1][2])
    pol = module.Policy(f.read_bytes(), 0)
    obs = np.random.default_rng(4).uniform(0.0, 8.0, (200, OBS_DIM)).astype(np.float32)
    det = np.array([pol.act(o, True) for o in obs], np.float64)
    sto = np.array([pol.act_with_noise(o, [0.3, 0.3]) for o in obs], np.float64)
    ok = (np.abs(det) < 0.999) & (np.abs(sto) < 0.999)  # atanh is exact enough there
    assert ok.sum() > 100
    log_std = np.log((np.arctanh(sto[ok]) - np.arctanh(det[ok])) / 0.3)
    assert np.isclose(log_std, -0.3, atol=1e-3).any() and np.isclose(log_std, 0.1, atol=1e-3).any()
    assert (log_std > -0.3 - 1e-3).all() and (log_std < 0.1 + 1e-3).all()
    # and the comparison with the Rust actor holds on these too
    want_det, want_sto = rust_actions(hdsac_bin, tmp_path, f, obs, np.full((200, 2), 0.3, np.float32))
    assert np.array_equal(det.astype(np.float32), want_det) and np.array_equal(sto.astype(np.float32), want_sto)


def test_the_observation_map_is_applied_as_the_rust_actor_does(module, hdsac_bin, tmp_path):
    # A session's H-DSAC standardises observations with the statistics of its first data
    # (policy.obs_shift, policy.obs_scale); a fresh policy's map is the identity, so give it a
    # fitted-looking one and let both sides act from the same file.
    f = rust_policy(hdsac_bin, tmp_path, "fresh", "hdsac", "[algo]\nhidden = [32, 32]\n")
    tensors, meta = read_safetensors(f.read_bytes())
    assert np.all(tensors["policy.obs_shift"] == 0) and np.all(tensors["policy.obs_scale"] == 1)
    rng = np.random.default_rng(3)
    # The map is over the networks' input: the default H-DSAC pools the lidar first (49 of 259).
    width = tensors["policy.obs_shift"].shape[0]
    tensors["policy.obs_shift"] = rng.uniform(0.0, 1.0, width).astype(np.float32)
    tensors["policy.obs_scale"] = rng.uniform(1.0, 20.0, width).astype(np.float32)
    mapped = tmp_path / "mapped.safetensors"
    mapped.write_bytes(write_safetensors(tensors, meta))
    obs, eps = observations()
    want_det, want_sto = rust_actions(hdsac_bin, tmp_path, mapped, obs, eps)
    det, sto = module_actions(module.Policy(mapped.read_bytes()), obs, eps)
    print(f"mapped: max |module - hdsac policy act| {np.abs(det - want_det).max():.2e} (mean), "
          f"{np.abs(sto - want_sto).max():.2e} (sampled)")
    assert np.array_equal(det, want_det) and np.array_equal(sto, want_sto)
    # the map matters: without it the actions are others
    unmapped, _ = module_actions(module.Policy(f.read_bytes()), obs, eps)
    assert np.abs(unmapped - want_det).max() > 1e-3
    # and a file lacking one of the pair is refused: every policy tensor must be in it
    del tensors["policy.obs_scale"]
    with pytest.raises(ValueError, match="policy.obs_scale"):
        module.Policy(write_safetensors(tensors, meta))


def test_stochastic_actions_are_draws_of_the_policys_seeded_stream(module, hdsac_bin, tmp_path):
    f = rust_policy(hdsac_bin, tmp_path, "sac", "sac", CASES[4][2]).read_bytes()
    obs, _ = observations(n=8)
    a, b, c = module.Policy(f, 11), module.Policy(f, 11), module.Policy(f, 12)
    run = lambda p: [p.act(o, False) for o in obs]  # noqa: E731
    first = run(a)
    assert first == run(b) and first != run(c)
    assert len({tuple(x) for x in first}) == len(obs)
    assert all(-1.0 <= x <= 1.0 for row in first for x in row)
    a.reseed(11)
    assert run(a) == first
    # deterministic actions take no draw: the stream is where it was
    a.reseed(11)
    det = [a.act(o, True) for o in obs]
    assert run(a) == first and det != first


def test_bad_observations_are_refused(module, hdsac_bin, tmp_path):
    pol = module.Policy(rust_policy(hdsac_bin, tmp_path, "sac", "sac", CASES[4][2]).read_bytes())
    good = np.full(OBS_DIM, 0.5, np.float32)
    for bad, why in [
        (good[:-1], "258 values"),
        (np.append(good, 0.5), "260 values"),
        ([], "0 values"),
        (np.where(np.arange(OBS_DIM) == 7, np.nan, good), "value 7 is NaN"),
        (np.where(np.arange(OBS_DIM) == 9, np.inf, good), "value 9 is inf"),
    ]:
        for deterministic in (True, False):
            with pytest.raises(ValueError, match=why):
                pol.act(bad, deterministic)
    with pytest.raises(ValueError, match="eps"):
        pol.act_with_noise(good, [0.0])
    with pytest.raises(TypeError):
        pol.act("not numbers", True)
    assert len(pol.act(good, True)) == 2


def test_a_policy_file_is_checked_whole(module, hdsac_bin, tmp_path):
    f = rust_policy(hdsac_bin, tmp_path, "sac", "sac", CASES[4][2])
    tensors, meta = read_safetensors(f.read_bytes())
    module.Policy(write_safetensors(tensors, meta))
    nan = {**tensors, "policy.1.bias": np.full_like(tensors["policy.1.bias"], np.nan)}
    cases = {
        "not safetensors": (b"\x08\0\0\0\0\0\0\0{}", "safetensors"),
        "no metadata (a PolicyUpdate)": (write_safetensors(tensors), "format"),
        "another format": (write_safetensors(tensors, {**meta, "format": "x"}), "not hdsac-policy/1"),
        "unknown algorithm": (write_safetensors(tensors, {**meta, "algorithm": "trpo"}), "trpo"),
        "another algorithm's config": (write_safetensors(tensors, {**meta, "algorithm": "ppo"}),
                                       "unknown ppo config key"),
        "another obs size": (write_safetensors(tensors, {**meta, "obs_dim": "4"}), "policy.0.weight"),
        "a layer missing": (write_safetensors({k: v for k, v in tensors.items() if k != "policy.1.bias"}, meta),
                            "policy.1.bias"),
        "a NaN weight": (write_safetensors(nan, meta), "policy.1.bias holds a NaN"),
        "not f32": (write_safetensors(tensors, meta, dtype="F16"), "safetensors"),
    }
    for what, (data, why) in cases.items():
        with pytest.raises(ValueError, match=why):
            module.Policy(data)
    # the bridge's loader names the file, and a file it cannot read
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(write_safetensors(tensors))
    with pytest.raises(PolicyError, match="bad.safetensors.*format"):
        load(str(bad), module=module)
    with pytest.raises(PolicyError, match="cannot read"):
        load(str(tmp_path / "missing.safetensors"), module=module)
    assert load(str(f), 3, hdsac_bin).version == 0
    # a module built before the policy moved into it is named as such
    with pytest.raises(native.NativeModuleError, match="no Policy"):
        load(str(f), module=object())


def test_updates_follow_the_rust_actors_rules(module, hdsac_bin, tmp_path):
    f = rust_policy(hdsac_bin, tmp_path, "default", "hdsac", "")
    pol = module.Policy(f.read_bytes())
    new = module.Policy(rust_policy(hdsac_bin, tmp_path, "seed9", "hdsac", "[algo]\nseed = 9\n").read_bytes())
    obs = observations(n=4)[0]
    window = module.VERSION_WINDOW
    assert window == 16

    def state():
        return pol.version, pol.update_bytes(), [pol.act(o, True) for o in obs]

    def refused(data, version, why):
        before = state()
        with pytest.raises(ValueError, match=why):
            pol.update(data, version)
        assert state() == before, "a refused update changed the policy"

    good = new.update_bytes()
    tensors, _ = read_safetensors(good)
    # the version: newer than the one in use, by at most the window
    refused(good, 0, "version 0 is not above the current 0")
    refused(good, window + 1, f"version {window + 1} is not above the current 0 by 1..={window}")
    refused(good, 2 ** 63, "not above the current 0")
    before = state()
    pol.update(good, window)  # the edge of the window is taken
    assert pol.version == window and state()[2] == [new.act(o, True) for o in obs] != before[2]
    for v in (window, window - 1, 2 * window + 1):  # equal, older, beyond the window
        refused(good, v, f"version {v} is not above the current {window}")
    # the weights: each bad one refuses the whole update (a good tensor comes along in each)
    w0 = {"policy.0.weight": tensors["policy.0.weight"] * 2}
    nan_last = {**w0, "policy.3.bias": np.array([0.0, np.nan, 0.0, 0.0], np.float32)}
    inf = {**w0, "policy.obs_scale": np.full_like(tensors["policy.obs_scale"], np.inf)}
    shape = {**w0, "policy.1.weight": tensors["policy.1.weight"].reshape(128, 512)}
    unknown = {**w0, "policy.9.weight": np.zeros((2, 2), np.float32)}
    critic = {**w0, "q1.0.weight": np.zeros((2, 2), np.float32)}
    for bad, why in [
        (write_safetensors(nan_last), "policy.3.bias holds a NaN"),
        (write_safetensors(inf), "policy.obs_scale holds a NaN or infinite"),
        (write_safetensors(shape), r"policy.1.weight has shape \[128, 512\], the policy \[256, 256\]"),
        (write_safetensors(unknown), "unknown tensor policy.9.weight"),
        (write_safetensors(critic), "unknown tensor q1.0.weight"),
        (write_safetensors(w0, dtype="F16"), "safetensors"),
        (b"\x08\0\0\0\0\0\0\0{}", "safetensors"),
        (b"garbage", "safetensors"),
    ]:
        refused(bad, window + 1, why)
    # part of the layers, as the Rust actor merges them; the file's own bytes are an update too
    pol.update(write_safetensors(w0), window + 1)
    assert pol.version == window + 1
    assert read_safetensors(pol.update_bytes())[0]["policy.0.weight"].tolist() == w0["policy.0.weight"].tolist()
    pol.update(f.read_bytes(), window + 2)
    assert pol.update_bytes() == module.Policy(f.read_bytes()).update_bytes()


def test_the_module_says_its_format():
    hdsac_native = pytest.importorskip("hdsac_native")
    assert hdsac_native.POLICY_FORMAT == FORMAT
    assert policy_metadata(5, 2, "sac", {})["format"] == FORMAT
