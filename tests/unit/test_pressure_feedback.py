"""Dynamic pressure feedback (controller/law/pressure_feedback.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from controller.config.load import ConfigError, load_text
from controller.law.pressure_feedback import PressureFeedback

A1, A2 = 1.96e-3, 1.0e-3


def pressures(cap: float, rod: float) -> list[float]:
    return [cap] * 6 + [rod] * 6


def test_a_change_of_leg_force_opens_the_valve_against_it_at_once():
    feedback = PressureFeedback(A1, A2, 5e-4, 1.0, 1e-3)
    u = [0.0] * 6
    feedback.apply(pressures(2.4e6, 4.6e6), u)
    assert u == [0.0] * 6  # the first tick is the baseline
    u = [1.0] * 6
    feedback.apply(pressures(2.4e6 + 1e6, 4.6e6), u)  # +1.96 kN
    assert 1.0 - u[0] == pytest.approx(5e-4 * A1 * 1e6, rel=0.01)  # 0.98 V


def test_a_held_load_fades_out_of_the_feedback():
    feedback = PressureFeedback(A1, A2, 5e-4, 1.0, 1e-3)
    feedback.apply(pressures(2.4e6, 4.6e6), [0.0] * 6)
    u = [0.0] * 6
    for _ in range(3000):  # 3 s at 1 Hz: e^-19
        u = [0.0] * 6
        feedback.apply(pressures(3.4e6, 4.6e6), u)
    assert abs(u[0]) < 1e-6


def test_pressure_feedback_without_transducers_is_a_config_error():
    text = Path("config/sim-upright.yaml").read_text() + "\npressure:\n  feedback_v_per_n: 0.0005\n"
    with pytest.raises(ConfigError, match="pressure feedback needs transducers"):
        load_text(text)


def test_the_feedback_gain_falls_with_the_oil_stiffness_towards_the_retracted_end():
    """k(y)/k(0) at y = −120 mm of ±140 mm with 30 cm³ dead volumes: 3.2."""
    scheduled = PressureFeedback(A1, A2, 5e-4, 1.0, 1e-3, 0.14, 3.0e-5)
    scheduled.apply(pressures(2.4e6, 4.6e6), [0.0] * 6, [0.0, -0.12, 0.0, 0.0, 0.0, 0.0])
    u = [0.0] * 6
    scheduled.apply(pressures(3.4e6, 4.6e6), u, [0.0, -0.12, 0.0, 0.0, 0.0, 0.0])
    assert u[1] / u[0] == pytest.approx(1 / 3.187, rel=1e-3)
