"""The simulated human's density rule and takeover state, the real human's input state."""

import math

import numpy as np
import pytest

from hdsac_metadrive.human import (
    HumanInputState,
    SimulatedHuman,
    TakeoverConfig,
    TakeoverModel,
    gaussian_density,
    takeover_cost,
)

MEAN, STD = [0.0, 0.5], [0.2, 0.2]
GOOD, BAD = [0.0, 0.5], [0.9, -1.0]


def test_density_matches_closed_form():
    # N(0;0,0.2) = 1/(0.2*sqrt(2pi)) = 1.99471; N(0.7;0.5,0.2) = 1.99471*exp(-0.5) = 1.20985
    p = gaussian_density([0.0, 0.7], MEAN, STD)
    assert p == pytest.approx(1.9947114 * 1.2098536, abs=1e-5)
    # a zero std is floored, not a division by zero
    assert gaussian_density([0.0, 0.0], [0.0, 0.0], [0.0, 0.0]) > 0


def test_density_rule_triggers_only_far_from_the_expert():
    m = TakeoverModel(TakeoverConfig())
    assert not m.triggers(GOOD, MEAN, STD)
    assert m.triggers(BAD, MEAN, STD)
    # free_level 1.0: only a zero density triggers; 0.0: any density below 1
    assert not TakeoverModel(TakeoverConfig(free_level=1.0)).triggers([0.5, 0.9], MEAN, STD)
    wide = [3.0, 3.0]  # density ~0.018 everywhere near the mean
    assert TakeoverModel(TakeoverConfig(free_level=0.0)).triggers(GOOD, MEAN, wide)


def test_pvp_default_judges_every_step_alone():
    m = TakeoverModel(TakeoverConfig())
    d = m.decide(BAD, MEAN, STD)
    assert d.takeover and d.takeover_start
    d = m.decide(BAD, MEAN, STD)
    assert d.takeover and not d.takeover_start
    assert not m.decide(GOOD, MEAN, STD).takeover
    assert m.decide(BAD, MEAN, STD).takeover_start


def test_reaction_delay_and_minimum_hold():
    # the same sequence as sim/src/takeover.rs's test
    m = TakeoverModel(TakeoverConfig(reaction_delay_steps=2, min_hold_steps=3))
    assert not m.decide(BAD, MEAN, STD).takeover
    assert not m.decide(BAD, MEAN, STD).takeover
    d = m.decide(BAD, MEAN, STD)
    assert d.takeover and d.takeover_start
    d = m.decide(GOOD, MEAN, STD)
    assert d.takeover and not d.takeover_start
    assert m.decide(GOOD, MEAN, STD).takeover
    assert not m.decide(GOOD, MEAN, STD).takeover
    assert not m.decide(BAD, MEAN, STD).takeover
    m.reset()
    assert not m.decide(BAD, MEAN, STD).takeover


def test_bad_takeover_settings_are_refused():
    for kw in [dict(free_level=1.5), dict(free_level=-0.1), dict(min_hold_steps=0),
               dict(reaction_delay_steps=-1)]:
        with pytest.raises(ValueError):
            TakeoverConfig(**kw)


def test_takeover_cost_is_one_minus_cosine():
    assert takeover_cost([1.0, 0.0], [1.0, 0.0]) == pytest.approx(0.0)
    assert takeover_cost([1.0, 0.0], [0.0, 1.0]) == pytest.approx(1.0)
    assert takeover_cost([1.0, 0.0], [-1.0, 0.0]) == pytest.approx(2.0)
    assert takeover_cost([0.0, 0.0], [1.0, 0.0]) == 1.0
    # actions are clipped first, as PVP does
    assert takeover_cost([3.0, 3.0], [1.0, 1.0]) == pytest.approx(0.0)


class FakeExpert:
    def __init__(self, mean, std):
        self.mean, self.std = np.array(mean), np.array(std)

    def gaussian(self, _vehicle):
        return self.mean, self.std


def test_simulated_human_reports_the_clipped_mean_or_a_clipped_draw():
    h = SimulatedHuman(TakeoverConfig(), expert=FakeExpert([1.4, 0.5], [0.2, 0.2]))
    v = h.judge(None, GOOD)
    assert v.a_h == (1.0, 0.5) and v.decision.takeover  # density of GOOD under this mean is 0
    h = SimulatedHuman(TakeoverConfig(), expert=FakeExpert(MEAN, STD), sample=True,
                       rng=np.random.default_rng(1))
    draws = [h.judge(None, GOOD).a_h for _ in range(200)]
    assert all(-1.0 <= x <= 1.0 for a in draws for x in a)
    assert np.mean([a[1] for a in draws]) == pytest.approx(0.5, abs=0.05)


class Input:
    def __init__(self, action, engaged):
        self.action, self.engaged = action, engaged


def test_real_human_input_engages_and_times_out():
    s = HumanInputState(timeout_s=0.5)
    v = s.judge(now=0.0)
    assert v.a_h is None and not v.decision.takeover  # nobody there
    assert s.take(Input([0.1, 0.2], False), now=1.0)
    v = s.judge(now=1.1)
    assert v.a_h == pytest.approx((0.1, 0.2)) and not v.decision.takeover
    s.take(Input([0.3, -0.5], True), now=1.2)
    v = s.judge(now=1.25)
    assert v.decision.takeover and v.decision.takeover_start and v.a_h == pytest.approx((0.3, -0.5))
    v = s.judge(now=1.3)
    assert v.decision.takeover and not v.decision.takeover_start
    v = s.judge(now=2.0)  # input 0.8 s old: the human (device) is gone
    assert v.a_h is None and not v.decision.takeover
    s.take(Input([0.0, 0.0], True), now=2.1)
    assert s.judge(now=2.1).decision.takeover_start
    # refused inputs are counted and do not replace the last good one
    assert not s.take(Input([math.nan, 0.0], True), now=2.2)
    assert not s.take(Input([0.0, 2.0], True), now=2.2)
    assert not s.take(None, now=2.2)
    assert (s.invalid, s.received) == (3, 3)
