"""Command line of the bridge: `hdsac_metadrive_bridge.py --connect tcp/HOST:PORT ...`; and
`python -m hdsac_metadrive export-scenario ...` (MetaDrive's scenarios and world snapshots as
docs/SCENARIO_FILE.md's JSON files, see `export_parser`)."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from typing import Any, Dict, List, Optional, Tuple

from . import protocol as P
from .bridge import HUMANS, Bridge, BridgeSettings

log = logging.getLogger("hdsac_metadrive")

#: MetaDrive's scenario sets: H-DSAC's 20 training maps from seed 100, PVP's 50 held-out maps
#: from seed 1000.
SCENARIO_SETS = {"train": (100, 119), "test": (1000, 1049)}


def parse_scenarios(spec: str) -> Tuple[int, int]:
    """`train`, `test` or an inclusive seed range `A..B` -> (first seed, count)."""
    spec = spec.strip()
    if spec in SCENARIO_SETS:
        a, b = SCENARIO_SETS[spec]
    else:
        try:
            a_s, b_s = spec.split("..", 1)
            a, b = int(a_s), int(b_s)
        except ValueError:
            raise ValueError(f"scenarios {spec!r}: expected train, test or A..B") from None
        if a < 0 or a > b:
            raise ValueError(f"scenarios {spec!r}: need 0 <= A <= B")
    return a, b - a + 1


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="hdsac_metadrive_bridge.py",
        description=(
            "The real MetaDrive (SafeMetaDriveEnv, headless, 259-value lidar-state observation) "
            "as an hdsac/v1 vehicle on zenoh: publishes obs, step, episode and heartbeat on "
            "hdsac/v1/<vehicle-id>/..., executes the ActionCommand answering each observation "
            "(watchdog brake otherwise), lets a simulated or real human take over."
        ),
        epilog=(
            "Settings come from --config FILE (TOML; keys are the long option names with _ for "
            "-, plus an [env] table passed to SafeMetaDriveEnv), then from the options given. "
            "Example: hdsac_metadrive_bridge.py --hdsac target/release/hdsac "
            "--connect tcp/127.0.0.1:7447 --scenarios train --steps 5000"
        ),
    )
    A = p.add_argument
    d = BridgeSettings()
    g = p.add_argument_group("network")
    g.add_argument("--vehicle-id", default=None, help=f"key segment (default {d.vehicle_id})")
    g.add_argument(
        "--zenoh-mode",
        choices=["peer", "client"],
        default=None,
        help="peer (default; link directly to the session's peers) or client (through a zenoh "
        "router such as zenohd, which forwards for clients but not between peers)",
    )
    g.add_argument(
        "--listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (port 0: a free one); repeat",
    )
    g.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="zenoh peer or router to connect to, e.g. tcp/10.0.0.5:7447; repeat",
    )
    g.add_argument(
        "--wait-for-peer",
        type=float,
        default=None,
        metavar="S",
        dest="wait_for_peer_s",
        help=f"before the first episode wait up to S s for a subscriber of the obs key "
        f"(default {d.wait_for_peer_s}; 0: start at once)",
    )
    g = p.add_argument_group("schemas (the hdsac.v1 classes come from hdsac itself)")
    g.add_argument(
        "--descriptor-set",
        metavar="FILE",
        help="FileDescriptorSet written by `hdsac schemas --descriptor-set FILE` "
        "(default: $HDSAC_DESCRIPTOR_SET, else ask --hdsac)",
    )
    g.add_argument(
        "--hdsac", metavar="BIN", help="hdsac binary to ask (default: $HDSAC_BIN, else PATH)"
    )
    g = p.add_argument_group("MetaDrive")
    g.add_argument(
        "--scenarios",
        default=None,
        help="train (seeds 100..119), test (1000..1049) or A..B; episodes cycle through them "
        "(default train)",
    )
    g.add_argument("--horizon", type=int, default=None, help=f"steps per episode (default {d.horizon})")
    g.add_argument(
        "--traffic-density", type=float, default=None, help=f"(default {d.traffic_density})"
    )
    g.add_argument(
        "--accident-prob", type=float, default=None, help="(default: SafeMetaDriveEnv's 0.8)"
    )
    g.add_argument("--steps", type=int, default=None, help="stop after N steps (default: never)")
    g.add_argument("--episodes", type=int, default=None, help="stop after N episodes")
    g.add_argument("--seed", type=int, default=None, help="numpy seed (expert samples)")
    g.add_argument("--stop-with-parent", type=int, default=None, metavar="PID",
                   help="stop (closing the episode) once process PID is no longer the parent: "
                   "a session passes its own pid, so a killed session leaves no bridge behind")
    g = p.add_argument_group("clock and watchdog")
    g.add_argument("--clock", choices=["lockstep", "realtime"], default=None, help="(default lockstep)")
    g.add_argument("--hz", type=float, default=None, help=f"real-time step rate (default {d.hz})")
    g.add_argument(
        "--action-deadline-ms",
        type=int,
        default=None,
        help="watchdog: brake when no valid action answers within this (default 1000 in "
        "lockstep, 200 in real time)",
    )
    g.add_argument(
        "--learner-slack-steps",
        type=int,
        default=None,
        help=f"lockstep: wait until the learner's trained_through heartbeat is within N steps "
        f"(default {d.learner_slack_steps})",
    )
    g.add_argument(
        "--no-learner-pacing",
        action="store_true",
        help="never wait for a learner (no learner on the network)",
    )
    g.add_argument(
        "--learner-timeout-ms",
        type=int,
        default=None,
        help=f"longest wait for the learner; then drive on until it is heard again "
        f"(default {d.learner_timeout_ms})",
    )
    g.add_argument(
        "--heartbeat-period-ms",
        type=int,
        default=None,
        help=f"vehicle heartbeat period, also while idle (default {d.heartbeat_period_ms})",
    )
    g.add_argument("--run-id", type=int, default=None, help="episode ids start here (default: ms since epoch * 1000)")
    g.add_argument(
        "--first-sequence",
        type=int,
        default=None,
        help="header sequences of every topic start here (default 0); a bridge restarted under "
        "the same vehicle id must start above its predecessor's",
    )
    g.add_argument(
        "--publish-batch-steps",
        type=int,
        default=None,
        help="onboard in lockstep: publish observations and step reports this many steps at a "
        "time (sooner before waiting for the learner and at episode ends; the first zenoh put "
        f"after an env.step costs ~80 us, the next ones ~4) (default {d.publish_batch_steps}; "
        "real time and remote actors publish every step)",
    )
    g = p.add_argument_group("actor (who computes the policy's action a_n)")
    g.add_argument(
        "--actor",
        choices=["remote", "onboard"],
        default=None,
        help="remote (default): execute the ActionCommand answering each Observation (an actor "
        "elsewhere, one round trip per step); onboard: evaluate the policy here, in-process "
        "(hdsac's own policy, the hdsac_native module), from --policy and the learner's "
        "PolicyUpdates on hdsac/v1/<vehicle-id>/policy",
    )
    g.add_argument(
        "--policy",
        metavar="FILE",
        default=None,
        help="onboard: the initial policy (safetensors with hdsac's metadata: `hdsac policy init "
        "-o FILE`, or the <out>/workers/initial-policy.safetensors a session writes)",
    )
    g.add_argument(
        "--deterministic",
        action="store_const",
        const=True,
        default=None,
        help="onboard: act with the policy's mean (tanh(mean)) instead of sampling",
    )
    g.add_argument(
        "--wait-for-learner",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="before the first episode also wait (within --wait-for-peer) for a learner "
        "heartbeat, so the learner sees every step report (default: on with --actor onboard)",
    )
    g = p.add_argument_group("human")
    g.add_argument(
        "--human",
        choices=list(HUMANS),
        default=None,
        help="expert: hdsac's native simulated human (its privileged expert, PVP's density rule "
        "and the safety roll-out, from the hdsac_native module) on MetaDrive's ground truth; "
        "ppo-expert: MetaDrive's shipped PPO expert with PVP's density rule only; input: "
        "HumanInput messages on hdsac/v1/<vehicle-id>/human (engaged -> the human drives); none "
        "(default expert)",
    )
    g.add_argument(
        "--human-knobs",
        metavar="JSON",
        default=None,
        help='--human expert: the native human\'s knobs, {"expert": {...}, "takeover": {...}} '
        "(the keys of a session's [human.expert] / [human.takeover]); --free-level, "
        "--reaction-delay-steps and --min-hold-steps fill the takeover keys it leaves out",
    )
    g.add_argument(
        "--free-level",
        type=float,
        default=None,
        help=f"take over when the expert density of a_n < 1 - free_level (default {d.free_level})",
    )
    g.add_argument("--reaction-delay-steps", type=int, default=None, help="(default 0)")
    g.add_argument(
        "--min-hold-steps", type=int, default=None, help="(default 1: PVP, every step judged alone)"
    )
    g.add_argument(
        "--expert-action",
        choices=["mean", "sample"],
        default=None,
        help="a_h of the simulated human: the expert's mean (native) or a draw (PVP) "
        "(default mean)",
    )
    g.add_argument(
        "--takeover-cost",
        choices=["off", "start", "all"],
        default=None,
        help="subtract PVP's 1 - cos(a_n, a_h) from the reward on takeover starts or on every "
        "takeover step (default off)",
    )
    g.add_argument(
        "--human-timeout-ms",
        type=int,
        default=None,
        help="--human input: an input older than this means no human (default 500)",
    )
    g = p.add_argument_group("output")
    A("--config", metavar="FILE", help="TOML settings file")
    A("--report", metavar="FILE", help="write the final report (JSON) here")
    A("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    A("--log-every", type=float, default=None, dest="log_every_s", metavar="S", help="progress log period")
    return p


def load_toml(path: str) -> Dict[str, Any]:
    import tomllib

    with open(path, "rb") as f:
        return tomllib.load(f)


def settings_from(args: argparse.Namespace) -> BridgeSettings:
    """TOML file first, then the options given on the command line."""
    fields = {f.name for f in dataclasses.fields(BridgeSettings)}
    values: Dict[str, Any] = {}
    if args.config:
        cfg = load_toml(args.config)
        unknown = sorted(k for k in cfg if k not in fields and k != "scenarios")
        if unknown:
            raise ValueError(f"{args.config}: unknown keys {', '.join(unknown)}")
        if "scenarios" in cfg:
            values["first_seed"], values["num_scenarios"] = parse_scenarios(str(cfg.pop("scenarios")))
        values.update(cfg)
    for name in fields:
        v = getattr(args, name, None)
        if v is not None:
            values[name] = v
    if args.scenarios is not None:
        values["first_seed"], values["num_scenarios"] = parse_scenarios(args.scenarios)
    if args.no_learner_pacing:
        values["learner_slack_steps"] = None
    if getattr(args, "hdsac", None) and "hdsac_bin" not in values:
        values["hdsac_bin"] = args.hdsac
    s = BridgeSettings(**values)
    s.validate()
    return s


#: The first argument that selects the exporter instead of the bridge.
EXPORT_SCENARIO = "export-scenario"


def parse_action(spec: str) -> Tuple[float, float]:
    """`STEER,THROTTLE`, each in [-1, 1] (MetaDrive's action)."""
    try:
        steer, throttle = (float(x) for x in spec.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{spec!r}: expected STEER,THROTTLE") from None
    if not (-1.0 <= steer <= 1.0 and -1.0 <= throttle <= 1.0):
        raise argparse.ArgumentTypeError(f"{spec!r}: both must be in [-1, 1]")
    return steer, throttle


def export_parser() -> argparse.ArgumentParser:
    d = BridgeSettings()
    p = argparse.ArgumentParser(
        prog=f"python -m hdsac_metadrive {EXPORT_SCENARIO}",
        description=(
            "Writes MetaDrive's scenario of each seed (road network, route, spawn, ego "
            "parameters, objects, traffic as spawned) as DIR/scenario-<seed>.json (format "
            "hdsac-scenario v1, docs/SCENARIO_FILE.md) for `hdsac sim --scenario-file`; with "
            "--steps also drives each seed and writes world snapshots (format hdsac-world v1) "
            "as DIR/world-<seed>-<step>.json. Files are written atomically, floats rounded to "
            "1e-6. The env is the bridge's SafeMetaDriveEnv (headless)."
        ),
        epilog=f"Example: python -m hdsac_metadrive {EXPORT_SCENARIO} --seeds 1003..1003 -o out "
        "--steps 30 --world-every 10 --action 0,0.5",
    )
    p.add_argument(
        "--seeds",
        required=True,
        help="train (100..119), test (1000..1049) or an inclusive range A..B",
    )
    p.add_argument("-o", "--out", required=True, metavar="DIR", help="output folder (created)")
    p.add_argument(
        "--traffic-density",
        type=float,
        default=d.traffic_density,
        help=f"MetaDrive's traffic_density (default {d.traffic_density}, the bridge's)",
    )
    p.add_argument(
        "--accident-prob",
        type=float,
        default=None,
        help="MetaDrive's accident_prob (default: SafeMetaDriveEnv's 0.8, the bridge's)",
    )
    p.add_argument(
        "--horizon",
        type=int,
        default=d.horizon,
        help=f"episode horizon, ends a --steps drive (default {d.horizon}, the bridge's)",
    )
    p.add_argument(
        "--steps",
        type=int,
        default=0,
        help="drive N steps per seed after writing its scenario and write world snapshots "
        "(default 0: scenarios only); the drive stops early when the episode ends",
    )
    p.add_argument(
        "--world-every",
        type=int,
        default=1,
        metavar="K",
        help="with --steps: a snapshot at step 0 (after the reset), every K-th step and the "
        "step that ends the episode (default 1)",
    )
    p.add_argument(
        "--action",
        type=parse_action,
        default=(0.0, 0.5),
        metavar="STEER,THROTTLE",
        help="with --steps: the constant action driven (default 0,0.5)",
    )
    return p


def export_main(argv: List[str]) -> int:
    """`export-scenario`: one env over the seed range, every seed exported in turn."""
    p = export_parser()
    args = p.parse_args(argv)
    try:
        first, count = parse_scenarios(args.seeds)
    except ValueError as e:
        p.error(str(e))
    if args.steps < 0 or args.world_every <= 0:
        p.error("--steps must be >= 0 and --world-every > 0")
    logging.basicConfig(level=logging.INFO, format="%(levelname)s export: %(message)s",
                        stream=sys.stderr)
    from .env import env_config, make_env
    from .world import export_run

    env = make_env(env_config(start_seed=first, num_scenarios=count,
                              traffic_density=args.traffic_density, horizon=args.horizon,
                              accident_prob=args.accident_prob))
    try:
        written = export_run(env, range(first, first + count), args.out, args.steps,
                             args.world_every, args.action)
    finally:
        env.close()
    log.info("wrote %d files to %s", len(written), args.out)
    return 0


def main(argv: Optional[List[str]] = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == [EXPORT_SCENARIO]:
        return export_main(argv[1:])
    p = parser()
    args = p.parse_args(argv)
    logging.basicConfig(
        level=getattr(logging, args.log_level),
        format="%(asctime)s %(levelname)s bridge: %(message)s",
        stream=sys.stderr,
    )
    try:
        s = settings_from(args)
    except (ValueError, OSError, TypeError) as e:
        p.error(str(e))
    try:
        msgs = P.load_messages(P.descriptor_set_bytes(args.descriptor_set, args.hdsac))
    except P.ProtocolError as e:
        log.error("%s", e)
        return 2
    import zenoh

    zenoh.init_log_from_env_or("error")
    from .native import NativeModuleError
    from .policy import PolicyError

    try:
        bridge = Bridge(s, msgs)
    except (PolicyError, NativeModuleError, ValueError) as e:
        # An unusable --policy, or no extension module to evaluate it with (onboard).
        log.error("%s", e)
        return 2
    bridge.install_signal_handlers()
    try:
        bridge.open()
        report = bridge.run()
    except RuntimeError as e:
        log.error("%s", e)
        return 1
    finally:
        # An open zenoh session keeps the interpreter from exiting.
        bridge.close()
    r = report
    if r.actor == "onboard":
        log.info(
            "onboard policy: version %d at the end, %d updates taken, %d refused",
            r.policy_version,
            r.policy_updates,
            r.bad_policy_updates,
        )
    log.info(
        "done (%s): %d steps in %d episodes, %.1f s, %.0f steps/s; human steps %d, takeovers %d, "
        "watchdog stops %d, stale %d, invalid %d, bad obs %d, heartbeats %d (max gap %.3f s)",
        r.stopped_by,
        r.steps,
        len(r.episodes),
        r.wall_seconds,
        r.steps_per_second,
        r.human_steps,
        r.takeovers,
        r.watchdog_stops,
        r.stale_actions,
        r.invalid_actions,
        r.bad_observations,
        r.heartbeats,
        r.max_heartbeat_gap_s,
    )
    if args.report:
        with open(args.report, "w") as f:
            f.write(r.to_json())
    return 0
