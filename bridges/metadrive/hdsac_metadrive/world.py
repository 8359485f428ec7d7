"""MetaDrive's scenario of one seed and the moving world of one step, as the JSON documents of
docs/SCENARIO_FILE.md (`hdsac-scenario` v1, `hdsac-world` v1).

The native simulator drives the exported scenario and the native expert/takeover model reads the
snapshots, so everything here is read from MetaDrive's own objects (no re-derivation that could
drift from what MetaDrive drives). Verified against metadrive-simulator 0.4.3 on seeds
1000..1049 and 100..119 (tests/test_world.py):

- lanes: `StraightLane` (start, end), `CircularLane` (center, radius, start_phase, angle,
  direction), `ExtendingLane` (a `StraightLane` whose width tapers: ramps' `decoration` road);
  `line_types` is (left, right) in the driving direction, its strings `LINE_TYPES`;
- MetaDrive's lane lateral is positive to the right of the driving direction (a straight lane's
  `direction_lateral` is (0, -1) at heading 0; an arc's `lateral * direction` widens the radius),
  the format's is left-positive: negated;
- ego: `velocity` is the chassis' world-frame linear velocity (m/s), `body.getAngularVelocity()`
  the yaw rate (rad/s, counter-clockwise about +z), `system.getSteeringValue(0)` the front wheel
  angle in degrees (= `steering` in [-1, 1] x `max_steering` 40 degrees, left positive);
  `config["max_engine_force"]`/`["max_brake_force"]` are drawn per seed;
- objects: `TrafficCone` (cylinder r 0.2), `TrafficWarning` (cylinder r 0.5), `TrafficBarrier`
  (box 0.3 along its heading x 2.0 across: its `LENGTH` 2.0 is the body's extent on its local
  y axis, which lies across its heading, measured with ray casts); a broken-down car of an accident scene is an
  `SVehicle`/`MVehicle`/`LVehicle`/`XLVehicle` spawned by the object manager (not the traffic
  manager) with `break_down` set;
- traffic (Trigger mode, MetaDrive's default): each block's cars stand still until the ego enters
  the road leading into that block (`traffic_manager.block_triggered_vehicles`).
"""

from __future__ import annotations

import collections
import json
import math
import os
import re
from typing import Any, Dict, Iterable, List, Optional, Sequence, Tuple

SCENARIO_FORMAT = "hdsac-scenario"
WORLD_FORMAT = "hdsac-world"
VERSION = 1

#: MetaDrive's line strings (`PGLineType`: NONE, BROKEN, CONTINUOUS, SIDE) -> the format's. The
#: only four met on seeds 1000..1049 and 100..119; `GUARDRAIL` (never placed by PG blocks) and
#: anything else is written `continuous` (not to be crossed) and counted in `unexpressed`.
LINE_TYPES = {
    "UNKNOWN_LINE": "none",
    "ROAD_LINE_BROKEN_SINGLE_WHITE": "broken",
    "ROAD_LINE_SOLID_SINGLE_WHITE": "continuous",
    "ROAD_EDGE_BOUNDARY": "side",
}
UNKNOWN_LINE_AS = "continuous"

#: MetaDrive's PG block ids (the `ID` of FirstPGBlock, Straight, Curve, InRampOnStraight,
#: OutRampOnStraight, StdTInterSection, StdInterSection, Roundabout: the blocks SafeMetaDriveEnv's
#: default distribution draws) -> the format's kinds. Others (Fork, Merge, TollGate, ... with
#: probability 0 there) are written `straight` and counted in `unexpressed`.
BLOCK_KINDS = {
    "I": "first",
    "S": "straight",
    "C": "curve",
    "r": "in_ramp",
    "R": "out_ramp",
    "T": "t_intersection",
    "X": "intersection",
    "O": "roundabout",
}
UNKNOWN_BLOCK_AS = "straight"

#: The classes MetaDrive's PG traffic and accident scenes draw from (`random_vehicle_type` with
#: probability 0 for DefaultVehicle) -> the format's sizes.
VEHICLE_SIZES = {"SVehicle": "S", "MVehicle": "M", "LVehicle": "L", "XLVehicle": "XL"}

