"""The MetaDrive bridge: the real MetaDrive behind hdsac/v1, as `online/src/vehicle.rs` drives the
native simulator.

Per step: publish the Observation, wait for the ActionCommand answering it, let the human judge
the action, execute `a_b`, publish the StepReport (and EpisodeEvents; Heartbeats come from a
timer thread, also while the bridge waits). The bridge is the authority on what was executed:
- an action answering any other observation (stale) is never executed, only counted;
- an undecodable action, or one with NaN, infinities, a wrong length or a component outside
  [-1, 1], is refused and counted;
- no valid action within the deadline: the watchdog brakes (`[0, -1]`) for this step and says so
  in the StepReport (`watchdog_stop`); it keeps braking until actions come back;
- an observation that is not finite or has the wrong length is never published: the episode ends
  there (END event) and the bridge goes on with the next one.
Stopping (SIGTERM, SIGINT, the step or episode budget) finishes the step in flight, reports it
with `truncated` set and closes the episode with its END event.

With `actor = "onboard"` the bridge is its own actor, as the paper's vehicle runs its policy on
board: it evaluates the policy in-process (hdsac's own, the extension module's `Policy`:
`policy.py`) from an initial-policy file and the learner's PolicyUpdates on
`hdsac/v1/<vehicle>/policy`, taken by the Rust actor's rules, with no round trip per step; it
publishes everything else as before (the recording and the learner's assembler need it), stamps
each StepReport with the version of the weights that acted, and refuses (counts as invalid,
brakes) an action that is not finite or outside [-1, 1].
"""

from __future__ import annotations

import json
import logging
import math
import os
import queue
import signal
import socket
import threading
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Dict, List, Optional

from . import protocol as P
from .human import HumanInputState, SimulatedHuman, TakeoverConfig, takeover_cost

#: Who may take over (`--human`): hdsac's native simulated human (default), MetaDrive's shipped
#: PPO expert, a real human's HumanInput messages, or nobody.
HUMANS = ("expert", "ppo-expert", "input", "none")

log = logging.getLogger("hdsac_metadrive")


# ---------------------------------------------------------------------------------------------
# Settings and report


