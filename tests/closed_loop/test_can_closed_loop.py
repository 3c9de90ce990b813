"""The whole loop on the CAN code path in lockstep: emulated nodes on the simulated rig."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import replace

import numpy as np
import pytest

from controller.config.backend import rig_io
from controller.emulate.can import VirtualPeer, plant_for
from controller.ipc.protocol import COL_Y, COL_YM, Command, FaultCode, LoopState
from controller.loop.cycle import Loop
from controller.rig.motions import MOTION_NAMES
from hal.can import CanBackend

from canrig import (
    CONFIG,
    NULL_V,
    PRESSURE_CONFIG,
    PRESSURE_TPDOS,
    RIG,
    PumpClock,
    can_params,
    pressure_params,
)

SINE = MOTION_NAMES.index("sine_50mm_0.25hz")


@contextlib.contextmanager
def _can_loop(config=CONFIG, **changes: object) -> Iterator[tuple[Loop, VirtualPeer]]:
    params = can_params(**changes)
    peer = VirtualPeer(params, plant_for(config))
    with peer.serving():
        loop = Loop(config, CanBackend(params, RIG), PumpClock(peer), telemetry_rows=16384)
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


def test_held_readings_of_a_starved_node_are_not_judged_for_tracking():
    """Issue 29: a starved emulator latched TRACKING_ERROR on a leg. At the sine's fastest
    point (78 mm/s) TPDO2 (legs 1-4) is missing 40 ticks: its legs' readings are held, 3 mm
    behind the model by the end, over a 2 mm limit. Held readings are not the legs of now, so
    they are not judged; with fresh readings back, the legs are within the limit again."""
    tight = replace(CONFIG, safety=replace(CONFIG.safety, tracking_error_max_m=0.002,
                                            follow_separation_m=0.0015))  # fmt: skip
    with _can_loop(tight, stale_ticks=50) as (loop, peer):
        _engage(loop)
        loop.request(Command.PLAY, SINE)
        loop.run_for(2.0)
        loop.telemetry()
        peer.emulator.drop(0x281, 40)
        loop.run_for(0.3)
        rows = loop.telemetry()
        assert loop.fault == FaultCode.NONE, loop.supervisor.describe()
    error = np.abs(rows[:, COL_YM : COL_YM + 4] - rows[:, COL_Y : COL_Y + 4]).max()
    assert error > 0.002  # the held readings were that far behind
    assert np.abs(rows[-1, COL_YM : COL_YM + 6] - rows[-1, COL_Y : COL_Y + 6]).max() < 0.001


def test_a_node_starved_past_stale_ticks_is_a_sensor_fault_not_a_leg_s():
    """Held past ``stale_ticks``, the readings are a read fault naming the TPDO (leg 0)."""
    tight = replace(CONFIG, safety=replace(CONFIG.safety, tracking_error_max_m=0.002,
                                            follow_separation_m=0.0015))  # fmt: skip
    with _can_loop(tight, stale_ticks=50) as (loop, peer):
        _engage(loop)
        loop.request(Command.PLAY, SINE)
        loop.run_for(2.0)
        peer.emulator.drop(0x281, 80)
        loop.run_for(0.3)
        assert loop.fault == FaultCode.HAL_READ and loop.supervisor.channel == 0
    assert "0x281" in loop.backend.last_error()


# ---- chamber pressures on the CAN path (issue 27 §1) ---------------------------------------


@contextlib.contextmanager
def _pressure_loop(config=PRESSURE_CONFIG, **changes: object) -> Iterator[tuple[Loop, VirtualPeer]]:
    """The loop on a rig with transducers, the twelve pressures from the emulated module."""
    params = pressure_params(**changes)
    peer = VirtualPeer(params, plant_for(config))
    with peer.serving():
        loop = Loop(config, CanBackend(params, rig_io(config)), PumpClock(peer),
                    telemetry_rows=4096)  # fmt: skip
    try:
        yield loop, peer
    finally:
        loop.close()
        peer.close()


def test_a_leg_pushed_beyond_its_rating_latches_leg_force_from_can_pressures():
    """As on the simulated rig (tests/closed_loop/test_leg_force.py): rated at 1.5 kN, a
    3 kN push on leg 3 latches LEG_FORCE on leg 3, and the valves go to null."""
    config = replace(PRESSURE_CONFIG,
                     safety=replace(PRESSURE_CONFIG.safety, leg_force_max_n=1500.0))  # fmt: skip
    with _pressure_loop(config) as (loop, peer):
        _engage(loop)
        loop.run_for(0.2)
        assert loop.fault == FaultCode.NONE
        peer.emulator.sim.faults.external_force(3, 3000.0)
        assert loop.run_until(lambda: loop.fault != FaultCode.NONE, 2.0)
        assert (loop.fault, loop.supervisor.channel) == (FaultCode.LEG_FORCE, 3)
        assert loop.supervisor.value > 1500.0
        loop.run_for(0.01)
        assert peer.emulator.valve_v == pytest.approx(list(NULL_V), abs=1e-3)


def test_lost_pressure_frames_latch_hal_read_naming_the_tpdo_and_null_the_valves():
    with _pressure_loop() as (loop, peer):
        _engage(loop)
        loop.request(Command.PLAY, SINE)
        loop.run_for(0.2)
        peer.emulator.drop(PRESSURE_TPDOS[0], 100)
        assert loop.run_until(lambda: loop.fault != FaultCode.NONE, 1.0)
        assert loop.fault == FaultCode.HAL_READ
        assert "TPDO1 0x183 of node 3" in loop.backend.last_error()
        loop.run_for(0.01)
        assert peer.emulator.valve_v == pytest.approx(list(NULL_V), abs=1e-3)


def test_the_pressure_feedback_acts_on_the_can_pressures():
    """``pressure.feedback_v_per_n`` > 0: the law's command gets the high-passed leg force of
    the pressures the CAN backend reads, and the sine still tracks."""
    config = replace(PRESSURE_CONFIG, pressure=replace(PRESSURE_CONFIG.pressure,
                                                       feedback_v_per_n=5.0e-4))  # fmt: skip
    with _pressure_loop(config) as (loop, _):
        _engage(loop)
        loop.telemetry()
        loop.request(Command.PLAY, SINE)
        loop.run_for(0.5)
        rows = loop.telemetry()
        assert loop.fault == FaultCode.NONE
        assert max(abs(h) for h in loop.pressure_feedback._hp) > 1.0  # N of force change
        error = np.abs(rows[:, COL_YM : COL_YM + 6] - rows[:, COL_Y : COL_Y + 6])
        assert error.max() < 0.5 * CONFIG.safety.tracking_error_max_m
