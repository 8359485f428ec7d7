"""The bridge's loop on loopback zenoh with a stand-in env: step numbering, sequences, episode
events, the watchdog, stale and invalid actions, bad observations, stopping, human takeovers.
MetaDrive itself is exercised by test_metadrive.py."""

import math
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from hdsac_metadrive import protocol as P
from hdsac_metadrive.actor import Actor
from hdsac_metadrive.bridge import Bridge, BridgeSettings, Pacing, zenoh_config
from hdsac_metadrive.human import SimulatedHuman, TakeoverConfig

OBS_DIM = 259


class FakeEnv:
    """SafeMetaDriveEnv's interface: episodes of `length` steps ending in success; observation
    value 3 carries the step; `bad_at`: the observation after that many steps has a NaN."""

    observation_space = SimpleNamespace(shape=(OBS_DIM,))

    def __init__(self, length=5, bad_at=None, bad_len_at=None, step_s=0.0):
        self.length, self.bad_at, self.bad_len_at, self.step_s = length, bad_at, bad_len_at, step_s
        self.agent = "vehicle"
        self.actions, self.seeds = [], []
        self.t = 0

    def obs(self):
        o = np.full(OBS_DIM, 0.5, np.float32)
        o[3] = self.t / 100.0
        return o

    def reset(self, seed):
        self.seeds.append(seed)
        self.t = 0
        return self.obs(), {}

    def step(self, a):
        if self.step_s:
            time.sleep(self.step_s)
        self.t += 1
        self.actions.append(tuple(float(x) for x in a))
        o = self.obs()
        if self.bad_at == self.t:
            o[7] = math.nan
        if self.bad_len_at == self.t:
            o = o[:-1]
        done = self.t >= self.length
        info = dict(cost=float(self.t % 2), arrive_dest=done, velocity=2.0,
                    route_completion=self.t / self.length, crash_object=self.t % 2 == 1)
        return o, 1.0, done, False, info


class Net:
    """A bridge listening on a free loopback port, an actor session connected to it, and a
    collector of every hdsac/v1 message the bridge publishes."""

    def __init__(self, msgs, env, sim_human=None, actor_kw=None, policy=None, **settings):
        import zenoh

        s = BridgeSettings(listen=["tcp/127.0.0.1:0"], run_id=1000, wait_for_peer_s=5.0,
                           heartbeat_period_ms=50,
                           **{"human": "none", "learner_slack_steps": None, **settings})
        self.bridge = Bridge(s, msgs, env=env, human=sim_human, policy=policy)
        self.bridge.open()
        self.session = zenoh.open(zenoh_config([], s.listen))
        self.got = []
        self.lock = threading.Lock()

        def keep(sample):
            with self.lock:
                self.got.append((str(sample.key_expr), sample.payload.to_bytes()))

        self.sub = self.session.declare_subscriber("hdsac/v1/**", keep)
        self.actor = Actor(msgs, self.session, s.vehicle_id, **(actor_kw or {}))
        self.msgs = msgs

    def run(self):
        try:
            return self.bridge.run()
        finally:
            time.sleep(0.2)  # the last messages in flight
            self.session.close()

    def of(self, topic):
        cls = dict(obs=self.msgs.Observation, step=self.msgs.StepReport,
                   episode=self.msgs.EpisodeEvent, heartbeat=self.msgs.Heartbeat,
                   act=self.msgs.ActionCommand, policy=self.msgs.PolicyUpdate)[topic]
        with self.lock:
            return [cls.FromString(p) for k, p in self.got if k.endswith("/" + topic)]