#: The first block's node names (`FirstPGBlock.NODE_1..3`), all block 0.
_FIRST_BLOCK_NODES = (">", ">>", ">>>")
#: `PGBlock.node`: block index, block id, part index, `_`, road index, `_`.
_NODE = re.compile(r"^(\d+)(\D+?)(\d+)_(\d+)_$")


class Unexpressed:
    """What MetaDrive had that the format cannot say exactly, counted per (what, how): the
    format's rule that nothing is dropped silently."""

    def __init__(self) -> None:
        self._counts: collections.Counter = collections.Counter()

    def add(self, what: str, how: str) -> None:
        self._counts[(what, how)] += 1

    def records(self) -> List[Dict[str, Any]]:
        return [{"what": w, "count": n, "how": h} for (w, h), n in sorted(self._counts.items())]


def node_block(node: str) -> Optional[Tuple[int, str]]:
    """(block index, block id) named by a road node, `None` for a node of no block.

    `>`, `>>`, `>>>` are the first block's; `3r0_1_` is block 3, id `r`; a leading `-` (the road
    of the opposite direction) is dropped. MetaDrive's `decoration`/`decoration_` (ramps' tapers)
    carry no block number.
    """
    name = node[1:] if node.startswith("-") else node
    if name in _FIRST_BLOCK_NODES:
        return 0, "I"
    m = _NODE.match(name)
    return (int(m.group(1)), m.group(2)) if m else None


def wrap(angle: float) -> float:
    """MetaDrive's `wrap_to_pi`, to (-pi, pi]: headings in the documents are always wrapped."""
    from metadrive.utils.math import wrap_to_pi

    return float(wrap_to_pi(float(angle)))


def _xy(p: Sequence[float]) -> List[float]:
    return [float(p[0]), float(p[1])]


def lane_samples(lane) -> List[List[float]]:
    """MetaDrive's own centre line at s = 0, length/2, length: the loader rebuilds every lane
    from its shape and refuses the file when these disagree (a sign or frame mistake)."""
    out = []
    for s in (0.0, float(lane.length) / 2.0, float(lane.length)):
        x, y = _xy(lane.position(s, 0.0))
        out.append([s, x, y, wrap(lane.heading_theta_at(s))])
    return out


def _line(lt: Any, unexpressed: Unexpressed) -> str:
    name = str(lt)
    if name in LINE_TYPES:
        return LINE_TYPES[name]
    unexpressed.add(f"line type {name}", UNKNOWN_LINE_AS)
    return UNKNOWN_LINE_AS


def lane_record(lane, unexpressed: Unexpressed) -> Dict[str, Any]:
    """One LANE of the format. Raises ValueError for a lane class the format has no shape for
    (PG maps build only the three below)."""
    from metadrive.component.lane.circular_lane import CircularLane
    from metadrive.component.lane.extension_lane import ExtendingLane
    from metadrive.component.lane.straight_lane import StraightLane

    if isinstance(lane, CircularLane):
        rec: Dict[str, Any] = {
            "shape": "arc",
            "center": _xy(lane.center),
            "radius": float(lane.radius),
            "start_phase": float(lane.start_phase),
            "sweep": float(lane.angle),
            "clockwise": lane.direction == -1,
        }
    elif isinstance(lane, StraightLane):
        rec = {"shape": "straight", "start": _xy(lane.start), "end": _xy(lane.end)}
        if isinstance(lane, ExtendingLane):
            unexpressed.add(
                f"lane shape ExtendingLane ({lane.extension_direction.name.lower()}: width "
                "tapers between 0 and full along the lane)",
                "straight lane of full width",
            )
    else:
        raise ValueError(f"lane {lane.index}: no shape in the format for {type(lane).__name__}")
    left, right = lane.line_types
    rec.update(
        width=float(lane.width),
        line_left=_line(left, unexpressed),
        line_right=_line(right, unexpressed),
        speed_limit_kmh=float(lane.speed_limit),
        samples=lane_samples(lane),
    )
    return rec


