"""The docking rig (config/sim.yaml, the default: docking geometry, nonlinear cylinders, dynamic
pressure feedback): the default law holds and tracks the paper's heave sine (short forms)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controller.bench import closed_loop as harness
from controller.config.backend import make_backend
from controller.config.load import load
from controller.ipc.protocol import Command, FaultCode, LoopState
from controller.loop.clock import SimClock
from controller.loop.cycle import Loop
from controller.rig.motions import make_motion

CONFIG = load(Path(__file__).resolve().parents[2] / "config" / "sim.yaml")


def test_engaged_and_holding_the_closed_chambers_do_not_ring():
    loop = Loop(CONFIG, make_backend(CONFIG), SimClock(), telemetry_rows=1024)
    try:
        loop.request(Command.ENGAGE)
        assert loop.run_until(lambda: loop.state == LoopState.ENGAGED, 20.0)
        worst = 0.0
        for _ in range(200):
            loop.run_for(0.01)
            worst = max(worst, *map(abs, loop.supervisor.leg_force_n))
        assert loop.fault == FaultCode.NONE
        assert worst < 5000.0  # static 2.4 kN a leg
    finally:
        loop.close()


def test_without_pressure_feedback_the_same_gains_ring_into_the_leg_force_limit():
    config = replace(CONFIG, pressure=replace(CONFIG.pressure, feedback_v_per_n=0.0))
    loop = Loop(config, make_backend(config), SimClock(), telemetry_rows=1024)
    try:
        loop.request(Command.ENGAGE)
        assert loop.run_until(lambda: loop.fault != FaultCode.NONE, 5.0)
        assert loop.fault in (FaultCode.LEG_FORCE, FaultCode.OSCILLATION)
    finally:
        loop.close()


def test_six_legs_follow_the_50mm_sine_within_half_a_millimetre():
    motion = make_motion("sine_50mm_0.25hz", CONFIG)
    trace = harness.run(CONFIG, harness.motion_reference(motion), 4.0)
    assert float(np.max(np.abs(trace.y_m - trace.r_m))) < 0.5e-3


def _to_park(speed_m_s: float) -> harness.Reference:
    park = CONFIG.stroke.park_m

    def ref(t_s: float, out: list[float]) -> None:
        for n in range(6):
            out[n] = max(park, -speed_m_s * t_s)

    return ref


def test_the_legs_ramp_down_to_park_and_hold_there_without_a_limit_cycle():
    """Near the retracted end the cap chamber is a fifth of its mid-stroke volume and the oil
    three times as stiff: the pressure feedback's gain, scheduled by k(0)/k(y), keeps its own
    loop (valve lag, ~40 Hz) stable there (one gain everywhere latched OSCILLATION)."""
    seconds = -CONFIG.stroke.park_m / 0.05 + 0.6
    trace = harness.run(CONFIG, _to_park(0.05), seconds)
    assert not trace.fault
    holding = trace.t_s > seconds - 0.4
    assert float(np.max(np.std(trace.u_v[holding], axis=0))) < 0.3  # V: no ringing


def test_one_feedback_gain_everywhere_rings_on_the_parking_ramp():
    """The same ramp and hold as above with the mid-stroke gain everywhere: it rings at park
    (0.72 V RMS at 2.75e-4 V/N; at 0.02 m/s it latches LEG_FORCE 5.7 s down the ramp)."""
    config = replace(CONFIG, pressure=replace(CONFIG.pressure, feedback_dead_volume_m3=0.0))
    seconds = -CONFIG.stroke.park_m / 0.05 + 0.6
    trace = harness.run(config, _to_park(0.05), seconds)
    holding = trace.t_s > seconds - 0.4
    ripple = float(np.max(np.std(trace.u_v[holding], axis=0)))
    assert trace.fault.startswith(("OSCILLATION", "LEG_FORCE")) or ripple > 0.3


@pytest.mark.xfail(
    strict=True,
    reason="open bug: with the valves null the docking rig sinks (~0.65 mm/s from mid-stroke, "
    "on its bottom stops ~215 s after start) and a leg resting on its end stop reads 0 V "
    "(config/sim.yaml maps 0-10 V over exactly the 280 mm hard stroke), below "
    "safety.sensor_valid_v's 0.05 V: SENSOR_RANGE latches with its cause present, and ack "
    "and engage are refused for as long as the rig rests (a wider sensor mapping latches "
    "HARD_LIMIT instead)",
)
def test_a_rig_resting_on_its_bottom_stops_can_be_engaged():
    params = replace(CONFIG.hal.params, initial_stroke_m=(-0.135,) * 6)
    config = replace(CONFIG, hal=replace(CONFIG.hal, params=params))
    loop = Loop(config, make_backend(config), SimClock(), telemetry_rows=1024)
    try:
        loop.run_for(20.0)  # READY, valves null: the legs sink onto their stops
        if loop.state == LoopState.FAULT:
            loop.request(Command.ACK)
            loop.run_for(0.1)
        loop.request(Command.ENGAGE)
        assert loop.run_until(lambda: loop.state == LoopState.ENGAGED, 60.0), (
            loop.supervisor.describe()
        )
    finally:
        loop.close()
