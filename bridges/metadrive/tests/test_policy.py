"""The onboard actor's numpy policy against the Rust actor (`hdsac policy init` writes the
weights a session starts with, `hdsac policy act` computes the Rust actor's actions from them),
and the refusals of safetensors bytes and PolicyUpdates."""

import json
import struct
import subprocess

import numpy as np
import pytest

from hdsac_metadrive.policy import FORMAT, Policy, PolicyError, read_safetensors, write_safetensors

OBS_DIM = 259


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
    # (name, algorithm, session-file text): the session's default H-DSAC (256 x 3, GELU),
    # a small ReLU one with a narrow log_std range (its clamps are hit), one pooling its lidar,
    # PVP's tanh head,
    # SAC's Gaussian
    ("hdsac-default", "hdsac", ""),
    ("hdsac-relu", "hdsac",
     '[algo]\nhidden = [32, 16]\nactivation = "relu"\nlog_std_min = -0.3\nlog_std_max = 0.1\nseed = 7\n'),
    # lidar min-pooled in sectors of 7 rays (the last of the 35 has 2)
    ("hdsac-pooled", "hdsac", "[algo]\nhidden = [32, 32]\nobs_pool_tail = 240\nobs_pool_width = 7\n"),
    ("pvp", "pvp", "[algo]\nhidden = [32, 32]\nexploration_noise = 0.3\n"),
    ("sac", "sac", "[algo]\nhidden = [24]\n"),
]


@pytest.mark.parametrize("name,algo,toml", CASES, ids=[c[0] for c in CASES])
def test_numpy_policy_acts_as_the_rust_actor(hdsac_bin, tmp_path, name, algo, toml):
    f = rust_policy(hdsac_bin, tmp_path, name, algo, toml)
    pol = Policy.from_file(str(f))
    obs, eps = observations()
    want_det, want_sto = rust_actions(hdsac_bin, tmp_path, f, obs, eps)
    det = np.array([pol.mean_action(o) for o in obs])
    sto = np.array([pol.act_with_noise(o, e) for o, e in zip(obs, eps)])
    # f32 both sides; Rust's GELU uses a rational tanh accurate to a few ulp, faer sums in
    # another order
    print(f"{name}: max |numpy - Rust| {np.abs(det - want_det).max():.2e} (mean), "
          f"{np.abs(sto - want_sto).max():.2e} (sampled)")
    np.testing.assert_allclose(det, want_det, rtol=0, atol=5e-6)
    np.testing.assert_allclose(sto, want_sto, rtol=0, atol=5e-6)
    assert np.abs(det).max() > 0.05 and not np.allclose(det, sto)  # the cases say something
    # the check can fail: the other activation, or the noise ignored, is far off
    other = Policy.from_file(str(f))
    other.activation = "relu" if pol.activation == "gelu" else "gelu"
    swapped = np.array([other.mean_action(o) for o in obs])
    assert np.abs(swapped - want_det).max() > 1e-3
    assert np.abs(det - want_sto).max() > 1e-3


def test_the_observation_map_is_applied_as_the_rust_actor_does(hdsac_bin, tmp_path):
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
    pol = Policy.from_file(str(mapped))
    det = np.array([pol.mean_action(o) for o in obs])
    sto = np.array([pol.act_with_noise(o, e) for o, e in zip(obs, eps)])
    # the map multiplies inputs by up to 20 (and the saturating half of `observations` by 40
    # more), so the summation-order differences grow with them
    np.testing.assert_allclose(det, want_det, rtol=0, atol=3e-5)
    np.testing.assert_allclose(sto, want_sto, rtol=0, atol=3e-5)
    # the map matters: without it the actions are others
    unmapped = Policy.from_file(str(f))
    assert np.abs(np.array([unmapped.mean_action(o) for o in obs]) - want_det).max() > 1e-3
    # and one of the pair alone is refused
    del tensors["policy.obs_scale"]
    with pytest.raises(PolicyError, match="obs_shift without policy.obs_scale"):
        Policy.from_bytes(write_safetensors(tensors, meta))


def test_the_cases_reach_the_clamps_and_saturate(hdsac_bin, tmp_path):
    f = rust_policy(hdsac_bin, tmp_path, "relu", "hdsac", CASES[1][2])
    pol = Policy.from_file(str(f))
    assert (pol.log_std_min, pol.log_std_max) == (np.float32(-0.3), np.float32(0.1))
    obs, eps = observations()
    raw = np.array([pol.forward(o)[2:] for o in obs])
    # the comparison above went through both clamps of log_std ...
    assert (raw > pol.log_std_max).any() and (raw < pol.log_std_min).any()
    # ... and near-saturated actions
    sto = np.array([pol.act_with_noise(o, e) for o, e in zip(obs, eps)])
    assert np.abs(sto).max() > 0.99


def tiny(activation="gelu", head="tanh_gaussian", obs_dim=3, seed=0, **extra):
    rng = np.random.default_rng(seed)
    sizes = [obs_dim, 5, 4 if head == "tanh_gaussian" else 2]
    t = {}
    for l, (i, o) in enumerate(zip(sizes[:-1], sizes[1:])):
        t[f"policy.{l}.weight"] = rng.uniform(-1, 1, (o, i)).astype(np.float32)
        t[f"policy.{l}.bias"] = rng.uniform(-1, 1, o).astype(np.float32)
    spec = dict(activation=activation, head=head)
    spec.update(dict(log_std_min=-20.0, log_std_max=0.5) if head == "tanh_gaussian" else dict(exploration_noise=0.1))
    spec.update(extra)
    meta = dict(format=FORMAT, obs_dim=str(obs_dim), action_dim="2", policy=json.dumps(spec))
    return t, meta


