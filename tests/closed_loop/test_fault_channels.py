"""A fault on one leg is reported on that leg, for every leg and every kind of leg fault.

Lockstep loop on the coupled simulated platform, playing the demo motion; the fault is a
``hal.sim.faults`` entry of the rig file, as a user would write it. On the coupled platform a
jammed or runaway leg drags its neighbours, so the leg over the limit first is not always the
faulty one unless the check reports the first leg over its limit (``check_tracking``).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from controller.config.backend import make_backend
from controller.config.load import load
from controller.ipc.protocol import Command, EventCode, FaultCode, LoopState
from controller.loop.clock import SimClock
from controller.loop.cycle import Loop
from controller.rig.motions import MOTION_NAMES
from hal.sim.faults import FaultSpec

CONFIG = load(Path(__file__).resolve().parents[2] / "config" / "sim.yaml")
DEMO = MOTION_NAMES.index("demo")

# kind → (value, fault codes it may latch)
KINDS = {
    # a jammed leg the law pushes on: its force (the transducers), or r − y without them
    "leg_jam": (None, {FaultCode.TRACKING_ERROR, FaultCode.LEG_FORCE}),
    "sensor_break": (None, {FaultCode.SENSOR_RANGE}),
    "sensor_stuck": (None, {FaultCode.TRACKING_ERROR}),
    "valve_stuck": (4.0, {FaultCode.TRACKING_ERROR, FaultCode.HARD_LIMIT}),
}


def first_fault(kind: str, channel: int, at_s: float) -> tuple[int, int]:
    """(FaultCode, leg) of the first fault latched with ``kind`` on ``channel`` from ``at_s``."""
    value, _ = KINDS[kind]
    spec = FaultSpec(kind, channel, at_s, None, value)  # type: ignore[arg-type]
    params = replace(CONFIG.hal.params, faults=(spec,))
    config = replace(CONFIG, hal=replace(CONFIG.hal, params=params))
    loop = Loop(config, make_backend(config), SimClock(), telemetry_rows=1024)
    try:
        loop.request(Command.ENGAGE)
        assert loop.run_until(lambda: loop.state == LoopState.ENGAGED, 20.0)
        loop.request(Command.PLAY, DEMO)
        assert loop.run_until(lambda: loop.fault != FaultCode.NONE, 20.0), "nothing latched"
        faults = [(a, b) for _, code, a, b, _ in loop.events() if code == EventCode.FAULT]
        return faults[0]
    finally:
        loop.close()


@pytest.mark.parametrize("channel", range(1, 7))
@pytest.mark.parametrize("kind", sorted(KINDS))
def test_the_reported_leg_is_the_faulty_one(kind: str, channel: int) -> None:
    """The fault 1.5 s into the demo (ENGAGED at 3 ms): the legs are well under way."""
    code, leg = first_fault(kind, channel, at_s=1.5)
    assert leg == channel, f"{kind} on leg {channel} reported on leg {leg} ({FaultCode(code).name})"
    assert code in KINDS[kind][1], FaultCode(code).name


@pytest.mark.parametrize("channel", [2, 5])  # issue 12's probe: leg 2 was reported as leg 5
def test_a_leg_jammed_later_in_the_motion_is_reported_on_its_leg(channel: int) -> None:
    code, leg = first_fault("leg_jam", channel, at_s=8.0)
    assert leg == channel and code in KINDS["leg_jam"][1], FaultCode(code).name
