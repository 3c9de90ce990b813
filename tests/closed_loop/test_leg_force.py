"""Chamber pressure transducers (``pressure.transducers``): the supervisor's leg force check."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from controller.config.backend import make_backend
from controller.config.load import load
from controller.ipc.protocol import Command, FaultCode, LoopState
from controller.loop.clock import SimClock
from controller.loop.cycle import Loop
from controller.loop.safety import Supervisor
from hal.base import Status

from simrig import sim_backend

ROOT = Path(__file__).resolve().parents[2]
CONFIG = load(ROOT / "config" / "sim-upright.yaml")  # no transducers


def with_transducers(config, fidelity: str = "linear"):
    params = replace(config.hal.params, fidelity=fidelity)
    return replace(config, pressure=replace(config.pressure, transducers=True),
                   hal=replace(config.hal, params=params))  # fmt: skip


def test_a_rig_without_transducers_reports_no_pressures():
    sim = sim_backend(CONFIG)
    assert sim.read_pressures(np.zeros(12)) == Status.READ_FAILED


def test_the_nonlinear_rig_reports_chambers_that_carry_the_platform():
    config = with_transducers(CONFIG, "nonlinear")
    sim = make_backend(config)
    sim.open()
    out = np.zeros(12)
    assert sim.read_pressures(out) == Status.OK
    force = config.pressure.cap_area_m2 * out[:6] - config.pressure.rod_area_m2 * out[6:]
    assert np.allclose(force, sim.platform.holding_force_n, rtol=1e-9)


def test_a_leg_pushed_beyond_its_rating_latches_leg_force_naming_it():
    """On the linear rig (the law is tuned for it), whose one pressure is the load
    pressure P_L: rated at 1.5 kN, a 3 kN push on leg 3 latches within the tick it shows."""
    config = with_transducers(CONFIG)
    config = replace(config, safety=replace(config.safety, leg_force_max_n=1500.0))
    loop = Loop(config, make_backend(config), SimClock(), telemetry_rows=1024)
    try:
        loop.request(Command.ENGAGE)
        assert loop.run_until(lambda: loop.state == LoopState.ENGAGED, 20.0)
        loop.run_for(0.5)
        assert loop.fault == FaultCode.NONE
        loop.backend.faults.external_force(3, 3000.0)
        assert loop.run_until(lambda: loop.fault != FaultCode.NONE, 2.0)
        assert loop.fault == FaultCode.LEG_FORCE
        assert loop.supervisor.channel == 3
        assert loop.supervisor.value > config.safety.leg_force_max_n
    finally:
        loop.close()


def test_closed_chambers_see_a_push_at_null_as_pressure():
    """The nonlinear rig, valves at null: 15 kN on leg 2 shows in its chambers at once."""
    config = with_transducers(CONFIG, "nonlinear")
    sim = make_backend(config)
    sim.open()
    sim.enable()
    sup = Supervisor(config)
    out = np.zeros(12)
    sim.faults.external_force(2, 15_000.0)
    for _ in range(50):
        sim.write(np.zeros(6))
        assert sim.read_pressures(out) == Status.OK
        if sup.check_leg_force(Status.OK, out.tolist()):
            break
    assert (sup.fault, sup.channel) == (FaultCode.LEG_FORCE, 2)
