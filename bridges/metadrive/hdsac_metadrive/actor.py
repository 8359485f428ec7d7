"""A minimal actor for tests and benchmarks: answers every observation of one vehicle at once
(inside the zenoh callback) with a zero, constant or seeded random action; can inject faults
(stale and invalid actions, unanswered observations) and play a learner that reports
`trained_through` = step reports seen, so a lockstep vehicle's pacing is exercised. With
`--sink` it answers nothing and only takes every message of the vehicle (the peer of an
onboard bridge in benchmarks, as a session's recorder).

    python actor.py --listen tcp/127.0.0.1:7448 --vehicle-id metadrive-0 --action random
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import random
import signal
import sys
import threading
import time
from typing import List, Optional

from . import protocol as P
from .bridge import with_free_ports, zenoh_config

log = logging.getLogger("hdsac_metadrive.actor")


class Actor:
    def __init__(
        self,
        msgs: P.Messages,
        session,
        vehicle_id: str,
        action: str = "zero",
        seed: int = 0,
        stale_every: int = 0,
        invalid_every: int = 0,
        skip_every: int = 0,
        learner: bool = False,
        learner_every: int = 1,
    ):
        import zenoh

        self.msgs = msgs
        self.action = action
        self.const = None
        if action not in ("zero", "random"):
            self.const = [float(x) for x in action.split(",")]
        self.rng = random.Random(seed)
        self.stale_every, self.invalid_every, self.skip_every = stale_every, invalid_every, skip_every
        self.counts = dict(observations=0, answered=0, stale_sent=0, invalid_sent=0, skipped=0,
                           step_reports=0, learner_heartbeats=0, bad_observations=0)
        self.seq = 0
        #: While set, observations are counted and left unanswered (a stalled actor).
        self.paused = False
        self.lock = threading.Lock()
        enc = zenoh.Encoding.APPLICATION_PROTOBUF
        self.act_pub = session.declare_publisher(
            P.key(vehicle_id, "act"),
            encoding=enc.with_schema("hdsac.v1.ActionCommand"),
            congestion_control=zenoh.CongestionControl.BLOCK,
            express=True,
        )
        self.vehicle_id = vehicle_id
        self.subs = [session.declare_subscriber(P.key(vehicle_id, "obs"), self.on_obs)]
        self.learner_every = max(1, learner_every)
        if learner:
            self.hb_pub = session.declare_publisher(
                P.key(vehicle_id, "heartbeat"),
                encoding=enc.with_schema("hdsac.v1.Heartbeat"),
                congestion_control=zenoh.CongestionControl.BLOCK,
                express=True,
            )
            self.hb_seq = 0
            self.subs.append(session.declare_subscriber(P.key(vehicle_id, "step"), self.on_step))

    def next_action(self) -> List[float]:
        if self.const is not None:
            return list(self.const)
        if self.action == "zero":
            return [0.0, 0.0]
        return [self.rng.uniform(-1.0, 1.0), self.rng.uniform(-1.0, 1.0)]

    def send(self, header, action, answers: int) -> None:
        h = self.msgs.Header(
            vehicle_id=self.vehicle_id,
            sequence=self.seq,
            stamp_ns=P.now_ns(),
            episode_id=header.episode_id,
            step=header.step,
        )
        self.seq += 1
        cmd = self.msgs.ActionCommand(header=h, action=action, policy_version=1, answers_sequence=answers)
        self.act_pub.put(cmd.SerializeToString())

    def on_obs(self, sample) -> None:
        obs = P.decode(self.msgs.Observation, sample.payload.to_bytes())
        with self.lock:
            c = self.counts
            if obs is None or len(obs.values) != obs.dims:
                c["bad_observations"] += 1
                return
            c["observations"] += 1
            n = c["observations"]
            h = obs.header
            if self.paused or (self.skip_every and n % self.skip_every == 0):
                c["skipped"] += 1
                return
            if self.stale_every and n % self.stale_every == 0:
                self.send(h, [0.0, 0.0], h.sequence + 1_000_000)
                c["stale_sent"] += 1
            if self.invalid_every and n % self.invalid_every == 0:
                bad = [[math.nan, 0.0], [0.0, 1.5], [0.0], [0.0, 0.0, 0.0]][(n // self.invalid_every) % 4]
                self.send(h, bad, h.sequence)
                c["invalid_sent"] += 1
            self.send(h, self.next_action(), h.sequence)
            c["answered"] += 1

    def on_step(self, sample) -> None:
        rep = P.decode(self.msgs.StepReport, sample.payload.to_bytes())
        if rep is None:
            return
        with self.lock:
            self.counts["step_reports"] += 1
            n = self.counts["step_reports"]
            if n % self.learner_every:
                return
            hb = self.msgs.Heartbeat(
                header=self.msgs.Header(vehicle_id=self.vehicle_id, sequence=self.hb_seq, stamp_ns=P.now_ns()),
                role=P.LEARNER_ROLE,
                trained_through=n,
            )
            self.hb_seq += 1
            self.hb_pub.put(hb.SerializeToString())
            self.counts["learner_heartbeats"] += 1


class Sink:
    """A peer that takes every message of one vehicle (`hdsac/v1/<vehicle>/**`) and answers
    nothing, as a session's recorder: what an onboard bridge publishes to (benchmarks)."""

    def __init__(self, session, vehicle_id: str):
        self.counts: dict = {}
        self.lock = threading.Lock()

        def take(sample):
            topic = str(sample.key_expr).rsplit("/", 1)[-1]
            with self.lock:
                self.counts[topic] = self.counts.get(topic, 0) + 1

        self.subs = [session.declare_subscriber(f"{P.KEY_PREFIX}/{vehicle_id}/**", take)]


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(
        prog="actor.py",
        description="Answers a vehicle's observations at once (tests and benchmarks).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--vehicle-id", default="metadrive-0")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("--action", default="zero", help="zero, random (uniform in [-1,1]^2) or 'STEER,THROTTLE'")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stale-every", type=int, default=0, help="before every N-th answer send a stale one")
    p.add_argument("--invalid-every", type=int, default=0, help="before every N-th answer send an invalid one")
    p.add_argument("--skip-every", type=int, default=0, help="leave every N-th observation unanswered")
    p.add_argument("--learner", action="store_true", help="also send learner heartbeats (trained_through = reports seen)")
    p.add_argument("--learner-every", type=int, default=1, help="a learner heartbeat every N reports")
    p.add_argument("--sink", action="store_true",
                   help="answer nothing: only take every message of the vehicle (an onboard bridge's peer)")
    p.add_argument("--duration", type=float, default=None, help="stop after S seconds (default: SIGINT/SIGTERM)")
    p.add_argument("--descriptor-set", metavar="FILE")
    p.add_argument("--hdsac", metavar="BIN")
    p.add_argument("--report", metavar="FILE", help="write the counts (JSON) here at exit")
    p.add_argument("--ready-file", metavar="FILE", help="write the listen endpoints here once up")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s actor: %(message)s")
    if not args.listen and not args.connect:
        p.error("give --listen and/or --connect")
    P.validate_vehicle_id(args.vehicle_id)
    try:
        msgs = P.load_messages(P.descriptor_set_bytes(args.descriptor_set, args.hdsac))
    except P.ProtocolError as e:
        log.error("%s", e)
        return 2
    import zenoh

    zenoh.init_log_from_env_or("error")
    listen = with_free_ports(args.listen)
    session = zenoh.open(zenoh_config(listen, args.connect))
    if args.sink:
        actor = Sink(session, args.vehicle_id)
    else:
        actor = Actor(msgs, session, args.vehicle_id, args.action, args.seed, args.stale_every,
                      args.invalid_every, args.skip_every, args.learner, args.learner_every)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    log.info("answering %s (listen %s, connect %s)", P.key(args.vehicle_id, "obs"), listen, args.connect)
    if args.ready_file:
        with open(args.ready_file, "w") as f:
            json.dump({"listen": listen}, f)
    stop.wait(args.duration)
    session.close()
    with actor.lock:
        counts = dict(actor.counts)
    log.info("%s", counts)
    if args.report:
        with open(args.report, "w") as f:
            json.dump(counts, f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
