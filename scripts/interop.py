#!/usr/bin/env python3
"""Interop check with tools that share no code with hdsac.

usage: interop.py HDSAC_BIN RECORDING.mcap REPLAY_DIR

(a) the reference `mcap` reader with `mcap_protobuf.decoder` decodes every message of the
    recording from the FileDescriptorSets stored in it (no hdsac code or generated classes);
(b) pyarrow and DuckDB read the replay table's Parquet parts;
and the counts of both agree with `hdsac inspect --json`.
"""

import collections
import json
import os
import subprocess
import sys

import duckdb
import pyarrow.parquet as pq
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def inspect(hdsac, path):
    out = subprocess.run([hdsac, "inspect", path, "--json"], check=True, capture_output=True)
    return json.loads(out.stdout)


def check(what, got, want):
    ok = got == want
    print(f"  {'ok ' if ok else 'BAD'} {what}: {got} (hdsac: {want})")
    return ok


def recording_counts(path):
    per_schema = collections.Counter()
    steps = human = starts = 0
    episodes = set()
    vehicles = set()
    obs_dims = set()
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, _message, msg in reader.iter_decoded_messages():
            assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf"
            per_schema[schema.name] += 1
            if schema.name == "hdsac.v1.StepReport":
                steps += 1
                human += int(msg.takeover or msg.takeover_start)
                starts += int(msg.takeover_start)
                episodes.add((msg.header.vehicle_id, msg.header.episode_id))
                vehicles.add(msg.header.vehicle_id)
                obs_dims.add(len(msg.next_obs))
            elif schema.name == "foxglove.SceneUpdate":
                assert len(msg.entities) > 0
    return {
        "messages": sum(per_schema.values()),
        "per_schema": dict(per_schema),
        "transitions": steps,
        "human_transitions": human,
        "takeover_starts": starts,
        "episodes": len(episodes),
        "vehicles": sorted(vehicles),
        "obs_dims": sorted(obs_dims),
    }


def main():
    hdsac, recording, table = sys.argv[1:4]
    ok = True

    print(f"(a) mcap + mcap_protobuf.decoder on {recording}")
    rec = recording_counts(recording)
    print(f"  messages per schema: {rec['per_schema']}")
    ins = inspect(hdsac, recording)
    ok &= check("messages", rec["messages"], ins["messages"])
    ok &= check("transitions (step reports)", rec["transitions"], ins["transitions"])
    ok &= check("human transitions", rec["human_transitions"], ins["human_transitions"])
    ok &= check("takeover starts", rec["takeover_starts"], ins["takeover_starts"])
    ok &= check("episodes", rec["episodes"], ins["episodes"])
    ok &= check("vehicles", rec["vehicles"], ins["vehicles"])
    ok &= check("SceneUpdate present", rec["per_schema"].get("foxglove.SceneUpdate", 0) > 0, True)

    print(f"(b) pyarrow and DuckDB on {table}")
    with open(os.path.join(table, "meta", "info.json")) as f:
        info = json.load(f)
    parts = [os.path.join(table, "data", p["file"]) for p in info["parts"]]
    tab = inspect(hdsac, table)
    arrow = pq.ParquetDataset(parts).read()
    cols = arrow.to_pydict()
    n = arrow.num_rows
    human = sum(1 for t, s in zip(cols["takeover"], cols["takeover_start"]) if t or s)
    eps = len(set(zip(cols["vehicle_id"], cols["episode_id"])))
    ok &= check("pyarrow rows", n, tab["transitions"])
    ok &= check("pyarrow human rows", human, tab["human_transitions"])
    ok &= check("pyarrow episodes", eps, tab["episodes"])
    ok &= check("pyarrow obs width", len(cols["obs"][0]) if n else 0, info["dims"]["obs"])
    ok &= check("pyarrow rows vs recording", n, rec["transitions"])

    files = "[" + ", ".join(f"'{p}'" for p in parts) + "]"
    rows, hum, episodes, cost = duckdb.sql(
        f"""SELECT count(*),
                   count(*) FILTER (WHERE takeover OR takeover_start),
                   count(DISTINCT (vehicle_id, episode_id)),
                   sum(cost)
            FROM read_parquet({files})"""
    ).fetchall()[0]
    ok &= check("duckdb rows", rows, tab["transitions"])
    ok &= check("duckdb human rows", hum, tab["human_transitions"])
    ok &= check("duckdb episodes", episodes, tab["episodes"])
    ok &= check("duckdb total cost", round(cost or 0.0, 3), round(tab["total_cost"], 3))

    print("interop: " + ("PASS" if ok else "FAIL"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