def _lane_owners(current_map) -> Dict[int, int]:
    """id(lane) -> index of the block whose own network built it: the block of a road whose
    nodes name none (MetaDrive's `decoration` road)."""
    owners: Dict[int, int] = {}
    for block in current_map.blocks:
        for tos in block.block_network.graph.values():
            for lanes in tos.values():
                for lane in lanes:
                    owners[id(lane)] = block.block_index
    return owners


def road_block(frm: str, to: str, lanes: Sequence[Any], owners: Dict[int, int],
               unexpressed: Unexpressed) -> int:
    """The block that built a road: the larger block number of its two nodes; for the
    `decoration` road (the tapered ends of ramps' acceleration/deceleration lanes, isolated from
    the graph) the block that built its first lane (several ramps put their tapers in that one
    road: counted in `unexpressed`)."""
    numbered = [b for b in (node_block(frm), node_block(to)) if b is not None]
    if numbered:
        return max(i for i, _ in numbered)
    built_by = sorted({owners[id(lane)] for lane in lanes})
    if len(built_by) > 1:
        unexpressed.add(
            f"road {frm}->{to} holds lanes of blocks {built_by}",
            f"block {owners[id(lanes[0])]} (that of its first lane)",
        )
    return owners[id(lanes[0])]


def _size(v) -> str:
    name = type(v).__name__
    if name not in VEHICLE_SIZES:
        raise ValueError(f"vehicle {v.name}: no size in the format for class {name}")
    return VEHICLE_SIZES[name]


def vehicle_record(v) -> Dict[str, Any]:
    """One VEHICLE of the format: where MetaDrive's navigation has it (lane, longitudinal, lateral
    made left-positive) and its pose, speed (m/s) and size."""
    frm, to, i = v.lane_index
    s, d = v.lane.local_coordinates(v.position)
    return {
        "size": _size(v),
        "from": frm,
        "to": to,
        "lane": int(i),
        "longitudinal": float(s),
        "lateral": -float(d),
        "position": _xy(v.position),
        "heading": wrap(v.heading_theta),
        "speed": float(v.speed),
        "length": float(v.LENGTH),
        "width": float(v.WIDTH),
    }


def object_records(env, unexpressed: Optional[Unexpressed] = None) -> List[Dict[str, Any]]:
    """The object manager's objects as OBJECTs (length along the heading, width across).

    MetaDrive's cones and warning triangles are cylinders: written as squares of side 2 r (what
    the lidar sees of them head-on), counted in `unexpressed` when given. Raises ValueError for a
    class the format has no kind for.
    """
    from metadrive.component.static_object.traffic_object import (
        TrafficBarrier,
        TrafficCone,
        TrafficWarning,
    )
    from metadrive.component.vehicle.base_vehicle import BaseVehicle

    out = []
    for o in env.engine.object_manager.spawned_objects.values():
        if isinstance(o, (TrafficCone, TrafficWarning)):
            kind = "cone" if isinstance(o, TrafficCone) else "warning_triangle"
            length = width = 2.0 * float(o.RADIUS)
            if unexpressed is not None:
                unexpressed.add(f"{type(o).__name__}: cylinder of radius {o.RADIUS}",
                                f"square {length} x {width}")
        elif isinstance(o, TrafficBarrier):
            # The body is a box of WIDTH along the heading, LENGTH across (see the module doc).
            kind, length, width = "barrier", float(o.WIDTH), float(o.LENGTH)
        elif isinstance(o, BaseVehicle) and o.break_down:
            kind, length, width = "broken_down_vehicle", float(o.LENGTH), float(o.WIDTH)
        else:
            raise ValueError(f"object {o.name}: no kind in the format for {type(o).__name__}")
        out.append({"kind": kind, "position": _xy(o.position), "heading": wrap(o.heading_theta),
                    "length": length, "width": width})
    return out


def _triggers(env) -> Dict[str, List[str]]:
    """Traffic vehicle name -> the road (from, to) whose entry by the ego starts it, for the
    vehicles still waiting (Trigger mode); the active ones and Respawn mode have none."""
    out: Dict[str, List[str]] = {}
    for bv in getattr(env.engine.traffic_manager, "block_triggered_vehicles", []):
        for name in bv.vehicles:
            out[name] = [bv.trigger_road.start_node, bv.trigger_road.end_node]
    return out


