"""The bridge on the real MetaDrive, end to end: a few hundred lockstep steps with the simulated
human (the shipped expert, density rule), recorded by `hdsac record`, then `hdsac ingest` and
`hdsac inspect` of the recording agree with what the bridge reported.

Topology: zenoh peers linked pairwise (peers do not forward for each other): `hdsac record`
listens; this process, a peer hosting the actor, a fake learner (trained_through = step reports
seen, so the bridge's pacing runs) and a watcher of every message, listens and connects to the
recorder; the bridge connects to both.
Midway the actor stalls for a while: the watchdog brakes and heartbeats keep coming. SIGTERM
then stops the bridge, which must close its episode (truncated report, END event).
"""

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

from hdsac_metadrive import protocol as P
from hdsac_metadrive.actor import Actor
from hdsac_metadrive.bench import free_port
from hdsac_metadrive.bridge import zenoh_config

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VID = "md-it"
STEPS_BEFORE_STALL = 150
STALL_S = 1.5
STEPS_BEFORE_STOP = 320


def wait_until(cond, timeout, what, proc=None):
    until = time.monotonic() + timeout
    while not cond():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"{what}: process exited with {proc.returncode}")
        if time.monotonic() > until:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


def hdsac_json(exe, *args):
    out = subprocess.run([exe, *args, "--json"], check=True, capture_output=True, text=True, timeout=120)
    return json.loads(out.stdout)


def test_bridge_on_metadrive_records_what_it_reports(msgs, hdsac_bin, tmp_path):
    import zenoh

    rec_ep, ep = (f"tcp/127.0.0.1:{free_port()}" for _ in range(2))
    mcap = tmp_path / "run.mcap"
    rec = subprocess.Popen([hdsac_bin, "record", "--listen", rec_ep, "--keys", "hdsac/v1/**", "-o", str(mcap)],
                           stderr=subprocess.PIPE, text=True)
    assert "recording" in rec.stderr.readline()
    router = zenoh.open(zenoh_config([ep], [rec_ep]))
    seen = []
    lock = threading.Lock()

    def watch(sample):
        with lock:
            seen.append((time.monotonic(), str(sample.key_expr), sample.payload.to_bytes()))

    watcher = router.declare_subscriber("hdsac/v1/**", watch)
    actor = Actor(msgs, router, VID, action="random", seed=7, stale_every=40, invalid_every=55,
                  learner=True)

    def of(topic, cls):
        with lock:
            return [(t, cls.FromString(p)) for t, k, p in seen if k == P.key(VID, topic)]

    bridge = None
    try:
        time.sleep(0.3)  # this peer's declarations reach the recorder
        report = tmp_path / "bridge.json"
        bridge = subprocess.Popen(
            [sys.executable, os.path.join(HERE, "hdsac_metadrive_bridge.py"), "--connect", ep, "--connect", rec_ep,
             "--vehicle-id", VID, "--hdsac", hdsac_bin, "--scenarios", "100..102", "--horizon", "200",
             "--human", "expert", "--learner-slack-steps", "5", "--action-deadline-ms", "300",
             "--report", str(report), "--log-level", "WARNING"])
        wait_until(lambda: actor.counts["observations"] >= STEPS_BEFORE_STALL, 120, "the first steps", bridge)
        actor.paused = True
        time.sleep(STALL_S)
        actor.paused = False
        wait_until(lambda: actor.counts["step_reports"] >= STEPS_BEFORE_STOP, 120, "more steps", bridge)
        bridge.send_signal(signal.SIGTERM)
        assert bridge.wait(timeout=60) == 0
        time.sleep(0.5)
    finally:
        if bridge is not None and bridge.poll() is None:
            bridge.kill()
        rec.send_signal(signal.SIGINT)
        rec.wait(timeout=60)
    watcher.undeclare()
    r = json.loads(report.read_text())
    router.close()

    # -- the bridge's own account --------------------------------------------------------
    assert r["stopped_by"] == "SIGTERM"
    assert r["steps"] >= STEPS_BEFORE_STOP
    c = actor.counts
    assert r["stale_actions"] == c["stale_sent"] > 0
    assert r["invalid_actions"] == c["invalid_sent"] > 0
    # the stall: every unanswered observation braked by the watchdog (300 ms each), nothing else
    assert r["watchdog_stops"] == c["skipped"] >= 2
    assert r["learner_timeouts"] == 0
    assert r["human_steps"] > 0 and r["takeovers"] > 0  # random actions: the expert takes over
    last = r["episodes"][-1]
    assert last["ended_by"] == "stop" and last["truncated"]

    # -- what crossed the wire (the watcher) ----------------------------------------------
    steps = [m for _, m in of("step", msgs.StepReport)]
    obs = [m for _, m in of("obs", msgs.Observation)]
    eps = [m for _, m in of("episode", msgs.EpisodeEvent)]
    assert len(steps) == len(obs) == r["steps"]
    assert [s.header.sequence for s in steps] == list(range(len(steps)))
    assert all(len(o.values) == o.dims == 259 for o in obs)
    assert steps[-1].truncated and eps[-1].kind == msgs.KIND_END and eps[-1].steps == last["episode_length"]
    starts = [e for e in eps if e.kind == msgs.KIND_START]
    ends = [e for e in eps if e.kind == msgs.KIND_END]
    assert len(starts) == len(ends) == len(r["episodes"])
    assert sum(s.watchdog_stop for s in steps) == r["watchdog_stops"]
    assert all(list(s.a_b) == [0.0, -1.0] and not s.has_human for s in steps if s.watchdog_stop)
    for s in steps:  # a_b = I a_h + (1 - I) a_n
        if not s.watchdog_stop:
            assert s.has_human
            assert list(s.a_b) == list(s.a_h if s.takeover else s.a_n)
    hbs = [(t, m) for t, m in of("heartbeat", msgs.Heartbeat) if m.role == "vehicle"]
    d = hbs[0][1].descriptor
    assert (d.obs_dim, d.action_dim, d.obs_layout) == (259, 2, "metadrive-259")
    # steady heartbeats (5 Hz), also through the stall and the resets
    t_first, t_last = of("obs", msgs.Observation)[0][0], of("step", msgs.StepReport)[-1][0]
    beats = [t for t, _ in hbs if t_first <= t <= t_last]
    gaps = [b - a for a, b in zip(beats, beats[1:])]
    print(f"\nmetadrive run: {r['steps']} steps, {len(r['episodes'])} episodes, human steps "
          f"{r['human_steps']}, takeovers {r['takeovers']}, watchdog stops {r['watchdog_stops']}, stale "
          f"{r['stale_actions']}, invalid {r['invalid_actions']}, {r['steps_per_second']:.0f} steps/s, "
          f"heartbeats seen {len(beats)}, largest gap {max(gaps):.3f} s (bridge's own: "
          f"{r['max_heartbeat_gap_s']:.3f} s)")
    assert max(gaps) < 1.0, f"heartbeat gap {max(gaps):.3f} s"
    assert len(beats) >= (t_last - t_first) / 0.2 * 0.5

    # -- the recording, its replay table ----------------------------------------------------
    ins = hdsac_json(hdsac_bin, "inspect", str(mcap))
    assert ins["vehicles"] == [VID]
    assert ins["transitions"] == r["steps"]
    assert ins["episodes"] == len(r["episodes"])
    assert ins["human_transitions"] == r["human_steps"]
    assert ins["takeover_starts"] == r["takeovers"]
    assert ins["total_cost"] == pytest.approx(r["total_cost"])
    assert ins["total_reward"] == pytest.approx(r["total_reward"], rel=1e-4)
    assert ins["successes"] == sum(e["success"] for e in r["episodes"])
    table = tmp_path / "replay"
    subprocess.run([hdsac_bin, "ingest", str(mcap), "-o", str(table)], check=True, capture_output=True,
                   timeout=120)
    tab = hdsac_json(hdsac_bin, "inspect", str(table))
    assert (tab["transitions"], tab["human_transitions"], tab["episodes"]) == (
        r["steps"], r["human_steps"], len(r["episodes"]))
    with open(table / "meta" / "info.json") as f:
        info = json.load(f)
    assert info["dims"]["obs"] == 259