@dataclass
class BridgeSettings:
    vehicle_id: str = "metadrive-0"
    #: "peer" (the embedded default) or "client" (through a zenoh router such as zenohd: routers
    #: forward for clients, not between peers).
    zenoh_mode: str = "peer"
    listen: List[str] = field(default_factory=list)
    connect: List[str] = field(default_factory=list)
    #: Env steps to drive (None: until stopped or `episodes` ran).
    steps: Optional[int] = None
    episodes: Optional[int] = None
    #: Scenario seeds first..first+count-1, cycled in order (episode k -> first + k % count).
    first_seed: int = 100
    num_scenarios: int = 20
    traffic_density: Optional[float] = 0.05
    accident_prob: Optional[float] = None
    horizon: int = 1000
    #: Extra SafeMetaDriveEnv config (TOML [env] table).
    env: Dict = field(default_factory=dict)
    clock: str = "lockstep"  # or "realtime"
    hz: float = 10.0
    #: Watchdog deadline; None: 1000 ms in lockstep, 200 ms in real time (as vehicle.rs).
    action_deadline_ms: Optional[int] = None
    #: Lockstep pacing on the learner's trained_through heartbeat; None: never wait.
    learner_slack_steps: Optional[int] = 10
    learner_timeout_ms: int = 5000
    #: Vehicle heartbeat period (also while waiting); <= 0 disables the timer.
    heartbeat_period_ms: int = 200
    #: "expert" (hdsac's native simulated human on MetaDrive's ground truth: `native.NativeHuman`),
    #: "ppo-expert" (MetaDrive's shipped PPO expert, density rule only), "input" (HumanInput
    #: messages), "none".
    human: str = "expert"
    #: "expert": the native human's knobs as JSON, `{"expert": {...}, "takeover": {...}}` (the
    #: keys of a session's `[human.expert]`/`[human.takeover]`); free_level, reaction_delay_steps
    #: and min_hold_steps below fill the takeover keys it leaves out.
    human_knobs: Optional[str] = None
    #: The hdsac binary whose version the native module must match (None: not checked).
    hdsac_bin: Optional[str] = None
    #: Stop (closing the episode) once the process of this pid is no longer the parent: a
    #: session's bridge does not outlive a session killed without the chance to stop it.
    stop_with_parent: Optional[int] = None
    free_level: float = 0.95
    reaction_delay_steps: int = 0
    min_hold_steps: int = 1
    #: a_h of the simulated human: the expert's mean ("mean") or a draw ("sample").
    expert_action: str = "mean"
    #: PVP's takeover cost 1 - cos(a_n, a_h), subtracted from the reward: "off", "start"
    #: (on takeover starts only) or "all" (every takeover step).
    takeover_cost: str = "off"
    human_timeout_ms: int = 500
    #: Episode ids are run_id + episode index (None: ms since the epoch * 1000, as sessions do).
    run_id: Optional[int] = None
    #: Every topic's header sequence starts here. A bridge restarted under the same vehicle id
    #: must start above what its predecessor sent, or readers (ingest's assembler) take its
    #: messages for late duplicates.
    first_sequence: int = 0
    #: Before the first episode wait this long for a subscriber of the obs key (0: do not wait).
    wait_for_peer_s: float = 30.0
    #: Who computes a_n: "remote" (ActionCommands answering each Observation) or "onboard"
    #: (this process, from `policy` and the PolicyUpdates).
    actor: str = "remote"
    #: Onboard: the initial-policy file (`hdsac policy init`; a session writes
    #: `<out>/workers/initial-policy.safetensors`).
    policy: Optional[str] = None
    #: Onboard: act with the policy's mean instead of sampling (training samples).
    deterministic: bool = False
    #: Before the first episode also wait (within `wait_for_peer_s`) for a learner's heartbeat,
    #: so that the learner sees the first step report. None: in onboard mode (with a remote
    #: actor the actor's first answer comes after the learner started).
    wait_for_learner: Optional[bool] = None
    seed: int = 0
    log_every_s: float = 10.0
    #: Onboard in lockstep: hand zenoh each step's observation and report in batches of this
    #: many steps (sooner when the bridge would wait for the learner, and at every episode's
    #: end). The first put after an env.step wakes zenoh's idle sender (~80 us measured, the
    #: next 4 us), so batching pays that once per batch; nobody waits on these messages
    #: onboard. Real time and remote actors publish every step.
    publish_batch_steps: int = 4

    def native_knobs(self) -> Dict[str, Any]:
        """The native human's knobs: `human_knobs` with the takeover keys it leaves out from
        free_level, reaction_delay_steps and min_hold_steps."""
        try:
            knobs = json.loads(self.human_knobs) if self.human_knobs else {}
        except json.JSONDecodeError as e:
            raise ValueError(f"human_knobs is not JSON: {e}") from None
        if not isinstance(knobs, dict) or set(knobs) - {"expert", "takeover"}:
            raise ValueError("human_knobs must be a JSON object with keys expert and/or takeover")
        take = dict(knobs.get("takeover") or {})
        take.setdefault("free_level", self.free_level)
        take.setdefault("reaction_delay_steps", self.reaction_delay_steps)
        take.setdefault("min_hold_steps", self.min_hold_steps)
        knobs["takeover"] = take
        return knobs

    def deadline_s(self) -> float:
        ms = self.action_deadline_ms
        if ms is None:
            ms = 1000 if self.clock == "lockstep" else 200
        return ms / 1000.0

    def validate(self) -> None:
        P.validate_vehicle_id(self.vehicle_id)
        if self.zenoh_mode not in ("peer", "client"):
            raise ValueError(f"zenoh mode must be peer or client, got {self.zenoh_mode!r}")
        if self.zenoh_mode == "client" and (self.listen or not self.connect):
            raise ValueError("a zenoh client does not listen: give --connect ROUTER only")
        if self.clock not in ("lockstep", "realtime"):
            raise ValueError(f"clock must be lockstep or realtime, got {self.clock!r}")
        if self.human not in HUMANS:
            raise ValueError(f"human must be one of {', '.join(HUMANS)}, got {self.human!r}")
        self.native_knobs()
        if self.expert_action not in ("mean", "sample"):
            raise ValueError(f"expert_action must be mean or sample, got {self.expert_action!r}")
        if self.actor not in ("remote", "onboard"):
            raise ValueError(f"actor must be remote or onboard, got {self.actor!r}")
        if self.takeover_cost not in ("off", "start", "all"):
            raise ValueError(f"takeover_cost must be off, start or all, got {self.takeover_cost!r}")
        if not self.listen and not self.connect:
            raise ValueError("no network: give --listen ENDPOINT and/or --connect ENDPOINT")
        if self.hz <= 0 or self.horizon <= 0 or self.num_scenarios <= 0:
            raise ValueError("hz, horizon and num_scenarios must be > 0")
        if self.publish_batch_steps < 1:
            raise ValueError("publish_batch_steps must be >= 1")
        for name in ("steps", "episodes", "learner_slack_steps", "action_deadline_ms", "first_sequence"):
            v = getattr(self, name)
            if v is not None and v < 0:
                raise ValueError(f"{name} must be >= 0")
        TakeoverConfig(self.free_level, self.reaction_delay_steps, self.min_hold_steps)

    def waits_for_learner(self) -> bool:
        return self.actor == "onboard" if self.wait_for_learner is None else self.wait_for_learner

    def seed_for_episode(self, episode: int) -> int:
        return self.first_seed + episode % self.num_scenarios


@dataclass
class EpisodeStats:
    """One finished episode (the fields of the native `EpisodeStats`, plus its id and why it
    ended: "terminated", "horizon", "stop" or "bad_observation")."""

    episode_id: int
    seed: int
    success: bool = False
    episodic_return: float = 0.0
    episodic_cost: float = 0.0
    route_completion: float = 0.0
    episode_length: int = 0
    takeover_steps: int = 0
    takeovers: int = 0
    crash_vehicle_steps: int = 0
    crash_object_steps: int = 0
    out_of_road: bool = False
    truncated: bool = False
    ended_by: str = ""