def test_steps_sequences_and_episodes_follow_vehicle_rs(msgs):
    env = FakeEnv(length=5)
    net = Net(msgs, env, actor_kw=dict(action="0.25,0.5"), steps=12, first_seed=100, num_scenarios=2)
    r = net.run()
    assert (r.steps, len(r.episodes), r.stopped_by) == (12, 3, "budget")
    assert env.seeds == [100, 101, 100]
    obs, steps, eps = net.of("obs"), net.of("step"), net.of("episode")
    assert len(obs) == len(steps) == 12
    assert [o.header.sequence for o in obs] == list(range(12))
    assert [s.header.sequence for s in steps] == list(range(12))
    assert [s.header.step for s in steps] == [0, 1, 2, 3, 4, 0, 1, 2, 3, 4, 0, 1]
    assert [s.header.episode_id for s in steps] == [1000] * 5 + [1001] * 5 + [1002] * 2
    for o, s in zip(obs, steps):
        assert (o.header.step, o.header.episode_id) == (s.header.step, s.header.episode_id)
        assert o.dims == OBS_DIM and len(o.values) == OBS_DIM
    # next_obs of step s is the observation published at s + 1
    assert list(steps[0].next_obs) == list(obs[1].values)
    assert all(list(s.a_n) == [0.25, 0.5] == list(s.a_b) for s in steps)
    assert all(s.policy_version == 1 and not s.watchdog_stop and not s.has_human for s in steps)
    assert [s.terminated for s in steps].count(True) == 2
    # the budget cut the third episode: its last report is truncated, its END sent
    assert steps[-1].truncated and not steps[-1].terminated
    kinds = [(e.kind, e.header.episode_id, e.steps) for e in eps]
    S, E = msgs.KIND_START, msgs.KIND_END
    assert kinds == [(S, 1000, 0), (E, 1000, 5), (S, 1001, 0), (E, 1001, 5), (S, 1002, 0), (E, 1002, 2)]
    assert [e.header.sequence for e in eps] == list(range(6))
    end = eps[1]
    assert end.outcome.success and end.total_reward == 5.0 and end.total_cost == 3.0
    assert end.scenario == "metadrive/100" and end.seed == 100
    assert r.episodes[2].ended_by == "stop" and r.episodes[2].truncated
    assert r.total_cost == 3.0 + 3.0 + 1.0
    hbs = net.of("heartbeat")
    assert hbs and all(h.role == "vehicle" and h.descriptor.obs_dim == OBS_DIM for h in hbs)
    assert [h.header.sequence for h in hbs] == list(range(len(hbs)))
    assert r.published == dict(obs=12, step=12, episode=6, heartbeat=r.heartbeats)
    # the evaluation figures leave the episode cut by the budget out
    assert r.summary["episodes"] == 2 and r.summary["success_rate"] == 1.0
    assert r.summary["episode_length"] == 5.0 and r.summary["episodic_cost"] == 3.0


def test_watchdog_brakes_and_bad_actions_are_never_executed(msgs):
    env = FakeEnv(length=100)
    net = Net(msgs, env, actor_kw=dict(action="0.5,0.5", stale_every=3, invalid_every=4, skip_every=5),
              steps=20, action_deadline_ms=100)
    r = net.run()
    c = net.actor.counts
    assert (r.stale_actions, r.invalid_actions, r.watchdog_stops) == (c["stale_sent"], c["invalid_sent"], c["skipped"])
    assert (c["stale_sent"], c["invalid_sent"], c["skipped"]) == (5, 4, 4)  # 15 is skipped before its stale answer
    steps = net.of("step")
    for i, s in enumerate(steps, start=1):
        if i % 5 == 0:
            assert s.watchdog_stop and list(s.a_n) == list(s.a_b) == [0.0, -1.0]
            assert s.policy_version == 0 and not s.has_human
        else:
            assert not s.watchdog_stop and list(s.a_b) == [0.5, 0.5]
    # what MetaDrive was given: only valid policy actions and brakes
    assert set(env.actions) == {(0.5, 0.5), (0.0, -1.0)}
    assert r.latency_p50_us is not None and r.latency_p50_us < 100_000


def test_a_bad_observation_is_never_published_and_ends_the_episode(msgs):
    for kw in [dict(bad_at=3), dict(bad_len_at=3)]:
        env = FakeEnv(length=10, **kw)
        net = Net(msgs, env, steps=4)
        r = net.run()
        assert r.bad_observations >= 1
        assert r.episodes[0].ended_by == "bad_observation" and r.episodes[0].episode_length == 2
        for o in net.of("obs"):
            assert len(o.values) == OBS_DIM and all(math.isfinite(x) for x in o.values)
        for s in net.of("step"):
            assert len(s.next_obs) == OBS_DIM and all(math.isfinite(x) for x in s.next_obs)
        ends = [e for e in net.of("episode") if e.kind == msgs.KIND_END]
        assert ends[0].steps == 2