def traffic_records(env, with_trigger: bool) -> List[Dict[str, Any]]:
    """The traffic manager's vehicles (the waiting ones too: they stand where they were spawned)
    as VEHICLEs, with their `trigger` road in a scenario file."""
    triggers = _triggers(env) if with_trigger else {}
    out = []
    for v in env.engine.traffic_manager.spawned_objects.values():
        rec = vehicle_record(v)
        if with_trigger:
            rec["trigger"] = triggers.get(v.name)
        out.append(rec)
    return out


def check_finite(doc: Any, where: str = "$") -> None:
    """Raises ValueError naming the first non-finite float (the format forbids NaN/inf, and
    `json.dumps` would write them as invalid JSON)."""
    if isinstance(doc, float):
        if not math.isfinite(doc):
            raise ValueError(f"{where}: non-finite {doc}")
    elif isinstance(doc, dict):
        for k, v in doc.items():
            check_finite(v, f"{where}.{k}")
    elif isinstance(doc, (list, tuple)):
        for i, v in enumerate(doc):
            check_finite(v, f"{where}[{i}]")


#: A continuous line more than this far (rad) off the direction of a route lane it lies in
#: crosses that lane (`blocked_out_ramps`; along the lane it is the lane's own edge).
DEFECT_ANGLE = math.radians(5.0)
#: Lines crossing every lane of a road within this distance along it (m) block it.
BLOCK_WINDOW = 6.0


def blocked_out_ramps(env) -> List[Dict[str, Any]]:
    """Where MetaDrive 0.4.3 lays a continuous line across the ego's route, so that no driver
    can finish the seed (touching a continuous line is out of road). Found on out ramps:
    `create_extension` (metadrive/component/pgblock/create_pg_block_utils.py) lays the merge
    taper from its start along +x (`start + [length, 0]`) whatever the road's heading, and
    the ramp's other parts built on it follow; on an out ramp not heading +x their lines cross
    the carriageway. Read from the physics world itself (the line bodies MetaDrive's contact
    test finds): a `ROAD_LINE_SOLID_SINGLE_WHITE` box whose centre lies inside a lane of the
    route (the ego's roads, its driving direction) more than 5 degrees off that lane's
    direction. Measured on seeds 1000..1049: the native expert and MetaDrive's shipped PPO
    expert both end out of road at such a line on every seed found, and the native expert
    finishes every other seed. One entry per blocked block: its index and where a line crosses."""
    from metadrive.constants import MetaDriveType

    net = env.current_map.road_network
    cps = list(env.agent.navigation.checkpoints)
    roads = [(a, b, net.graph.get(a, {}).get(b, [])) for a, b in zip(cps, cps[1:])]
    world = env.engine.physics_world.static_world
    # Each line body as points along its box (a box may overhang the lane its centre is
    # beside), with its direction.
    lines = []
    for body in list(world.getRigidBodies()) + list(world.getGhosts()):
        if body.getName() != MetaDriveType.LINE_SOLID_SINGLE_WHITE or body.getNumShapes() == 0:
            continue
        t = body.getTransform()
        p, heading = t.getPos(), math.radians(float(t.getHpr()[0]))
        half = float(body.getShape(0).getHalfExtentsWithMargin()[0])
        d = (math.cos(heading), math.sin(heading))
        for k in range(-4, 5):
            u = half * k / 4.0
            lines.append(((float(p[0]) + u * d[0], float(p[1]) + u * d[1]), heading))
    out = []
    for a, b, lanes in roads:
        # Per lane of the road, where along it a line crosses it.
        crossings: List[List[Tuple[float, List[float]]]] = [[] for _ in lanes]
        for i, lane in enumerate(lanes):
            for p, heading in lines:
                ls, lat = lane.local_coordinates(p)
                # A little past the lane's ends too: a line across the road where two roads
                # meet crosses some lanes of each.
                if (-BLOCK_WINDOW / 2.0 <= ls <= lane.length + BLOCK_WINDOW / 2.0
                        and abs(lat) < float(lane.width) / 2.0):
                    off = abs(wrap(heading - lane.heading_theta_at(min(max(ls, 0.0), lane.length))))
                    if min(off, math.pi - off) > DEFECT_ANGLE:
                        crossings[i].append((ls, list(p)))
        # Blocked: every lane of the carriageway there crossed within BLOCK_WINDOW of one place
        # along the road (a line across the whole carriageway, where a line across one lane
        # only can be driven round). A lane the place is not beside (MetaDrive's misplaced
        # ramp lanes start elsewhere) is not part of that carriageway.
        span = len(lanes) * max((float(l.width) for l in lanes), default=0.0)

        def beside(lane, p) -> bool:
            ls, lat = lane.local_coordinates(p)
            return -BLOCK_WINDOW <= ls <= lane.length + BLOCK_WINDOW and abs(lat) <= span

        def crossed_near(i, p) -> bool:
            ls0, _ = lanes[i].local_coordinates(p)
            return any(abs(ls - ls0) <= BLOCK_WINDOW for ls, _ in crossings[i])

        for ls0, at in crossings[0] if lanes else []:
            if all(crossed_near(i, at) for i, lane in enumerate(lanes) if beside(lane, at)):
                block = node_block(b) or node_block(a)
                entry = {"block": block[0] if block else -1, "road": [a, b], "at": at}
                # The same line where two roads meet: one entry, the later road's.
                near = [e for e in out if math.dist(e["at"], at) <= BLOCK_WINDOW]
                if near:
                    out[out.index(near[0])] = entry
                else:
                    out.append(entry)
                break
    return out


