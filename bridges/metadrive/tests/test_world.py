"""The scenario files and world snapshots of docs/SCENARIO_FILE.md, checked on the real MetaDrive:
the geometry written rebuilds MetaDrive's own lanes, every string MetaDrive uses is mapped, every
road, lane and object the file names exists, the ego's kinematics agree with its motion, and the
fixtures under sim/tests/fixtures are what the exporter writes now.

The seed sets are the two the project drives (test 1000..1049, train 100..119): the mappings
(line types, block ids, object classes) are claimed for them, so they are surveyed whole.
"""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("metadrive")

from hdsac_metadrive import world as W  # noqa: E402
from hdsac_metadrive.env import env_config, make_env  # noqa: E402

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIXTURES = os.path.join(HERE, "..", "..", "sim", "tests", "fixtures")
SEED_SETS = [(1000, 50), (100, 20)]
#: What the loader allows between a rebuilt lane and MetaDrive's samples.
POS_TOL_M = 0.01
HEADING_TOL_RAD = 1e-3
#: Points per lane compared with MetaDrive's own `lane.position` (beyond the file's 3 samples).
DENSE = 9
DT = 0.1  # decision_repeat 5 x physics_world_step_size 0.02


def _env(first, count):
    return make_env(env_config(start_seed=first, num_scenarios=count, traffic_density=0.05,
                               horizon=1000, accident_prob=0.8))


def _survey_seed(env):
    """What the tests compare about one seed, read while its map is alive."""
    m = env.current_map
    owners = {}
    for b in m.blocks:
        for f, tos in b.block_network.graph.items():
            for t, lanes in tos.items():
                owners.setdefault((f, t), set()).add(b.block_index)
    dense = {}
    raw_lines = set()
    for f, tos in m.road_network.graph.items():
        for t, lanes in tos.items():
            for i, lane in enumerate(lanes):
                raw_lines.update(str(lt) for lt in lane.line_types)
                dense[(f, t, i)] = [
                    (float(s), *map(float, lane.position(s, 0.0)), float(lane.heading_theta_at(s)))
                    for s in np.linspace(0.0, lane.length, DENSE)
                ]
    objects = sorted(type(o).__name__ + ("(broken down)" if getattr(o, "break_down", False) else "")
                     for o in env.engine.object_manager.spawned_objects.values())
    return {"doc": W.export_scenario(env), "owners": owners, "dense": dense,
            "raw_lines": raw_lines, "objects": objects, "ego_lane": env.agent.lane_index}


@pytest.fixture(scope="module")
def surveys():
    """seed -> survey, over both seed sets (one env at a time: MetaDrive's engine is a
    singleton, so each is closed before the next and before `live` opens its own)."""
    out = {}
    for first, count in SEED_SETS:
        env = _env(first, count)
        try:
            for seed in range(first, first + count):
                env.reset(seed=seed)
                out[seed] = _survey_seed(env)
        finally:
            env.close()
    return out


@pytest.fixture(scope="module")
def live(surveys):
    """An env of seed 1003 for the tests that drive (after `surveys` has closed its envs)."""
    env = _env(1003, 1)
    yield env
    env.close()


def _lanes(doc):
    return {(r["from"], r["to"]): r["lanes"] for r in doc["roads"]}


def rebuild(lane, s):
    """The format's reading of a LANE: the centre point and heading at s."""
    if lane["shape"] == "straight":
        (x0, y0), (x1, y1) = lane["start"], lane["end"]
        h = math.atan2(y1 - y0, x1 - x0)
        return x0 + s * math.cos(h), y0 + s * math.sin(h), h
    sign = -1.0 if lane["clockwise"] else 1.0
    phi = lane["start_phase"] + sign * s / lane["radius"]
    cx, cy = lane["center"]
    return cx + lane["radius"] * math.cos(phi), cy + lane["radius"] * math.sin(phi), phi + sign * math.pi / 2


def left_normal(lane, s):
    _, _, h = rebuild(lane, s)
    return np.array([-math.sin(h), math.cos(h)])


def _close(lane, s, x, y, h, where):
    rx, ry, rh = rebuild(lane, s)
    assert math.hypot(rx - x, ry - y) < POS_TOL_M, f"{where} s={s}: rebuilt ({rx}, {ry}) vs ({x}, {y})"
    assert abs(W.wrap(rh - h)) < HEADING_TOL_RAD, f"{where} s={s}: rebuilt heading {rh} vs {h}"


