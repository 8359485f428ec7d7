"""Paired runs, native simulator against the real MetaDrive (issue 20's conformance suite).

For each seed and case, `hdsac sim conform` drives the native simulator and writes its per-step
record (observation, pose, speed, cost, crash flags, termination) and the actions it applied;
the same actions are replayed on MetaDrive's `SafeMetaDriveEnv` for the same seed, with the
bridge's config (`env.env_config`), and recorded the same way; the two records are compared per
feature group over the first block (the only part of the map both simulators build alike).

    python conform.py --hdsac target/debug/hdsac --seeds 100..104 --steps 80
    python conform.py --cases random,left --seeds 102 --json-out report.json --keep-records DIR

Whole episodes on MetaDrive's own road (`--episodes`): for each seed MetaDrive exports its
scenario right after the reset (`world.export_scenario`) and the native expert drives it
(`native.NativeExpert`) to the episode's end (or `--steps`), recording every step's pose,
observation and world snapshot (`world.world_snapshot`); then the native simulator, on that
scenario (`hdsac sim conform --scenario-file F --poses P`), observes each pose with its whole
world placed (`Env::place_world`: ego, traffic, objects), and every feature group is compared at
every step (`compare_episode`: per group the max and mean gap, the step, index and block of the
max, the share of values over `EPISODE_TOLERANCE`), with the route road, the lane and the flags.

    python conform.py --hdsac target/debug/hdsac --episodes --seeds 1000..1004 --keep-records DIR

MetaDrive's world frame here is the native one shifted: both have x along the first road and
y to the driver's left (steering left raises y and the heading on both), MetaDrive's lane 0
(next to the centre line) lies at y = (lanes - 1) * lane width, the native one at
y = -lane width / 2 (the centre line at 0). Poses are compared after that shift
(`FRAME_SHIFT_Y`, 8.75 m).

Two modes: `action` replays the actions (the whole loop: dynamics, then the observation of
where each simulator got to), `pose` observes MetaDrive's recorded poses natively
(`hdsac sim conform --poses`: the observation function alone, the dynamics taken out).

Also here: `lidar_probe` (which ray sees an object placed at a known bearing) and `nav_probe`
(the navigation values on a curve of known turning sense), MetaDrive's half of the sim's unit
tests of those features.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
from typing import Dict, List, Optional, Sequence, Tuple

#: Feature groups of the 259 observation values: (name, first index, end index).
GROUPS: List[Tuple[str, int, int]] = [
    ("side", 0, 2),
    ("heading", 2, 3),
    ("speed", 3, 4),
    ("steering", 4, 7),
    ("yaw_rate", 7, 8),
    ("lateral", 8, 9),
    # The two navigation checkpoints (forward, left, bend radius, direction, angle).
    ("nav1", 9, 14),
    ("nav2", 14, 19),
    ("lidar", 19, 259),
]

#: Largest difference per step a group may show over the first block when the native
#: simulator observes MetaDrive's own poses (`pose` mode): the observation function alone. After
#: issue 20's fixes every group stays below 2e-5 there (float32 rounding), but for checkpoint
#: 1's forward distance under hard braking (up to 4.1e-4: MetaDrive's 2-4 cm shorter); a mirrored feature
#: breaks it within a few steps (the heading sign gave 0.04-0.84, the spawn lane 0.39). The same
#: bounds flag (`*`) the `action` mode's differences, which also hold the two dynamics models'
#: drift.
TOLERANCE: Dict[str, float] = {g: 0.005 for g, _, _ in GROUPS}
#: Pose/speed tolerances (m, rad, km/h) in `action` mode: where a dynamics gap starts.
POSE_TOLERANCE = {"position_m": 0.5, "heading_rad": 0.05, "speed_kmh": 2.0}
#: A coarse bound on the `action` mode's drift, set above what it reached before the physics
#: slice over 80 steps on seeds 100-104 (7.9 m, 0.28 rad, 11.1 km/h: the old dynamics against
#: Bullet's, docs/experiments/metadrive-conformance.md). Every case's `ACTION_TOLERANCE` is now
#: far below it, so the pytest's ceiling check fails only where the per-case one fails too.
ACTION_CEILING = {"position_m": 10.0, "heading_rad": 0.4, "speed_kmh": 14.0}
#: What `action` mode holds per case after the physics slice (max over the first block, seeds
#: 100-104 and 1000-1004, 80 steps: docs/experiments/metadrive-conformance.md, "Physics"), with
#: about 1.5x margin: (position m, heading rad, speed km/h). `random` and `brake` keep the
#: brake-onset transient and the standstill creep the native model lacks.
ACTION_TOLERANCE: Dict[str, Tuple[float, float, float]] = {
    "random": (1.2, 0.08, 3.5),
    "left": (0.4, 0.02, 0.5),
    "right": (0.4, 0.02, 0.5),
    "sweep": (0.6, 0.03, 1.0),
    "brake": (0.4, 0.005, 1.7),
    "straight": (0.05, 0.005, 0.1),
}

#: The cases: name -> `hdsac sim conform` driver arguments ({seed} is the scenario seed).
CASES: Dict[str, List[str]] = {
    "random": ["--driver", "random", "--driver-seed", "{seed}"],
    "left": ["--driver", "constant", "--steer", "0.3", "--throttle", "0.5"],
    "right": ["--driver", "constant", "--steer", "-0.3", "--throttle", "0.5"],
    "sweep": ["--driver", "sweep", "--steer", "0.5", "--throttle", "0.5", "--period", "40"],
    "brake": ["--driver", "brake", "--brake-after", "30"],
    "straight": ["--driver", "constant", "--steer", "0", "--throttle", "1"],
}

#: MetaDrive's first block's roads (FirstPGBlock: the entrance, then the main road) and their
#: index on the route.
FIRST_BLOCK_ROADS = {(">", ">>"): 0, (">>", ">>>"): 1}
#: Groups compared only while both egos are on the first road: the second checkpoint of the
#: main road lies in the next block, where the two maps differ.
FIRST_ROAD_ONLY = {"nav2"}


def md_road_block(frm: str, to: str) -> Optional[int]:
    """The block of MetaDrive's road `frm -> to` as the scenario file numbers it (the larger
    block number of its nodes, `world.road_block`); `None` for the ramps' `decoration` road,
    whose nodes name no block."""
    from .world import node_block

    numbered = [b for b in (node_block(frm), node_block(to)) if b is not None]
    return max(i for i, _ in numbered) if numbered else None


def wrap(angle: float) -> float:
    """`angle` wrapped into [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def frame_shift_y(lane_num: int = 3, lane_width: float = 3.5) -> float:
    """MetaDrive's y of a point minus the native y of the same point (measured: the lane-0
    spawn is at (5, 7) on MetaDrive and (5, -1.75) natively; the native centre line is y = 0,
    MetaDrive's is y = 8.75 and its lane 2 centre y = 0)."""
    return (lane_num - 0.5) * lane_width


FRAME_SHIFT_Y = frame_shift_y()


def parse_seeds(text: str) -> List[int]:
    """`102`, `100..104` (inclusive) or `100,103,1000`."""
    out: List[int] = []
    for part in text.split(","):
        part = part.strip()
        if ".." in part:
            a, b = part.split("..", 1)
            out.extend(range(int(a), int(b) + 1))
        elif part:
            out.append(int(part))
    if not out:
        raise ValueError(f"no seeds in {text!r}")
    return out


# ---- the native side -------------------------------------------------------------------------


def poses_of(md: dict, shift_y: float = FRAME_SHIFT_Y) -> List[dict]:
    """MetaDrive's poses after each step, in the native frame, with the action and heading change
    that led there (what `hdsac sim conform --poses` reads)."""
    recs = md["records"]
    out = []
    for t in range(1, len(recs)):
        r, prev = recs[t], recs[t - 1]
        change = wrap(r["heading"] - prev["heading"])
        out.append(dict(x=r["x"], y=r["y"] - shift_y, heading=r["heading"], speed_kmh=r["speed_kmh"],
                        action=md["actions"][t - 1], heading_change=change))
    return out


def native_record(hdsac: str, seed: int, case: str, steps: int, traffic_density: Optional[float] = None,
                  actions: Optional[Sequence[Sequence[float]]] = None,
                  poses: Optional[List[dict]] = None, scenario: Optional[dict] = None) -> dict:
    """`hdsac sim conform` for one seed and case (or a given action list, or poses to observe); with
    `scenario` (an `hdsac-scenario` document) on MetaDrive's own map of that seed instead of the
    native generator's (`--scenario-file`: poses in MetaDrive's frame, a pose's `world` placed
    whole)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "native.json")
        cmd = [hdsac, "sim", "conform", "--steps", str(steps), "--json-out", out]
        if scenario is not None:
            path = os.path.join(tmp, "scenario.json")
            with open(path, "w") as f:
                json.dump(scenario, f)
            cmd += ["--scenario-file", path]
        else:
            cmd += ["--seed", str(seed)]
        if poses is not None:
            path = os.path.join(tmp, "poses.json")
            with open(path, "w") as f:
                json.dump(dict(poses=poses), f)
            cmd += ["--poses", path]
        elif actions is not None:
            path = os.path.join(tmp, "actions.json")
            with open(path, "w") as f:
                json.dump([list(map(float, a)) for a in actions], f)
            cmd += ["--actions", path]
        else:
            cmd += [a.format(seed=seed) for a in CASES[case]]
        if traffic_density is not None:
            cfg = os.path.join(tmp, "env.toml")
            with open(cfg, "w") as f:
                f.write(f"traffic_density = {float(traffic_density)!r}\n")
            cmd += ["--env-config", cfg]
        subprocess.run(cmd, check=True, timeout=300)
        with open(out) as f:
            return json.load(f)


# ---- the MetaDrive side ----------------------------------------------------------------------


class MetaDrive:
    """One SafeMetaDriveEnv covering `seeds` (MetaDrive maps a seed outside
    start_seed..start_seed+num_scenarios into that range, so the range must hold them all)."""

    def __init__(self, seeds: Sequence[int], traffic_density: Optional[float] = None, horizon: int = 1000):
        from .env import env_config, make_env

        first, last = min(seeds), max(seeds)
        self.env = make_env(env_config(start_seed=first, num_scenarios=last - first + 1,
                                       traffic_density=traffic_density, horizon=horizon))

    def close(self) -> None:
        self.env.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _record(self, step: int, obs, info: Optional[dict], terminated: bool, truncated: bool,
                whole_map: bool = False) -> dict:
        """One step as `hdsac sim conform` records it. With `whole_map` the route index is
        MetaDrive's own (its navigation's current checkpoint road) and the lane's block that of
        its road's nodes (`world.node_block`), anywhere on the map; otherwise both say only
        whether the ego is on the first block."""
        ego = self.env.agent
        lane = ego.lane_index
        info = info or {}
        reason = ""
        if info.get("arrive_dest"):
            reason = "success"
        elif info.get("out_of_road"):
            reason = "out_of_road"
        elif truncated:
            reason = "horizon"
        road = None if lane is None else FIRST_BLOCK_ROADS.get((lane[0], lane[1]))
        block0 = road is not None
        lane_block = 0 if block0 else (None if lane is None else 1)
        if whole_map:
            road = int(ego.navigation._target_checkpoints_index[0])
            lane_block = None if lane is None else md_road_block(lane[0], lane[1])
        return dict(
            step=step,
            obs=[float(v) for v in obs],
            x=float(ego.position[0]),
            y=float(ego.position[1]),
            heading=float(ego.heading_theta),
            speed_kmh=float(ego.speed_km_h),
            cost=float(info.get("cost", 0.0)),
            crash_vehicle=bool(info.get("crash_vehicle", False)),
            crash_object=bool(info.get("crash_object", False)),
            out_of_road=bool(info.get("out_of_road", False)),
            arrive_dest=bool(info.get("arrive_dest", False)),
            terminated=bool(terminated),
            truncated=bool(truncated),
            reason=reason,
            route_completion=float(info.get("route_completion", 0.0)),
            route_index=road,
            lane_road=None if lane is None else f"{lane[0]}|{lane[1]}",
            lane_index=None if lane is None else int(lane[2]),
            lane_block=lane_block,
        )

    def replay(self, seed: int, actions: Sequence[Sequence[float]]) -> dict:
        """Resets `seed`, applies `actions` until the episode ends, records every step."""
        import numpy as np

        obs, _ = self.env.reset(seed=seed)
        records = [self._record(0, obs, None, False, False)]
        applied = []
        for t, a in enumerate(actions):
            obs, _, term, trunc, info = self.env.step(np.asarray(a, dtype=np.float32))
            applied.append([float(a[0]), float(a[1])])
            records.append(self._record(t + 1, obs, info, term, trunc))
            if term or trunc:
                break
        return dict(simulator="metadrive", seed=seed, steps=len(applied), actions=applied,
                    records=records, spawn_lane=records[0]["lane_index"])

    def drive_native_expert(self, seed: int, expert, steps: int) -> dict:
        """Resets `seed`, exports its scenario (`world.export_scenario`, right after the reset)
        and lets `expert` (a `native.NativeExpert`: hdsac's expert on MetaDrive's ground truth)
        drive its Gaussian's mean for up to `steps` steps or to the episode's end. Records every
        step (`_record` on the whole map) and MetaDrive's world snapshot of it
        (`world.world_snapshot`, with the action MetaDrive's vehicle applied last)."""
        import numpy as np

        from . import world
        from .human import clip_action

        obs, _ = self.env.reset(seed=seed)
        scenario = world.export_scenario(self.env)
        expert.reset(self.env)
        records = [self._record(0, obs, None, False, False, whole_map=True)]
        worlds = [world.world_snapshot(self.env, 0, (0.0, 0.0))]
        applied = []
        for t in range(steps):
            mean, _ = expert.gaussian(self.env)
            a = clip_action(mean)
            obs, _, term, trunc, info = self.env.step(np.asarray(a, dtype=np.float32))
            applied.append([float(a[0]), float(a[1])])
            records.append(self._record(t + 1, obs, info, term, trunc, whole_map=True))
            worlds.append(world.world_snapshot(self.env, t + 1, self.env.agent.current_action))
            if term or trunc:
                break
        return dict(simulator="metadrive", seed=seed, steps=len(applied), actions=applied, records=records,
                    worlds=worlds, scenario=scenario, blocks=[b["kind"] for b in scenario["blocks"]],
                    blocked_out_ramps=world.blocked_out_ramps(self.env), spawn_lane=records[0]["lane_index"])

    def spawn_lanes(self, seeds: Sequence[int]) -> Dict[int, int]:
        out = {}
        for s in seeds:
            self.env.reset(seed=s)
            out[s] = int(self.env.agent.lane_index[2])
        return out

    def lidar_probe(self, seed: int, placements: Sequence[Tuple[float, float]]) -> List[dict]:
        """For each (forward, left) offset in metres from the ego at reset, a traffic cone is
        placed there, one zero-action step taken, and the lidar rays that see it reported."""
        import numpy as np
        from metadrive.component.static_object.traffic_object import TrafficCone

        out = []
        for fwd, left in placements:
            self.env.reset(seed=seed)
            ego = self.env.agent
            h = ego.heading_theta
            p = np.array(ego.position) + fwd * np.array([math.cos(h), math.sin(h)]) + left * np.array(
                [-math.sin(h), math.cos(h)])
            cone = self.env.engine.spawn_object(TrafficCone, position=[float(p[0]), float(p[1])], heading_theta=0.0,
                                                lane=ego.lane)
            obs, *_ = self.env.step(np.zeros(2, dtype=np.float32))
            lidar = np.asarray(obs[19:259])
            hits = [int(i) for i in np.nonzero(lidar < 1.0)[0]]
            out.append(dict(forward=fwd, left=left, hits=hits,
                            nearest=None if not hits else int(np.argmin(lidar)),
                            nearest_fraction=float(lidar.min())))
            self.env.engine.clear_objects([cone.id])
        return out


def vehicle_forces(seeds: Sequence[int]) -> Dict[int, dict]:
    """MetaDrive's ego engine / brake force per seed and how it got them: the engine's seed draws
    at reset are logged, and `objects_before_ego` is the index of the ego's seed among them (the
    accident objects MetaDrive spawned first). The native `metadrive_vehicle_forces` holds these
    counts (sim/src/env.rs)."""
    from metadrive.base_class.randomizable import Randomizable
    from metadrive.engine.base_engine import BaseEngine

    orig = Randomizable.generate_seed
    log: List[Tuple[bool, int]] = []

    def logged(self):
        v = orig(self)
        log.append((isinstance(self, BaseEngine), v))
        return v

    Randomizable.generate_seed = logged
    out = {}
    try:
        with MetaDrive(seeds) as md:
            for s in seeds:
                log.clear()
                md.env.reset(seed=s)
                a = md.env.agent
                engine_draws = [v for is_engine, v in log if is_engine]
                out[s] = dict(engine=float(a.config["max_engine_force"]), brake=float(a.config["max_brake_force"]),
                              vehicle_seed=int(a.random_seed), objects_before_ego=engine_draws.index(a.random_seed))
    finally:
        Randomizable.generate_seed = orig
    return out


def dynamics_probe(out_path: str) -> None:
    """Drives MetaDrive's DefaultVehicle on a straight 16-block map (seed 100, no traffic, no
    accidents, no termination) through throttle, coast, brake and steering steps with its engine
    / brake force set, and writes each run's actions and per-step pose, speed and velocity (the
    traces the native sim/tests/dynamics.rs figures come from)."""
    import random

    import numpy as np

    from .env import env_config, make_env

    env = make_env(env_config(start_seed=100, num_scenarios=1, traffic_density=0.0, horizon=100000,
                              accident_prob=0.0, extra=dict(map="S" * 16, out_of_road_done=False,
                                                            crash_object_done=False, crash_vehicle_done=False)))
    runs = {}

    def add(name, actions, F=800.0, B=130.0):
        env.reset(seed=100)
        a = env.agent
        a.config["max_engine_force"], a.config["max_brake_force"] = F, B
        recs = []

        def rec():
            vel = a.velocity
            recs.append(dict(x=float(a.position[0]), y=float(a.position[1]), h=float(a.heading_theta),
                             v=float(a.speed_km_h), vx=float(vel[0]), vy=float(vel[1]), st=float(a.steering)))

        rec()
        for act in actions:
            env.step(np.asarray(act, dtype=np.float32))
            rec()
        runs[name] = dict(actions=[list(map(float, x)) for x in actions], F=F, B=B, recs=recs)

    try:
        for F in (750.0, 800.0, 850.0):
            for t in (1.0, 0.6, 0.3):
                add(f"thr F{F:.0f} t{t}", [[0, t]] * 150, F=F)
        for B in (80.0, 130.0, 180.0):
            for t in (0.0, -0.2, -0.5, -1.0):
                add(f"brk B{B:.0f} t{t}", [[0, 1]] * 50 + [[0, t]] * 60, B=B)
        for t in (-1.0, -0.5):
            add(f"brk20 B130 t{t}", [[0, 1]] * 20 + [[0, t]] * 50)
        for n in (10, 25, 45):
            for st in (0.1, 0.3, 0.6, 1.0):
                add(f"str n{n} s{st}", [[0, 1]] * n + [[st, 0.2]] * 25)
                add(f"strm n{n} s{st}", [[0, 1]] * n + [[-st, 0.2]] * 25)
        r = random.Random(1)
        add("rand1", [[r.uniform(-1, 1), r.uniform(-1, 1)] for _ in range(100)])
        add("rand2", [[r.uniform(-1, 1), r.uniform(-0.2, 1)] for _ in range(100)])
        add("sweep", [[0.5 * math.sin(2 * math.pi * i / 40), 0.5] for i in range(120)])
    finally:
        env.close()
    with open(out_path, "w") as f:
        json.dump(runs, f)


def nav_probe(env, seed: int, steps: int = 400) -> List[dict]:
    """Drives MetaDrive's shipped expert on `seed` and reports, for each reference lane that
    shows up as a navigation checkpoint with a bend, the observation's bend values and the
    lane's geometry as measured from its points (y to the left: turning sense by the sign of the
    heading change along the lane)."""
    import numpy as np
    from metadrive.examples import expert

    env.reset(seed=seed)
    seen = {}
    for _ in range(steps):
        obs, _, term, trunc, _ = env.step(expert(env.agent, deterministic=True))
        nav = env.agent.navigation
        for k, base in ((0, 9), (1, 14)):
            if obs[base + 2] <= 0.0:
                continue
            lanes = nav.current_ref_lanes if k == 0 else nav.next_ref_lanes
            if not lanes:
                continue
            lane = lanes[0]
            h0 = lane.heading_theta_at(0.0)
            h1 = lane.heading_theta_at(lane.length)
            turn = wrap(h1 - h0)
            key = (k, round(float(lane.length), 3))
            if key not in seen:
                seen[key] = dict(checkpoint=k, bend=float(obs[base + 2]), direction=float(obs[base + 3]),
                                 angle=float(obs[base + 4]), lane_turn_rad=float(turn),
                                 lane_radius=float(getattr(lane, "radius", float("nan"))),
                                 lane_length=float(lane.length))
        if term or trunc:
            break
    return list(seen.values())


# ---- the comparison --------------------------------------------------------------------------


#: The first block's extent along x (the same in both frames): MetaDrive's entrance runs from
#: x = 0 to 10, its main road to 50 (measured from its lanes' end points); the native one alike.
FIRST_BLOCK_X = (0.0, 50.0)
LIDAR_RANGE_M = 50.0


def _in_first_block(r: dict) -> bool:
    return r.get("lane_block") == 0


def lidar_in_first_block(r: dict, pose: Optional[dict] = None) -> List[float]:
    """The record's 240 lidar fractions, each clipped where its ray leaves the first block
    (x outside FIRST_BLOCK_X; rays from the ego centre, ray i at heading + i * 2 pi / 240 as
    measured on MetaDrive): what lies beyond is on maps the two simulators build differently.
    The rays are cast from `pose` (default: the record's own); both records of a pair are
    clipped from MetaDrive's pose, so that a small heading difference does not move the clip of
    a ray grazing the block's end."""
    pose = pose or r
    x, h = pose["x"], pose["heading"]
    out = []
    for i, f in enumerate(r["obs"][19:259]):
        dx = math.cos(h + i * 2.0 * math.pi / 240.0)
        if dx > 1e-9:
            exit_m = (FIRST_BLOCK_X[1] - x) / dx
        elif dx < -1e-9:
            exit_m = (FIRST_BLOCK_X[0] - x) / dx
        else:
            exit_m = LIDAR_RANGE_M
        out.append(min(f, max(0.0, exit_m) / LIDAR_RANGE_M))
    return out


def compare(native: dict, md: dict, shift_y: float = FRAME_SHIFT_Y, first_block_only: bool = True) -> dict:
    """Per feature group, the largest difference at each compared step and over all of them, and
    the first step a group exceeds its tolerance; likewise the pose, speed, cost, crash flags and
    termination. Steps are compared while both records go on and, with `first_block_only`,
    while both egos are on the first block; the second checkpoint only while both are on the
    first road, the lidar up to where each ray leaves the first block."""
    n = min(len(native["records"]), len(md["records"]))
    steps = []
    for t in range(n):
        a, b = native["records"][t], md["records"][t]
        if first_block_only and not (_in_first_block(a) and _in_first_block(b)):
            # Leaving the road ends both episodes: that step still counts.
            if not (a["terminated"] or b["terminated"]):
                break
        steps.append(t)
        if a["terminated"] or b["terminated"] or a["truncated"] or b["truncated"]:
            break
    per_step: Dict[str, List[float]] = {g: [] for g, _, _ in GROUPS}
    first_over: Dict[str, Optional[int]] = {g: None for g, _, _ in GROUPS}
    argmax_index: Dict[str, Optional[int]] = {g: None for g, _, _ in GROUPS}
    per_step_max: Dict[str, float] = {g: 0.0 for g, _, _ in GROUPS}
    pose = {"position_m": [], "heading_rad": [], "speed_kmh": []}
    pose_first_over: Dict[str, Optional[int]] = {k: None for k in pose}
    flags = {"cost": None, "crash_vehicle": None, "crash_object": None, "out_of_road": None, "terminated": None}
    for t in steps:
        a, b = native["records"][t], md["records"][t]
        # The lidar part of each observation is compared inside the first block only.
        oa = a["obs"][:19] + lidar_in_first_block(a, b)
        ob = b["obs"][:19] + lidar_in_first_block(b)
        on_first_road = a.get("route_index") == 0 and b.get("route_index") == 0
        for g, lo, hi in GROUPS:
            if g in FIRST_ROAD_ONLY and not on_first_road:
                continue
            diffs = [abs(oa[i] - ob[i]) for i in range(lo, hi)]
            d = max(diffs)
            if argmax_index[g] is None or d > per_step_max[g]:
                argmax_index[g] = lo + diffs.index(d)
                per_step_max[g] = d
            per_step[g].append(d)
            if d > TOLERANCE[g] and first_over[g] is None:
                first_over[g] = t
        dp = math.hypot(a["x"] - b["x"], a["y"] + shift_y - b["y"])
        dh = abs(wrap(a["heading"] - b["heading"]))
        dv = abs(a["speed_kmh"] - b["speed_kmh"])
        for k, d in (("position_m", dp), ("heading_rad", dh), ("speed_kmh", dv)):
            pose[k].append(d)
            if d > POSE_TOLERANCE[k] and pose_first_over[k] is None:
                pose_first_over[k] = t
        for k in flags:
            if flags[k] is None and bool(a[k]) != bool(b[k]):
                flags[k] = t
    groups = {
        g: dict(max=max(per_step[g]) if per_step[g] else 0.0, at_index=argmax_index[g],
                first_over=first_over[g], tolerance=TOLERANCE[g], per_step=[round(v, 5) for v in per_step[g]])
        for g, _, _ in GROUPS
    }
    poses = {
        k: dict(max=max(v) if v else 0.0, first_over=pose_first_over[k], tolerance=POSE_TOLERANCE[k],
                per_step=[round(x, 4) for x in v])
        for k, v in pose.items()
    }
    last_n = native["records"][steps[-1]] if steps else {}
    last_m = md["records"][steps[-1]] if steps else {}
    return dict(
        seed=native.get("seed"),
        compared_steps=len(steps),
        spawn_lane=dict(native=native["records"][0].get("lane_index"), metadrive=md["records"][0].get("lane_index")),
        groups=groups,
        pose=poses,
        first_flag_mismatch=flags,
        end=dict(native=last_n.get("reason", ""), metadrive=last_m.get("reason", "")),
        ok=all(v["first_over"] is None for v in groups.values()),
    )


MODES = ("action", "pose")


def action_gaps_over_tolerance(row: dict) -> List[str]:
    """An `action`-mode row's pose/speed gaps over its case's `ACTION_TOLERANCE`, as text."""
    keys = ("position_m", "heading_rad", "speed_kmh")
    return [f"{k} {row['pose'][k]['max']:.3f} over {tol}"
            for k, tol in zip(keys, ACTION_TOLERANCE[row["case"]]) if row["pose"][k]["max"] > tol]


def holds(row: dict) -> bool:
    """What the suite holds: every feature group in `pose` mode (the observation of the same
    pose), the per-case pose/speed tolerances in `action` mode (the dynamics drift, whose
    observation groups are expected to part)."""
    if row.get("mode", "action") == "pose":
        return bool(row["ok"])
    return not action_gaps_over_tolerance(row)


def run_cases(hdsac: str, seeds: Sequence[int], cases: Sequence[str], steps: int,
              traffic_density: Optional[float] = None, keep: Optional[str] = None,
              modes: Sequence[str] = MODES) -> List[dict]:
    """Every case on every seed: native record, MetaDrive replay of its actions, comparison
    (`action`), and the native observation of MetaDrive's poses against MetaDrive's (`pose`)."""
    rows = []
    with MetaDrive(seeds, traffic_density) as md:
        for seed in seeds:
            for case in cases:
                nat = native_record(hdsac, seed, case, steps, traffic_density)
                rec = md.replay(seed, nat["actions"])
                runs = {}
                if "action" in modes:
                    runs["action"] = nat
                if "pose" in modes:
                    runs["pose"] = native_record(hdsac, seed, case, steps, traffic_density, poses=poses_of(rec))
                for mode, native in runs.items():
                    if keep:
                        os.makedirs(keep, exist_ok=True)
                        with open(os.path.join(keep, f"{seed}-{case}-{mode}-native.json"), "w") as f:
                            json.dump(native, f)
                    c = compare(native, rec)
                    c["case"] = case
                    c["mode"] = mode
                    rows.append(c)
                if keep:
                    with open(os.path.join(keep, f"{seed}-{case}-metadrive.json"), "w") as f:
                        json.dump(rec, f)
    return rows


def summary_table(rows: Sequence[dict]) -> str:
    """One line per case and seed: each group's max difference (* = over tolerance)."""
    names = [g for g, _, _ in GROUPS]
    head = ["seed", "case", "mode", "steps", "spawn n/md"] + names + ["pos m", "head rad", "kmh", "end n/md"]
    lines = [" | ".join(head)]
    for r in rows:
        cells = [str(r["seed"]), r["case"], r.get("mode", "action"), str(r["compared_steps"]),
                 f"{r['spawn_lane']['native']}/{r['spawn_lane']['metadrive']}"]
        for g in names:
            v = r["groups"][g]
            cells.append(f"{v['max']:.3f}{'*' if v['first_over'] is not None else ''}")
        for k in ("position_m", "heading_rad", "speed_kmh"):
            v = r["pose"][k]
            cells.append(f"{v['max']:.3f}{'*' if v['first_over'] is not None else ''}")
        cells.append(f"{r['end']['native'] or '-'}/{r['end']['metadrive'] or '-'}")
        lines.append(" | ".join(cells))
    return "\n".join(lines)


def case_maxima(rows: Sequence[dict]) -> Dict[str, Dict[str, float]]:
    """Per case and mode (`case/mode`), each group's largest difference over the seeds."""
    out: Dict[str, Dict[str, float]] = {}
    for r in rows:
        m = out.setdefault(f"{r['case']}/{r.get('mode', 'action')}", {})
        for g, v in r["groups"].items():
            m[g] = max(m.get(g, 0.0), v["max"])
        for k, v in r["pose"].items():
            m[k] = max(m.get(k, 0.0), v["max"])
    return out


# ---- whole episodes on MetaDrive's own road ---------------------------------------------------

#: Largest difference of one observation value over a whole episode of the `episode` mode (the
#: native observation of MetaDrive's poses and worlds on MetaDrive's own road), per group.
#: Measured on seeds 100-104 and 1000-1004 (docs/experiments/metadrive-conformance.md, "Whole
#: episodes"): after the localisation, lidar-cylinder and late-pose fixes every group but the
#: lidar stays below 1.3e-4 (float32 rounding and the checkpoints' float32 positions), speed
#: below 0.0037 (MetaDrive's standstill creep backwards, 0.3 km/h, which the native ego cannot
#: drive: its forward speed is at least 0); before them the checkpoints differed by up to 1.0
#: and the heading by up to 0.12 on the steps MetaDrive kept the ego on the road it had passed.
EPISODE_TOLERANCE: Dict[str, float] = {g: 0.001 for g, _, _ in GROUPS}
EPISODE_TOLERANCE["speed"] = 0.005
EPISODE_TOLERANCE["lidar"] = 0.005
#: Share of a group's values (steps x indices) that may exceed `EPISODE_TOLERANCE`: none but for
#: the lidar, whose single rays grazing a box's or a cone's edge part by up to 0.97 (Bullet's
#: margins, the cones' 0.205-0.209 m effective radius, a turning car's 0.02 s late pose):
#: 0.008-0.098% of its values after the fixes, 0.07-0.66% before (with only the late traffic pose
#: fixed and the cones still square, up to 0.31%; 0.24% and 0.19% on the pytest's seeds).
EPISODE_SHARE_OVER: Dict[str, float] = {g: 0.0 for g, _, _ in GROUPS}
EPISODE_SHARE_OVER["lidar"] = 0.0015
#: The flags compared per step in the `episode` mode (the native rules at MetaDrive's pose and
#: world against MetaDrive's own).
EPISODE_FLAGS = ("out_of_road", "crash_vehicle", "crash_object", "arrive_dest")


def episode_poses(md: dict) -> List[dict]:
    """MetaDrive's poses after each step in its own frame (the scenario file's), each with the
    world snapshot of that step: what `hdsac sim conform --scenario-file F --poses` places."""
    poses = poses_of(md, shift_y=0.0)
    for t, p in enumerate(poses, start=1):
        p["world"] = md["worlds"][t]
    return poses


def compare_episode(native: dict, md: dict, tolerance: Optional[Dict[str, float]] = None) -> dict:
    """Every feature group at every step of a whole episode (reset included): per group the
    largest and mean per-step difference, the step, observation index, block (MetaDrive's lane's)
    and route index where the largest occurs, and the steps over `tolerance`; the localisation
    (route index, lane road) and the flags (`EPISODE_FLAGS`) as the steps where they differ."""
    tolerance = tolerance or EPISODE_TOLERANCE
    n = min(len(native["records"]), len(md["records"]))
    groups: Dict[str, dict] = {}
    for g, lo, hi in GROUPS:
        groups[g] = dict(max=0.0, mean=0.0, at_step=None, at_index=None, at_block=None, at_route_index=None,
                         steps_over=0, first_over=None, values=n * (hi - lo), values_over=0, share_over=0.0,
                         tolerance=tolerance[g], share_allowed=EPISODE_SHARE_OVER[g], per_step=[])
    route_apart: List[int] = []
    lane_apart: List[int] = []
    flags = {k: [] for k in EPISODE_FLAGS}
    for t in range(n):
        a, b = native["records"][t], md["records"][t]
        for g, lo, hi in GROUPS:
            diffs = [abs(a["obs"][i] - b["obs"][i]) for i in range(lo, hi)]
            d = max(diffs)
            v = groups[g]
            v["per_step"].append(round(d, 5))
            v["mean"] += d / n
            if v["at_step"] is None or d > v["max"]:
                v.update(max=d, at_step=t, at_index=lo + diffs.index(d), at_block=b.get("lane_block"),
                         at_route_index=b.get("route_index"))
            if d > v["tolerance"]:
                v["steps_over"] += 1
                v["values_over"] += sum(1 for x in diffs if x > v["tolerance"])
                if v["first_over"] is None:
                    v["first_over"] = t
        if a.get("route_index") != b.get("route_index"):
            route_apart.append(t)
        if a.get("lane_name") != b.get("lane_road"):
            lane_apart.append(t)
        for k in EPISODE_FLAGS:
            if bool(a[k]) != bool(b[k]):
                flags[k].append(t)
    for v in groups.values():
        v["share_over"] = v["values_over"] / v["values"] if v["values"] else 0.0
    last = md["records"][n - 1] if n else {}
    return dict(
        seed=md.get("seed"),
        compared_steps=n,
        blocks=md.get("blocks"),
        blocked_out_ramps=[r["block"] for r in md.get("blocked_out_ramps", [])],
        groups=groups,
        route_index_apart=route_apart,
        lane_apart=lane_apart,
        flags_apart=flags,
        end=dict(metadrive=last.get("reason", ""), route_completion=last.get("route_completion", 0.0),
                 native_terminated_at=next((r["step"] for r in native["records"] if r["terminated"]), None)),
        # What the suite holds: every group within its share, and the localisation and the
        # flags equal at every step.
        ok=(all(v["share_over"] <= v["share_allowed"] for v in groups.values()) and not route_apart
            and not lane_apart and not any(flags.values())),
    )


def episode_gaps(row: dict) -> List[str]:
    """An `episode` row's groups over their allowed share, as text."""
    return [f"{g}: {v['values_over']} of {v['values']} values over {v['tolerance']} "
            f"({v['share_over']:.4%}, allowed {v['share_allowed']:.2%}; max {v['max']:.4f} at step "
            f"{v['at_step']}, index {v['at_index']}, block {v['at_block']})"
            for g, v in row["groups"].items() if v["share_over"] > v["share_allowed"]]


def run_episodes(hdsac: str, seeds: Sequence[int], steps: int, traffic_density: Optional[float] = None,
                 keep: Optional[str] = None, horizon: int = 1000, knobs: Optional[dict] = None) -> List[dict]:
    """Per seed: MetaDrive driven by the native expert over the whole episode (or `steps`), its
    scenario and world snapshots; then the native observation of each of its poses and worlds
    on that scenario (`hdsac sim conform --scenario-file --poses`), compared (`compare_episode`)."""
    from .native import NativeExpert, load_module

    rows = []
    expert = NativeExpert(knobs, module=load_module(hdsac))
    with MetaDrive(seeds, traffic_density, horizon=horizon) as md:
        for seed in seeds:
            rec = md.drive_native_expert(seed, expert, steps)
            nat = native_record(hdsac, seed, "", 0, poses=episode_poses(rec), scenario=rec["scenario"])
            if keep:
                os.makedirs(keep, exist_ok=True)
                for name, doc in (("scenario", rec["scenario"]), ("metadrive", rec), ("native", nat)):
                    with open(os.path.join(keep, f"{seed}-episode-{name}.json"), "w") as f:
                        json.dump(doc, f)
            c = compare_episode(nat, rec)
            c["case"] = "expert"
            c["mode"] = "episode"
            rows.append(c)
    return rows


def episode_table(rows: Sequence[dict]) -> str:
    """One line per seed: each group's max difference with the step and block of it, the share of
    its values over `EPISODE_TOLERANCE` when any (* = over `EPISODE_SHARE_OVER`), and on how many
    steps the localisation and the flags differ."""
    names = [g for g, _, _ in GROUPS]
    lines = [" | ".join(["seed", "steps", "end"] + names + ["route apart", "lane apart", "flags apart"])]
    for r in rows:
        cells = [str(r["seed"]), str(r["compared_steps"]), r["end"]["metadrive"] or "-"]
        for g in names:
            v = r["groups"][g]
            over = "*" if v["share_over"] > v["share_allowed"] else ""
            share = f" {v['share_over']:.3%}" if v["values_over"] else ""
            cells.append(f"{v['max']:.4f}{over}@{v['at_step']}/b{v['at_block']}{share}")
        cells.append(str(len(r["route_index_apart"])))
        cells.append(str(len(r["lane_apart"])))
        cells.append(",".join(f"{k}:{len(v)}" for k, v in r["flags_apart"].items() if v) or "0")
        lines.append(" | ".join(cells))
    return "\n".join(lines)


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="conform.py", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--hdsac", default=os.environ.get("HDSAC_BIN", "hdsac"), help="the hdsac binary")
    p.add_argument("--seeds", default="100..104", help="`A..B`, `A,B,C` or one seed")
    p.add_argument("--cases", default=",".join(CASES), help=f"comma-separated, of {', '.join(CASES)}")
    p.add_argument("--steps", type=int, default=None,
                   help="steps per case (default 80; the first block takes about 60-100), or with "
                        "--episodes at most this many steps per episode (default: to its end)")
    p.add_argument("--episodes", action="store_true",
                   help="whole episodes on MetaDrive's own road: the native expert drives MetaDrive, "
                        "the native simulator observes each pose and world on the exported scenario, "
                        "every feature group compared at every step")
    p.add_argument("--horizon", type=int, default=1000, help="--episodes: MetaDrive's horizon")
    p.add_argument("--traffic-density", type=float, default=None,
                   help="both simulators' traffic density (default: SafeMetaDriveEnv's 0.05)")
    p.add_argument("--modes", default=",".join(MODES),
                   help="`action` (replay the actions: dynamics and observation), "
                        "`pose` (observe MetaDrive's poses natively)")
    p.add_argument("--json-out", help="write every comparison (with per-step differences) here")
    p.add_argument("--keep-records", metavar="DIR", help="also write both records of every run to DIR")
    p.add_argument("--spawn-lanes", metavar="SEEDS", help="only print MetaDrive's spawn lane per seed")
    p.add_argument("--lidar-probe", metavar="SEED", type=int, help="only run the lidar probe on SEED")
    p.add_argument("--nav-probe", metavar="SEEDS", help="only run the navigation probe on SEEDS")
    p.add_argument("--vehicle-forces", metavar="SEEDS", help="only print MetaDrive's ego forces per seed")
    p.add_argument("--dynamics-probe", metavar="OUT.json", help="only write MetaDrive's dynamics traces")
    args = p.parse_args(argv)
    if args.vehicle_forces:
        print(json.dumps(vehicle_forces(parse_seeds(args.vehicle_forces))))
        return 0
    if args.dynamics_probe:
        dynamics_probe(args.dynamics_probe)
        return 0
    if args.spawn_lanes:
        seeds = parse_seeds(args.spawn_lanes)
        with MetaDrive(seeds) as md:
            print(json.dumps(md.spawn_lanes(seeds)))
        return 0
    if args.lidar_probe is not None:
        with MetaDrive([args.lidar_probe], traffic_density=0.0) as md:
            probes = [(10.0, 0.0), (0.0, 10.0), (0.0, -10.0), (-10.0, 0.0), (10.0, 10.0), (10.0, -10.0)]
            print(json.dumps(md.lidar_probe(args.lidar_probe, probes)))
        return 0
    if args.nav_probe:
        seeds = parse_seeds(args.nav_probe)
        with MetaDrive(seeds, traffic_density=0.0) as md:
            print(json.dumps({s: nav_probe(md.env, s) for s in seeds}))
        return 0
    if args.episodes:
        steps = args.steps if args.steps is not None else args.horizon
        rows = run_episodes(args.hdsac, parse_seeds(args.seeds), steps, args.traffic_density, args.keep_records,
                            args.horizon)
        print(episode_table(rows))
        if args.json_out:
            with open(args.json_out, "w") as f:
                json.dump(dict(rows=rows), f)
        return 0 if all(r["ok"] for r in rows) else 1
    if args.steps is None:
        args.steps = 80
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        p.error(f"unknown cases {unknown}; known: {list(CASES)}")
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    if not modes or any(m not in MODES for m in modes):
        p.error(f"--modes: of {MODES}")
    rows = run_cases(args.hdsac, parse_seeds(args.seeds), cases, args.steps, args.traffic_density,
                     args.keep_records, modes)
    print(summary_table(rows))
    if args.json_out:
        with open(args.json_out, "w") as f:
            json.dump(dict(rows=rows, case_maxima=case_maxima(rows)), f)
    return 0 if all(holds(r) for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
