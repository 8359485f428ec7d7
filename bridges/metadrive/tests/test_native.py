"""The extension module hdsac_native (the sim crate's expert and simulated human, pyo3) on the
real MetaDrive: built from this checkout, equal to the Rust crate on the same inputs, driving
MetaDrive to its destination, refusing bad input and a build from another hdsac."""

import json
import math
import os
import stat
import subprocess

import pytest

from hdsac_metadrive import native
from hdsac_metadrive.human import clip_action

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIXTURES = os.path.join(HERE, "..", "..", "sim", "tests", "fixtures")
SCENARIO = os.path.join(FIXTURES, "metadrive-scenario-1003.json")
WORLD = os.path.join(FIXTURES, "metadrive-world-1003.json")


@pytest.fixture(scope="module")
def module(hdsac_bin):
    return native.load_module(hdsac_bin)


def read(path):
    with open(path) as f:
        return f.read()


def rust_judge(hdsac_bin, action, world=WORLD):
    out = subprocess.run(
        [hdsac_bin, "sim", "judge", "--scenario-file", SCENARIO, "--world", world, "--action",
         f"{action[0]},{action[1]}"],
        check=True, capture_output=True, text=True, timeout=60)
    return json.loads(out.stdout)


@pytest.mark.parametrize("action", [(0.0, 0.69), (-1.0, 1.0), (0.3, -0.2), (0.0, 1.0)])
def test_the_module_judges_as_the_rust_crate(module, hdsac_bin, action):
    want = rust_judge(hdsac_bin, action)
    human = module.NativeHuman(read(SCENARIO))
    human.place(read(WORLD))
    got = human.judge(action)
    for key in ("takeover", "takeover_start", "agent_action_unsafe"):
        assert got[key] == want[key], (key, got, want)
    for key in ("mean", "std", "a_h"):
        assert got[key] == pytest.approx(want[key], abs=1e-6), (key, got, want)
    assert human.observation() == pytest.approx(want["observation"], abs=1e-6)
    expert = module.NativeExpert(read(SCENARIO))
    expert.place(read(WORLD))
    mean, std = expert.act()
    assert list(mean) == pytest.approx(want["mean"], abs=1e-6)
    assert list(std) == pytest.approx(want["std"], abs=1e-6)


def test_an_action_far_from_the_expert_is_taken_over_and_a_close_one_is_not(module, hdsac_bin):
    human = module.NativeHuman(read(SCENARIO))
    human.place(read(WORLD))
    mean = rust_judge(hdsac_bin, (0.0, 0.0))["mean"]
    assert not human.judge(tuple(mean))["takeover"]
    human.reset()
    v = human.judge((-1.0, 1.0))
    assert v["takeover"] and v["takeover_start"], v


def test_bad_worlds_and_scenarios_are_refused_naming_what(module):
    human = module.NativeHuman(read(SCENARIO))
    world = json.loads(read(WORLD))
    world["traffic"][0]["from"] = "nowhere"
    with pytest.raises(ValueError, match="nowhere"):
        human.place(json.dumps(world))
    world = json.loads(read(WORLD))
    world["ego"]["velocity"][0] = math.nan
    with pytest.raises(ValueError, match="velocity"):
        human.place(json.dumps(world))
    scenario = json.loads(read(SCENARIO))
    scenario["version"] = 2
    with pytest.raises(ValueError, match="version 2"):
        module.NativeHuman(json.dumps(scenario))
    with pytest.raises(ValueError, match="not finite"):
        human.judge((math.inf, 0.0))
    with pytest.raises(ValueError, match="human knobs"):
        module.NativeHuman(read(SCENARIO), json.dumps({"takeover": {"free_levle": 0.9}}))


def test_a_module_of_another_hdsac_is_refused(tmp_path):
    fake = tmp_path / "hdsac"
    fake.write_text("#!/bin/sh\necho hdsac 9.9.9\n")
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    with pytest.raises(native.NativeModuleError, match="9.9.9"):
        native.load_module(str(fake))


def test_the_native_expert_drives_metadrive_to_the_destination(hdsac_bin):
    from hdsac_metadrive.expert_eval import evaluate

    r = evaluate(1000, 2, 1000, 0.05, "mean", progress=False, hdsac_bin=hdsac_bin)
    assert r["success_rate"] == 1.0, r["per_episode"]
    assert r["episodic_cost"] == 0.0, r["per_episode"]
    assert r["blocked_seeds"] == []


def test_the_blocked_out_ramp_defect_is_found_where_it_is(hdsac_bin):
    """Seed 1019's out ramp (block 2) heads -y: its taper's line lies across the road; 1000's
    heads +x (block 1), where the taper lies along the road."""
    from hdsac_metadrive.env import env_config, make_env
    from hdsac_metadrive.world import blocked_out_ramps

    env = make_env(env_config(start_seed=1000, num_scenarios=50, traffic_density=0.05, horizon=1000))
    try:
        env.reset(seed=1019)
        blocked = blocked_out_ramps(env)
        assert [b["block"] for b in blocked] == [2], blocked
        # The line the native expert ran into there (docs/experiments/metadrive-native-expert.md).
        x, y = blocked[0]["at"]
        assert 56.0 < x < 69.0 and -46.0 < y < -42.0, blocked
        env.reset(seed=1000)
        assert blocked_out_ramps(env) == []
        # The native human on MetaDrive's world: a reset builds the copy, a judged step
        # places MetaDrive's state in it.
        human = native.NativeHuman(module=native.load_module(hdsac_bin))
        human.reset(env)
        v = human.judge(env, (0.0, 0.5))
        assert all(math.isfinite(x) for x in v.a_h), v
    finally:
        env.close()
