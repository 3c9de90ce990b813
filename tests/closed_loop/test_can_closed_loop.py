"""The whole loop on the CAN code path in lockstep: emulated nodes on the simulated rig."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import numpy as np
import pytest

from controller.emulate.can import VirtualPeer, plant_for
from controller.ipc.protocol import COL_Y, COL_YM, Command, FaultCode, LoopState
from controller.loop.cycle import Loop
from controller.rig.motions import MOTION_NAMES
from hal.can import CanBackend

from canrig import CONFIG, NULL_V, RIG, PumpClock, can_params

SINE = MOTION_NAMES.index("sine_50mm_0.25hz")


@contextlib.contextmanager
def _can_loop(**changes: object) -> Iterator[tuple[Loop, VirtualPeer]]:
    params = can_params(**changes)
    peer = VirtualPeer(params, plant_for(CONFIG))
    with peer.serving():
        loop = Loop(CONFIG, CanBackend(params, RIG), PumpClock(peer), telemetry_rows=16384)
    try:
        yield loop, peer
    finally:
        loop.close()
        peer.close()


@pytest.fixture
def can_loop() -> Iterator[tuple[Loop, VirtualPeer]]:
    with _can_loop() as pair:
        yield pair


def _engage(loop: Loop) -> None:
    loop.request(Command.ENGAGE)
    assert loop.run_until(lambda: loop.state == LoopState.ENGAGED, 20.0)


def test_the_loop_engages_and_tracks_a_sine_through_the_can_backend(can_loop):
    loop, _ = can_loop
    _engage(loop)
    loop.telemetry()
    loop.request(Command.PLAY, SINE)
    loop.run_for(4.0)
    rows = loop.telemetry()
    assert loop.fault == FaultCode.NONE
    error = np.abs(rows[:, COL_YM : COL_YM + 6] - rows[:, COL_Y : COL_Y + 6])
    assert error.max() < 0.5 * CONFIG.safety.tracking_error_max_m
    assert np.ptp(rows[:, COL_Y]) > 0.05  # the legs really moved 2 × 50 mm (minus lag)


def test_an_emcy_during_motion_faults_the_loop_and_the_valves_go_to_null(can_loop):
    loop, peer = can_loop
    _engage(loop)
    loop.request(Command.PLAY, SINE)
    loop.run_for(1.0)
    peer.emulator.emcy(2, 0x3210, 0x05)
    loop.run_for(0.01)
    assert loop.state == LoopState.FAULT and loop.fault == FaultCode.HAL_READ
    assert "EMCY from node 2" in loop.backend.last_error()
    assert peer.emulator.valve_v == pytest.approx(list(NULL_V), abs=1e-3)


def test_after_the_error_reset_the_fault_is_acknowledged_and_the_rig_engages_again(can_loop):
    loop, peer = can_loop
    _engage(loop)
    peer.emulator.emcy(1, 0x5000)
    loop.run_for(0.01)
    loop.request(Command.ACK)
    loop.run_for(0.01)
    assert loop.state == LoopState.FAULT  # cause present: refused
    peer.emulator.emcy(1, 0x0000)
    loop.run_for(0.01)
    loop.request(Command.ACK)
    loop.run_for(0.05)
    assert loop.fault == FaultCode.NONE
    _engage(loop)


def test_tpdos_lost_for_fewer_than_stale_ticks_in_motion_are_no_sensor_jump():
    """The lost TPDO's channels hold their values, and the next one brings all the motion
    since, more than one tick's max jump: motion, not a jump (the emulated rig file allows
    50 ticks, as a loaded VM delays the emulator)."""
    with _can_loop(stale_ticks=50) as (loop, peer):
        _engage(loop)
        loop.request(Command.PLAY, SINE)
        loop.run_for(2.0)  # the sine's fastest point
        loop.telemetry()
        peer.emulator.drop(0x281, 40)
        loop.run_for(0.2)
        rows = loop.telemetry()
        assert loop.fault == FaultCode.NONE
        step = np.abs(np.diff(rows[:, COL_Y : COL_Y + 4], axis=0)).max()
        assert step > 1.5 * CONFIG.safety.max_jump_m