@dataclass
class BridgeReport:
    """What happened on the vehicle side (VehicleReport of vehicle.rs, plus bridge counters)."""

    steps: int = 0
    episodes: List[EpisodeStats] = field(default_factory=list)
    human_steps: int = 0
    takeovers: int = 0
    total_cost: float = 0.0
    total_reward: float = 0.0
    total_takeover_cost: float = 0.0
    stale_actions: int = 0
    invalid_actions: int = 0
    watchdog_stops: int = 0
    #: "remote" or "onboard" (who computed a_n).
    actor: str = "remote"
    #: Onboard: PolicyUpdates taken and refused (undecodable, old version, unknown tensors or
    #: shapes), and the version in use at the end.
    policy_updates: int = 0
    bad_policy_updates: int = 0
    policy_version: int = 0
    learner_wait_seconds: float = 0.0
    learner_timeouts: int = 0
    bad_observations: int = 0
    bad_human_inputs: int = 0
    #: Steps the native simulated human could not judge (its copy refused MetaDrive's world;
    #: the policy drove them): should stay 0.
    unjudged_steps: int = 0
    bad_heartbeats: int = 0
    human_inputs: int = 0
    heartbeats: int = 0
    max_heartbeat_gap_s: float = 0.0
    published: Dict[str, int] = field(default_factory=dict)
    latency_p50_us: Optional[float] = None
    latency_p99_us: Optional[float] = None
    wall_seconds: float = 0.0
    #: From the first episode's reset to the end of the last step (no start-up, no peer wait).
    drive_seconds: float = 0.0
    #: Of drive_seconds, the time inside MetaDrive (env.reset and env.step); the rest is the
    #: bridge's own work, the wire and the actor.
    env_seconds: float = 0.0
    #: Median per step of env.step, and of everything else in a step (publishing, waiting for
    #: the action, the human's judgement, the report): the bridge's own cost per step.
    env_step_p50_us: Optional[float] = None
    other_p50_us: Optional[float] = None
    #: steps / drive_seconds.
    steps_per_second: float = 0.0
    stopped_by: str = ""
    #: The keys of `hdsac sim --json` (RunSummary) over the episodes that ended by themselves
    #: (terminated or horizon; not those cut by a stop or a bad observation).
    summary: Dict[str, float] = field(default_factory=dict)

    def summarize(self) -> None:
        done = [e for e in self.episodes if e.ended_by in ("terminated", "horizon")]
        n = len(done)
        steps = sum(e.episode_length for e in done)
        mean = lambda f: sum(f(e) for e in done) / n if n else 0.0  # noqa: E731
        self.summary = dict(
            episodes=n,
            success_rate=mean(lambda e: float(e.success)),
            episodic_return=mean(lambda e: e.episodic_return),
            episodic_cost=mean(lambda e: e.episodic_cost),
            route_completion=mean(lambda e: e.route_completion),
            episode_length=mean(lambda e: e.episode_length),
            steps_per_second=self.steps_per_second,
            takeover_rate=sum(e.takeover_steps for e in done) / steps if steps else 0.0,
        )

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1)


def quantile(sorted_values: List[float], q: float) -> Optional[float]:
    if not sorted_values:
        return None
    i = round((len(sorted_values) - 1) * min(1.0, max(0.0, q)))
    return sorted_values[i]


# ---------------------------------------------------------------------------------------------
# Zenoh


def with_free_ports(endpoints: List[str]) -> List[str]:
    """Every `tcp/HOST:0` given a free port, so the endpoint can be printed for peers."""
    out = []
    for e in endpoints:
        if e.startswith("tcp/") and e.endswith(":0"):
            host = e[len("tcp/") : -len(":0")]
            with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
                s.bind((host.strip("[]"), 0))
                e = f"tcp/{host}:{s.getsockname()[1]}"
        out.append(e)
    return out


def zenoh_config(listen: List[str], connect: List[str], mode: str = "peer"):
    """Peer mode (or client), listening and connecting only where told, no multicast or gossip
    scouting (`online/src/net.rs`: a loopback session must not discover or be discovered)."""
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("listen/endpoints", json.dumps(listen))
    c.insert_json5("connect/endpoints", json.dumps(connect))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    return c


