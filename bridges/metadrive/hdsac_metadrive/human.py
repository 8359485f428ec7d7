"""Who may take over: MetaDrive's shipped PPO expert with PVP's density rule (`--human
ppo-expert`) or a real human (HumanInput messages on the vehicle's `human` key). The default
simulated human, hdsac's own native one, is `native.NativeHuman` (the Rust crate's rules).

The PPO expert's decision is the native takeover model's (`sim/src/takeover.rs` through the
extension module, never a Python copy) under the PPO expert's Gaussian, without the native
human's safety rule, which needs the native world:
- density rule (PVP): take over when the expert's Gaussian density of the agent's action,
  `p = N(a0; m0, s0) * N(a1; m1, s1)`, falls below `1 - free_level`;
- `reaction_delay_steps` consecutive triggered steps before the human acts;
- once engaged the human holds control for at least `min_hold_steps` and lets go on the first
  untriggered step after that. `min_hold_steps = 1` (the default) is PVP's rule: every step is
  judged on its own.
`takeover` is true on every step the human drives, the first one included; `takeover_start`
marks that first step (the native convention, which ingest relies on).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

from .protocol import check_action


def gaussian_density(a: Sequence[float], mean: Sequence[float], std: Sequence[float]) -> float:
    """PVP's density of `a` under independent Gaussians per component (std floored at 1e-6):
    `sim::takeover::gaussian_density`, through hdsac_native."""
    from .native import load_module

    return load_module().gaussian_density(_pair(a), _pair(mean), _pair(std))


def _pair(v: Sequence[float]) -> Tuple[float, float]:
    return float(v[0]), float(v[1])


def takeover_cost(agent: Sequence[float], human: Sequence[float]) -> float:
    """PVP's takeover cost `1 - cos(agent action, human action)` (1 when either is ~zero)."""
    a = [max(-1.0, min(1.0, float(x))) for x in agent]
    h = [max(-1.0, min(1.0, float(x))) for x in human]
    dot = sum(x * y for x, y in zip(a, h))
    norm = math.hypot(*a) * math.hypot(*h)
    return 1.0 if norm < 1e-6 else 1.0 - dot / norm


@dataclass(frozen=True)
class Decision:
    takeover: bool = False
    takeover_start: bool = False


NO_TAKEOVER = Decision()


@dataclass
class TakeoverConfig:
    free_level: float = 0.95
    reaction_delay_steps: int = 0
    min_hold_steps: int = 1

    def __post_init__(self):
        if not 0.0 <= self.free_level <= 1.0:
            raise ValueError(f"free_level must be in [0, 1], got {self.free_level}")
        if self.reaction_delay_steps < 0 or self.min_hold_steps < 1:
            raise ValueError("reaction_delay_steps must be >= 0 and min_hold_steps >= 1")


class TakeoverModel:
    """The native takeover decision (`sim::takeover::TakeoverModel` through hdsac_native: the
    density rule, reaction delay, minimum hold; no safety roll-out) of one vehicle under a
    Gaussian from elsewhere; `reset()` between episodes."""

    def __init__(self, config: TakeoverConfig, module=None):
        from .native import load_module

        self.config = config
        knobs = {"takeover": {"density_rule": True, "free_level": config.free_level,
                              "reaction_delay_steps": config.reaction_delay_steps,
                              "min_hold_steps": config.min_hold_steps}}
        self._native = (module if module is not None else load_module()).TakeoverModel(
            json.dumps(knobs))

    def reset(self) -> None:
        self._native.reset()

    def triggers(self, agent, mean, std) -> bool:
        return gaussian_density(agent, mean, std) < 1.0 - self.config.free_level

    def decide(self, agent, mean, std) -> Decision:
        takeover, start = self._native.decide(_pair(agent), _pair(mean), _pair(std))
        return Decision(takeover=takeover, takeover_start=start)


def clip_action(a) -> Tuple[float, float]:
    return tuple(max(-1.0, min(1.0, float(x))) for x in a)