def test_every_lane_rebuilds_metadrives_own_centre_line(surveys):
    arcs = {True: 0, False: 0}
    for seed, sv in surveys.items():
        lanes = _lanes(sv["doc"])
        for (f, t, i), dense in sv["dense"].items():
            lane = lanes[(f, t)][i]
            where = f"seed {seed} lane {f}->{t}[{i}] ({lane['shape']})"
            for s, x, y, h in dense + [tuple(p) for p in lane["samples"]]:
                _close(lane, s, x, y, h, where)
            assert [p[0] for p in lane["samples"]] == pytest.approx(
                [0.0, dense[-1][0] / 2, dense[-1][0]]), where
            if lane["shape"] == "arc":
                arcs[lane["clockwise"]] += 1
                assert lane["sweep"] > 0 and lane["radius"] > 0, where
                # sweep is MetaDrive's angle: the arc's length is radius x sweep.
                assert lane["radius"] * lane["sweep"] == pytest.approx(dense[-1][0]), where
                assert -math.pi < lane["start_phase"] <= math.pi, where
    assert arcs[True] > 100 and arcs[False] > 100, arcs  # both turning directions exercised


def test_every_line_type_string_is_mapped(surveys):
    met = set().union(*(sv["raw_lines"] for sv in surveys.values()))
    assert met == set(W.LINE_TYPES), f"met {sorted(met)}"
    for seed, sv in surveys.items():
        assert not [u for u in sv["doc"]["unexpressed"] if u["what"].startswith("line type")], seed
        for r in sv["doc"]["roads"]:
            for lane in r["lanes"]:
                assert {lane["line_left"], lane["line_right"]} <= {"none", "broken", "continuous", "side"}
    # (left, right) in the driving direction: the first road's lane 0 runs along the centre line
    # (continuous), its outermost lane along the road's edge (side).
    first = _lanes(surveys[1003]["doc"])[(">", ">>")]
    assert (first[0]["line_left"], first[-1]["line_right"]) == ("continuous", "side")


def test_blocks_and_their_roads(surveys):
    kinds = set()
    for seed, sv in surveys.items():
        doc = sv["doc"]
        assert [b["index"] for b in doc["blocks"]] == list(range(len(doc["blocks"])))
        assert doc["blocks"][0]["kind"] == "first"
        assert doc["source"]["blocks"] == len(doc["blocks"]) - 1
        kinds.update(b["kind"] for b in doc["blocks"])
        assert not [u for u in doc["unexpressed"] if u["what"].startswith("block kind")], seed
        for r in doc["roads"]:
            built_by = sv["owners"][(r["from"], r["to"])]
            if W.node_block(r["from"]) or W.node_block(r["to"]):
                # The node-name rule is the block that built the road.
                assert built_by == {r["block"]}, (seed, r["from"], r["to"], built_by)
                for node in (r["from"], r["to"]):
                    b = W.node_block(node)
                    if b is not None and b[0] == r["block"]:
                        assert W.BLOCK_KINDS[b[1]] == doc["blocks"][b[0]]["kind"], (seed, node)
            else:
                assert (r["from"], r["to"]) == ("decoration", "decoration_"), (seed, r["from"])
                assert r["block"] in built_by
    assert kinds == set(W.BLOCK_KINDS.values())


def test_decoration_roads_are_ramp_tapers_and_counted(surveys):
    taper = "lane shape ExtendingLane"
    for seed, sv in surveys.items():
        doc = sv["doc"]
        deco = _lanes(doc).get(("decoration", "decoration_"), [])
        assert sum(u["count"] for u in doc["unexpressed"] if u["what"].startswith(taper)) == len(deco)
        ramps = [b["index"] for b in doc["blocks"] if b["kind"] in ("in_ramp", "out_ramp")]
        assert bool(deco) == bool(ramps), seed
        mixed = [u for u in doc["unexpressed"] if u["what"].startswith("road decoration")]
        assert bool(mixed) == (len(sv["owners"].get(("decoration", "decoration_"), ())) > 1), seed
    # Seeds 113 and 119 each have two ramps, whose tapers share the one decoration road.
    assert all(any(u["what"].startswith("road decoration") for u in surveys[s]["doc"]["unexpressed"])
               for s in (113, 119))


