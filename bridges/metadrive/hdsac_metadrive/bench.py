"""Bridge overhead: steps/s of the bridge in lockstep with an instant actor (no learner pacing)
against a raw `env.step` loop in Python with the same action source, the same scenarios, on the
same machine, in one command. Rounds alternate (raw, bridge, raw, bridge, ...) so both see the
same machine load; the best round of each is compared.

The actor draws its actions from the same seeded generator as the raw loop, so both drive the
same trajectories: the total reward of the two must agree (a check that the bridge executes
exactly the actions it was sent).

`--actor onboard`: the bridge evaluates the policy itself (`--actor onboard --policy FILE`,
hdsac's policy from the hdsac_native module; default FILE: a fresh H-DSAC from `hdsac policy
init`, the weights a session starts with) with a peer subscribing every key of the vehicle and
answering nothing; the raw loop acts with the same policy and the same seeded draws, so again
both drive the same trajectories and the difference is the bridge alone. The peer is `--peer
recorder` (default): `hdsac record`, the recorder node a session runs, writing MCAP (its
transitions must equal the bridge's steps); or `--peer sink`: `actor.py --sink`, a Python
subscriber that only counts.

    python bench.py --hdsac target/release/hdsac --steps 3000 --rounds 2 --action random
    python bench.py --hdsac target/release/hdsac --steps 3000 --rounds 2 --actor onboard
    python bench.py --hdsac target/release/hdsac --steps 3000 --rounds 2 --actor onboard --peer sink
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from typing import List, Optional

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def action_source(spec: str, seed: int):
    """The actor's action generator (`actor.py --action`), for the raw loop."""
    rng = random.Random(seed)
    if spec == "zero":
        return lambda: [0.0, 0.0]
    if spec == "random":
        return lambda: [rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0)]
    const = [float(x) for x in spec.split(",")]
    return lambda: list(const)


