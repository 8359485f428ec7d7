"""hdsac's own simulated human and expert on the real MetaDrive: the Rust `Expert`,
`TakeoverModel` and safety roll-out of `sim/` (the extension module `hdsac_native`, built from
the workspace by `scripts/setup-metadrive.sh`), fed MetaDrive's ground truth each step.

At each episode start the bridge exports MetaDrive's scenario (`world.export_scenario`: roads,
lanes, route, spawn, objects, traffic; `docs/SCENARIO_FILE.md`) and the module builds a native
copy of that world; each step it places MetaDrive's world snapshot (ego state, traffic, objects)
in the copy and asks the native expert. The rules are not copied into Python.
"""

from __future__ import annotations

import json
import logging
import subprocess
from typing import Any, Dict, Optional, Sequence, Tuple

from . import world
from .human import Decision, Verdict, clip_action

log = logging.getLogger("hdsac_metadrive")


class NativeModuleError(RuntimeError):
    """The extension module is missing or was built from another hdsac."""


def load_module(hdsac_bin: Optional[str] = None):
    """`hdsac_native`, checked: its scenario format is the exporter's, and its hdsac version is
    the one of `hdsac_bin` (when given: `hdsac --version`)."""
    try:
        import hdsac_native
    except ImportError as e:
        raise NativeModuleError(
            f"the extension module hdsac_native is not installed in this Python ({e}): run "
            "scripts/setup-metadrive.sh, which builds it from the workspace"
        ) from None
    if hdsac_native.SCENARIO_FORMAT_VERSION != world.VERSION:
        raise NativeModuleError(
            f"hdsac_native reads scenario format v{hdsac_native.SCENARIO_FORMAT_VERSION}, this "
            f"bridge writes v{world.VERSION}: rebuild it (scripts/setup-metadrive.sh)"
        )
    if hdsac_bin:
        try:
            out = subprocess.run([hdsac_bin, "--version"], check=True, capture_output=True,
                                 timeout=30).stdout.decode().split()
        except (OSError, subprocess.SubprocessError) as e:
            raise NativeModuleError(f"`{hdsac_bin} --version` failed: {e}") from None
        version = out[-1] if out else ""
        if version != hdsac_native.HDSAC_VERSION:
            raise NativeModuleError(
                f"hdsac_native was built from hdsac {hdsac_native.HDSAC_VERSION}, the hdsac "
                f"binary {hdsac_bin} is {version or 'unknown'}: rebuild it "
                "(scripts/setup-metadrive.sh)"
            )
    return hdsac_native


def knobs_json(knobs: Optional[Dict[str, Any]]) -> Optional[str]:
    """The `{"expert": {...}, "takeover": {...}}` overrides as the module reads them."""
    return None if not knobs else json.dumps(knobs)


class _NativeWorld:
    """The per-episode native copy of MetaDrive's world, with what it could not express logged
    once per episode."""

    def __init__(self, module, cls_name: str, knobs: Optional[Dict[str, Any]]):
        self._module = module
        self._cls = getattr(module, cls_name)
        self._knobs = knobs_json(knobs)
        self._native = None
        self.unexpressed: Dict[str, int] = {}

    def start(self, env) -> None:
        scenario = world.export_scenario(env)
        self._native = self._cls(json.dumps(scenario), self._knobs)
        for what, n in self._native.unexpressed:
            self.unexpressed[what] = self.unexpressed.get(what, 0) + int(n)
            log.info("scenario %s: %d x %s not expressed exactly", scenario["source"].get("seed"),
                     n, what)

    def clear(self) -> None:
        self._native = None

    def place(self, env, step: int):
        if self._native is None:
            self.start(env)
        # The action MetaDrive executed last (clipped, as its vehicle applied it).
        last = env.agent.current_action
        self._native.place(json.dumps(world.world_snapshot(env, step, last)))
        return self._native


class NativeHuman:
    """The native simulated human (expert Gaussian, PVP density rule, safety roll-out against
    MetaDrive's objects and traffic, the native knobs) judging the agent on MetaDrive.

    `reset(env)` after each `env.reset`, `judge(env, a_n)` before each `env.step`.
    """

    def __init__(self, knobs: Optional[Dict[str, Any]] = None, module=None, sample: bool = False,
                 rng=None):
        self._world = _NativeWorld(module if module is not None else load_module(), "NativeHuman",
                                   knobs)
        self._step = 0
        self.sample = sample
        self.rng = rng
        #: Steps the native copy could not judge (a snapshot it refused).
        self.errors = 0
        self._logged_this_episode = False

    @property
    def unexpressed(self) -> Dict[str, int]:
        return self._world.unexpressed

    def reset(self, env) -> None:
        self._step = 0
        self._logged_this_episode = False
        try:
            self._world.start(env)
        except ValueError as e:
            # Judged steps retry the export and count as unjudged while it fails.
            self._world.clear()
            self._logged_this_episode = True
            log.warning("the native human has no copy of this scenario: %s", e)

    def judge(self, env, a_n: Sequence[float]) -> Verdict:
        step = self._step
        self._step += 1
        try:
            native = self._world.place(env, step)
            d = native.judge((float(a_n[0]), float(a_n[1])))
        except ValueError as e:
            # A world the native copy cannot take (never seen in 50K steps once lagging
            # traffic lanes were handled): this step goes unjudged, the policy drives, and it
            # is counted and logged (once per episode) instead of stopping the vehicle.
            self.errors += 1
            if not self._logged_this_episode:
                self._logged_this_episode = True
                log.warning("the native human could not judge step %d: %s", step, e)
            return Verdict(a_h=None, decision=Decision())
        a_h = tuple(d["a_h"])
        if self.sample:
            # PVP's fake human: a draw from the expert's Gaussian instead of its mean.
            a_h = clip_action(self.rng.normal(d["mean"], d["std"]))
        return Verdict(a_h=a_h,
                       decision=Decision(takeover=bool(d["takeover"]),
                                         takeover_start=bool(d["takeover_start"])))


class NativeExpert:
    """The native expert driving MetaDrive itself (`expert_eval --expert native`): its
    Gaussian's mean (or a draw) each step."""

    def __init__(self, knobs: Optional[Dict[str, Any]] = None, module=None):
        self._world = _NativeWorld(module if module is not None else load_module(), "NativeExpert",
                                   knobs)
        self._step = 0

    @property
    def unexpressed(self) -> Dict[str, int]:
        return self._world.unexpressed

    def reset(self, env) -> None:
        self._world.start(env)
        self._step = 0

    def gaussian(self, env) -> Tuple[Tuple[float, float], Tuple[float, float]]:
        native = self._world.place(env, self._step)
        self._step += 1
        return native.act()
