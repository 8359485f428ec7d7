"""MetaDrive's shipped expert (`metadrive.examples.expert`) on MetaDrive's held-out seeds, with the
figures of `hdsac sim --json` (success rate, episodic return and cost, episode length, route
completion, steps/s), for the table next to the native expert on the native `test` set.

PVP's evaluation protocol: seeds from 1000, one episode each, horizon 1500. The env is
SafeMetaDriveEnv with its own defaults (traffic 0.05, accident_prob 0.8), which the native
simulator reproduces.

    python expert_eval.py --episodes 50 --mode mean --json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import List, Optional


def evaluate(first_seed: int, episodes: int, horizon: int, traffic_density: float, mode: str,
             seed: int = 0, progress: bool = True) -> dict:
    import numpy as np

    from .env import env_config, make_env

    env = make_env(env_config(start_seed=first_seed, num_scenarios=episodes,
                              traffic_density=traffic_density, horizon=horizon))
    from metadrive.examples import expert

    np.random.seed(seed)
    rows = []
    steps_total = 0
    t0 = time.monotonic()
    for k in range(episodes):
        s = first_seed + k
        env.reset(seed=s)
        ret = cost = 0.0
        n = 0
        info = {}
        while True:
            a = expert(env.agent, deterministic=mode == "mean")
            _, r, term, trunc, info = env.step(a)
            ret += float(r)
            cost += float(info.get("cost", 0.0))
            n += 1
            if term or trunc or n >= horizon:
                break
        steps_total += n
        rows.append(dict(seed=s, success=bool(info.get("arrive_dest", False)), episodic_return=ret,
                         episodic_cost=cost, episode_length=n,
                         route_completion=float(info.get("route_completion", 0.0)),
                         out_of_road=bool(info.get("out_of_road", False))))
        if progress:
            print(f"  seed {s}: {'success' if rows[-1]['success'] else 'fail'} return {ret:.1f} "
                  f"cost {cost:.0f} length {n}", file=sys.stderr, flush=True)
    dt = time.monotonic() - t0
    env.close()
    mean = lambda key: sum(float(r[key]) for r in rows) / len(rows)  # noqa: E731
    return dict(
        driver=f"metadrive-expert-{mode}",
        scenarios=f"{first_seed}..{first_seed + episodes - 1}",
        episodes=len(rows),
        success_rate=mean("success"),
        episodic_return=mean("episodic_return"),
        episodic_cost=mean("episodic_cost"),
        route_completion=mean("route_completion"),
        episode_length=mean("episode_length"),
        steps_per_second=steps_total / dt,
        seconds=dt,
        per_episode=rows,
    )


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="expert_eval.py", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--first-seed", type=int, default=1000)
    p.add_argument("--episodes", type=int, default=50, help="one per seed from --first-seed")
    p.add_argument("--horizon", type=int, default=1500)
    p.add_argument("--traffic-density", type=float, default=0.05)
    p.add_argument("--mode", choices=["mean", "sample"], default="mean",
                   help="the expert's mean action (as the native expert drives) or a draw")
    p.add_argument("--seed", type=int, default=0, help="numpy seed of the draws")
    p.add_argument("--json", action="store_true", help="print one JSON object (with per-episode rows)")
    args = p.parse_args(argv)
    r = evaluate(args.first_seed, args.episodes, args.horizon, args.traffic_density, args.mode, args.seed)
    if args.json:
        print(json.dumps(r))
    else:
        for k in ("driver", "scenarios", "episodes", "success_rate", "episodic_return", "episodic_cost",
                  "route_completion", "episode_length", "steps_per_second"):
            v = r[k]
            print(f"{k:18} {v:.3f}" if isinstance(v, float) else f"{k:18} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
