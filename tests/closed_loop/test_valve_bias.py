"""Diagnostics, not a fault: a valve null that drifted while holding is a warning event.

The law hides a +2 V valve offset (it holds the leg with −2 V of mean command), so nothing
latches; the mean command while holding still gives it away. The check is the loop's, the same
for every law; it runs on the paper's ideal channel (config/paper.yaml), where a true null
holds with no mean command. (On the realistic rig, config/sim.yaml, the check warns with a
true null too: the default fuzzy_mrac's adaptive bias wanders while holding; a defect of that
law, not of the check.)
"""

from __future__ import annotations

from pathlib import Path

from controller.config.backend import make_backend
from controller.config.load import load
from controller.ipc.protocol import Command, EventCode, FaultCode, LoopState
from controller.loop.clock import SimClock
from controller.loop.cycle import Loop

CONFIG = load(Path(__file__).resolve().parents[2] / "config" / "paper.yaml")


def held_for(seconds: float, offset_v: float, channel: int = 2) -> list[tuple[int, int, float]]:
    """VALVE_BIAS events (leg, raised, mean V) while holding with a valve offset on a leg."""
    loop = Loop(CONFIG, make_backend(CONFIG), SimClock(), telemetry_rows=1024)
    try:
        loop.request(Command.ENGAGE)
        assert loop.run_until(lambda: loop.state == LoopState.ENGAGED, 20.0)
        if offset_v:
            loop.backend.faults.valve_offset(channel, offset_v)
        loop.run_for(seconds)
        assert loop.fault == FaultCode.NONE  # the law hides it: no fault
        return [(a, b, v) for _, c, a, b, v in loop.events() if c == EventCode.VALVE_BIAS]
    finally:
        loop.close()


def test_a_drifted_valve_null_while_holding_raises_a_warning_on_its_leg() -> None:
    events = held_for(10.0, 2.0, channel=2)
    assert [(leg, raised) for leg, raised, _ in events] == [(2, 1)]
    assert events[0][2] < -CONFIG.safety.hold_bias_max_v  # the law pushes back


def test_holding_with_a_true_null_raises_no_warning() -> None:
    assert held_for(10.0, 0.0) == []