def test_stop_request_truncates_the_step_in_flight_and_closes_the_episode(msgs):
    env = FakeEnv(length=1000)
    net = Net(msgs, env)
    b = net.bridge

    def stopper():
        while b.report.steps < 7:
            time.sleep(0.001)
        b.request_stop("SIGTERM")

    threading.Thread(target=stopper, daemon=True).start()
    r = net.run()
    assert r.stopped_by == "SIGTERM"
    steps = net.of("step")
    assert len(steps) == r.steps >= 7
    assert steps[-1].truncated and not any(s.truncated for s in steps[:-1])
    ends = [e for e in net.of("episode") if e.kind == msgs.KIND_END]
    assert len(ends) == 1 and ends[0].steps == r.steps


class FakeExpert:
    def gaussian(self, _vehicle):
        return np.array([0.0, 0.5]), np.array([0.1, 0.1])


def test_simulated_human_takes_over_from_a_far_action(msgs):
    env = FakeEnv(length=100)
    human = SimulatedHuman(TakeoverConfig(free_level=0.95), expert=FakeExpert())
    net = Net(msgs, env, sim_human=human, actor_kw=dict(action="0.9,-1.0"), steps=5)
    r = net.run()
    steps = net.of("step")
    assert r.human_steps == 5 and r.takeovers == 1
    assert [s.takeover_start for s in steps] == [True, False, False, False, False]
    assert all(s.takeover and s.has_human and list(s.a_b) == [0.0, 0.5] for s in steps)
    assert all(list(s.a_n) == pytest.approx([0.9, -1.0]) for s in steps)
    assert set(env.actions) == {(0.0, 0.5)}


def test_takeover_cost_is_charged_on_the_reward(msgs):
    env = FakeEnv(length=100)
    human = SimulatedHuman(TakeoverConfig(), expert=FakeExpert())
    net = Net(msgs, env, sim_human=human, actor_kw=dict(action="0.5,0.0"), steps=3, takeover_cost="start")
    r = net.run()
    steps = net.of("step")
    c = 1 - (0.5 * 0 + 0 * 0.5) / (0.5 * 0.5)  # cos([.5, 0], [0, .5]) = 0
    assert steps[0].reward == pytest.approx(1.0 - c) and steps[1].reward == pytest.approx(1.0)
    assert r.total_takeover_cost == pytest.approx(c)


def test_real_human_input_drives_when_engaged(msgs):
    env = FakeEnv(length=100)
    net = Net(msgs, env, actor_kw=dict(action="0.2,0.2"), steps=1, human="input")
    r0 = net.run()
    assert r0.human_steps == 0  # nobody sent input
    env = FakeEnv(length=100)
    net = Net(msgs, env, actor_kw=dict(action="0.2,0.2"), steps=30, human="input",
              human_timeout_ms=5000)
    hum = net.session.declare_publisher(P.key("metadrive-0", "human"))
    hum.put(msgs.HumanInput(action=[0.0, 2.0], engaged=True).SerializeToString())  # refused
    hum.put(msgs.HumanInput(action=[-0.3, 0.7], engaged=True, device="wheel").SerializeToString())
    time.sleep(0.3)
    r = net.run()
    steps = net.of("step")
    assert r.bad_human_inputs == 1 and r.human_inputs == 1
    assert steps[0].takeover_start and all(s.takeover for s in steps)
    assert all(list(s.a_b) == pytest.approx([-0.3, 0.7]) for s in steps)
    assert all(a == pytest.approx((-0.3, 0.7)) for a in env.actions)


def test_pacing_waits_for_the_learner_and_gives_up_after_the_timeout():
    p = Pacing(slack=2, timeout_s=0.2)
    assert not p.wait(2)  # within the slack: no wait
    t = time.monotonic()
    threading.Timer(0.05, p.take, args=(5,)).start()
    assert not p.wait(6)  # the learner catches up
    assert time.monotonic() - t < 0.19
    t = time.monotonic()
    assert p.wait(100) and p.suspended  # timed out: drive on
    assert 0.19 <= time.monotonic() - t < 1.0
    assert not p.wait(200)  # suspended: no waiting until the learner is heard again
    p.take(150)
    assert not p.suspended and p.trained_through == 150


def test_settings_are_validated():
    for kw in [dict(vehicle_id="a/b"), dict(clock="fast"), dict(human="robot"), dict(listen=[], connect=[]),
               dict(free_level=2.0), dict(steps=-1), dict(takeover_cost="x"),
               dict(zenoh_mode="router"), dict(zenoh_mode="client")]:
        base = dict(listen=["tcp/127.0.0.1:0"])
        base.update(kw)
        with pytest.raises(ValueError):
            BridgeSettings(**base).validate()
    assert BridgeSettings(clock="realtime").deadline_s() == 0.2
    assert BridgeSettings().deadline_s() == 1.0
    assert BridgeSettings(first_seed=1000, num_scenarios=3).seed_for_episode(4) == 1001


