"""The companion's commissioning part (controller/companion/commissioning.py) without a
daemon: what it refuses before anything moves."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from controller.commission.excite import commission_config
from controller.companion.commissioning import Commissioning
from controller.config.load import load
from controller.ipc.protocol import COL_Y, N_COLUMNS
from tests.conftest import SIM_YAML

CONFIG = load(SIM_YAML)


def part(y_m: list[float] | None) -> Commissioning:
    row = None
    if y_m is not None:
        row = np.zeros(N_COLUMNS)
        row[COL_Y : COL_Y + 6] = y_m
    shared = SimpleNamespace(commission=None, name="unused")
    view = SimpleNamespace(last_row=row, state=1)
    return Commissioning(CONFIG, shared, view, None, None, None)


def test_a_leg_beyond_the_commissioning_limit_refuses_the_start_naming_it():
    limits = commission_config(CONFIG)
    beyond = limits.stroke.hard_limit_m - 0.001
    why = part([0.0, 0.0, -beyond, 0.0, 0.0, 0.0])._outside(limits)
    assert why is not None and why.startswith("commission start: leg 3 is at")
    assert "commission.stroke_window_m" in why


def test_legs_at_the_rigs_own_park_position_may_start():
    limits = commission_config(CONFIG)
    assert part([CONFIG.stroke.park_m - 0.0005] * 6)._outside(limits) is None
    assert part(None)._outside(limits) is None  # no telemetry yet: the loop judges


def test_a_confirm_when_nothing_runs_is_not_taken_and_status_says_none():
    c = part(None)
    assert c.confirm(1, 0.02) is False
    assert c.status() is None and not c.active
