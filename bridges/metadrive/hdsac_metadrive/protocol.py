"""hdsac/v1 on the Python side: message classes, keys, headers, message builders, checks.

The message classes are built at run time from the FileDescriptorSet that hdsac itself
compiles from `schemas/proto/hdsac/v1/hdsac.proto` (`hdsac schemas --descriptor-set FILE`), the
same bytes every MCAP channel carries as its schema. Nothing here copies the .proto by hand, so a
field added on the Rust side is a field here after `hdsac schemas` runs again.

The builders mirror `online/src/convert.rs`, the mapping the native vehicle node uses, so a
MetaDrive step and a native-sim step become the same messages.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import time
from dataclasses import dataclass
from typing import Iterable, Optional, Sequence

KEY_PREFIX = "hdsac/v1"
TOPICS = ("obs", "act", "human", "step", "episode", "policy", "heartbeat", "scene")
VEHICLE_ID_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")

#: The message names the bridge uses, and fields it relies on (an older hdsac lacking one of
#: them is refused with a clear error instead of misbehaving).
REQUIRED_FIELDS = {
    "hdsac.v1.Header": ("vehicle_id", "sequence", "stamp_ns", "episode_id", "step"),
    "hdsac.v1.Observation": ("header", "values", "dims"),
    "hdsac.v1.ActionCommand": ("header", "action", "policy_version", "answers_sequence"),
    "hdsac.v1.HumanInput": ("header", "action", "engaged", "device"),
    "hdsac.v1.Outcome": (
        "success",
        "crash_vehicle",
        "crash_object",
        "out_of_road",
        "route_completion",
        "speed",
    ),
    "hdsac.v1.StepReport": (
        "header",
        "next_obs",
        "a_n",
        "a_h",
        "has_human",
        "a_b",
        "takeover",
        "takeover_start",
        "reward",
        "cost",
        "terminated",
        "truncated",
        "outcome",
        "policy_version",
        "watchdog_stop",
    ),
    "hdsac.v1.EpisodeEvent": (
        "header",
        "kind",
        "seed",
        "scenario",
        "outcome",
        "steps",
        "total_reward",
        "total_cost",
    ),
    "hdsac.v1.PolicyUpdate": ("header", "version", "safetensors"),
    "hdsac.v1.StreamDescriptor": ("obs_dim", "action_dim", "obs_layout"),
    "hdsac.v1.Heartbeat": ("header", "role", "descriptor", "trained_through"),
}

#: Zenoh payload encoding of every hdsac message (the schema is the full message name).
ENCODING = "application/protobuf"

#: The action the watchdog executes: no steering, full brake.
BRAKE = (0.0, -1.0)
ACTION_DIM = 2
VEHICLE_ROLE = "vehicle"
LEARNER_ROLE = "learner"


class ProtocolError(RuntimeError):
    """The schemas could not be loaded or do not define what the bridge needs."""


def validate_vehicle_id(vid: str) -> str:
    """The id if it is a valid key segment (`[A-Za-z0-9_-]{1,64}`), else ValueError."""
    if not VEHICLE_ID_RE.match(vid):
        raise ValueError(
            f"vehicle id {vid!r} is not valid: 1 to 64 characters of A-Z a-z 0-9 _ -"
        )
    return vid


def key(vehicle_id: str, topic: str) -> str:
    """`hdsac/v1/<vehicle_id>/<topic>`, as `schemas/src/keys.rs` builds it."""
    if topic not in TOPICS:
        raise ValueError(f"unknown topic {topic!r}")
    return f"{KEY_PREFIX}/{vehicle_id}/{topic}"


def now_ns() -> int:
    """Nanoseconds since the Unix epoch (the header stamp clock)."""
    return time.time_ns()


# ---------------------------------------------------------------------------------------------
# Descriptor set -> message classes


def hdsac_exe(explicit: Optional[str] = None) -> Optional[str]:
    """The hdsac binary to run: `explicit`, else `$HDSAC_BIN`, else `hdsac` on PATH (None if
    there is none)."""
    return explicit or os.environ.get("HDSAC_BIN") or shutil.which("hdsac")


def descriptor_set_bytes(
    descriptor_set: Optional[str] = None, hdsac_bin: Optional[str] = None
) -> bytes:
    """The serialized FileDescriptorSet of hdsac.v1.

    From, in this order: the file `descriptor_set`, the file in `$HDSAC_DESCRIPTOR_SET`, or
    `HDSAC schemas --descriptor-set -` with HDSAC = `hdsac_bin`, `$HDSAC_BIN` or `hdsac` on PATH.
    """
    path = descriptor_set or os.environ.get("HDSAC_DESCRIPTOR_SET")
    if path:
        try:
            with open(path, "rb") as f:
                return f.read()
        except OSError as e:
            raise ProtocolError(f"cannot read the descriptor set {path}: {e}") from e
    exe = hdsac_exe(hdsac_bin)
    if not exe:
        raise ProtocolError(
            "no hdsac schemas: give --descriptor-set FILE (written by "
            "`hdsac schemas --descriptor-set FILE`) or --hdsac PATH_TO_HDSAC_BINARY "
            "(or set HDSAC_DESCRIPTOR_SET / HDSAC_BIN, or put hdsac on PATH)"
        )
    try:
        out = subprocess.run(
            [exe, "schemas", "--descriptor-set", "-"], check=True, capture_output=True, timeout=60
        )
    except (OSError, subprocess.SubprocessError) as e:
        detail = getattr(e, "stderr", b"") or b""
        raise ProtocolError(
            f"`{exe} schemas --descriptor-set -` failed: {e} {detail.decode(errors='replace')}"
        ) from e
    return out.stdout


@dataclass(frozen=True)
class Messages:
    """The hdsac.v1 message classes (protobuf, built from the descriptor set)."""

    Header: type
    Observation: type
    ActionCommand: type
    HumanInput: type
    Outcome: type
    StepReport: type
    EpisodeEvent: type
    PolicyUpdate: type
    StreamDescriptor: type
    Heartbeat: type
    KIND_START: int
    KIND_END: int
    descriptor_set: bytes


def load_messages(data: bytes) -> Messages:
    """Message classes from a serialized FileDescriptorSet; ProtocolError if it is not one or
    lacks a message or field the bridge uses."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from google.protobuf.message import DecodeError

    try:
        fds = descriptor_pb2.FileDescriptorSet.FromString(data)
    except DecodeError as e:
        raise ProtocolError(f"not a protobuf FileDescriptorSet: {e}") from e
    pool = descriptor_pool.DescriptorPool()
    try:
        for f in fds.file:
            pool.Add(f)
    except Exception as e:  # the pool raises TypeError/KeyError on inconsistent sets
        raise ProtocolError(f"descriptor set does not load: {e}") from e
    classes = {}
    for name, fields in REQUIRED_FIELDS.items():
        try:
            d = pool.FindMessageTypeByName(name)
        except KeyError as e:
            raise ProtocolError(f"descriptor set lacks {name} (is it hdsac's?)") from e
        missing = [f for f in fields if f not in d.fields_by_name]
        if missing:
            raise ProtocolError(
                f"{name} in the descriptor set lacks {', '.join(missing)}: the hdsac that wrote "
                "it is older than this bridge"
            )
        classes[name.rsplit(".", 1)[1]] = message_factory.GetMessageClass(d)
    kind = pool.FindEnumTypeByName("hdsac.v1.EpisodeEvent.Kind")
    return Messages(
        **classes,
        KIND_START=kind.values_by_name["KIND_START"].number,
        KIND_END=kind.values_by_name["KIND_END"].number,
        descriptor_set=data,
    )