def export_scenario(env) -> Dict[str, Any]:
    """The `hdsac-scenario` document of the seed `env` was just reset to (call right after
    `env.reset(seed=S)`, before any step: the spawn and the traffic are read as they are now)."""
    from metadrive.version import VERSION as MD_VERSION

    m = env.current_map
    ego = env.agent
    unexpressed = Unexpressed()
    blocks = []
    for b in m.blocks:
        kind = BLOCK_KINDS.get(b.ID)
        if kind is None:
            unexpressed.add(f"block kind {b.ID} ({type(b).__name__})", UNKNOWN_BLOCK_AS)
            kind = UNKNOWN_BLOCK_AS
        blocks.append({"index": int(b.block_index), "kind": kind})
    owners = _lane_owners(m)
    roads = []
    for frm, tos in m.road_network.graph.items():
        for to, lanes in tos.items():
            if not lanes:
                # Seen on seed 2019: a node pair with an empty lane list (nothing to drive).
                unexpressed.add(f"road {frm}->{to} without lanes", "left out")
                continue
            roads.append({
                "from": frm,
                "to": to,
                "block": road_block(frm, to, lanes, owners, unexpressed),
                "lanes": [lane_record(lane, unexpressed) for lane in lanes],
            })
    frm, to, lane = ego.config["spawn_lane_index"]
    if float(ego.config["spawn_lateral"]) != 0.0:
        unexpressed.add(f"spawn lateral {ego.config['spawn_lateral']}", "in spawn.position only")
    doc = {
        "format": SCENARIO_FORMAT,
        "version": VERSION,
        "source": {
            "simulator": "metadrive",
            "simulator_version": MD_VERSION,
            "seed": int(env.current_seed),
            "traffic_density": float(env.config["traffic_density"]),
            "accident_prob": float(env.config["accident_prob"]),
            "lane_num": int(m.config[m.LANE_NUM]),
            "lane_width": float(m.config[m.LANE_WIDTH]),
            "blocks": len(m.blocks) - 1,
        },
        "blocks": blocks,
        "roads": roads,
        "route": list(ego.navigation.checkpoints),
        "spawn": {
            "from": frm,
            "to": to,
            "lane": int(lane),
            "longitudinal": float(ego.config["spawn_longitude"]),
            "position": _xy(ego.position),
            "heading": wrap(ego.heading_theta),
        },
        "ego": {
            "engine_force": float(ego.config["max_engine_force"]),
            "brake_force": float(ego.config["max_brake_force"]),
            "max_speed_kmh": float(ego.max_speed_km_h),
            "length": float(ego.LENGTH),
            "width": float(ego.WIDTH),
        },
        "objects": object_records(env, unexpressed),
        "traffic": traffic_records(env, with_trigger=True),
    }
    doc["unexpressed"] = unexpressed.records()
    check_finite(doc)
    return doc


