"""An expert driving the real MetaDrive alone, with the figures of `hdsac sim --json` (success
rate, episodic return and cost, episode length, route completion, steps/s): hdsac's native
privileged expert on MetaDrive's ground truth (`--expert native`, the default simulated human's
driver; `hdsac sim --vehicle metadrive --driver expert` runs this) or MetaDrive's shipped PPO
expert (`--expert ppo`, `metadrive.examples.expert`).

PVP's evaluation protocol: seeds from 1000, one episode each, horizon 1500. The env is
SafeMetaDriveEnv with its own defaults (traffic 0.05, accident_prob 0.8), which the native
simulator reproduces.

    python -m hdsac_metadrive.expert_eval --episodes 50 --mode mean --json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import List, Optional


def evaluate(first_seed: int, episodes: int, horizon: int, traffic_density: float, mode: str,
             seed: int = 0, progress: bool = True, expert_kind: str = "native",
             knobs: Optional[dict] = None, accident_prob: Optional[float] = None,
             hdsac_bin: Optional[str] = None) -> dict:
    import numpy as np

    from .env import env_config, make_env
    from .world import blocked_out_ramps

    env = make_env(env_config(start_seed=first_seed, num_scenarios=episodes,
                              traffic_density=traffic_density, horizon=horizon,
                              accident_prob=accident_prob))
    np.random.seed(seed)
    rng = np.random.default_rng(seed)
    native = None
    if expert_kind == "native":
        from .native import NativeExpert, load_module
        from .human import clip_action

        native = NativeExpert(knobs, module=load_module(hdsac_bin))

        def act(_env):
            mean, std = native.gaussian(_env)
            return clip_action(mean if mode == "mean" else rng.normal(mean, std))
    else:
        from metadrive.examples import expert

        def act(_env):
            return expert(_env.agent, deterministic=mode == "mean")

    rows = []
    steps_total = 0
    t0 = time.monotonic()
    for k in range(episodes):
        s = first_seed + k
        env.reset(seed=s)
        blocked = blocked_out_ramps(env)
        if native is not None:
            native.reset(env)
        ret = cost = 0.0
        n = crash_vehicle = crash_object = 0
        info = {}
        truncated = False
        while True:
            _, r, term, trunc, info = env.step(act(env))
            ret += float(r)
            cost += float(info.get("cost", 0.0))
            crash_vehicle += int(bool(info.get("crash_vehicle", False)))
            crash_object += int(bool(info.get("crash_object", False)))
            n += 1
            if term or trunc or n >= horizon:
                truncated = not term
                break
        steps_total += n
        # The keys of the native simulator's per-episode statistics (`sim::rollout::EpisodeStats`).
        rows.append(dict(seed=s, success=bool(info.get("arrive_dest", False)), episodic_return=ret,
                         episodic_cost=cost, route_completion=float(info.get("route_completion", 0.0)),
                         episode_length=n, takeover_steps=0, takeovers=0,
                         crash_vehicle_steps=crash_vehicle, crash_object_steps=crash_object,
                         out_of_road=bool(info.get("out_of_road", False)), truncated=truncated,
                         blocked_out_ramps=[b["block"] for b in blocked]))
        if progress:
            note = f" (MetaDrive defect: out ramp of block {blocked[0]['block']} blocked)" if blocked else ""
            print(f"  seed {s}: {'success' if rows[-1]['success'] else 'fail'} return {ret:.1f} "
                  f"cost {cost:.0f} length {n}{note}", file=sys.stderr, flush=True)
    dt = time.monotonic() - t0
    env.close()
    mean = lambda key: sum(float(r[key]) for r in rows) / len(rows)  # noqa: E731
    return dict(
        driver=f"metadrive-{expert_kind}-expert-{mode}",
        scenarios=f"{first_seed}..{first_seed + episodes - 1}",
        episodes=len(rows),
        success_rate=mean("success"),
        episodic_return=mean("episodic_return"),
        episodic_cost=mean("episodic_cost"),
        route_completion=mean("route_completion"),
        episode_length=mean("episode_length"),
        steps_per_second=steps_total / dt,
        takeover_rate=0.0,
        steps=steps_total,
        seconds=dt,
        per_episode=rows,
        unexpressed=dict(native.unexpressed) if native is not None else {},
        # Seeds no driver can finish in MetaDrive 0.4.3 (world.blocked_out_ramps), and the
        # success rate on the others.
        blocked_seeds=[r["seed"] for r in rows if r["blocked_out_ramps"]],
        success_rate_passable=(
            sum(r["success"] for r in rows if not r["blocked_out_ramps"])
            / max(1, sum(1 for r in rows if not r["blocked_out_ramps"]))
        ),
    )


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="expert_eval.py", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--expert", choices=["native", "ppo"], default="native",
                   help="native: hdsac's privileged expert on MetaDrive's ground truth "
                   "(hdsac_native); ppo: MetaDrive's shipped PPO expert")
    p.add_argument("--first-seed", type=int, default=1000)
    p.add_argument("--episodes", type=int, default=50, help="one per seed from --first-seed")
    p.add_argument("--horizon", type=int, default=1500)
    p.add_argument("--traffic-density", type=float, default=0.05)
    p.add_argument("--mode", choices=["mean", "sample"], default="mean",
                   help="the expert's mean action (as the native expert drives) or a draw")
    p.add_argument("--seed", type=int, default=0, help="numpy seed of the draws")
    p.add_argument("--accident-prob", type=float, default=None,
                   help="MetaDrive's accident_prob (default: SafeMetaDriveEnv's, 0.8)")
    p.add_argument("--human-knobs", default=None, metavar="JSON",
                   help='--expert native: {"expert": {...}} overrides of the expert\'s knobs')
    p.add_argument("--hdsac", default=None, metavar="BIN",
                   help="--expert native: refuse a module built from another version than BIN's")
    p.add_argument("--json", action="store_true", help="print one JSON object (with per-episode rows)")
    p.add_argument("--quiet", action="store_true", help="no per-episode lines on stderr")
    args = p.parse_args(argv)
    knobs = json.loads(args.human_knobs) if args.human_knobs else None
    r = evaluate(args.first_seed, args.episodes, args.horizon, args.traffic_density, args.mode, args.seed,
                 progress=not args.quiet, expert_kind=args.expert, knobs=knobs,
                 accident_prob=args.accident_prob, hdsac_bin=args.hdsac)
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