def test_route_and_spawn_are_in_the_network(surveys):
    for seed, sv in surveys.items():
        doc = sv["doc"]
        lanes = _lanes(doc)
        route = doc["route"]
        assert route[:3] == [">", ">>", ">>>"] and len(route) >= 4, seed
        for a, b in zip(route, route[1:]):
            assert (a, b) in lanes, f"seed {seed}: route road {a}->{b} not in roads"
        sp = doc["spawn"]
        assert (sp["from"], sp["to"], sp["lane"]) == tuple(sv["ego_lane"]), seed
        lane = lanes[(sp["from"], sp["to"])][sp["lane"]]
        x, y, h = rebuild(lane, sp["longitudinal"])
        assert math.hypot(x - sp["position"][0], y - sp["position"][1]) < POS_TOL_M, seed
        assert abs(W.wrap(h - sp["heading"])) < HEADING_TOL_RAD, seed
        ego = doc["ego"]
        # The per-seed draws of DefaultVehicle's parameter space (BoxSpace 750..850, 80..180).
        assert 750 <= ego["engine_force"] <= 850 and 80 <= ego["brake_force"] <= 180, ego
        assert (ego["max_speed_kmh"], ego["length"], ego["width"]) == (80.0, 4.515, 1.852)
    assert len({sv["doc"]["ego"]["engine_force"] for sv in surveys.values()}) == len(surveys)


def test_objects_are_the_accident_scenes(surveys):
    sizes = {"cone": (0.4, 0.4), "warning_triangle": (1.0, 1.0), "barrier": (0.3, 2.0)}
    kinds = set()
    for seed, sv in surveys.items():
        doc = sv["doc"]
        objects = doc["objects"]
        kinds.update(o["kind"] for o in objects)
        assert len(objects) == len(sv["objects"])
        broken = [o for o in objects if o["kind"] == "broken_down_vehicle"]
        assert len(broken) == sum(n.endswith("(broken down)") for n in sv["objects"]), seed
        # Each broken-down car has its warning triangle (10 m behind it).
        assert len(broken) == sum(o["kind"] == "warning_triangle" for o in objects), seed
        for o in objects:
            if o["kind"] in sizes:
                assert (o["length"], o["width"]) == sizes[o["kind"]], o
            else:
                assert 4.0 < o["length"] < 6.0 and 1.6 < o["width"] < 2.4, o
        cones = sum(o["kind"] == "cone" for o in objects)
        assert sum(u["count"] for u in doc["unexpressed"] if u["what"].startswith("TrafficCone")) == cones
    assert kinds == {"cone", "warning_triangle", "barrier", "broken_down_vehicle"}


def test_traffic_is_on_lanes_of_the_network(surveys):
    sizes = set()
    for seed, sv in surveys.items():
        lanes = _lanes(sv["doc"])
        for v in sv["doc"]["traffic"]:
            sizes.add(v["size"])
            assert (v["from"], v["to"]) in lanes, (seed, v)
            lane = lanes[(v["from"], v["to"])][v["lane"]]
            x, y, _ = rebuild(lane, v["longitudinal"])
            p = np.array([x, y]) + v["lateral"] * left_normal(lane, v["longitudinal"])
            assert np.linalg.norm(p - v["position"]) < POS_TOL_M, (seed, v)
            # Trigger mode: every car waits for the ego to enter a road of the network.
            assert v["trigger"] is not None and tuple(v["trigger"]) in lanes, (seed, v)
            assert v["speed"] == 0.0
    assert sizes == {"S", "M", "L", "XL"}


