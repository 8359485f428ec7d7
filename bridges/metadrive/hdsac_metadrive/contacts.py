"""What a contact does on the real MetaDrive: the ego driven straight at an obstacle in its lane,
then held at a throttle, per scenario seed. The native simulator's contact rules (`sim/src/env.rs`)
follow these figures.

For each seed with such an obstacle (no traffic; SafeMetaDriveEnv's accident_prob 0.8 places
them): the shipped expert drives until the obstacle is 45 m ahead within 1 m of the ego's line,
then the ego steers at it and holds `--approach-kmh`; from the first contact it keeps
`--press-throttle` straight for `--press-steps` steps and then brakes fully. Reported per
contact: the ego's speed at the hit, the steps of overlap (`crash_object` or `crash_vehicle`,
each a cost), how far the ego moved along its heading at the hit and how far the obstacle
moved, the ego's speed at the end, and for a pushed vehicle its speed at the end and how many
steps after the ego braked it stood still.

    python contacts.py --kind objects --approach-kmh 6 --json
    python contacts.py --kind broken-down --approach-kmh 6 --press-steps 15
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import List, Optional

import numpy as np

#: An obstacle this far ahead (m) and this close to the ego's line (m) starts the run-in.
LOOK_AHEAD_M = 45.0
LINE_M = 1.0


def _obstacles(env, kind: str):
    from metadrive.component.static_object.traffic_object import TrafficObject
    from metadrive.component.vehicle.base_vehicle import BaseVehicle

    for o in env.engine.get_objects().values():
        if kind == "objects" and isinstance(o, TrafficObject):
            yield o
        elif kind == "broken-down" and isinstance(o, BaseVehicle) and o is not env.agent:
            # No traffic is spawned, so every other vehicle is a broken-down one.
            yield o


def _frame(ego):
    h = np.array([np.cos(ego.heading_theta), np.sin(ego.heading_theta)])
    return h, np.array([-h[1], h[0]])


def measure(first_seed: int, episodes: int, kind: str, approach_kmh: float, press_throttle: float,
            press_steps: int, watch_steps: int) -> dict:
    from metadrive.examples import expert

    from .env import env_config, make_env

    env = make_env(env_config(start_seed=first_seed, num_scenarios=episodes, traffic_density=0.0,
                              horizon=1500))
    try:
        rows = _drive_into(env, expert, first_seed, episodes, kind, approach_kmh, press_throttle,
                           press_steps, watch_steps)
    finally:
        env.close()
    return dict(kind=kind, approach_kmh=approach_kmh, press_throttle=press_throttle,
                press_steps=press_steps, seeds=f"{first_seed}..{first_seed + episodes - 1}",
                contacts=rows)


def _drive_into(env, expert, first_seed: int, episodes: int, kind: str, approach_kmh: float,
                press_throttle: float, press_steps: int, watch_steps: int) -> list:
    overlap_key = "crash_object" if kind == "objects" else "crash_vehicle"
    rows = []
    for seed in range(first_seed, first_seed + episodes):
        env.reset(seed=seed)
        target = None
        hit_t = None
        row: dict = {}
        for t in range(1500):
            ego = env.agent
            forward, left = _frame(ego)
            if target is None:
                action = expert(ego, deterministic=True)
                ahead = []
                for o in _obstacles(env, kind):
                    d = np.array(o.position) - np.array(ego.position)
                    if 0.0 < d @ forward < LOOK_AHEAD_M and abs(d @ left) < LINE_M:
                        ahead.append((float(d @ forward), o))
                if ahead:
                    target = min(ahead, key=lambda a: a[0])[1]
            elif hit_t is None:
                lateral = (np.array(target.position) - np.array(ego.position)) @ left
                v = ego.speed_km_h
                throttle = 0.6 if v < approach_kmh else (-0.6 if v > approach_kmh + 3.0 else 0.0)
                action = np.array([np.clip(0.5 * lateral, -0.3, 0.3), throttle])
            else:
                action = np.array([0.0, press_throttle if t - hit_t < press_steps else -1.0])
            _, _, term, trunc, info = env.step(action)
            if target is not None and hit_t is None and info[overlap_key]:
                hit_t = t
                row = dict(seed=seed, object=type(target).__name__, hit_kmh=round(ego.speed_km_h, 1),
                           overlap_steps=0, ego_start=np.array(ego.position), forward0=forward,
                           object_start=np.array(target.position), stop_t=None)
            if hit_t is not None:
                row["overlap_steps"] += int(bool(info[overlap_key]))
                braking = t - hit_t >= press_steps
                if kind == "broken-down" and braking and row["stop_t"] is None and target.speed_km_h < 0.1:
                    row["stop_t"] = t
                if t - hit_t >= watch_steps or term or trunc:
                    forward0 = row.pop("forward0")
                    moved = np.array(ego.position) - row.pop("ego_start")
                    pushed = np.array(target.position) - row.pop("object_start")
                    row.update(ego_moved_m=round(float(moved @ forward0), 2),
                               object_moved_m=round(float(np.linalg.norm(pushed)), 2),
                               ego_kmh=round(ego.speed_km_h, 1),
                               ended="out_of_road" if info.get("out_of_road") else None)
                    stop_t = row.pop("stop_t")
                    if kind == "broken-down":
                        # A static body reports no meaningful speed; a vehicle's is its roll.
                        row["object_kmh"] = round(target.speed_km_h, 1)
                        row["object_stopped_after_braking_steps"] = (
                            None if stop_t is None else stop_t - hit_t - press_steps)
                    rows.append(row)
                    break
            if term or trunc:
                break
    return rows


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="contacts.py", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--kind", choices=["objects", "broken-down"], default="objects",
                   help="cones, warning triangles and barriers, or broken-down vehicles")
    p.add_argument("--first-seed", type=int, default=100)
    p.add_argument("--episodes", type=int, default=60, help="one per seed from --first-seed")
    p.add_argument("--approach-kmh", type=float, default=6.0, help="speed held on the run-in")
    p.add_argument("--press-throttle", type=float, default=0.5, help="throttle held after the hit")
    p.add_argument("--press-steps", type=int, default=150, help="steps at that throttle, then full brake")
    p.add_argument("--watch-steps", type=int, default=150, help="steps after the hit that are watched")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    if args.watch_steps < 1 or args.press_steps < 0 or args.episodes < 1:
        p.error("--watch-steps and --episodes must be >= 1, --press-steps >= 0")
    r = measure(args.first_seed, args.episodes, args.kind, args.approach_kmh, args.press_throttle,
                args.press_steps, args.watch_steps)
    if args.json:
        print(json.dumps(r))
    else:
        for row in r["contacts"]:
            print(" ".join(f"{k}={v}" for k, v in row.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
