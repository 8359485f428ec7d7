"""Issue 20's paired runs on the real MetaDrive: the native simulator (`hdsac sim conform`, from
HDSAC_BIN) against SafeMetaDriveEnv from the same seed, over the first block and over whole
episodes on MetaDrive's own road (hdsac_metadrive/conform.py; the measured differences are in
docs/experiments/metadrive-conformance.md).

- `pose` mode: the native simulator observes MetaDrive's poses; every feature group must agree
  within `conform.TOLERANCE` (the observation function: signs, spawn lane, checkpoints, lidar).
- `action` mode: both drive the same actions; the spawn lane and the steering features must
  agree, and the pose/speed drift of the two dynamics models must stay below
  `conform.ACTION_CEILING`, and per case below `conform.ACTION_TOLERANCE` (what the physics
  slice reached: e.g. 0.23 m, 0.011 rad, 0.28 km/h in `left`).
- `episode` mode: the native expert drives MetaDrive through a whole episode; the native
  simulator, on the exported scenario, observes each of MetaDrive's poses and world snapshots;
  every feature group must hold `conform.EPISODE_TOLERANCE` (the lidar on all but
  `conform.EPISODE_SHARE_OVER` of its values), the route road and lane under the ego and the
  contact / out-of-road / arrival flags must agree at every step.
"""

import pytest

from hdsac_metadrive import conform as C

#: Seed 100 spawns on lane 2, 102 on lane 0 (MetaDrive's random_spawn_lane_index).
SEEDS = [100, 102]
CASES = ["random", "left", "right", "sweep", "brake", "straight"]
STEPS = 80


@pytest.fixture(scope="module")
def rows(hdsac_bin):
    return C.run_cases(hdsac_bin, SEEDS, CASES, STEPS)


def _where(r):
    return f"seed {r['seed']} {r['case']} ({r['mode']})"


def test_every_case_ran_in_both_modes(rows):
    assert sorted((r["seed"], r["case"], r["mode"]) for r in rows) == sorted(
        (s, c, m) for s in SEEDS for c in CASES for m in C.MODES)
    for r in rows:
        # Not vacuous: most of the first block, or up to leaving the road.
        assert r["compared_steps"] >= 15, f"{_where(r)}: only {r['compared_steps']} steps compared"


def test_observation_of_metadrive_poses_agrees_per_feature_group(rows):
    bad = []
    for r in rows:
        if r["mode"] != "pose":
            continue
        for g, v in r["groups"].items():
            if v["first_over"] is not None:
                bad.append(f"{_where(r)}: {g} max {v['max']:.4f} (index {v['at_index']}) over "
                           f"{v['tolerance']} from step {v['first_over']}")
    assert not bad, "\n" + C.summary_table(rows) + "\n" + "\n".join(bad)


def test_same_actions_agree_in_spawn_steering_and_within_the_dynamics_ceiling(rows):
    bad = []
    for r in rows:
        if r["mode"] != "action":
            continue
        if r["spawn_lane"]["native"] != r["spawn_lane"]["metadrive"]:
            bad.append(f"{_where(r)}: spawn lane {r['spawn_lane']}")
        if r["groups"]["steering"]["first_over"] is not None:
            bad.append(f"{_where(r)}: steering max {r['groups']['steering']['max']:.4f}")
        for k, ceiling in C.ACTION_CEILING.items():
            if r["pose"][k]["max"] > ceiling:
                bad.append(f"{_where(r)}: {k} {r['pose'][k]['max']:.3f} over the ceiling {ceiling}")
    assert {r["spawn_lane"]["metadrive"] for r in rows} == {0, 2}
    assert not bad, "\n" + C.summary_table(rows) + "\n" + "\n".join(bad)


def test_metadrive_lidar_rays_run_counter_clockwise_from_the_nose():
    # The convention sim/tests/conformance.rs holds the native lidar to.
    with C.MetaDrive([102], traffic_density=0.0) as md:
        probes = md.lidar_probe(102, [(10.0, 0.0), (0.0, 10.0), (0.0, -10.0)])
    assert [p["nearest"] for p in probes] == [0, 60, 180]
    assert all(abs(p["nearest_fraction"] - 0.196) < 0.005 for p in probes)


def test_same_actions_keep_the_physics_slice_tolerances(rows):
    bad = []
    for r in rows:
        if r["mode"] != "action":
            continue
        bad += [f"{_where(r)}: {gap}" for gap in C.action_gaps_over_tolerance(r)]
    assert not bad, "\n" + C.summary_table(rows) + "\n" + "\n".join(bad)


def test_metadrive_ego_forces_are_the_native_ones():
    # sim/tests/conformance.rs holds the native side to these (metadrive_vehicle_forces).
    got = C.vehicle_forces([100, 102, 1000])
    assert {s: (round(v["engine"], 3), round(v["brake"], 3), v["objects_before_ego"]) for s, v in got.items()} == {
        100: (799.237, 129.237, 24), 102: (820.085, 150.085, 2), 1000: (837.284, 167.284, 12)}


#: Whole episodes: 1000 drives an out ramp and two intersections (370 steps), 1003 a curve, a
#: roundabout and an in ramp, past a row of cones (452 steps); neither meets MetaDrive 0.4.3's
#: blocked out ramp. Before the whole-episode fixes, 13 of their steps were localised on another
#: road (checkpoints apart by up to 1.0) and 0.64% / 0.59% of their lidar values were apart.
EPISODE_SEEDS = [1000, 1003]


@pytest.fixture(scope="module")
def episodes(hdsac_bin):
    return C.run_episodes(hdsac_bin, EPISODE_SEEDS, steps=1000)


def test_whole_episodes_on_metadrives_road_agree_in_every_feature_group(episodes):
    assert [r["seed"] for r in episodes] == EPISODE_SEEDS
    bad = []
    for r in episodes:
        where = f"seed {r['seed']} (blocks {r['blocks']})"
        # Not vacuous: the native expert takes MetaDrive to its destination.
        assert r["end"]["metadrive"] == "success" and r["compared_steps"] >= 300, (where, r["end"])
        assert not r["blocked_out_ramps"], where
        bad += [f"{where}: {gap}" for gap in C.episode_gaps(r)]
        for what in ("route_index_apart", "lane_apart"):
            if r[what]:
                bad.append(f"{where}: {what} at steps {r[what][:10]}")
        for flag, steps in r["flags_apart"].items():
            if steps:
                bad.append(f"{where}: {flag} apart at steps {steps[:10]}")
    assert not bad, "\n" + C.episode_table(episodes) + "\n" + "\n".join(bad)