def test_through_a_router_in_client_mode(msgs):
    """Beyond one machine: a router (zenohd's role) between the bridge and the actor; routers
    forward for clients (not between peers), so both are clients."""
    import socket

    import zenoh

    with socket.socket() as so:
        so.bind(("127.0.0.1", 0))
        ep = f"tcp/127.0.0.1:{so.getsockname()[1]}"
    router = zenoh.open(zenoh_config([ep], [], "router"))
    try:
        actor_session = zenoh.open(zenoh_config([], [ep], "client"))
        actor = Actor(msgs, actor_session, "metadrive-0", action="0.1,0.1")
        s = BridgeSettings(zenoh_mode="client", connect=[ep], steps=6, human="none",
                           learner_slack_steps=None, wait_for_peer_s=5.0)
        r = Bridge(s, msgs, env=FakeEnv(length=4)).run()
        assert (r.steps, r.watchdog_stops, actor.counts["answered"]) == (6, 0, 6)
        actor_session.close()
    finally:
        router.close()


def test_a_restarted_bridge_continues_the_sequences(msgs):
    net = Net(msgs, FakeEnv(length=100), steps=3, first_sequence=500)
    net.run()
    assert [o.header.sequence for o in net.of("obs")] == [500, 501, 502]
    assert [s.header.sequence for s in net.of("step")] == [500, 501, 502]
    assert net.of("episode")[0].header.sequence == 500


def test_realtime_clock_and_episode_budget(msgs):
    env = FakeEnv(length=3)
    net = Net(msgs, env, clock="realtime", hz=50.0, episodes=2)
    r = net.run()
    assert (r.steps, len(r.episodes), r.stopped_by) == (6, 2, "budget")
    assert all(e.ended_by == "terminated" for e in r.episodes)
    # 6 ticks of 20 ms: the first at once
    assert 0.09 <= r.drive_seconds < 1.0


# ---------------------------------------------------------------------------------------------
# The onboard actor: the bridge evaluates the policy itself


def small_policy(seed=0):
    """A 259 -> 8 -> 4 tanh-Gaussian GELU policy (SAC's, smaller), in the extension module."""
    from hdsac_metadrive.native import load_module
    from policy_files import policy_metadata, write_safetensors

    meta = policy_metadata(OBS_DIM, 2, "sac", dict(hidden=[8], activation="gelu"))
    return load_module().Policy(write_safetensors(small_tensors(seed), meta))


class NanPolicy:
    """An onboard policy whose every action is NaN (the module's refuses NaN weights, so a
    stand-in: what the bridge does with such an action is the point)."""

    obs_dim, action_dim, version = OBS_DIM, 2, 0

    def reseed(self, seed):
        pass

    def act(self, obs, deterministic):
        return [float("nan"), 0.0]


def small_tensors(seed):
    rng = np.random.default_rng(seed)
    # large weights so the fake env's observations give actions far from 0
    return {"policy.0.weight": rng.uniform(-0.5, 0.5, (8, OBS_DIM)).astype(np.float32),
            "policy.0.bias": rng.uniform(-1, 1, 8).astype(np.float32),
            "policy.1.weight": rng.uniform(-1, 1, (4, 8)).astype(np.float32),
            "policy.1.bias": rng.uniform(-1, 1, 4).astype(np.float32)}