def test_a_killed_bridge_and_its_restart_ingest_as_two_chains(msgs, hdsac_bin, tmp_path):
    """SIGKILL mid-episode: heartbeats stop, no END comes; a new bridge numbering from 0 again
    drives on, and ingest keeps every transition of both."""
    import zenoh

    rec_ep, ep = (f"tcp/127.0.0.1:{free_port()}" for _ in range(2))
    mcap = tmp_path / "kill.mcap"
    rec = subprocess.Popen([hdsac_bin, "record", "--listen", rec_ep, "-o", str(mcap)],
                           stderr=subprocess.PIPE, text=True)
    assert "recording" in rec.stderr.readline()
    peer = zenoh.open(zenoh_config([ep], [rec_ep]))
    beats = []
    hb_sub = peer.declare_subscriber(P.key(VID, "heartbeat"), lambda s: beats.append(time.monotonic()))
    actor = Actor(msgs, peer, VID, action="0.0,0.3")
    time.sleep(0.3)

    def bridge(*extra):
        return subprocess.Popen(
            [sys.executable, os.path.join(HERE, "hdsac_metadrive_bridge.py"), "--connect", ep, "--connect",
             rec_ep, "--vehicle-id", VID, "--hdsac", hdsac_bin, "--scenarios", "100..101", "--horizon", "400",
             "--human", "none", "--no-learner-pacing", "--log-level", "WARNING", *extra])

    try:
        first = bridge()
        wait_until(lambda: actor.counts["observations"] >= 80, 120, "the first bridge's steps", first)
        first.kill()
        first.wait(timeout=30)
        killed_at = time.monotonic()
        time.sleep(1.0)
        assert not [t for t in beats if t > killed_at + 0.3], "heartbeats after the kill"
        sent_by_first = actor.counts["observations"]
        report = tmp_path / "second.json"
        # Numbered from 0 again, as a restarted vehicle does (the assembler takes sequence 0 of
        # a new episode as a restart); a --first-sequence above the old one's must stay within
        # the wire's sequence window (10 000) of it: a jump of 10^6 is refused as forged.
        second = bridge("--steps", "60", "--report", str(report))
        assert second.wait(timeout=120) == 0
        time.sleep(0.5)
    finally:
        for p in (locals().get("first"), locals().get("second")):
            if p is not None and p.poll() is None:
                p.kill()
        rec.send_signal(signal.SIGINT)
        rec.wait(timeout=60)
    hb_sub.undeclare()
    peer.close()
    r = json.loads(report.read_text())
    assert r["steps"] == 60
    ins = hdsac_json(hdsac_bin, "inspect", str(mcap))
    # the first bridge's reports up to the kill (the observation in flight has none) and all
    # of the second's
    assert sent_by_first - 1 <= ins["transitions"] - 60 <= sent_by_first
    assert ins["episodes"] == 2
    table = tmp_path / "replay"
    subprocess.run([hdsac_bin, "ingest", str(mcap), "-o", str(table)], check=True, capture_output=True,
                   timeout=120)
    assert hdsac_json(hdsac_bin, "inspect", str(table))["transitions"] == ins["transitions"]
