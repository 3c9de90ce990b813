"""Built-in motions on the default rig, closed loop: what check-motion calls feasible plays
without a fault, and ``stop`` anywhere in it blends home without one (issue 30 §1).

The law and the simulated plant in lockstep, the loop as the daemon runs it. The reference's
own limits at a stop (speed, acceleration, home exactly, at 20 instants of every motion) are
tests/unit/test_states.py's; this is whether the rig follows. A motion check-motion refuses
is skipped, saying why. Short form: 2 random instants a motion; ``STEWARTD_SOAK=1``: 20. (On
the upright rig sim.yaml was before d9825ee, a stop 4.2-6.9 s into the demo latched
TRACKING_ERROR and yaw_20deg_0.5hz passed check-motion yet faulted; on the docking rig both
hold.)
"""

from __future__ import annotations

import os
import random
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from controller.companion.verdicts import MotionVerdicts
from controller.config.load import load
from controller.ipc.protocol import COL_R, BufferEnd, Command, EventCode, FaultCode
from controller.loop.cycle import Loop
from controller.rig.motions import MOTION_NAMES, make_motion

from simrig import engaged_loop

CONFIG = load(Path(__file__).resolve().parents[2] / "config" / "sim.yaml")
STOPS = 20 if os.environ.get("STEWARTD_SOAK") == "1" else 2


@pytest.fixture(scope="module")
def verdicts() -> MotionVerdicts:
    """check-motion's verdict of every built-in motion on the rig, as ``motions`` gives them
    (computed in a child once, or read from the verdict cache)."""
    found = MotionVerdicts(CONFIG)
    assert found.wait(600.0)
    return found


def _feasible(verdicts: MotionVerdicts, name: str) -> None:
    feasible, verdict = verdicts.get(name)
    if not feasible:
        pytest.skip(f"check-motion refuses {name} on this rig: {' '.join(verdict.split())[:160]}")


@pytest.fixture
def loop() -> Iterator[Loop]:
    loop = engaged_loop(CONFIG, 1.0)
    yield loop
    loop.close()


def _done(loop: Loop, done: list) -> bool:
    done += [e for e in loop.events() if e[1] == EventCode.MOTION_DONE]
    return bool(done) or loop.fault != FaultCode.NONE


@pytest.mark.parametrize("name", MOTION_NAMES)
def test_a_motion_check_motion_calls_feasible_plays_whole_without_a_fault(
    verdicts, loop, name
) -> None:
    _feasible(verdicts, name)
    index, done = MOTION_NAMES.index(name), []
    loop.events()
    loop.request(Command.PLAY, index)
    duration = make_motion(name, CONFIG).duration_s
    assert loop.run_until(lambda: _done(loop, done), duration + 5.0)
    assert loop.fault == FaultCode.NONE, f"{name}: fault {FaultCode(loop.fault).name}"
    assert [(e[2], e[3]) for e in done] == [(index, BufferEnd.END)]


@pytest.mark.slow
@pytest.mark.parametrize("name", MOTION_NAMES)
def test_stop_at_random_instants_of_a_motion_blends_home_and_never_faults(
    verdicts, loop, name
) -> None:
    _feasible(verdicts, name)
    index = MOTION_NAMES.index(name)
    duration = make_motion(name, CONFIG).duration_s
    home = None
    for at in random.Random(index).sample(range(1, int(duration * 1000) - 1), STOPS):
        loop.events(), loop.telemetry()
        loop.request(Command.PLAY, index)
        loop.run_for(at / 1000)
        loop.request(Command.STOP_MOTION)
        done: list = []
        assert loop.run_until(lambda: _done(loop, done), 20.0), f"{name} at {at} ms: not home"  # noqa: B023
        assert loop.fault == FaultCode.NONE, (
            f"{name} stopped at {at} ms: {FaultCode(loop.fault).name}"
        )
        assert [(e[2], e[3]) for e in done] == [(index, BufferEnd.STOPPED)]
        r = loop.telemetry()[-1, COL_R : COL_R + 6]
        home = r if home is None else home
        assert np.allclose(r, home, atol=1e-9)  # the same home after every stop
        loop.run_for(0.3)