def test_onboard_the_bridge_drives_with_its_own_policy_and_takes_updates(msgs):
    from policy_files import write_safetensors

    env = FakeEnv(length=7, step_s=0.01)
    pol = small_policy(seed=0)
    reference = {0: small_policy(seed=0), 3: small_policy(seed=1)}
    # an actor answering on the act key too: onboard, its actions are never executed
    net = Net(msgs, env, actor_kw=dict(action="0.9,0.9"), policy=pol, actor="onboard",
              deterministic=True, wait_for_learner=False, steps=30)
    b = net.bridge
    upd = net.session.declare_publisher("hdsac/v1/metadrive-0/policy")

    def update(version, tensors):
        u = msgs.PolicyUpdate(header=msgs.Header(vehicle_id="metadrive-0"), version=version,
                              safetensors=write_safetensors(tensors))
        upd.put(u.SerializeToString())

    def learner():
        while b.report.steps < 8:
            time.sleep(0.001)
        bad = small_tensors(1)
        bad["policy.1.weight"] = np.zeros((4, 9), np.float32)
        update(2, bad)  # refused: another shape
        nan = small_tensors(2)
        nan["policy.0.bias"][3] = np.nan
        update(3, nan)  # refused: not finite
        update(3, small_tensors(1))
        update(1, small_tensors(2))  # refused: older
        update(3 + 17, small_tensors(2))  # refused: beyond the version window
        upd.put(b"garbage")  # refused: undecodable

    threading.Thread(target=learner, daemon=True).start()
    r = net.run()
    assert (r.steps, r.actor, r.watchdog_stops, r.invalid_actions, r.stale_actions) == (30, "onboard", 0, 0, 0)
    assert (r.policy_updates, r.bad_policy_updates, r.policy_version) == (1, 5, 3)
    obs, steps = net.of("obs"), net.of("step")
    assert len(obs) == len(steps) == 30 and net.of("act")  # the actor did answer, in vain
    versions = [s.policy_version for s in steps]
    assert versions == sorted(versions) and versions[0] == 0 and versions[-1] == 3
    assert versions.count(0) >= 8
    for o, s in zip(obs, steps):
        want = reference[s.policy_version].act(np.asarray(o.values, np.float32), True)
        assert list(s.a_n) == list(s.a_b) == [float(x) for x in want]
        assert list(s.a_n) != [0.9, 0.9] and not s.watchdog_stop
    assert [tuple(s.a_b) for s in steps] == env.actions
    # everything else as with a remote actor
    assert [s.header.sequence for s in steps] == list(range(30))
    assert [e.kind for e in net.of("episode")].count(msgs.KIND_END) == 5
    assert r.latency_p50_us is not None and r.latency_p50_us < 50_000


def test_onboard_stochastic_actions_are_seeded_draws(msgs):
    env = FakeEnv(length=100)
    net = Net(msgs, env, policy=small_policy(), actor="onboard", wait_for_learner=False, steps=6, seed=11)
    net.run()
    ref = small_policy()
    ref.reseed(11)  # the bridge's --seed
    for o, s in zip(net.of("obs"), net.of("step")):
        assert list(s.a_n) == [float(x) for x in ref.act(np.asarray(o.values, np.float32), False)]
    assert len({tuple(s.a_n) for s in net.of("step")}) == 6


def test_onboard_an_invalid_action_is_refused_and_braked(msgs):
    env = FakeEnv(length=100)
    net = Net(msgs, env, policy=NanPolicy(), actor="onboard", deterministic=True,
              wait_for_learner=False, steps=4)
    r = net.run()
    assert (r.invalid_actions, r.watchdog_stops) == (4, 4)
    assert all(list(s.a_b) == [0.0, -1.0] and s.watchdog_stop and s.policy_version == 0 for s in net.of("step"))
    assert set(env.actions) == {(0.0, -1.0)}


def test_onboard_waits_for_the_learner_before_the_first_step(msgs):
    env = FakeEnv(length=100)
    net = Net(msgs, env, policy=small_policy(), actor="onboard", steps=3)
    hb = net.session.declare_publisher("hdsac/v1/metadrive-0/heartbeat")
    sent = []

    def learner():
        time.sleep(0.8)
        sent.append(time.monotonic())
        h = msgs.Heartbeat(header=msgs.Header(vehicle_id="metadrive-0"), role=P.LEARNER_ROLE, trained_through=0)
        hb.put(h.SerializeToString())

    threading.Thread(target=learner, daemon=True).start()
    r = net.run()
    assert r.steps == 3 and sent and len(net.of("step")) == 3
    # the drive began after the learner's heartbeat (0.8 s in), not after the peer alone
    assert r.wall_seconds - r.drive_seconds >= 0.75
    net = Net(msgs, FakeEnv(length=100), policy=small_policy(), actor="onboard", steps=3, wait_for_learner=False)
    r = net.run()
    assert r.steps == 3 and r.wall_seconds - r.drive_seconds < 0.75


