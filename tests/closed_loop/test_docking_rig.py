"""The docking rig (config/sim.yaml, the default: docking geometry, nonlinear cylinders, dynamic
pressure feedback): the default law holds and tracks the paper's heave sine (short forms)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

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