def raw_loop(args) -> dict:
    """`env.step` in a plain loop: the baseline (and, with --human expert, the same expert
    judging every step as the bridge's simulated human)."""
    import numpy as np

    from .cli import parse_scenarios
    from .env import env_config, make_env
    from .human import SimulatedHuman, TakeoverConfig

    first, count = parse_scenarios(args.scenarios)
    env = make_env(env_config(start_seed=first, num_scenarios=count, traffic_density=args.traffic_density,
                              horizon=args.horizon))
    if args.human == "expert":
        from .native import NativeHuman

        human = NativeHuman()
    elif args.human == "ppo-expert":
        human = SimulatedHuman(TakeoverConfig())
    else:
        human = None
    if args.actor == "onboard":
        from .policy import load

        # What the bridge does: np.random seeded by --seed, the policy's draws from its own
        # stream of the same seed, the observation as float32.
        np.random.seed(args.seed)
        policy = load(args.policy, args.seed, hdsac_bin(args))
        obs_box = [None]

        def act():
            return policy.act(np.asarray(obs_box[0], dtype=np.float32), args.deterministic)
    else:
        np.random.seed(0)
        act = action_source(args.action, args.seed)
        obs_box = [None]
    steps = episodes = 0
    total_reward = 0.0
    t0 = time.monotonic()
    env_s = 0.0
    env_us, other_us = [], []
    while steps < args.steps:
        t_env = time.monotonic()
        obs_box[0], _ = env.reset(seed=first + episodes % count)
        env_s += time.monotonic() - t_env
        if human is not None:
            human.reset(env)
        ep_steps = 0
        while True:
            t_step = time.monotonic()
            # the actor sends float32 on the wire: round the same way
            a = [float(np.float32(x)) for x in act()]
            a_b = a
            if human is not None:
                v = human.judge(env, a)
                if v.decision.takeover:
                    a_b = v.a_h
            t_env = time.monotonic()
            obs_box[0], r, term, trunc, _ = env.step(np.asarray(a_b, dtype=np.float32))
            dt_env = time.monotonic() - t_env
            env_s += dt_env
            steps += 1
            ep_steps += 1
            total_reward += float(r)
            env_us.append(dt_env * 1e6)
            other_us.append((time.monotonic() - t_step - dt_env) * 1e6)
            if term or trunc or ep_steps >= args.horizon or steps >= args.steps:
                break
        episodes += 1
    dt = time.monotonic() - t0
    env.close()
    return dict(steps=steps, seconds=dt, steps_per_second=steps / dt, total_reward=total_reward,
                episodes=episodes, env_seconds=env_s, env_step_p50_us=sorted(env_us)[len(env_us) // 2],
                other_p50_us=sorted(other_us)[len(other_us) // 2])


def free_port() -> int:
    """A loopback TCP port nobody listens on now (for the recorder's --listen)."""
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def hdsac_bin(args) -> str:
    from .protocol import hdsac_exe

    return hdsac_exe(args.hdsac) or "hdsac"


def peer_kind(args) -> str:
    """Who takes the bridge's messages: "recorder", "sink" (onboard) or "actor" (remote)."""
    return args.peer if args.actor == "onboard" else "actor"


def start_peer(args, py: str, tmp: str, common: List[str]):
    """The peer process and the endpoint it listens on, once it listens."""
    if peer_kind(args) == "recorder":
        port = free_port()
        mcap = os.path.join(tmp, "bench.mcap")
        proc = subprocess.Popen(
            [hdsac_bin(args), "record", "--listen", f"tcp/127.0.0.1:{port}", "-o", mcap, "--json",
             "--keys", f"hdsac/v1/{args.vehicle_id}/**"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        # It says "recording KEYS to FILE" once its session listens and its recorder runs.
        line = proc.stderr.readline()
        if "recording" not in line:
            proc.kill()
            raise RuntimeError(f"hdsac record did not start: {line.strip()}")
        time.sleep(0.1)
        return proc, f"tcp/127.0.0.1:{port}"
    ready = os.path.join(tmp, "ready.json")
    if peer_kind(args) == "sink":
        # Nobody answers; a peer takes every message, as a session's recorder would.
        peer = ["--sink"]
    else:
        peer = ["--action", args.action, "--seed", str(args.seed)]
    proc = subprocess.Popen(
        [py, os.path.join(HERE, "actor.py"), "--listen", "tcp/127.0.0.1:0", "--ready-file", ready,
         "--report", os.path.join(tmp, "actor.json"), *peer, *common],
        stderr=subprocess.DEVNULL,
    )
    until = time.monotonic() + 60
    while not os.path.exists(ready):
        if proc.poll() is not None or time.monotonic() > until:
            raise RuntimeError("the actor did not start")
        time.sleep(0.05)
    time.sleep(0.1)
    with open(ready) as f:
        return proc, json.load(f)["listen"][0]


def stop_peer(args, proc, tmp: str) -> dict:
    """Stops the peer; what it took: per-topic counts (`step`: step reports)."""
    if peer_kind(args) == "recorder":
        proc.send_signal(signal.SIGINT)  # its Ctrl-C: finish the MCAP, print the summary
        _, err = proc.communicate(timeout=60)
        if proc.returncode != 0:
            raise RuntimeError(f"hdsac record failed: {err.strip()}")
        inspect = subprocess.run([hdsac_bin(args), "inspect", "--json", os.path.join(tmp, "bench.mcap")],
                                 check=True, capture_output=True, text=True)
        return dict(step=json.loads(inspect.stdout)["transitions"])
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=30)
    with open(os.path.join(tmp, "actor.json")) as f:
        return json.load(f)


def bridge_round(args, py: str) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        brep = os.path.join(tmp, "bridge.json")
        common = [f"--vehicle-id={args.vehicle_id}"]
        if args.descriptor_set:
            common.append(f"--descriptor-set={args.descriptor_set}")
        if args.hdsac:
            common.append(f"--hdsac={args.hdsac}")
        if args.actor == "onboard":
            onboard = ["--actor", "onboard", "--policy", args.policy, "--seed", str(args.seed),
                       *([f"--publish-batch-steps={args.publish_batch_steps}"]
                         if args.publish_batch_steps else []),
                       "--no-wait-for-learner", *(["--deterministic"] if args.deterministic else [])]
        else:
            onboard = []
        peer, ep = start_peer(args, py, tmp, common)
        try:
            cmd = [py, os.path.join(HERE, "hdsac_metadrive_bridge.py"), "--connect", ep,
                   "--steps", str(args.steps), "--no-learner-pacing", "--report", brep,
                   "--scenarios", args.scenarios, "--horizon", str(args.horizon),
                   "--traffic-density", str(args.traffic_density), "--human", args.human,
                   "--log-level", "WARNING", *onboard, *common]
            subprocess.run(cmd, check=True, timeout=args.steps / 20 + 120)
        finally:
            peer_counts = stop_peer(args, peer, tmp)
        with open(brep) as f:
            rep = json.load(f)
    return dict(peer=peer_counts, invalid_actions=rep["invalid_actions"], policy_version=rep["policy_version"],steps=rep["steps"], seconds=rep["drive_seconds"], steps_per_second=rep["steps_per_second"],
                env_seconds=rep["env_seconds"], env_step_p50_us=rep["env_step_p50_us"],
                other_p50_us=rep["other_p50_us"],
                total_reward=rep["total_reward"], episodes=len(rep["episodes"]),
                watchdog_stops=rep["watchdog_stops"], latency_p50_us=rep["latency_p50_us"],
                latency_p99_us=rep["latency_p99_us"], max_heartbeat_gap_s=rep["max_heartbeat_gap_s"])


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="bench.py", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--steps", type=int, default=3000, help="env steps per round")
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--action", default="random", help="zero, random or 'STEER,THROTTLE'")
    p.add_argument("--human", choices=["none", "expert", "ppo-expert"], default="none",
                   help="expert: the native simulated human (hdsac_native) judges every step, "
                   "ppo-expert: MetaDrive's shipped PPO expert does, in both loops")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scenarios", default="train")
    p.add_argument("--horizon", type=int, default=1000)
    p.add_argument("--traffic-density", type=float, default=0.05)
    p.add_argument("--vehicle-id", default="bench-0")
    p.add_argument("--descriptor-set", metavar="FILE")
    p.add_argument("--hdsac", metavar="BIN")
    p.add_argument("--actor", choices=["remote", "onboard"], default="remote",
                   help="remote: an instant actor process answers each observation (--action); "
                   "onboard: the bridge runs the policy of --policy itself (hdsac_native)")
    p.add_argument("--policy", metavar="FILE",
                   help="--actor onboard: the initial policy (default: `hdsac policy init`, a fresh "
                   "H-DSAC of the session defaults)")
    p.add_argument("--deterministic", action="store_true", help="--actor onboard: act with the mean")
    p.add_argument("--publish-batch-steps", type=int, metavar="N",
                   help="--actor onboard: the bridge's --publish-batch-steps (default: the bridge's)")
    p.add_argument("--peer", choices=["recorder", "sink"], default="recorder",
                   help="--actor onboard: who takes the bridge's messages: `hdsac record` (the "
                   "recorder node of a session, writing MCAP) or `actor.py --sink` (Python, counts only)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--raw-only", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.raw_only:
        print(json.dumps(raw_loop(args)))
        return 0
    py = sys.executable
    with tempfile.TemporaryDirectory() as tmp:
        if args.actor == "onboard" and not args.policy:
            args.policy = os.path.join(tmp, "initial-policy.safetensors")
            subprocess.run([hdsac_bin(args), "policy", "init", "-o", args.policy], check=True, capture_output=True)
        return run_rounds(args, argv, py)


def run_rounds(args, argv, py) -> int:
    raws, bridges = [], []
    raw_argv = [*(argv or sys.argv[1:])]
    if args.policy:
        raw_argv += ["--policy", args.policy]
    for i in range(args.rounds):
        out = subprocess.run([py, os.path.join(HERE, "bench.py"), "--raw-only", *raw_argv],
                             check=True, capture_output=True, text=True)
        raws.append(json.loads(out.stdout.strip().splitlines()[-1]))
        bridges.append(bridge_round(args, py))
        print(f"round {i + 1}: raw {raws[-1]['steps_per_second']:.0f} steps/s, "
              f"bridge {bridges[-1]['steps_per_second']:.0f} steps/s", file=sys.stderr)
    raw = max(raws, key=lambda r: r["steps_per_second"])
    br = max(bridges, key=lambda r: r["steps_per_second"])
    slower = 1.0 - br["steps_per_second"] / raw["steps_per_second"]
    # Medians per step, inside and outside env.step: robust to machine load, whose stalls land
    # in the mean of whichever loop they hit.
    raw_other_us = min(r["other_p50_us"] for r in raws)
    bridge_other_us = min(b["other_p50_us"] for b in bridges)
    env_us = min(r["env_step_p50_us"] for r in raws + bridges)
    same = all(abs(b["total_reward"] - r["total_reward"]) < 1e-3 * max(1.0, abs(r["total_reward"]))
               for b, r in zip(bridges, raws))
    # Every step report reached the peer (onboard: it subscribes every key).
    delivered = (all(b["peer"].get("step", 0) == b["steps"] for b in bridges)
                 if args.actor == "onboard" else None)
    action = "onboard policy" if args.actor == "onboard" else args.action
    result = dict(publish_batch_steps=args.publish_batch_steps, actor=args.actor, peer=peer_kind(args),
                  action=action, human=args.human, steps=args.steps, rounds=args.rounds,
                  raw_steps_per_second=raw["steps_per_second"],
                  bridge_steps_per_second=br["steps_per_second"], bridge_slower=slower,
                  goal_at_most=0.15, same_trajectories=same,
                  bridge_latency_p50_us=br["latency_p50_us"], bridge_latency_p99_us=br["latency_p99_us"],
                  bridge_watchdog_stops=br["watchdog_stops"],
                  bridge_invalid_actions=sum(b["invalid_actions"] for b in bridges),
                  step_reports_delivered=delivered,
                  env_us_per_step=env_us, raw_loop_other_us_per_step=raw_other_us,
                  bridge_other_us_per_step=bridge_other_us,
                  bridge_overhead_vs_env=(bridge_other_us - raw_other_us) / env_us,
                  bridge_max_heartbeat_gap_s=max(b["max_heartbeat_gap_s"] for b in bridges),
                  raw_rounds=[round(r["steps_per_second"], 1) for r in raws],
                  bridge_rounds=[round(b["steps_per_second"], 1) for b in bridges])
    if args.json:
        print(json.dumps(result))
    else:
        peer = f", peer {result['peer']}" if args.actor == "onboard" else ""
        print(f"MetaDrive bridge overhead ({action} actions, actor {args.actor}{peer}, human {args.human}, "
              f"{args.steps} steps x {args.rounds} rounds, best round)")
        print(f"  raw env.step loop      {raw['steps_per_second']:8.1f} steps/s")
        who = "onboard policy" if args.actor == "onboard" else "instant actor"
        print(f"  bridge + {who:<14}{br['steps_per_second']:8.1f} steps/s   "
              f"({100 * slower:+.1f}% slower; goal <= 15%)")
        print(f"  per step (medians): env.step {env_us:.0f} us; the rest: raw loop {raw_other_us:.0f} us, "
              f"bridge {bridge_other_us:.0f} us (+{100 * result['bridge_overhead_vs_env']:.1f}% of an env.step)")
        what = "policy evaluation" if args.actor == "onboard" else "action latency"
        print(f"  {what} p50/p99 {br['latency_p50_us']:.0f} / {br['latency_p99_us']:.0f} us, "
              f"watchdog stops {br['watchdog_stops']}, max heartbeat gap "
              f"{result['bridge_max_heartbeat_gap_s']:.3f} s")
        print(f"  same trajectories (total reward raw = bridge): {same}; every step report "
              f"delivered: {delivered}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