def test_safetensors_round_trip_and_refusals():
    t, meta = tiny()
    data = write_safetensors(t, meta)
    back, m = read_safetensors(data)
    assert m == meta and set(back) == set(t)
    assert all(np.array_equal(back[k], t[k]) for k in t)
    n = struct.unpack("<Q", data[:8])[0]
    header = json.loads(data[8 : 8 + n])

    def with_header(h, body=None):
        raw = json.dumps(h).encode()
        return struct.pack("<Q", len(raw)) + raw + (data[8 + n :] if body is None else body)

    name = "policy.0.weight"
    bad = {
        "short": data[:5],
        "header longer than the file": struct.pack("<Q", len(data)) + data[8:],
        "not json": struct.pack("<Q", 3) + b"{x]",
        "not f32": with_header({**header, name: {**header[name], "dtype": "F16"}}),
        "bytes do not fit the shape": with_header({**header, name: {**header[name], "shape": [5, 4]}}),
        "a gap": with_header(header, data[8 + n :] + b"\0\0\0\0"),
        "offsets overlap": with_header({**header, name: {**header[name], "data_offsets": [0, 60]},
                                        "policy.0.bias": {**header["policy.0.bias"], "data_offsets": [0, 20]}}),
    }
    for what, b in bad.items():
        with pytest.raises(PolicyError):
            read_safetensors(b)
        with pytest.raises(PolicyError):
            Policy.from_bytes(b)


def test_a_policy_file_is_checked_whole():
    t, meta = tiny()
    Policy.from_bytes(write_safetensors(t, meta))
    cases = {
        "no metadata": (t, None),
        "other format": (t, {**meta, "format": "x"}),
        "unknown tensor": ({**t, "q1.0.weight": t["policy.0.weight"]}, meta),
        "a bias missing": ({k: v for k, v in t.items() if k != "policy.1.bias"}, meta),
        "a layer missing": ({k: v for k, v in t.items() if not k.startswith("policy.0")}, meta),
        "layers do not chain": ({**t, "policy.1.weight": np.zeros((4, 6), np.float32)}, meta),
        "another obs size": (t, {**meta, "obs_dim": "4"}),
        "unknown head": (t, {**meta, "policy": json.dumps(dict(activation="gelu", head="beta"))}),
        "unknown activation": (t, {**meta, "policy": json.dumps(dict(activation="swish", head="tanh_gaussian",
                                                                      log_std_min=-20, log_std_max=0.5))}),
        "a head without its constants": (t, {**meta, "policy": json.dumps(dict(activation="gelu", head="tanh_gaussian"))}),
    }
    for what, (tensors, m) in cases.items():
        with pytest.raises(PolicyError):
            Policy.from_bytes(write_safetensors(tensors, m))


def test_updates_are_all_or_nothing_and_only_newer():
    t, meta = tiny()
    pol = Policy.from_bytes(write_safetensors(t, meta))
    obs = np.array([0.3, -0.7, 0.2], np.float32)
    before = pol.mean_action(obs)
    new, _ = tiny(seed=1)
    # a good tensor with a bad one: nothing changes
    for bad in [
        {"policy.0.weight": new["policy.0.weight"], "policy.1.weight": np.zeros((4, 4), np.float32)},
        {"policy.0.weight": new["policy.0.weight"], "policy.7.bias": np.zeros(4, np.float32)},
    ]:
        with pytest.raises(PolicyError):
            pol.update(write_safetensors(bad), 1)
        assert pol.version == 0 and np.array_equal(pol.mean_action(obs), before)
    with pytest.raises(PolicyError):
        pol.update(b"\x08\0\0\0\0\0\0\0{}", 1)  # a header length beyond the bytes
    pol.update(write_safetensors(new), 2)
    assert pol.version == 2 and not np.array_equal(pol.mean_action(obs), before)
    after = pol.mean_action(obs)
    for v in (1, 2):  # not newer
        with pytest.raises(PolicyError):
            pol.update(write_safetensors(t), v)
    assert np.array_equal(pol.mean_action(obs), after)
    # part of the layers, as the Rust actor merges them
    pol.update(write_safetensors({"policy.1.bias": t["policy.1.bias"]}), 3)
    assert pol.version == 3 and np.array_equal(pol.layers[1][1], t["policy.1.bias"])


def test_heads():
    obs = np.array([0.3, -0.7, 0.2], np.float32)
    t, meta = tiny(head="tanh")
    pol = Policy.from_bytes(write_safetensors(t, meta))
    u = pol.forward(obs)
    assert np.array_equal(pol.mean_action(obs), np.tanh(u))
    e = np.array([30.0, -0.5], np.float32)
    assert np.allclose(pol.act_with_noise(obs, e), np.clip(np.tanh(u) + np.float32(0.1) * e, -1, 1))
    assert pol.act_with_noise(obs, e)[0] == 1.0
    t, meta = tiny(log_std_min=-1.0, log_std_max=-0.5)
    pol = Policy.from_bytes(write_safetensors(t, meta))
    out = pol.forward(obs)
    e = np.array([1.0, 1.0], np.float32)
    std = np.exp(np.clip(out[2:], -1.0, -0.5))
    assert np.allclose(pol.act_with_noise(obs, e), np.tanh(out[:2] + std * e))
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    a = pol.act(obs, False, rng_a)
    assert np.array_equal(a, pol.act_with_noise(obs, rng_b.standard_normal(2, dtype=np.float32)))
    assert np.array_equal(pol.act(obs, True), np.tanh(out[:2]))
