"""Message building and checks of the bridge (no MetaDrive, no network)."""

import math

import pytest
from google.protobuf import descriptor_pb2

from hdsac_metadrive import protocol as P


def test_descriptor_set_defines_every_message(msgs):
    assert msgs.StepReport.DESCRIPTOR.full_name == "hdsac.v1.StepReport"
    assert (msgs.KIND_START, msgs.KIND_END) == (1, 2)
    # proto3 scalars: a default message is all zeros
    assert msgs.StepReport().watchdog_stop is False


def test_an_older_or_foreign_descriptor_set_is_refused(fds_bytes):
    with pytest.raises(P.ProtocolError, match="FileDescriptorSet"):
        P.load_messages(b"\xff\xff not protobuf")
    fds = descriptor_pb2.FileDescriptorSet.FromString(fds_bytes)
    for f in fds.file:
        for m in f.message_type:
            if m.name == "StepReport":
                keep = [x for x in m.field if x.name != "watchdog_stop"]
                del m.field[:]
                m.field.extend(keep)
    with pytest.raises(P.ProtocolError, match="StepReport.*watchdog_stop.*older"):
        P.load_messages(fds.SerializeToString())
    with pytest.raises(P.ProtocolError, match="lacks hdsac.v1"):
        P.load_messages(descriptor_pb2.FileDescriptorSet().SerializeToString())


