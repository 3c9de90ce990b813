"""A leg that moves with the valves null (READY, FAULT) on the docking rig (config/sim.yaml):
reported to the companion, and LEG_DRIFT latched when it heads for a stop at speed; the rig
sinking onto its bottom stops through the cylinders' leakage is neither (Supervisor.check_drift)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from controller.config.backend import make_backend
from controller.config.load import load
from controller.ipc.protocol import Command, EventCode, FaultCode, LoopState
from controller.loop.clock import SimClock
from controller.loop.cycle import Loop
from controller.rig.motions import MOTION_NAMES

CONFIG = load(Path(__file__).resolve().parents[2] / "config" / "sim.yaml")
DRIFT = (EventCode.LEG_DRIFT, EventCode.LEG_DRIFT_ENDED)


def _loop(start_m: float = 0.0) -> Loop:
    params = replace(CONFIG.hal.params, initial_stroke_m=(start_m,) * 6)
    config = replace(CONFIG, hal=replace(CONFIG.hal, params=params))
    loop = Loop(config, make_backend(config), SimClock(), telemetry_rows=1024)
    loop.run_for(0.2)
    assert loop.state == LoopState.READY
    return loop


def _until_event(loop: Loop, code: int, seconds: float) -> tuple[int, int, int, int, float]:
    seen: list[tuple[int, int, int, int, float]] = []

    def found() -> bool:
        seen.extend(e for e in loop.events() if e[1] == code)
        return bool(seen)

    assert loop.run_until(found, seconds), f"no {EventCode(code).name} in {seconds} s"
    return seen[0]


def test_a_valve_whose_null_drifted_lifts_a_leg_in_ready_and_it_is_reported():
    loop = _loop()
    try:
        loop.backend.faults.valve_offset(2, 0.5)  # 0.5 V: ~3.6 mm/s up against the load
        _, _, leg, at_um, speed = _until_event(loop, EventCode.LEG_DRIFT, 3.0)
        assert leg == 2 and 0.002 < speed < 0.006
        assert abs(at_um * 1e-6 - loop.y[1]) < 0.2e-3
        assert loop.state == LoopState.READY and loop.fault == FaultCode.NONE
    finally:
        loop.close()


def test_a_rig_sinking_onto_its_bottom_stops_with_the_valves_null_is_not_reported():
    """The cylinders' leakage lets the docking rig sink 0.65-0.84 mm/s under its load; 3 mm
    above the stops it rests on them within 5 s, and nothing is reported on the way."""
    loop = _loop(-CONFIG.stroke.hard_limit_m + 0.003)
    try:
        events, sink = [], 0.0
        for _ in range(6):
            loop.run_for(1.0)
            events += [e for e in loop.events() if e[1] in DRIFT]
            sink = min(sink, *(loop.supervisor.drift_at(leg)[1] for leg in range(1, 7)))
        assert events == []
        assert sink < -0.0005  # the watch saw it sink
        assert max(loop.y) < -CONFIG.stroke.hard_limit_m + 0.1e-3  # on the stops
        assert loop.state == LoopState.READY and loop.fault == FaultCode.NONE
    finally:
        loop.close()


def test_a_spool_stuck_open_in_ready_latches_leg_drift_acknowledged_once_the_leg_rests():
    loop = _loop()
    try:
        loop.backend.faults.valve_stuck(5, 10.0)  # ~97 mm/s up
        _until_event(loop, EventCode.LEG_DRIFT, 2.0)
        assert loop.run_until(lambda: loop.fault != FaultCode.NONE, 0.2)
        assert (loop.fault, loop.supervisor.channel) == (FaultCode.LEG_DRIFT, 5)
        assert 0.08 < loop.supervisor.value < 0.12 and loop.state == LoopState.FAULT
        loop.request(Command.ACK)
        loop.run_for(0.01)
        assert loop.fault == FaultCode.LEG_DRIFT  # refused: still running to its stop
        _until_event(loop, EventCode.LEG_DRIFT_ENDED, 3.0)  # at rest on its top stop
        loop.request(Command.ACK)
        assert loop.run_until(lambda: loop.state == LoopState.READY, 0.1)
    finally:
        loop.close()


def test_an_estop_in_a_fast_motion_is_not_reported_as_a_drift():
    """E-stopped at 60 mm/s (leg 1's 10 mm at 2 Hz), the leg stops within ~0.1 s of the
    valves going null, over 2 mm/s for 0.2 s: under drift_time_s (0.5 s)."""
    loop = _loop()
    try:
        loop.request(Command.ENGAGE)
        assert loop.run_until(lambda: loop.state == LoopState.ENGAGED, 5.0)
        loop.request(Command.PLAY, MOTION_NAMES.index("leg1_sine_10mm_2hz"))
        loop.run_for(1.0)
        assert loop.fault == FaultCode.NONE
        loop.request(Command.ESTOP)
        fastest = 0.0
        for _ in range(1500):
            loop.run(max_ticks=1)
            fastest = max(fastest, abs(loop.supervisor.drift_at(1)[1]))
        assert loop.fault == FaultCode.ESTOP
        assert fastest > 0.005  # the watch saw the leg stop (from rest at the e-stop tick)
        assert [e for e in loop.events() if e[1] in DRIFT] == []
    finally:
        loop.close()
