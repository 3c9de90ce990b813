"""The tracking fault judges each law against the reference it tracks (issue 28 §4).

``pid`` follows r, not the reference model: its y_m lags r by ~10 mm on the nominal sine, so
a check of |y_m − y| faulted healthy PID runs. Lockstep loop on the coupled simulated rig, the
tracking limit tightened to 5 mm (the PID's |y − y_m| on this sine is 9 mm, its |y − r| 2 mm)
so the test tells the two references apart.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from controller.config.backend import make_backend
from controller.config.load import load
from controller.ipc.protocol import Command, FaultCode, LoopState
from controller.loop.clock import SimClock
from controller.loop.cycle import Loop
from controller.rig.motions import MOTION_NAMES
from hal.sim.faults import FaultSpec

# the upright linear rig (config/sim-upright.yaml): r − y, not a leg force, is what these judge
CONFIG = load(Path(__file__).resolve().parents[2] / "config" / "sim-upright.yaml")
LIMIT_M = 0.005


def pid_rig(*faults: FaultSpec):
    config = replace(CONFIG, controller=replace(CONFIG.controller, law="pid"),
                     safety=replace(CONFIG.safety, tracking_error_max_m=LIMIT_M))  # fmt: skip
    params = replace(config.hal.params, faults=faults)
    return replace(config, hal=replace(config.hal, params=params))


def play(config, motion: str, seconds: float) -> Loop:
    loop = Loop(config, make_backend(config), SimClock(), telemetry_rows=1024)
    loop.request(Command.ENGAGE)
    assert loop.run_until(lambda: loop.state == LoopState.ENGAGED, 20.0)
    loop.request(Command.PLAY, MOTION_NAMES.index(motion))
    loop.run_until(lambda: loop.fault != FaultCode.NONE, seconds)
    return loop


def test_a_healthy_pid_on_the_nominal_sine_does_not_fault():
    loop = play(pid_rig(), "sine_50mm_0.25hz", 12.0)
    try:
        assert loop.fault == FaultCode.NONE, loop.supervisor.describe()
    finally:
        loop.close()


def test_a_pid_leg_that_cannot_follow_r_still_faults_on_that_leg():
    loop = play(pid_rig(FaultSpec("leg_jam", 3, 4.0, None, None)), "sine_50mm_0.25hz", 12.0)
    try:
        assert (loop.fault, loop.supervisor.channel) == (FaultCode.TRACKING_ERROR, 3)
    finally:
        loop.close()