class ShippedExpert:
    """MetaDrive's shipped PPO expert (`metadrive.examples.expert`) as a Gaussian policy.

    `metadrive.examples.expert(vehicle, deterministic=True, need_obs=True)` gives the mean action
    and the expert's own 275-value observation; the standard deviation is the network's other
    head, evaluated here with the same shipped weights (`ppo_expert/expert_weights.npz`).
    """

    def __init__(self):
        import numpy as np
        from metadrive.examples.ppo_expert import numpy_expert

        self._np = np
        self._expert = numpy_expert.expert
        w = np.load(numpy_expert.ckpt_path)
        p = "default_policy/"
        self._layers = [
            (w[p + "fc_1/kernel"], w[p + "fc_1/bias"]),
            (w[p + "fc_2/kernel"], w[p + "fc_2/bias"]),
            (w[p + "fc_out/kernel"], w[p + "fc_out/bias"]),
        ]

    def heads(self, expert_obs):
        """(mean, log_std) of the network on a (1, 275) expert observation."""
        np = self._np
        (w1, b1), (w2, b2), (w3, b3) = self._layers
        x = np.tanh(expert_obs @ w1 + b1)
        x = np.tanh(x @ w2 + b2)
        x = (x @ w3 + b3).reshape(-1)
        return x[:2], x[2:]

    def gaussian(self, vehicle):
        """(mean, std) of the expert's action in the vehicle's current state."""
        mean, obs = self._expert(vehicle, deterministic=True, need_obs=True)
        _, log_std = self.heads(obs)
        return mean, self._np.exp(log_std)


@dataclass(frozen=True)
class Verdict:
    """What the human made of one agent action."""

    a_h: Optional[Tuple[float, float]]
    decision: Decision


class SimulatedHuman:
    """The shipped PPO expert supervising the agent with the density rule (`--human ppo-expert`).

    `a_h` (reported on every judged step) is the expert's mean action, clipped, as the native
    simulated human uses; with `sample=True` it is a draw from the expert's Gaussian (PVP's fake
    human), clipped.
    """

    def __init__(self, config: TakeoverConfig, expert=None, sample: bool = False, rng=None):
        import numpy as np

        self.model = TakeoverModel(config)
        self.expert = expert if expert is not None else ShippedExpert()
        self.sample = sample
        self.rng = rng if rng is not None else np.random.default_rng(0)

    def reset(self, env=None) -> None:
        self.model.reset()

    def judge(self, env, a_n) -> Verdict:
        """`env`: the MetaDrive env (its ego is judged) or None (a test's fake expert)."""
        mean, std = self.expert.gaussian(getattr(env, "agent", None))
        decision = self.model.decide(a_n, mean, std)
        a = self.rng.normal(mean, std) if self.sample else mean
        return Verdict(a_h=clip_action(a), decision=decision)


class HumanInputState:
    """The latest HumanInput of a real human (wheel, pedals, gamepad through hdsac's human node).

    An input older than `timeout_s` means nobody is there (device or node gone): no human.
    Engaged -> the human drives; `takeover_start` on the first engaged step.
    """

    def __init__(self, timeout_s: float = 0.5):
        self.timeout_s = timeout_s
        self._latest: Optional[Tuple[float, Tuple[float, float], bool]] = None
        self._was_engaged = False
        self.received = 0
        self.invalid = 0

    def take(self, msg, now: Optional[float] = None) -> bool:
        """Stores a decoded HumanInput (None: undecodable); returns whether it was valid."""
        if msg is None:
            self.invalid += 1
            return False
        a = check_action(msg.action)
        if a is None:
            self.invalid += 1
            return False
        self.received += 1
        self._latest = (time.monotonic() if now is None else now, a, bool(msg.engaged))
        return True

    def reset(self) -> None:
        self._was_engaged = False

    def judge(self, now: Optional[float] = None) -> Verdict:
        now = time.monotonic() if now is None else now
        if self._latest is None or now - self._latest[0] > self.timeout_s:
            self._was_engaged = False
            return Verdict(a_h=None, decision=NO_TAKEOVER)
        _, a, engaged = self._latest
        start = engaged and not self._was_engaged
        self._was_engaged = engaged
        return Verdict(a_h=a, decision=Decision(takeover=engaged, takeover_start=start))