def test_a_missing_descriptor_source_says_what_to_give(monkeypatch, tmp_path):
    monkeypatch.delenv("HDSAC_DESCRIPTOR_SET", raising=False)
    monkeypatch.delenv("HDSAC_BIN", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(P.ProtocolError, match="--descriptor-set FILE"):
        P.descriptor_set_bytes()
    with pytest.raises(P.ProtocolError, match="cannot read"):
        P.descriptor_set_bytes(str(tmp_path / "nope.fds"))


def test_keys_and_vehicle_ids():
    assert P.key("ego", "step") == "hdsac/v1/ego/step"
    assert P.key("metadrive-0", "heartbeat") == "hdsac/v1/metadrive-0/heartbeat"
    with pytest.raises(ValueError):
        P.key("ego", "nope")
    assert P.validate_vehicle_id("ugv-01_a") == "ugv-01_a"
    for bad in ["", "a/b", "a*", "x" * 65, "ä"]:
        with pytest.raises(ValueError):
            P.validate_vehicle_id(bad)


def test_actions_outside_the_box_or_not_finite_are_refused():
    # the table of vehicle.rs's test
    assert P.check_action([0.5, -1.0]) == (0.5, -1.0)
    assert P.check_action([math.nan, 0.0]) is None
    assert P.check_action([0.0, math.inf]) is None
    assert P.check_action([1.01, 0.0]) is None
    assert P.check_action([0.0]) is None
    assert P.check_action([0.0, 0.0, 0.0]) is None
    assert P.check_action([-1.0, 1.0]) == (-1.0, 1.0)


def test_bad_observations_are_named():
    assert P.obs_problem([0.5] * 259, 259) is None
    assert "258 values" in P.obs_problem([0.5] * 258, 259)
    assert "NaN" in P.obs_problem([0.5] * 258 + [math.nan], 259)
    assert "NaN" in P.obs_problem([math.inf] + [0.5] * 258, 259)


def test_sequences_count_per_topic(msgs):
    h = P.Headers(msgs, "v")
    assert h.next("obs", 0).sequence == 0
    assert h.next("obs", 1).sequence == 1
    h.episode_id = 9
    s = h.next("step", 0)
    assert (s.sequence, s.episode_id, s.vehicle_id, s.step) == (0, 9, "v", 0)
    assert h.peek("obs") == 2 and h.peek("heartbeat") == 0
    assert abs(s.stamp_ns - P.now_ns()) < 10**9


def test_step_report_carries_every_field(msgs):
    h = P.Headers(msgs, "md")
    out = P.StepOutcome.from_info(
        dict(arrive_dest=True, crash_vehicle=False, crash_object=True, out_of_road=False,
             route_completion=0.97, velocity=4.5)
    )
    r = P.step_report(
        msgs, h.next("step", 3), next_obs=[0.25] * 259, a_n=[0.1, 0.2], a_h=[0.3, -0.4],
        a_b=[0.3, -0.4], takeover=True, takeover_start=True, reward=1.5, cost=1.0,
        terminated=True, truncated=False, step_outcome=out, policy_version=7, watchdog_stop=False,
    )
    back = msgs.StepReport.FromString(r.SerializeToString())
    assert back.header.step == 3 and back.header.vehicle_id == "md"
    assert len(back.next_obs) == 259
    assert list(back.a_h) == pytest.approx([0.3, -0.4]) and back.has_human
    assert back.takeover and back.takeover_start and back.terminated and not back.truncated
    assert back.outcome.success and back.outcome.crash_object and not back.outcome.crash_vehicle
    assert back.outcome.route_completion == pytest.approx(0.97)
    assert back.outcome.speed == pytest.approx(4.5)
    assert (back.policy_version, back.reward, back.cost) == (7, 1.5, 1.0)
    # no human watching: a_h empty, has_human false (as convert.rs)
    r = P.step_report(
        msgs, h.next("step", 4), next_obs=[0.0] * 259, a_n=P.BRAKE, a_h=None, a_b=P.BRAKE,
        takeover=False, takeover_start=False, reward=0.0, cost=0.0, terminated=False,
        truncated=True, step_outcome=P.StepOutcome(), policy_version=0, watchdog_stop=True,
    )
    assert not r.has_human and list(r.a_h) == [] and r.watchdog_stop and list(r.a_b) == [0.0, -1.0]
    assert r.header.sequence == 1


def test_episode_events_and_heartbeat(msgs):
    h = P.Headers(msgs, "md")
    h.episode_id = 42
    s = P.episode_start(msgs, h.next("episode", 0), 1003)
    assert (s.kind, s.seed, s.scenario, s.header.episode_id) == (msgs.KIND_START, 1003, "metadrive/1003", 42)
    assert not s.HasField("outcome")
    e = P.episode_end(msgs, h.next("episode", 17), seed=1003, steps=17, total_reward=2.5,
                      total_cost=3.0, last=P.StepOutcome(out_of_road=True))
    assert (e.kind, e.steps, e.header.step, e.header.sequence) == (msgs.KIND_END, 17, 17, 1)
    assert e.outcome.out_of_road and e.total_cost == 3.0
    hb = P.vehicle_heartbeat(msgs, h.next("heartbeat", 5), 259)
    assert hb.role == "vehicle" and hb.trained_through == 0
    d = hb.descriptor
    assert (d.obs_dim, d.action_dim, d.obs_layout) == (259, 2, "metadrive-259")


def test_decode_tells_garbage_apart(msgs):
    assert P.decode(msgs.ActionCommand, b"\xff\xff\xff") is None
    cmd = msgs.ActionCommand(action=[0.1, 0.2], answers_sequence=5)
    assert P.decode(msgs.ActionCommand, cmd.SerializeToString()).answers_sequence == 5


def test_packed_float_bytes_are_the_messages_protobuf_builds(msgs):
    import numpy as np

    rng = np.random.default_rng(0)
    obs = rng.uniform(0.0, 1.0, 259)
    # values float32 rounds, signed zero, extremes, and lengths whose byte count needs a
    # two-byte varint (259 * 4 = 1036)
    obs[:6] = [1.0 / 3.0, -0.0, 1e-40, 3.4e38, -2.5, 0.1]
    h = P.Headers(msgs, "md-0")
    header = h.next("obs", 4)
    built = P.observation(msgs, header, obs.tolist())
    fast = msgs.Observation.FromString(P.observation_bytes(msgs, header, obs))
    assert fast == built
    assert fast.dims == 259 and len(fast.values) == 259
    out = P.StepOutcome(success=True, route_completion=0.5)
    kw = dict(a_n=[0.1, 0.2], a_h=[0.3, -0.4], a_b=[0.3, -0.4], takeover=True, takeover_start=True,
              reward=1.5, cost=0.0, terminated=False, truncated=False, step_outcome=out,
              policy_version=7, watchdog_stop=False)
    rep = P.step_report(msgs, h.next("step", 4), next_obs=obs.tolist(), **kw)
    empty = P.step_report(msgs, rep.header, next_obs=(), **kw)
    fast = msgs.StepReport.FromString(
        empty.SerializeToString() + P.packed_floats(msgs.StepReport, "next_obs", obs)
    )
    assert fast == rep
    # an empty field encodes as an empty packed run, still the same message
    assert msgs.Observation.FromString(P.observation_bytes(msgs, header, [])) == P.observation(msgs, header, [])
    assert P._varint(300) == bytes([0xAC, 0x02]) and P._varint(0) == b"\x00"
