"""The rig file's ``commission:`` section: validated like every section, and never looser
than the rig's own limits."""

from __future__ import annotations

import pytest

from controller.commission.excite import GUARD_M, PARKED_M, commission_config
from controller.config.load import derive, load
from controller.config.records import ConfigError
from tests.conftest import SIM_YAML

CONFIG = load(SIM_YAML)


def _refused(changes: dict) -> str:
    with pytest.raises(ConfigError) as caught:
        derive(CONFIG, {"commission": changes})
    return "\n".join(caught.value.lines)


def test_a_valve_limit_above_the_rigs_is_refused_naming_both():
    with pytest.raises(ConfigError) as caught:
        derive(CONFIG, {"valves": {"limit_v": [5.0] * 6}})
    text = "\n".join(caught.value.lines)
    assert "commission.valve_limit_v: got 8" in text and "valves.limit_v (5 V)" in text


def test_a_stroke_window_beyond_the_soft_limit_is_refused():
    text = _refused({"stroke_window_m": 0.135})
    assert "commission.stroke_window_m: got 0.135" in text and "soft_limit_m (0.13 m)" in text


def test_confirmation_strokes_outside_the_window_are_refused():
    text = _refused({"confirm_positions_m": [-0.05, 0.08], "stroke_window_m": 0.06})
    assert "commission.confirm_positions_m" in text and "±stroke_window_m (0.06 m)" in text


def test_an_unknown_key_is_refused_with_the_allowed_ones():
    text = _refused({"valve_limt_v": 5.0})
    assert "commission.valve_limt_v" in text


def test_commissioning_reduces_the_valve_limit_stroke_and_speed_the_supervisor_enforces():
    c = commission_config(CONFIG)
    assert c.valves.limit_v == (CONFIG.commission.valve_limit_v,) * 6
    assert c.stroke.soft_limit_m == CONFIG.commission.stroke_window_m
    guard = CONFIG.commission.stroke_window_m + GUARD_M
    assert c.stroke.hard_limit_m == pytest.approx(max(guard, abs(CONFIG.stroke.park_m) + PARKED_M))
    assert abs(c.stroke.park_m) <= c.stroke.soft_limit_m
    assert c.motion.extend_speed_max_m_s == CONFIG.commission.speed_max_m_s


def test_a_leg_resting_at_the_rigs_own_park_position_is_inside_the_commissioning_limits():
    """Every shipped rig parks at -120 mm, the end of the window's guard: the commissioning
    loop latched HARD_LIMIT at its start on a parked rig, for good (the cause stays)."""
    c = commission_config(CONFIG)
    parked = abs(CONFIG.stroke.park_m) + 0.002  # a parked leg sinks a little
    assert parked < c.stroke.hard_limit_m <= CONFIG.stroke.hard_limit_m