def test_lateral_is_left_positive(live):
    """A traffic car put 0.8 m left of its lane's centre (the format's left normal) is written
    with lateral +0.8, on a straight and on an arc of each turning direction."""
    live.reset(seed=1003)
    lanes = _lanes(W.export_scenario(live))
    net = live.current_map.road_network
    shapes = set()
    for v in live.engine.traffic_manager.spawned_objects.values():
        lane = lanes[v.lane_index[:2]][v.lane_index[2]]
        s = v.lane.local_coordinates(v.position)[0]
        x, y, _ = rebuild(lane, s)
        v.set_position(tuple(np.array([x, y]) + 0.8 * left_normal(lane, s)))
        rec = W.vehicle_record(v)
        assert rec["lateral"] == pytest.approx(0.8, abs=1e-3), rec
        assert rec["longitudinal"] == pytest.approx(s, abs=1e-3), rec
        shapes.add((lane["shape"], lane.get("clockwise")))
    # MetaDrive's own lateral is right-positive: its lateral +1 is 1 m right of the centre.
    for f, t in [(">", ">>"), (">>>", "1C0_0_")]:
        md = net.get_lane((f, t, 0))
        p = np.array(md.position(2.0, 1.0)) - np.array(md.position(2.0, 0.0))
        assert p @ left_normal(lanes[(f, t)][0], 2.0) == pytest.approx(-1.0)
    assert {("straight", None), ("arc", True)} <= shapes, shapes


def test_snapshots_are_finite_json_and_agree_with_the_motion(live):
    """Over drives straight, turning and braking: velocity (m/s, world frame) and yaw rate
    (rad/s, counter-clockwise) agree with the displacement and heading change of each step,
    steering is the front wheel angle (action x 40 degrees, in radians).

    Measured on seed 1003: |displacement/dt - mean velocity| <= 0.3 |velocity change| + 0.001
    m/s (Bullet's positions lag its velocities by ~0.03 s: 0.04 m/s accelerating at 1.4 m/s^2,
    0.25 m/s braking at 8 m/s^2), |heading change/dt - mean yaw rate| <= 0.01 rad/s.
    """
    for act in ([0.0, 0.5], [0.5, 0.5], [-0.4, 1.0]):
        live.reset(seed=1003)
        prev = W.world_snapshot(live, 0, (0.0, 0.0))
        turned = 0.0
        for k in range(1, 60):
            a = act if k < 40 else [act[0], -0.5]
            _, _, terminated, truncated, _ = live.step(a)
            cur = W.world_snapshot(live, k, a)
            json.loads(json.dumps(cur, allow_nan=False))
            e0, e1 = prev["ego"], cur["ego"]
            assert (cur["step"], e1["last_action"]) == (k, a)
            v0, v1 = np.array(e0["velocity"]), np.array(e1["velocity"])
            moved = (np.array(e1["position"]) - np.array(e0["position"])) / DT
            assert np.linalg.norm(moved - (v0 + v1) / 2) <= 0.3 * np.linalg.norm(v1 - v0) + 0.02, (act, k)
            turn = W.wrap(e1["heading"] - e0["heading"]) / DT
            assert turn == pytest.approx((e0["yaw_rate"] + e1["yaw_rate"]) / 2, abs=0.02), (act, k)
            assert e1["steering"] == pytest.approx(math.radians(40.0 * a[0]), abs=1e-6)
            turned += abs(turn) * DT
            prev = cur
            if terminated or truncated:
                break
        assert (turned > 0.1) == (act[0] != 0.0), (act, turned)  # 0.2 rad before [-0.4, 1] leaves the road
        assert {o["kind"] for o in cur["objects"]} == {"cone"}  # seed 1003: one cone zone


def test_the_fixtures_are_what_the_exporter_writes(tmp_path):
    """sim/tests/fixtures' seed-1003 files (the Rust loader's tests read them) are current: the
    command, in a fresh process, writes them byte for byte."""
    subprocess.run([sys.executable, "-m", "hdsac_metadrive", "export-scenario", "--seeds", "1003..1003",
                    "-o", str(tmp_path), "--steps", "30", "--world-every", "30", "--action", "0,0.5"],
                   check=True, cwd=HERE, timeout=300, capture_output=True)
    assert sorted(os.listdir(tmp_path)) == ["scenario-1003.json", "world-1003-0000.json",
                                            "world-1003-0030.json"]
    for ours, fixture in [("scenario-1003.json", "metadrive-scenario-1003.json"),
                          ("world-1003-0030.json", "metadrive-world-1003.json")]:
        with open(tmp_path / ours) as a, open(os.path.join(FIXTURES, fixture)) as b:
            assert a.read() == b.read(), f"{fixture} is stale: regenerate it (bridges/metadrive/README.md)"