# ---------------------------------------------------------------------------------------------
# Checks


def check_action(action: Sequence[float], dim: int = ACTION_DIM) -> Optional[tuple]:
    """The action as a tuple if it may be executed: `dim` finite components in [-1, 1]
    (`check_action` of `online/src/vehicle.rs`); None otherwise."""
    if len(action) != dim:
        return None
    out = tuple(float(x) for x in action)
    if all(math.isfinite(x) and abs(x) <= 1.0 for x in out):
        return out
    return None


def obs_problem(values: Sequence[float], dims: int) -> Optional[str]:
    """Why an observation must not be published (None: it may): wrong length or not finite."""
    if len(values) != dims:
        return f"observation has {len(values)} values, {dims} expected"
    if not all(math.isfinite(float(x)) for x in values):
        return "observation has NaN or infinite values"
    return None


# ---------------------------------------------------------------------------------------------
# Headers and builders (online/src/convert.rs)


class Headers:
    """Headers of one vehicle: a sequence counter per topic, the current episode id."""

    def __init__(self, msgs: Messages, vehicle_id: str, first_sequence: int = 0):
        self.msgs = msgs
        self.vehicle_id = validate_vehicle_id(vehicle_id)
        self.episode_id = 0
        self._seq = {t: first_sequence for t in TOPICS}

    def next(self, topic: str, step: int, stamp_ns: Optional[int] = None):
        """The header of the next message on `topic` (its sequence counter advances)."""
        seq = self._seq[topic]
        self._seq[topic] = seq + 1
        return self.msgs.Header(
            vehicle_id=self.vehicle_id,
            sequence=seq,
            stamp_ns=now_ns() if stamp_ns is None else stamp_ns,
            episode_id=self.episode_id,
            step=step,
        )

    def peek(self, topic: str) -> int:
        """The sequence the next message on `topic` will get."""
        return self._seq[topic]