class Publisher:
    """One protobuf message type on one key: encoding application/protobuf with the message
    name as schema, blocking congestion control (never dropped), as `ProtoPublisher`.

    `express` (sent at once, not batched) is for what the loop waits on: observations. An
    express put from Python costs a send per call (measured 160 us under load against 5-8 us
    batched) and the round trip is no shorter for the messages nobody waits on (step reports,
    episode events, heartbeats), so those are batched by zenoh's transmit thread."""

    def __init__(self, session, key: str, full_name: str, counts: Dict[str, int], topic: str,
                 express: bool = True):
        import zenoh

        self._pub = session.declare_publisher(
            key,
            encoding=zenoh.Encoding.APPLICATION_PROTOBUF.with_schema(full_name),
            congestion_control=zenoh.CongestionControl.BLOCK,
            express=express,
        )
        self._counts = counts
        self._topic = topic
        counts.setdefault(topic, 0)

    def put(self, msg) -> None:
        self.put_bytes(msg.SerializeToString())

    def put_bytes(self, payload: bytes) -> None:
        """A message already serialised (the per-step messages, see `P.packed_floats`)."""
        self._pub.put(payload)
        self._counts[self._topic] += 1

    @property
    def matched(self) -> bool:
        # zenoh 1.10 returns a MatchingStatus (always truthy), older ones a bool
        ms = self._pub.matching_status
        return bool(getattr(ms, "matching", ms))


class PublishBatch:
    """Per-step messages held back and handed to zenoh `steps` steps at a time, in order."""

    def __init__(self, steps: int):
        self.steps = max(1, steps)
        self._held: List = []
        self._steps_held = 0

    def add(self, publisher: "Publisher", payload: bytes) -> None:
        self._held.append((publisher, payload))

    def end_step(self) -> None:
        self._steps_held += 1
        if self._steps_held >= self.steps:
            self.flush()

    def flush(self) -> None:
        held, self._held, self._steps_held = self._held, [], 0
        for publisher, payload in held:
            publisher.put_bytes(payload)


class Pacing:
    """Lockstep pacing on the learner's `trained_through` heartbeats (vehicle.rs `Pacing`)."""

    def __init__(self, slack: int, timeout_s: float):
        self.slack = slack
        self.timeout_s = timeout_s
        self.trained_through = 0
        self.suspended = False
        self._cv = threading.Condition()

    def take(self, trained_through: int) -> None:
        with self._cv:
            self.trained_through = max(self.trained_through, trained_through)
            self.suspended = False
            self._cv.notify_all()

    def _behind(self, steps: int) -> bool:
        # under self._cv
        return not self.suspended and steps > self.trained_through + self.slack

    def would_wait(self, steps: int) -> bool:
        """Whether `wait(steps)` would block now."""
        with self._cv:
            return self._behind(steps)

    def wait(self, steps: int, stop: Optional[threading.Event] = None) -> bool:
        """Waits until the learner is within `slack` of `steps`; returns whether it timed out
        (then drives on without pacing until the learner is heard again)."""
        until = time.monotonic() + self.timeout_s
        with self._cv:
            while self._behind(steps):
                if stop is not None and stop.is_set():
                    return False
                left = until - time.monotonic()
                if left <= 0:
                    self.suspended = True
                    return True
                self._cv.wait(min(left, 0.1))
        return False


# ---------------------------------------------------------------------------------------------
# The bridge