def test_onboard_a_bad_observation_ends_the_episode_as_with_a_remote_actor(msgs):
    seen = {}
    for actor in ("remote", "onboard"):
        kw = dict(policy=small_policy(), actor="onboard", wait_for_learner=False) if actor == "onboard" else {}
        net = Net(msgs, FakeEnv(length=10, bad_at=3), steps=4, **kw)
        r = net.run()
        assert r.bad_observations >= 1 and r.episodes[0].episode_length == 2
        obs, steps = net.of("obs"), net.of("step")
        assert all(all(math.isfinite(x) for x in o.values) for o in obs)
        # the Observation of the step whose next one was bad is published, its report not
        seen[actor] = ([(o.header.episode_id, o.header.step) for o in obs],
                       [(s.header.episode_id, s.header.step) for s in steps])
    assert seen["onboard"] == seen["remote"]
    assert (1000, 2) in seen["onboard"][0] and (1000, 2) not in seen["onboard"][1]


def test_onboard_needs_a_policy(msgs):
    with pytest.raises(ValueError, match="--policy"):
        Bridge(BridgeSettings(listen=["tcp/127.0.0.1:0"], actor="onboard"), msgs, env=FakeEnv())
    with pytest.raises(ValueError):
        BridgeSettings(listen=["tcp/127.0.0.1:0"], actor="elsewhere").validate()
    env = FakeEnv()
    env.observation_space = SimpleNamespace(shape=(OBS_DIM - 1,))
    b = Bridge(BridgeSettings(listen=["tcp/127.0.0.1:0"], actor="onboard", wait_for_peer_s=0), msgs,
               env=env, policy=small_policy())
    try:
        with pytest.raises(RuntimeError, match="the policy takes obs 259"):
            b.run()
    finally:
        b.close()


def test_publish_batch_hands_messages_over_in_order_every_n_steps():
    from hdsac_metadrive.bridge import PublishBatch

    sent = []

    class Pub:
        def __init__(self, name):
            self.name = name

        def put_bytes(self, payload):
            sent.append((self.name, payload))

    obs, step = Pub("obs"), Pub("step")
    batch = PublishBatch(3)
    for i in range(5):
        batch.add(obs, b"o%d" % i)
        batch.add(step, b"s%d" % i)
        batch.end_step()
        # held until the third step, then all six at once, in the order added
        assert len(sent) == (6 if i >= 2 else 0)
    batch.flush()
    assert sent == [(n, b"%s%d" % (n[0].encode(), i)) for i in range(5) for n in ("obs", "step")]
    batch.flush()  # nothing held: nothing sent
    assert len(sent) == 10


def test_onboard_lockstep_batches_yet_a_pacing_learner_never_starves(msgs):
    """Batches of 4 steps with a learner 1 step of slack behind: before every wait the bridge
    sends what it holds, so a learner that trains only on the reports it received keeps up;
    every message arrives, in order, observation before the report of its step."""
    env = FakeEnv(length=7)
    net = Net(msgs, env, policy=small_policy(), actor="onboard", wait_for_learner=False, steps=20,
              learner_slack_steps=1, learner_timeout_ms=3000, publish_batch_steps=4)
    hb = net.session.declare_publisher("hdsac/v1/metadrive-0/heartbeat")
    order = []

    def learner(sample):
        key = str(sample.key_expr)
        if key.endswith("/obs") or key.endswith("/step"):
            order.append(key.rsplit("/", 1)[1])
        if key.endswith("/step"):
            h = msgs.Heartbeat(header=msgs.Header(vehicle_id="metadrive-0"), role=P.LEARNER_ROLE,
                               trained_through=order.count("step"))
            hb.put(h.SerializeToString())

    sub = net.session.declare_subscriber("hdsac/v1/metadrive-0/*", learner)
    r = net.run()
    del sub
    assert (r.steps, r.learner_timeouts, r.watchdog_stops) == (20, 0, 0)
    assert order == ["obs", "step"] * 20
    steps = net.of("step")
    assert [s.header.sequence for s in steps] == list(range(20))
    assert [e.kind for e in net.of("episode")].count(msgs.KIND_END) == 3


def test_a_bridge_whose_parent_is_gone_stops_and_closes_its_episode(msgs):
    """--stop-with-parent: a pid that is not the parent (as after the session died) stops the
    bridge within about a second, the episode closed as on SIGTERM."""
    import os

    env = FakeEnv(length=100_000, step_s=0.001)
    net = Net(msgs, env, actor_kw=dict(action="0.1,0.1"), stop_with_parent=os.getppid() + 1_000_000)
    r = net.run()
    assert r.stopped_by == "parent gone", r.stopped_by
    eps = net.of("episode")
    assert eps[-1].kind == msgs.KIND_END and net.of("step")[-1].truncated