@dataclass
class StepOutcome:
    """What MetaDrive said about a step (info dict, reduced)."""

    success: bool = False
    crash_vehicle: bool = False
    crash_object: bool = False
    out_of_road: bool = False
    route_completion: float = 0.0
    speed: float = 0.0  # m/s

    @classmethod
    def from_info(cls, info: dict) -> "StepOutcome":
        return cls(
            success=bool(info.get("arrive_dest", False)),
            crash_vehicle=bool(info.get("crash_vehicle", False)),
            crash_object=bool(info.get("crash_object", False)),
            out_of_road=bool(info.get("out_of_road", False)),
            route_completion=float(info.get("route_completion", 0.0)),
            speed=float(info.get("velocity", 0.0)),
        )


def outcome(msgs: Messages, o: StepOutcome):
    return msgs.Outcome(
        success=o.success,
        crash_vehicle=o.crash_vehicle,
        crash_object=o.crash_object,
        out_of_road=o.out_of_road,
        route_completion=o.route_completion,
        speed=o.speed,
    )


def observation(msgs: Messages, header, values: Sequence[float]):
    return msgs.Observation(header=header, values=list(values), dims=len(values))


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        low = n & 0x7F
        n >>= 7
        if n:
            out.append(low | 0x80)
        else:
            out.append(low)
            return bytes(out)


def packed_floats(msg_class, field: str, values) -> bytes:
    """The wire bytes of the repeated float `field` of `msg_class` holding `values` (packed,
    as proto3 and prost write it): appended to the serialisation of the message without that
    field, they give the serialisation with it (protobuf parsers accept fields in any order).
    One numpy conversion instead of building a Python list and a repeated field from it, the
    larger part of a step's message building for 259 values."""
    import numpy as np

    number = msg_class.DESCRIPTOR.fields_by_name[field].number
    data = np.asarray(values, dtype="<f4").tobytes()
    return _varint((number << 3) | 2) + _varint(len(data)) + data


def observation_bytes(msgs: Messages, header, values) -> bytes:
    """`observation(msgs, header, values).SerializeToString()`, built faster (packed_floats)."""
    head = msgs.Observation(header=header, dims=len(values)).SerializeToString()
    return head + packed_floats(msgs.Observation, "values", values)


def step_report(
    msgs: Messages,
    header,
    *,
    next_obs: Sequence[float],
    a_n: Sequence[float],
    a_h: Optional[Sequence[float]],
    a_b: Sequence[float],
    takeover: bool,
    takeover_start: bool,
    reward: float,
    cost: float,
    terminated: bool,
    truncated: bool,
    step_outcome: StepOutcome,
    policy_version: int,
    watchdog_stop: bool,
):
    """The report of one executed step (`header.step` is the step of the observation acted
    on; `next_obs` is the observation at step + 1)."""
    return msgs.StepReport(
        header=header,
        next_obs=list(next_obs),
        a_n=list(a_n),
        a_h=list(a_h) if a_h is not None else [],
        has_human=a_h is not None,
        a_b=list(a_b),
        takeover=takeover,
        takeover_start=takeover_start,
        reward=reward,
        cost=cost,
        terminated=terminated,
        truncated=truncated,
        outcome=outcome(msgs, step_outcome),
        policy_version=policy_version,
        watchdog_stop=watchdog_stop,
    )


def scenario_name(seed: int) -> str:
    return f"metadrive/{seed}"


def episode_start(msgs: Messages, header, seed: int):
    return msgs.EpisodeEvent(
        header=header, kind=msgs.KIND_START, seed=seed, scenario=scenario_name(seed)
    )


def episode_end(
    msgs: Messages,
    header,
    *,
    seed: int,
    steps: int,
    total_reward: float,
    total_cost: float,
    last: Optional[StepOutcome],
):
    ev = msgs.EpisodeEvent(
        header=header,
        kind=msgs.KIND_END,
        seed=seed,
        scenario=scenario_name(seed),
        steps=steps,
        total_reward=total_reward,
        total_cost=total_cost,
    )
    if last is not None:
        ev.outcome.CopyFrom(outcome(msgs, last))
    return ev


def obs_layout(obs_dim: int) -> str:
    """Observation layout name announced in heartbeats."""
    return f"metadrive-{obs_dim}"


def vehicle_heartbeat(msgs: Messages, header, obs_dim: int, action_dim: int = ACTION_DIM):
    return msgs.Heartbeat(
        header=header,
        role=VEHICLE_ROLE,
        descriptor=msgs.StreamDescriptor(
            obs_dim=obs_dim, action_dim=action_dim, obs_layout=obs_layout(obs_dim)
        ),
        trained_through=0,
    )


def decode(cls: type, payload: bytes):
    """The message, or None when the bytes are not one."""
    from google.protobuf.message import DecodeError

    try:
        return cls.FromString(payload)
    except (DecodeError, ValueError, TypeError):
        return None


def floats(xs: Iterable) -> list:
    return [float(x) for x in xs]
