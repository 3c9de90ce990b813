"""The oscillation watch on the simulated rig (issue 28): a limit cycle latches OSCILLATION
naming its leg; holding on every ``bench robustness`` row latches nothing.

Lockstep loop, coupled platform. The limit cycle is the issue's measured case: valve bandwidth
16 Hz with 3 ticks of delay, a 10 mm step down: 9.5 Hz, ±2 mm, valve σ 8 V, with the law's
margin back-off off (``margin_amplitude_v: 0``, the gains held as configured); the shipped
law backs its feedback off on that rig and latches nothing.
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import pytest

from controller.bench import closed_loop as cl
from controller.bench.robustness import GRID_CELLS, grid_cell, grid_checks, sine, variants
from controller.config.backend import make_backend
from controller.config.load import load
from controller.ipc.protocol import Command, FaultCode, LoopState, SetpointMode
from controller.loop.clock import SimClock
from controller.loop.cycle import Loop
from controller.rig.motions import make_motion

SOAK = os.environ.get("STEWARTD_SOAK") == "1"

CONFIG = load(Path(__file__).resolve().parents[2] / "config" / "sim-upright.yaml")  # as tuned
DOCKING = load(Path(__file__).resolve().parents[2] / "config" / "sim.yaml")  # the default rig


def slow_valve(config=CONFIG):
    p = config.hal.params
    params = replace(p, delay_ticks=3, cylinder=replace(p.cylinder, valve_bandwidth_hz=16.0))
    return replace(config, hal=replace(config.hal, params=params))


def engaged(config, backend=None) -> Loop:
    loop = Loop(config, backend or make_backend(config), SimClock(), telemetry_rows=1024)
    loop.request(Command.ENGAGE)
    assert loop.run_until(lambda: loop.state == LoopState.ENGAGED, 20.0)
    return loop


def step_down(config) -> tuple[Loop, float]:
    loop = engaged(config)
    loop.run_for(0.5)
    start = loop.t_s
    loop.set_setpoint(SetpointMode.LEGS, [-0.01] * 6)
    loop.run_until(lambda: loop.fault != FaultCode.NONE, 3.0)
    return loop, start


def test_the_slow_valve_limit_cycle_latches_oscillation_within_a_second():
    loop, start = step_down(cl.with_gains(slow_valve(), "fuzzy_mrac", margin_amplitude_v=0.0))
    try:
        assert loop.fault == FaultCode.OSCILLATION, loop.supervisor.describe()
        assert 1 <= loop.supervisor.channel <= 6
        assert loop.t_s - start <= 1.0
    finally:
        loop.close()


def test_the_shipped_law_backs_off_on_the_slow_valve_and_latches_nothing():
    loop, _ = step_down(slow_valve())
    try:
        assert loop.fault == FaultCode.NONE, loop.supervisor.describe()
        g = CONFIG.controller.fuzzy_mrac
        assert all(g.margin_min_ratio <= s < 0.8 for s in loop.channels.feedback_scale)
    finally:
        loop.close()


def _hold(row: str, seconds: float, rig=CONFIG) -> None:
    config, setup, _ = variants(rig)[row]
    trace = cl.run(config, sine(0.0), seconds, schedule=setup)
    assert not trace.fault, f"{row}: {trace.fault}"


@pytest.mark.parametrize("row", list(variants(CONFIG)))
def test_holding_on_a_robustness_row_latches_nothing_short(row: str) -> None:
    _hold(row, 3.0)


@pytest.mark.slow
@pytest.mark.skipif(not SOAK, reason="a minute a row: STEWARTD_SOAK=1 (short form above)")
@pytest.mark.parametrize("row", list(variants(CONFIG)))
def test_holding_a_minute_on_a_robustness_row_latches_nothing(row: str) -> None:
    _hold(row, 60.0)


@pytest.mark.parametrize("row", list(variants(DOCKING)))
def test_holding_on_a_robustness_row_of_the_docking_rig_latches_nothing_short(row: str) -> None:
    """At 5e-4 V/N and the feedback ×1/0.6 valve gain ×1.5 latched OSCILLATION here."""
    _hold(row, 3.0, DOCKING)


@pytest.mark.slow
@pytest.mark.skipif(not SOAK, reason="a minute a row: STEWARTD_SOAK=1 (short form above)")
@pytest.mark.parametrize("row", list(variants(DOCKING)))
def test_holding_a_minute_on_a_robustness_row_of_the_docking_rig_latches_nothing(row: str) -> None:
    _hold(row, 60.0, DOCKING)


def _grid(cells, config=CONFIG) -> None:
    failed = [c.line() for c in grid_checks(cl.with_gains(config, "fuzzy_mrac"), cells) if not c.ok]
    assert failed == []


def test_the_grids_slowest_cell_steps_sine_and_demo_latch_nothing() -> None:
    _grid(((16.0, 3),))


@pytest.mark.slow
@pytest.mark.skipif(not SOAK, reason="12 cells of 21.5 s: STEWARTD_SOAK=1 (short form above)")
def test_no_cell_of_the_valve_and_delay_grid_latches() -> None:
    _grid(GRID_CELLS)


def test_on_the_docking_rig_the_slowest_cell_plays_the_demo_without_latching() -> None:
    """The pressure feedback's own loop (force → valve → flow → force) with the 16 Hz valve
    and 3 ticks: at 5e-4 V/N and the feedback ×1/0.6 it latched LEG_FORCE 3.0 s into the demo."""
    cell = grid_cell(cl.with_gains(DOCKING, "fuzzy_mrac"), 16.0, 3)
    demo = make_motion("demo", DOCKING)
    trace = cl.run(cell, demo, demo.duration_s)
    assert not trace.fault, trace.fault


@pytest.mark.slow
@pytest.mark.skipif(not SOAK, reason="12 cells of 21.5 s: STEWARTD_SOAK=1 (short form above)")
def test_no_cell_of_the_valve_and_delay_grid_latches_on_the_docking_rig() -> None:
    _grid(GRID_CELLS, DOCKING)
