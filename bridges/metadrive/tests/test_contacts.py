"""The contact physics the native simulator copies (sim/src/env.rs), checked on the real
MetaDrive: the ego drives through a barrier, which stays where it is, and pushes a broken-down
car, which rolls on and stops. Seeds 111 (a barrier) and 104 (a broken-down car) of the
SafeMetaDriveEnv maps, run in a subprocess (MetaDrive's engine is one per process)."""

import json
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def contacts(*args):
    out = subprocess.run([sys.executable, os.path.join(HERE, "contacts.py"), "--json", *args],
                         check=True, capture_output=True, text=True, timeout=300, cwd=HERE)
    return json.loads(out.stdout)["contacts"]


def test_the_ego_drives_through_a_barrier_that_does_not_move():
    rows = contacts("--kind", "objects", "--first-seed", "111", "--episodes", "1",
                    "--approach-kmh", "6", "--watch-steps", "60")
    assert len(rows) == 1, rows
    r = rows[0]
    assert r["object"] == "TrafficBarrier", r
    assert r["object_moved_m"] == 0.0, r
    # Through it: several metres on, every step of overlap a crash_object.
    assert r["ego_moved_m"] > 5.0 and r["overlap_steps"] >= 5, r


def test_a_broken_down_car_is_pushed_and_rolls_to_a_stop():
    rows = contacts("--kind", "broken-down", "--first-seed", "104", "--episodes", "1",
                    "--approach-kmh", "6", "--press-steps", "15", "--watch-steps", "120")
    assert len(rows) == 1, rows
    r = rows[0]
    # It rolled on after the ego braked (farther than the ego went), and came to a stop.
    assert r["object_moved_m"] > r["ego_moved_m"] + 1.0, r
    assert r["object_stopped_after_braking_steps"] is not None, r