class Bridge:
    def __init__(self, settings: BridgeSettings, msgs: P.Messages, env=None, human=None, policy=None):
        settings.validate()
        self.s = settings
        self.msgs = msgs
        self.report = BridgeReport(actor=settings.actor)
        #: Onboard: the policy that acts (`hdsac_native.Policy`, see `policy.py`; its
        #: stochastic draws are seeded by `seed` when the drive starts) and its PolicyUpdates
        #: as they arrive.
        self.policy = None
        if settings.actor == "onboard":
            from .policy import load

            if policy is None:
                if not settings.policy:
                    raise ValueError("--actor onboard needs --policy FILE (hdsac policy init)")
                policy = load(settings.policy, settings.seed, settings.hdsac_bin)
            self.policy = policy
        self._policy_q: "queue.SimpleQueue[bytes]" = queue.SimpleQueue()
        self._learner_heard = threading.Event()
        self.stop = threading.Event()
        self.stop_reason = ""
        self.headers = P.Headers(msgs, settings.vehicle_id, settings.first_sequence)
        self._env = env
        self._human = human
        self._hb_lock = threading.Lock()
        self._act_q: "queue.SimpleQueue[bytes]" = queue.SimpleQueue()
        self._latencies: List[float] = []
        self._env_us: List[float] = []
        self._other_us: List[float] = []
        self._obs_dim = 0
        self._step_now = 0
        self._last_hb = None
        self._session = None
        self._threads: List[threading.Thread] = []
        self.human_input: Optional[HumanInputState] = None
        self.pacing: Optional[Pacing] = None

    # -- signals --------------------------------------------------------------------------

    def request_stop(self, reason: str) -> None:
        if not self.stop.is_set():
            self.stop_reason = reason
            self.stop.set()

    def _watch_parent(self, pid: int, done: threading.Event) -> None:
        """Asks the loop to stop once `pid` is no longer this process's parent (it died: the
        orphan is re-parented), checked twice a second."""
        while not done.wait(0.5):
            if os.getppid() != pid:
                log.warning("parent %d is gone: stopping", pid)
                self.request_stop("parent gone")
                return

    def install_signal_handlers(self) -> None:
        def handler(signum, _frame):
            name = signal.Signals(signum).name
            if self.stop.is_set():
                log.warning("%s again: exiting without closing the episode", name)
                raise SystemExit(130)
            log.info("%s: finishing the step in flight, closing the episode", name)
            self.request_stop(name)

        signal.signal(signal.SIGTERM, handler)
        signal.signal(signal.SIGINT, handler)

    # -- zenoh ----------------------------------------------------------------------------

    def open(self) -> None:
        import zenoh

        s = self.s
        s.listen = with_free_ports(s.listen)
        try:
            self._session = zenoh.open(zenoh_config(s.listen, s.connect, s.zenoh_mode))
        except Exception as e:
            raise RuntimeError(
                f"zenoh session (listen {s.listen}, connect {s.connect}) failed to open: {e}"
            ) from e
        vid, m, counts = s.vehicle_id, self.msgs, self.report.published
        sess = self._session

        def pub(topic, cls, express=False):
            name = cls.DESCRIPTOR.full_name
            return Publisher(sess, P.key(vid, topic), name, counts, topic, express)

        # Express: the loop waits for the answer to it. Onboard nobody answers, so it is
        # batched like the rest (an express put from Python is a send per call).
        self._obs_pub = pub("obs", m.Observation, express=self.policy is None)
        self._step_pub = pub("step", m.StepReport)
        self._episode_pub = pub("episode", m.EpisodeEvent)
        self._heartbeat_pub = pub("heartbeat", m.Heartbeat)
        if self.policy is None:
            q = self._act_q
            self._subs = [
                sess.declare_subscriber(
                    P.key(vid, "act"), lambda sample: q.put(sample.payload.to_bytes())
                )
            ]
        else:
            # Onboard: no actions come over the wire; the weights do.
            pq = self._policy_q
            self._subs = [
                sess.declare_subscriber(
                    P.key(vid, "policy"), lambda sample: pq.put(sample.payload.to_bytes())
                )
            ]
        if s.clock == "lockstep" and s.learner_slack_steps is not None:
            self.pacing = Pacing(s.learner_slack_steps, s.learner_timeout_ms / 1000.0)
        if self.pacing is not None or s.waits_for_learner():
            self._subs.append(sess.declare_subscriber(P.key(vid, "heartbeat"), self._on_heartbeat))
        if s.human == "input":
            self.human_input = HumanInputState(s.human_timeout_ms / 1000.0)
            self._subs.append(sess.declare_subscriber(P.key(vid, "human"), self._on_human))
        log.info(
            "zenoh %s: listening on %s, connecting to %s; keys %s",
            s.zenoh_mode,
            s.listen or "-",
            s.connect or "-",
            f"{P.KEY_PREFIX}/{vid}/*",
        )

    def _on_heartbeat(self, sample) -> None:
        hb = P.decode(self.msgs.Heartbeat, sample.payload.to_bytes())
        if hb is None:
            self.report.bad_heartbeats += 1
            return
        if hb.role == P.LEARNER_ROLE:
            self._learner_heard.set()
            if self.pacing is not None:
                self.pacing.take(hb.trained_through)

    def _on_human(self, sample) -> None:
        msg = P.decode(self.msgs.HumanInput, sample.payload.to_bytes())
        if self.human_input is not None:
            self.human_input.take(msg)

    def heartbeat(self) -> None:
        with self._hb_lock:
            h = self.headers.next("heartbeat", self._step_now)
            self._heartbeat_pub.put(P.vehicle_heartbeat(self.msgs, h, self._obs_dim))
            now = time.monotonic()
            if self._last_hb is not None:
                gap = now - self._last_hb
                self.report.max_heartbeat_gap_s = max(self.report.max_heartbeat_gap_s, gap)
            self._last_hb = now
            self.report.heartbeats += 1

    def _heartbeat_loop(self, done: threading.Event) -> None:
        period = self.s.heartbeat_period_ms / 1000.0
        while not done.wait(period):
            try:
                self.heartbeat()
            except Exception as e:  # the session is closing
                log.debug("heartbeat failed: %s", e)
                return

    # -- the loop -------------------------------------------------------------------------

    def wait_action(self, obs_seq: int, until: float):
        """A valid action answering observation `obs_seq` before `until` (monotonic), with its
        policy version; None when the deadline passes. Counts what it refuses on the way."""
        msgs, r = self.msgs, self.report
        while True:
            left = until - time.monotonic()
            if left <= 0:
                return None
            try:
                payload = self._act_q.get(timeout=left)
            except queue.Empty:
                return None
            cmd = P.decode(msgs.ActionCommand, payload)
            if cmd is None:
                r.invalid_actions += 1
                continue
            if cmd.answers_sequence != obs_seq:
                r.stale_actions += 1
                continue
            a = P.check_action(cmd.action)
            if a is None:
                r.invalid_actions += 1
                continue
            return a, cmd.policy_version

    def take_policy_updates(self) -> None:
        """Onboard: every PolicyUpdate that arrived, in order, into the policy (the Rust actor
        merges them before its next answer). A refused one (undecodable, a version not within
        the window above the one in use, an unknown tensor, another shape, a weight not finite)
        is counted; the weights in use stay."""
        from .policy import PolicyError

        r, pol = self.report, self.policy
        while True:
            try:
                payload = self._policy_q.get_nowait()
            except queue.Empty:
                return
            u = P.decode(self.msgs.PolicyUpdate, payload)
            try:
                if u is None:
                    raise PolicyError("undecodable PolicyUpdate")
                pol.update(u.safetensors, u.version)
            except ValueError as e:  # the module's refusals, and PolicyError
                r.bad_policy_updates += 1
                log.warning("PolicyUpdate refused, version %d keeps driving: %s", pol.version, e)
                continue
            r.policy_updates += 1
            r.policy_version = pol.version
            log.debug("policy version %d", pol.version)

    def onboard_action(self, obs):
        """Onboard: the policy's action for `obs` (float32) with its version; None (counted as
        invalid) when it is not finite or outside [-1, 1]."""
        self.take_policy_updates()
        try:
            a = P.check_action(self.policy.act(obs, self.s.deterministic))
        except ValueError as e:
            # The loop hands over only checked observations, so this is not expected; the
            # vehicle brakes (as when the Rust actor refuses an observation) instead of stopping.
            log.warning("the onboard policy refused the observation: %s", e)
            a = None
        if a is None:
            self.report.invalid_actions += 1
            return None
        return a, self.policy.version

    def _budget_reached(self) -> bool:
        s, r = self.s, self.report
        return (s.steps is not None and r.steps >= s.steps) or (
            s.episodes is not None and len(r.episodes) >= s.episodes
        )

    def _wait_for_peer(self) -> None:
        if self.s.wait_for_peer_s <= 0:
            return
        until = time.monotonic() + self.s.wait_for_peer_s
        while not self._obs_pub.matched:
            if self.stop.is_set() or time.monotonic() > until:
                log.warning(
                    "nobody subscribes to %s after %.0f s: driving anyway (the watchdog brakes "
                    "while no actor answers)",
                    P.key(self.s.vehicle_id, "obs"),
                    self.s.wait_for_peer_s,
                )
                return
            time.sleep(0.02)
        # Let the peer's remaining declarations (its act publisher) arrive.
        time.sleep(0.2)
        log.info("a subscriber of the observations is there")
        if self.s.waits_for_learner():
            while not self._learner_heard.wait(0.02):
                if self.stop.is_set() or time.monotonic() > until:
                    log.warning(
                        "no learner heartbeat on %s after %.0f s: driving anyway (its first step "
                        "reports may reach nobody but the recorder)",
                        P.key(self.s.vehicle_id, "heartbeat"),
                        self.s.wait_for_peer_s,
                    )
                    return
            log.info("a learner is there")

    def _make_env(self):
        from .env import env_config, make_env

        s = self.s
        cfg = env_config(
            start_seed=s.first_seed,
            num_scenarios=s.num_scenarios,
            traffic_density=s.traffic_density,
            horizon=s.horizon,
            accident_prob=s.accident_prob,
            extra=s.env,
        )
        return make_env(cfg)

    def _make_human(self):
        s = self.s
        import numpy as np

        rng = np.random.default_rng(s.seed)
        sample = s.expert_action == "sample"
        if s.human == "expert":
            from .native import NativeHuman, load_module

            return NativeHuman(s.native_knobs(), module=load_module(s.hdsac_bin), sample=sample,
                               rng=rng)
        if s.human == "ppo-expert":
            cfg = TakeoverConfig(s.free_level, s.reaction_delay_steps, s.min_hold_steps)
            return SimulatedHuman(cfg, sample=sample, rng=rng)
        return None

    def run(self) -> BridgeReport:
        """Drives until stopped or the budget is spent; always closes the session."""
        import numpy as np

        s, r, msgs = self.s, self.report, self.msgs
        started = time.monotonic()
        if self._session is None:
            self.open()
        env = self._env if self._env is not None else self._make_env()
        human = self._human if self._human is not None else self._make_human()
        self._obs_dim = int(env.observation_space.shape[0])
        if self.policy is not None:
            if (self.policy.obs_dim, self.policy.action_dim) != (self._obs_dim, P.ACTION_DIM):
                raise RuntimeError(
                    f"the policy takes obs {self.policy.obs_dim} and gives action "
                    f"{self.policy.action_dim}; this vehicle has obs {self._obs_dim} action "
                    f"{P.ACTION_DIM}"
                )
            # Each drive's draws start from --seed, whoever built the policy.
            self.policy.reseed(s.seed)
        run_id = s.run_id if s.run_id is not None else (time.time_ns() // 1_000_000) * 1000
        np.random.seed(s.seed)  # the shipped expert and MetaDrive's own draws use it
        batch = PublishBatch(
            s.publish_batch_steps if (self.policy is not None and s.clock == "lockstep") else 1
        )
        hb_done = threading.Event()
        if s.stop_with_parent is not None:
            t = threading.Thread(target=self._watch_parent, args=(s.stop_with_parent, hb_done),
                                 daemon=True)
            t.start()
            self._threads.append(t)
        if s.heartbeat_period_ms > 0:
            t = threading.Thread(target=self._heartbeat_loop, args=(hb_done,), daemon=True)
            t.start()
            self._threads.append(t)
        self.heartbeat()
        deadline = s.deadline_s()
        period = 1.0 / s.hz
        next_tick = time.monotonic()
        last_log = time.monotonic()
        drive_start = None
        try:
            self._wait_for_peer()
            drive_start = next_tick = time.monotonic()
            episode = 0
            while not self.stop.is_set() and not self._budget_reached():
                seed = s.seed_for_episode(episode)
                self.headers.episode_id = run_id + episode
                t_env = time.monotonic()
                obs, _info = env.reset(seed=seed)
                r.env_seconds += time.monotonic() - t_env
                if human is not None:
                    human.reset(env)
                if self.human_input is not None:
                    self.human_input.reset()
                self._step_now = 0
                self.heartbeat()
                start = P.episode_start(msgs, self.headers.next("episode", 0), seed)
                self._episode_pub.put(start)
                stats = EpisodeStats(episode_id=self.headers.episode_id, seed=seed)
                # The values of the next Observation as on the wire (float32), which is also
                # what an onboard actor gets.
                obs_f32 = np.asarray(obs, dtype=np.float32)
                problem = P.obs_problem(obs.tolist(), self._obs_dim)
                last = None
                while problem is None:
                    if s.clock == "realtime":
                        now = time.monotonic()
                        if next_tick > now:
                            time.sleep(next_tick - now)
                        # A late step moves the tick: the next one is a full period after it,
                        # never bunched up behind it.
                        next_tick = max(next_tick, now) + period
                    if self.pacing is not None:
                        if self.pacing.would_wait(r.steps):
                            batch.flush()  # the learner cannot catch up on what is not sent
                        t0 = time.monotonic()
                        r.learner_timeouts += int(self.pacing.wait(r.steps, self.stop))
                        r.learner_wait_seconds += time.monotonic() - t0
                    t_step = time.monotonic()
                    step = stats.episode_length
                    self._step_now = step
                    header = self.headers.next("obs", step)
                    obs_seq = header.sequence
                    published = time.monotonic()
                    obs_msg = P.observation_bytes(msgs, header, obs_f32)
                    if self.policy is None:
                        self._obs_pub.put_bytes(obs_msg)
                        answer = self.wait_action(obs_seq, published + deadline)
                    else:
                        # Nobody waits for it: it goes out with the step's report, in the
                        # step batches of `publish_batch_steps`.
                        answer = self.onboard_action(obs_f32)
                    if answer is None:
                        a_n, policy_version, watchdog = P.BRAKE, 0, True
                    else:
                        self._latencies.append((time.monotonic() - published) * 1e6)
                        (a_n, policy_version), watchdog = answer, False
                    # The human judges only a policy action; a watchdog stop is the vehicle's own.
                    a_h, takeover, takeover_start = None, False, False
                    if not watchdog:
                        if human is not None:
                            v = human.judge(env, a_n)
                        elif self.human_input is not None:
                            v = self.human_input.judge()
                        else:
                            v = None
                        if v is not None:
                            a_h = v.a_h
                            takeover, takeover_start = v.decision.takeover, v.decision.takeover_start
                    a_b = a_h if (takeover and a_h is not None) else a_n
                    t_env = time.monotonic()
                    obs, reward, terminated, truncated, info = env.step(np.asarray(a_b, dtype=np.float32))
                    env_dt = time.monotonic() - t_env
                    r.env_seconds += env_dt
                    if not _finite(obs) or len(obs) != self._obs_dim:
                        # Executed, but its next observation cannot be reported: the episode
                        # ends at the last good report.
                        if self.policy is not None:
                            batch.add(self._obs_pub, obs_msg)
                        problem = P.obs_problem(obs.tolist(), self._obs_dim)
                        break
                    obs_f32 = np.asarray(obs, dtype=np.float32)
                    reward, cost = float(reward), float(info.get("cost", 0.0))
                    if s.takeover_cost != "off" and a_h is not None:
                        charged = takeover_start if s.takeover_cost == "start" else takeover
                        if charged:
                            c = takeover_cost(a_n, a_h)
                            reward -= c
                            r.total_takeover_cost += c
                    stats.episode_length += 1
                    horizon_hit = bool(truncated) or stats.episode_length >= s.horizon
                    r.steps += 1
                    cut = self.stop.is_set() or self._budget_reached()
                    truncated = horizon_hit or (cut and not terminated)
                    out = P.StepOutcome.from_info(info)
                    rep = P.step_report(
                        msgs,
                        self.headers.next("step", step),
                        next_obs=(),  # appended packed below
                        a_n=a_n,
                        a_h=a_h,
                        a_b=a_b,
                        takeover=takeover,
                        takeover_start=takeover_start,
                        reward=reward,
                        cost=cost,
                        terminated=bool(terminated),
                        truncated=truncated,
                        step_outcome=out,
                        policy_version=policy_version,
                        watchdog_stop=watchdog,
                    )
                    rep_bytes = rep.SerializeToString() + P.packed_floats(
                        msgs.StepReport, "next_obs", obs_f32
                    )
                    if self.policy is not None:
                        batch.add(self._obs_pub, obs_msg)
                    batch.add(self._step_pub, rep_bytes)
                    batch.end_step()
                    self._env_us.append(env_dt * 1e6)
                    self._other_us.append((time.monotonic() - t_step - env_dt) * 1e6)
                    last = out
                    r.human_steps += int(takeover)
                    r.takeovers += int(takeover_start)
                    r.watchdog_stops += int(watchdog)
                    r.total_cost += cost
                    r.total_reward += reward
                    stats.episodic_return += reward
                    stats.episodic_cost += cost
                    stats.takeover_steps += int(takeover)
                    stats.takeovers += int(takeover_start)
                    stats.crash_vehicle_steps += int(out.crash_vehicle)
                    stats.crash_object_steps += int(out.crash_object)
                    stats.out_of_road |= out.out_of_road
                    stats.route_completion = out.route_completion
                    if time.monotonic() - last_log > s.log_every_s:
                        last_log = time.monotonic()
                        self._log_progress(started)
                    if terminated or truncated:
                        stats.success = out.success
                        stats.truncated = not terminated
                        stats.ended_by = (
                            "terminated" if terminated else ("horizon" if horizon_hit else "stop")
                        )
                        break
                if problem is not None:
                    r.bad_observations += 1
                    stats.truncated = True
                    stats.ended_by = "bad_observation"
                    log.error(
                        "episode %d (seed %d) step %d: %s; not published, episode ended",
                        stats.episode_id,
                        seed,
                        stats.episode_length,
                        problem,
                    )
                end = P.episode_end(
                    msgs,
                    self.headers.next("episode", stats.episode_length),
                    seed=seed,
                    steps=stats.episode_length,
                    total_reward=stats.episodic_return,
                    total_cost=stats.episodic_cost,
                    last=last,
                )
                batch.flush()
                self._episode_pub.put(end)
                r.episodes.append(stats)
                log.info(
                    "episode %d seed %d: %s after %d steps, return %.1f, cost %.0f, "
                    "takeover steps %d, route %.2f",
                    stats.episode_id,
                    seed,
                    "success" if stats.success else stats.ended_by,
                    stats.episode_length,
                    stats.episodic_return,
                    stats.episodic_cost,
                    stats.takeover_steps,
                    stats.route_completion,
                )
                episode += 1
        finally:
            try:
                batch.flush()
            except Exception as e:  # the session is closing; the episode is cut anyway
                log.debug("last batch not sent: %s", e)
            hb_done.set()
            for t in self._threads:
                t.join(timeout=2.0)
            r.stopped_by = self.stop_reason or ("budget" if self._budget_reached() else "error")
            r.wall_seconds = time.monotonic() - started
            if drive_start is not None:
                r.drive_seconds = time.monotonic() - drive_start
            r.steps_per_second = r.steps / r.drive_seconds if r.drive_seconds > 0 else 0.0
            r.summarize()
            r.env_step_p50_us = quantile(sorted(self._env_us), 0.5)
            r.other_p50_us = quantile(sorted(self._other_us), 0.5)
            lat = sorted(self._latencies)
            r.latency_p50_us = quantile(lat, 0.5)
            r.latency_p99_us = quantile(lat, 0.99)
            if self.policy is not None:
                r.policy_version = self.policy.version
            r.unjudged_steps = int(getattr(human, "errors", 0))
            if self.human_input is not None:
                r.bad_human_inputs = self.human_input.invalid
                r.human_inputs = self.human_input.received
            self.close(env)
        return r

    def _log_progress(self, started: float) -> None:
        r = self.report
        dt = time.monotonic() - started
        log.info(
            "%d steps, %d episodes, %.0f steps/s, takeover rate %.3f, watchdog stops %d, "
            "stale %d, invalid %d",
            r.steps,
            len(r.episodes),
            r.steps / dt if dt > 0 else 0.0,
            r.human_steps / r.steps if r.steps else 0.0,
            r.watchdog_stops,
            r.stale_actions,
            r.invalid_actions,
        )

    def close(self, env=None) -> None:
        if env is not None and self._env is None:
            try:
                env.close()
            except Exception as e:
                log.debug("env.close: %s", e)
        if self._session is not None:
            try:
                self._session.close()
            except Exception as e:
                log.debug("session.close: %s", e)
            self._session = None


def _finite(obs) -> bool:
    """All values finite (numpy arrays fast, sequences in Python)."""
    try:
        import numpy as np

        return bool(np.isfinite(obs).all())
    except (TypeError, ImportError):
        return all(math.isfinite(float(x)) for x in obs)