def front_wheel_angle(ego) -> float:
    """The front wheels' steering angle in radians, left positive: what Bullet was given
    (`setSteeringValue` takes degrees)."""
    return math.radians(float(ego.system.getSteeringValue(0)))


def world_snapshot(env, step: int, last_action: Sequence[float]) -> Dict[str, Any]:
    """The `hdsac-world` document of now: `step` env steps after the reset, `last_action` the
    [steer, throttle] of the last `env.step` ([0, 0] right after a reset)."""
    ego = env.agent
    doc = {
        "format": WORLD_FORMAT,
        "version": VERSION,
        "step": int(step),
        "ego": {
            "position": _xy(ego.position),
            "heading": wrap(ego.heading_theta),
            "velocity": _xy(ego.velocity),
            "yaw_rate": float(ego.body.getAngularVelocity()[2]),
            "steering": front_wheel_angle(ego),
            "last_action": [float(last_action[0]), float(last_action[1])],
        },
        "traffic": traffic_records(env, with_trigger=False),
        "objects": object_records(env),
    }
    check_finite(doc)
    return doc


def rounded(doc: Any, digits: int = 6) -> Any:
    """Floats rounded to `digits` decimals (1e-6 m/rad is far inside the loader's 1 cm/1 mrad),
    for files that diff well."""
    if isinstance(doc, float):
        return round(doc, digits) + 0.0  # + 0.0: no "-0.0"
    if isinstance(doc, dict):
        return {k: rounded(v, digits) for k, v in doc.items()}
    if isinstance(doc, list):
        return [rounded(v, digits) for v in doc]
    return doc


def dumps(doc: Any, width: int = 120, _indent: int = 0, _lead: int = 0) -> str:
    """JSON with every value that fits in `width` columns on one line, the rest one item a line:
    a lane's samples, an object, a pose each stay on a line, so a diff shows what moved."""
    flat = json.dumps(doc, allow_nan=False)
    if _lead + len(flat) <= width or not isinstance(doc, (dict, list)) or not doc:
        return flat
    pad = " " * (_indent + 2)
    if isinstance(doc, dict):
        items = []
        for k, v in doc.items():
            key = json.dumps(k) + ": "
            items.append(pad + key + dumps(v, width, _indent + 2, len(pad) + len(key)))
        brackets = "{}"
    else:
        items = [pad + dumps(v, width, _indent + 2, len(pad)) for v in doc]
        brackets = "[]"
    return brackets[0] + "\n" + ",\n".join(items) + "\n" + " " * _indent + brackets[1]


def write_json(path: str, doc: Any) -> None:
    """Writes `doc` (rounded, see `dumps`) to `path` atomically: a temporary file beside it,
    flushed, then renamed over `path`, so a reader never sees half a file."""
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        with open(tmp, "w") as f:
            f.write(dumps(rounded(doc)) + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def export_run(env, seeds: Iterable[int], out_dir: str, steps: int, world_every: int,
               action: Sequence[float]) -> List[str]:
    """For each seed: reset, write DIR/scenario-<seed>.json; with `steps` > 0 drive up to
    `steps` env steps of the constant `action` and write DIR/world-<seed>-<step>.json at step 0
    (right after the reset), every step divisible by `world_every` and the step that ends the
    episode (which stops the drive). Returns the paths written."""
    os.makedirs(out_dir, exist_ok=True)
    written = []
    for seed in seeds:
        env.reset(seed=seed)
        path = os.path.join(out_dir, f"scenario-{seed}.json")
        write_json(path, export_scenario(env))
        written.append(path)
        if steps <= 0:
            continue
        path = os.path.join(out_dir, f"world-{seed}-{0:04d}.json")
        write_json(path, world_snapshot(env, 0, (0.0, 0.0)))
        written.append(path)
        for step in range(1, steps + 1):
            _, _, terminated, truncated, _ = env.step(list(action))
            if step % world_every == 0 or terminated or truncated:
                path = os.path.join(out_dir, f"world-{seed}-{step:04d}.json")
                write_json(path, world_snapshot(env, step, action))
                written.append(path)
            if terminated or truncated:
                break
    return written
