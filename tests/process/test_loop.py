"""The whole loop in lockstep on the simulated rig: tracking, parking, every fault, schedule."""

from __future__ import annotations

import ctypes
import mmap
import multiprocessing
import os
import time
import tracemalloc
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from controller.config.backend import rig_io
from controller.config.load import load
from controller.config.records import Stroke
from controller.ipc.protocol import (
    COL_ADAPT,
    COL_COMPUTE,
    COL_FAULT,
    COL_R,
    COL_STATE,
    COL_T,
    COL_TICK,
    COL_TRUE_STROKE,
    COL_U,
    COL_WAKE,
    COL_Y,
    COL_YM,
    Command,
    EventCode,
    FaultCode,
    LoopExit,
    LoopState,
    Reject,
    SetpointMode,
)
from controller.ipc.region import H_ESTOP_SOCKET, Shared
from controller.loop.clock import RealClock, SimClock
from controller.loop.cycle import ADAPT_EVERY, Loop
from controller.loop.process import loop_process_main
from controller.rig.calibration import ValveCalibrator
from controller.rig.motions import MOTION_NAMES
from hal.base import Backend, Status
from hal.sim import SimBackend

SIM_YAML = Path(__file__).resolve().parents[2] / "config" / "sim.yaml"
CONFIG = load(SIM_YAML)
NULL_V = [0.0] * 6
ValveCalibrator(CONFIG).null_into(NULL_V)
DEMO = MOTION_NAMES.index("demo")
SINE = MOTION_NAMES.index("sine_50mm_0.25hz")


class FlakySim(SimBackend):
    """The simulated rig plus HAL failures and slow ticks on demand (test double)."""

    def __init__(self, config, clock: SimClock | None = None) -> None:
        super().__init__(config.hal.params, rig_io(config))
        self.fail_read = self.fail_write = False
        self.stall_ns = 0
        self.clock = clock

    def read(self, out_v):
        status = super().read(out_v)
        return Status.READ_FAILED if self.fail_read else status

    def write(self, valve_v):
        self.written_v = tuple(valve_v.tolist())  # a genexpr left 88 B a tick (3.11.7)
        status = super().write(valve_v)
        if self.stall_ns and self.clock is not None:
            self.clock.advance(self.stall_ns)
        return Status.WRITE_FAILED if self.fail_write else status


@pytest.fixture
def make_loop() -> Iterator:
    loops: list[Loop] = []

    def make(config=CONFIG, backend=None, clock=None) -> Loop:
        clock = clock or SimClock()
        loop = Loop(config, backend or FlakySim(CONFIG, clock), clock, telemetry_rows=16384)
        loops.append(loop)
        return loop

    yield make
    for loop in loops:
        loop.close()


def _engage(loop: Loop) -> None:
    loop.request(Command.ENGAGE)
    assert loop.run_until(lambda: loop.state == LoopState.ENGAGED, 20.0)


def _play(loop: Loop, index: int, seconds: float) -> None:
    _engage(loop)
    loop.request(Command.PLAY, index)
    loop.run_for(seconds)


def _until_fault(loop: Loop, timeout_s: float = 20.0) -> None:
    assert loop.run_until(lambda: loop.fault != FaultCode.NONE, timeout_s), "no fault latched"


def _faults(loop: Loop) -> list[tuple[int, int]]:
    return [(a, b) for _, code, a, b, _ in loop.events() if code == EventCode.FAULT]


# ---- normal operation -----------------------------------------------------------------------


def test_the_loop_starts_in_ready_with_the_valves_at_null(make_loop):
    loop = make_loop()
    loop.run_for(0.05)
    assert loop.state == LoopState.READY
    assert list(loop.valve_v) == NULL_V
    assert loop.shared.heartbeat() == 50


def test_engage_play_the_demo_and_park_tracks_well_inside_the_tracking_limit(make_loop):
    loop = make_loop()
    _play(loop, DEMO, 10.5)
    rows = loop.telemetry()
    assert loop.state == LoopState.ENGAGED and loop.fault == FaultCode.NONE
    error = np.abs(rows[:, COL_YM : COL_YM + 6] - rows[:, COL_Y : COL_Y + 6])
    assert error.max() < 0.5 * CONFIG.safety.tracking_error_max_m
    loop.request(Command.PARK)
    assert loop.run_until(lambda: loop.state == LoopState.READY, 30.0)
    assert loop.y == pytest.approx([CONFIG.stroke.park_m] * 6, abs=2e-3)
    assert list(loop.valve_v) == NULL_V


def test_engaging_from_a_retracted_rig_has_no_command_step(make_loop):
    params = replace(CONFIG.hal.params, initial_stroke_m=(-0.1,) * 6)
    data_config = replace(CONFIG, hal=replace(CONFIG.hal, params=params))
    loop = make_loop(backend=FlakySim(data_config))
    loop.run_for(0.1)
    loop.request(Command.ENGAGE)
    loop.run_for(0.02)
    u = loop.telemetry()[:, COL_U]
    assert np.max(np.abs(np.diff(u))) < 0.5
    assert loop.run_until(lambda: loop.state == LoopState.ENGAGED, 20.0)
    loop.run_for(1.0)
    assert loop.y == pytest.approx([0.0] * 6, abs=5e-4)


def test_shutdown_while_engaged_parks_then_finishes_with_valves_null(make_loop):
    loop = make_loop()
    _engage(loop)
    loop.request(Command.SHUTDOWN)
    ticks = loop.run(max_ticks=40_000)
    assert loop.finished and ticks < 40_000
    assert loop.exit_code == LoopExit.OK
    assert loop.y == pytest.approx([CONFIG.stroke.park_m] * 6, abs=2e-3)
    assert list(loop.valve_v) == NULL_V


def test_a_pose_setpoint_is_reached_through_the_rate_limit(make_loop):
    loop = make_loop()
    _engage(loop)
    pose = list(CONFIG.geometry.home.as_tuple())
    pose[2] += 0.02
    loop.set_setpoint(SetpointMode.POSE, pose)
    loop.run_for(2.0)
    assert loop.y == pytest.approx(loop.kin.leg_outputs(pose), abs=5e-4)


def test_lockstep_runs_are_deterministic(make_loop):
    runs = []
    for _ in range(2):
        loop = make_loop()
        _play(loop, SINE, 2.0)
        rows = loop.telemetry()
        rows[:, [COL_WAKE, COL_COMPUTE]] = 0.0
        runs.append(rows)
    np.testing.assert_array_equal(runs[0], runs[1])


def test_a_command_in_the_wrong_state_is_rejected_with_an_event(make_loop):
    loop = make_loop()
    loop.request(Command.PLAY, DEMO)
    loop.run_for(0.01)
    rejected = [(a, b) for _, code, a, b, _ in loop.events() if code == EventCode.REJECTED]
    assert rejected == [(Command.PLAY, Reject.WRONG_STATE)]


def test_the_tick_allocates_nothing_that_outlives_it(make_loop):
    loop = make_loop()
    _play(loop, DEMO, 0.5)
    tracemalloc.start()
    try:
        loop.run_for(0.2)
        before = tracemalloc.take_snapshot()
        loop.run_for(2.0)
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    ignore = [tracemalloc.Filter(False, tracemalloc.__file__)]
    diff = after.filter_traces(ignore).compare_to(before.filter_traces(ignore), "lineno")
    grown = [d for d in diff if d.size_diff > 0]
    # One object kept per tick would be ≥ 2000 × 16 bytes; a few replaced ints are not growth.
    assert sum(d.size_diff for d in grown) < 1024, grown[:5]


# ---- faults: each one nulls the valves in the tick that sees it, and latches ----------------


def _assert_null_and_latched(loop: Loop, code: int) -> None:
    assert loop.fault == code, FaultCode(loop.fault).name
    assert loop.state == LoopState.FAULT
    assert list(loop.valve_v) == NULL_V
    loop.run_for(0.2)
    rows = loop.telemetry()
    assert np.all(rows[-200:, COL_U : COL_U + 6] == 0.0)
    assert np.all(rows[-200:, COL_FAULT] == code)
    assert list(loop.valve_v) == NULL_V


def test_a_sensor_wire_break_latches_sensor_range_and_nulls_the_valves(make_loop):
    loop = make_loop()
    _play(loop, SINE, 1.0)
    loop.backend.faults.sensor_break(3)
    _until_fault(loop, 0.01)
    assert loop.volts_f[2] == 0.0
    _assert_null_and_latched(loop, FaultCode.SENSOR_RANGE)
    assert _faults(loop)[-1] == (FaultCode.SENSOR_RANGE, 3)


def test_a_sensor_that_jumps_latches_sensor_jump(make_loop):
    loop = make_loop()
    _play(loop, SINE, 1.0)
    loop.backend.faults.sensor_stuck(5, volts=8.0)
    _until_fault(loop, 0.01)
    _assert_null_and_latched(loop, FaultCode.SENSOR_JUMP)


def test_a_jammed_leg_latches_tracking_error(make_loop):
    loop = make_loop()
    _play(loop, SINE, 2.0)
    loop.backend.faults.leg_jam(2)
    _until_fault(loop, 5.0)
    _assert_null_and_latched(loop, FaultCode.TRACKING_ERROR)


NARROW = replace(CONFIG, stroke=Stroke(hard_limit_m=0.100, soft_limit_m=0.090, park_m=-0.08))


def test_a_leg_driven_beyond_the_hard_limit_latches_hard_limit(make_loop):
    """While the law drives; with a tracking allowance of 30 mm, so it is the check here."""
    config = replace(NARROW, safety=replace(NARROW.safety, tracking_error_max_m=0.030))
    loop = make_loop(config=config, backend=FlakySim(CONFIG))
    _engage(loop)
    loop.set_setpoint(SetpointMode.LEGS, [0.085, 0.0, 0.0, 0.0, 0.0, 0.0])
    loop.run_for(3.0)
    loop.backend.faults.valve_stuck(1, 10.0)  # leg 1 runs out, 15 mm from its reference
    _until_fault(loop, 10.0)
    assert loop.y[0] > 0.100
    _assert_null_and_latched(loop, FaultCode.HARD_LIMIT)


def test_a_leg_beyond_the_hard_limit_with_the_valves_null_latches_no_hard_limit(make_loop):
    """HARD_LIMIT latches only while the law drives (a leg rests on its stop in READY); a leg
    that runs out there with the valves null latches LEG_DRIFT on its way (drift watch)."""
    loop = make_loop(config=NARROW, backend=FlakySim(CONFIG))
    loop.run_for(0.1)
    loop.backend.faults.valve_offset(1, 5.0)  # valves at null, yet leg 1 runs out
    assert loop.run_until(lambda: loop.y[0] > NARROW.stroke.hard_limit_m, 5.0)
    loop.run_for(0.1)
    assert (loop.fault, loop.supervisor.channel) == (FaultCode.LEG_DRIFT, 1)


def test_a_failed_hal_read_latches_hal_read(make_loop):
    loop = make_loop()
    _play(loop, SINE, 1.0)
    loop.backend.fail_read = True
    loop.run(max_ticks=1)
    _assert_null_and_latched(loop, FaultCode.HAL_READ)


def test_a_failed_hal_write_latches_hal_write_and_writes_null_again(make_loop):
    loop = make_loop()
    _play(loop, SINE, 1.0)
    loop.backend.fail_write = True
    loop.run(max_ticks=1)
    assert loop.fault == FaultCode.HAL_WRITE
    assert loop.backend.written_v == pytest.approx(NULL_V)


def _behind_schedule(loop: Loop, stall_ns: int, ticks: int) -> None:
    loop.backend.stall_ns = stall_ns
    loop.run(max_ticks=ticks)


def test_consecutive_overruns_latch_overrun_and_null_the_next_tick(make_loop):
    clock = SimClock()
    loop = make_loop(backend=FlakySim(CONFIG, clock), clock=clock)
    _play(loop, SINE, 1.0)
    # 1.5 periods a tick: each late tick puts the loop two periods further behind.
    ticks = int(CONFIG.loop.overrun_fault_ms * 1e-3 / CONFIG.loop.period_s / 2) + 2
    _behind_schedule(loop, int(1.5 * loop.period_ns), ticks)
    assert loop.fault == FaultCode.OVERRUN
    loop.backend.stall_ns = 0
    loop.run(max_ticks=1)
    _assert_null_and_latched(loop, FaultCode.OVERRUN)


@pytest.mark.parametrize("rate_hz", [1000.0, 2000.0])
def test_overrun_faults_after_the_same_time_behind_schedule_at_any_rate(make_loop, rate_hz):
    config = replace(CONFIG, loop=replace(CONFIG.loop, rate_hz=rate_hz, spin_s=100e-6))
    clock = SimClock()
    loop = make_loop(config=config, backend=FlakySim(config, clock), clock=clock)
    limit_s = config.loop.overrun_fault_ms * 1e-3
    stall = int(1.5 * loop.period_ns)
    while loop.fault == FaultCode.NONE and loop.t_s < 1.0:
        _behind_schedule(loop, stall, 1)
    late_ticks = loop.stats.summary()["overruns"]
    behind_s = (2 * late_ticks - 1.5) * config.loop.period_s
    assert loop.fault == FaultCode.OVERRUN
    assert limit_s <= behind_s < limit_s + 2 * config.loop.period_s


def test_one_stall_longer_than_overrun_fault_ms_latches_overrun(make_loop):
    clock = SimClock()
    loop = make_loop(backend=FlakySim(CONFIG, clock), clock=clock)
    _engage(loop)
    _behind_schedule(loop, int(CONFIG.loop.overrun_fault_ms * 1e6) + loop.period_ns, 1)
    assert loop.fault == FaultCode.OVERRUN


def test_one_stall_shorter_than_overrun_fault_ms_does_not_fault(make_loop):
    clock = SimClock()
    loop = make_loop(backend=FlakySim(CONFIG, clock), clock=clock)
    _engage(loop)
    _behind_schedule(loop, int(CONFIG.loop.overrun_fault_ms * 1e6 / 2), 1)
    assert loop.fault == FaultCode.NONE


def test_the_tick_after_a_stall_knows_how_many_periods_passed_since_its_last_read(make_loop):
    clock = SimClock()
    loop = make_loop(backend=FlakySim(CONFIG, clock), clock=clock)
    _engage(loop)
    _behind_schedule(loop, 20 * loop.period_ns + loop.period_ns // 2, 1)  # 20.5 periods late
    assert loop.supervisor.periods_since_read == 21  # 20 deadlines skipped: read 21 periods on
    _behind_schedule(loop, 0, 1)
    assert loop.supervisor.periods_since_read == 1


def test_an_operator_estop_nulls_the_valves_in_the_same_tick(make_loop):
    loop = make_loop()
    _play(loop, SINE, 1.0)
    loop.request(Command.ESTOP)
    loop.run(max_ticks=1)
    _assert_null_and_latched(loop, FaultCode.ESTOP)


def test_an_estop_socket_request_nulls_the_valves_in_the_same_tick(make_loop):
    """The e-stop socket's listener writes its own header word, not the command ring."""
    loop = make_loop()
    _play(loop, SINE, 1.0)
    with open(loop.shared.name, "r+b") as f, mmap.mmap(f.fileno(), mmap.PAGESIZE) as m:
        hdr = memoryview(m).cast("q")
        hdr[H_ESTOP_SOCKET] += 1
        hdr.release()
    loop.run(max_ticks=1)
    _assert_null_and_latched(loop, FaultCode.ESTOP)


def test_a_non_finite_setpoint_latches_kinematics(make_loop):
    loop = make_loop()
    _engage(loop)
    loop.set_setpoint(SetpointMode.LEGS, [float("nan")] * 6)
    loop.run(max_ticks=1)
    _assert_null_and_latched(loop, FaultCode.KINEMATICS)


def test_ack_is_refused_while_the_wire_is_broken_and_clears_once_it_is_mended(make_loop):
    loop = make_loop()
    _engage(loop)
    spec = loop.backend.faults.sensor_break(1)
    _until_fault(loop, 0.01)
    loop.events()
    loop.request(Command.ACK)
    loop.run_for(0.01)
    assert loop.state == LoopState.FAULT
    assert (Command.ACK, Reject.CAUSE_PRESENT) in [(e[2], e[3]) for e in loop.events()]
    loop.backend.faults.specs.remove(spec)
    loop.backend.faults.add(replace(spec, until_s=loop.backend.time_s + 0.005))
    loop.run_for(0.02)
    loop.request(Command.ACK)
    loop.run_for(0.01)
    assert loop.state == LoopState.READY and loop.fault == FaultCode.NONE
    _engage(loop)


def test_a_restart_of_the_loop_comes_up_ready_even_after_a_fault(make_loop):
    loop = make_loop()
    _engage(loop)
    loop.request(Command.ESTOP)
    loop.run_for(0.01)
    again = make_loop()
    again.run_for(0.01)
    assert again.state == LoopState.READY


# ---- schedule -------------------------------------------------------------------------------


def test_an_overrun_skips_the_missed_deadlines_instead_of_bursting(make_loop):
    clock = SimClock()
    loop = make_loop(backend=FlakySim(CONFIG, clock), clock=clock)
    loop.run(max_ticks=10)
    loop.backend.stall_ns = int(3.5 * loop.period_ns)
    loop.run(max_ticks=1)
    loop.backend.stall_ns = 0
    t_before = loop.t_s
    loop.run(max_ticks=1)
    summary = loop.stats.summary()
    assert summary["overruns"] == 1 and summary["misses"] == 3
    assert loop.t_s - t_before == pytest.approx(4 * CONFIG.loop.period_s)
    assert loop.fault == FaultCode.NONE
    events = [(code, a, b) for _, code, a, b, _ in loop.events()]
    assert (EventCode.OVERRUN, 1, 3) in events


def test_isolated_overruns_do_not_fault(make_loop):
    clock = SimClock()
    loop = make_loop(backend=FlakySim(CONFIG, clock), clock=clock)
    for _ in range(round(3 * CONFIG.loop.overrun_fault_ms * 1e-3 / CONFIG.loop.period_s)):
        loop.backend.stall_ns = int(1.5 * loop.period_ns)
        loop.run(max_ticks=1)
        loop.backend.stall_ns = 0
        loop.run(max_ticks=1)
    assert loop.fault == FaultCode.NONE


def test_stats_count_every_tick_and_time_every_stage(make_loop):
    loop = make_loop()
    loop.run_for(0.5)
    summary = loop.stats.summary()
    assert summary["ticks"] == 500 and summary["misses"] == 0
    assert set(summary["stages"]) == {
        "read", "convert", "safety", "setpoint", "kinematics", "law", "clamp", "write", "telemetry"
    }  # fmt: skip
    assert all(s["max_us"] > 0.0 for s in summary["stages"].values())


class SlowPlant(SimBackend):
    """The simulated rig whose plant step takes ``write_s`` of CPU, declaring its truth or not."""

    def __init__(self, config, declares_truth: bool, write_s: float) -> None:
        super().__init__(config.hal.params, rig_io(config))
        self.declares_truth, self.write_ns = declares_truth, round(write_s * 1e9)

    def truth(self):
        return super().truth() if self.declares_truth else None

    def write(self, valve_v):
        until = time.perf_counter_ns() + self.write_ns
        while time.perf_counter_ns() < until:
            pass
        return super().write(valve_v)


class PlantElsewhere(Backend):
    """A backend that is not the sim and has no ``plant``: it runs one behind its calls and
    offers its truth through the capability only (as an in-process emulated rig would)."""

    Params = SimBackend.Params

    def __init__(self, config) -> None:
        super().__init__(config.hal.params, rig_io(config))
        self._rig = SimBackend(config.hal.params, rig_io(config))

    def open(self):
        self._rig.open()

    def enable(self):
        self._rig.enable()

    def disable(self):
        self._rig.disable()

    def close(self):
        self._rig.close()

    def read(self, out_v):
        return self._rig.read(out_v)

    def write(self, valve_v):
        return self._rig.write(valve_v)

    def write_null(self):
        return self._rig.write_null()

    def truth(self):
        return self._rig.truth()


def test_the_truth_columns_come_from_the_backends_truth_capability(make_loop):
    config = load(SIM_YAML.with_name("sim-upright.yaml"))  # no transducers: a daq backend's rig
    backend = PlantElsewhere(config)
    loop = make_loop(config=replace(config, hal=replace(config.hal, backend="daq")),
                     backend=backend)  # fmt: skip
    _play(loop, SINE, 0.3)
    last = loop.telemetry()[-1]
    assert list(last[COL_TRUE_STROKE : COL_TRUE_STROKE + 6]) == list(backend._rig.plant.y_m)
    assert loop.simulated


def test_each_telemetry_column_carries_what_its_name_says(make_loop):
    loop = make_loop()
    _play(loop, SINE, 0.2)
    while loop.ticks % ADAPT_EVERY != 1:  # the adaptive columns are refreshed on these ticks
        loop.run(max_ticks=1)
    row = loop.telemetry()[-1]
    theta = [0.0] * (COL_TRUE_STROKE - COL_ADAPT)
    loop.channels.adaptation_into(theta, 0)
    columns = {COL_R: loop.seq.r, COL_Y: loop.y, COL_YM: loop.channels.ym_m, COL_U: loop.u,
               COL_ADAPT: theta, COL_TRUE_STROKE: loop.backend.plant.y_m}  # fmt: skip
    for start, values in columns.items():
        assert list(row[start : start + len(values)]) == list(values), start
    assert (row[COL_T], row[COL_TICK], row[COL_STATE]) == (loop.t_s, loop.ticks - 1, 3)


def test_a_backend_without_truth_has_nan_truth_and_its_calls_count_as_the_loops_time(make_loop):
    plant_s = 0.02
    with_truth = make_loop(backend=SlowPlant(CONFIG, True, plant_s))
    without = make_loop(backend=SlowPlant(CONFIG, False, plant_s))
    for loop in (with_truth, without):
        loop.run_for(0.003)
    rows, bare = with_truth.telemetry(), without.telemetry()
    assert np.all(np.isnan(bare[:, COL_TRUE_STROKE : COL_TRUE_STROKE + 6]))
    assert np.all(np.isfinite(rows[:, COL_TRUE_STROKE : COL_TRUE_STROKE + 6]))
    assert np.all(bare[:, COL_COMPUTE] >= plant_s) and np.all(rows[:, COL_COMPUTE] < plant_s)


# ---- the loop process -----------------------------------------------------------------------


def _companion(shared: Shared, proc) -> int:
    proc.start()
    shared.send_command(Command.ENGAGE)
    deadline = time.monotonic() + 60.0
    while shared.state()[0] != LoopState.ENGAGED and time.monotonic() < deadline:
        time.sleep(0.01)
    shared.send_command(Command.SHUTDOWN)
    proc.join(120)
    return proc.exitcode


def test_the_loop_process_engages_parks_on_shutdown_and_exits_zero():
    ctx = multiprocessing.get_context("spawn")
    with Shared.create(telemetry_rows=1024, event_slots=4096) as shared:
        proc = ctx.Process(target=loop_process_main, args=(CONFIG, shared.name, True))
        assert _companion(shared, proc) == 0
        assert shared.exit_code() == LoopExit.OK
        assert shared.state()[0] == LoopState.EXITED
        events = shared.drain_events()
        states = [a for _, code, a, _, _ in events if code == EventCode.STATE]
        engage = [LoopState.READY, LoopState.ENGAGING, LoopState.ENGAGED, LoopState.PARKING]
        assert states[:4] == engage
        assert states[-1] == LoopState.READY
        assert events[-1][1:3] == (EventCode.LOOP_EXIT, LoopExit.OK)


def test_the_loop_process_runs_the_config_it_is_given_and_reads_no_file(tmp_path):
    rig = tmp_path / "rig.yaml"
    rig.write_text(SIM_YAML.read_text())
    config = load(rig)
    rig.unlink()
    ctx = multiprocessing.get_context("spawn")
    with Shared.create(telemetry_rows=1024, event_slots=4096) as shared:
        proc = ctx.Process(target=loop_process_main, args=(config, shared.name, True))
        assert _companion(shared, proc) == 0
        assert shared.exit_code() == LoopExit.OK


def test_the_loop_process_reports_a_backend_it_cannot_start(tmp_path):
    data = yaml.safe_load(SIM_YAML.read_text())
    data["hal"] = {"backend": "daq"}
    data.pop("pressure")  # sim.yaml's transducers are the simulated rig's: no DAQ channels
    rig = tmp_path / "daq.yaml"
    rig.write_text(yaml.safe_dump(data))
    with Shared.create(telemetry_rows=16, event_slots=16) as shared:
        assert loop_process_main(load(rig), shared.name, True) == LoopExit.BACKEND
        assert any("cannot start the 'daq' backend" in m for m in shared.read_messages())


def test_when_the_companion_vanishes_the_loop_nulls_the_valves_at_once_and_exits(make_loop):
    """Issue 29: with the companion gone nobody can e-stop, so the loop e-stops itself within
    one parent check (5 ms), not after a park of seconds; the legs stay where they were."""
    loop = make_loop()
    _engage(loop)
    held = list(loop.y)
    not_our_parent = -1
    ticks = loop.run(max_ticks=40_000, parent_pid=not_our_parent)
    assert loop.finished and loop.exit_code == LoopExit.PARENT_DIED
    assert ticks <= round(0.005 / CONFIG.loop.period_s)
    assert loop.fault == FaultCode.ESTOP
    assert list(loop.valve_v) == NULL_V
    assert loop.y == pytest.approx(held, abs=1e-3)


class PulsedSim(FlakySim):
    """The simulated rig, beating the companion's pulse word once a tick until told to stop
    (the companion's pulse thread, in step with the ticks; the SIGKILL is ``beating = False``)."""

    def __init__(self, config, clock=None) -> None:
        super().__init__(config, clock)
        self.word: ctypes.c_int64 | None = None
        self.beating = True
        self.enable_v: list[bool] = []

    def write(self, valve_v):
        if self.beating and self.word is not None:
            self.word.value += 1
        return super().write(valve_v)

    def set_safety_output(self, on):
        self.enable_v.append(on)
        return super().set_safety_output(on)


class JudgedSimClock(SimClock):
    """Simulated time with the pulse judged (a real-time loop's watch, run in lockstep)."""

    lockstep = False


def _pulsed_loop(make_loop) -> tuple[Loop, PulsedSim]:
    clock = JudgedSimClock()
    backend = PulsedSim(CONFIG, clock)
    loop = make_loop(backend=backend, clock=clock)
    backend.word = ctypes.c_int64.from_address(loop.shared.pulse_address())
    return loop, backend


def test_a_companion_whose_pulse_stops_latches_companion_silent_with_valves_null_in_its_timeout(
    make_loop,
):
    """Issue 29: a SIGKILLed companion's pulse stops at once; the kernel's teardown, which
    ``getppid`` waits for, took 0.2-0.7 s. The loop drops the enable and nulls the valves within
    ``loop.companion_timeout_ms`` (20 ms) plus one check (5 ms) of the last beat."""
    loop, backend = _pulsed_loop(make_loop)
    loop.request(Command.ENGAGE)
    assert loop.run_until(lambda: loop.state == LoopState.ENGAGED, 20.0)
    loop.request(Command.PLAY, SINE)
    loop.run(max_ticks=500, parent_pid=os.getppid())
    assert loop.fault == FaultCode.NONE and backend.enable_v[-1] is True
    backend.beating = False
    at = loop.ticks
    limit = round((CONFIG.loop.companion_timeout_ms * 1e-3 + 0.005) / CONFIG.loop.period_s)
    assert loop.run_until(lambda: loop.fault != FaultCode.NONE, 1.0)
    assert loop.fault == FaultCode.COMPANION_SILENT
    assert loop.ticks - at <= limit
    assert backend.enable_v[-1] is False
    assert list(loop.valve_v) == NULL_V
    assert not loop.finished  # silent is not gone: the companion may come back


def test_ack_of_companion_silent_is_refused_while_silent_and_taken_once_it_beats_again(make_loop):
    loop, backend = _pulsed_loop(make_loop)
    loop.run(max_ticks=50, parent_pid=os.getppid())
    backend.beating = False
    assert loop.run_until(lambda: loop.fault == FaultCode.COMPANION_SILENT, 1.0)
    loop.request(Command.ACK)
    loop.run_for(0.01)
    assert loop.fault == FaultCode.COMPANION_SILENT
    rejected = [(code, a, b) for _, code, a, b, _ in loop.events()]
    assert (EventCode.REJECTED, Command.ACK, Reject.CAUSE_PRESENT) in rejected
    backend.beating = True
    loop.run_for(0.01)
    loop.request(Command.ACK)
    loop.run_for(0.01)
    assert loop.fault == FaultCode.NONE


def test_a_pulse_that_beats_trips_nothing_over_a_minute_of_ticks(make_loop):
    loop, _ = _pulsed_loop(make_loop)
    loop.run(max_ticks=60_000, parent_pid=os.getppid())
    assert loop.fault == FaultCode.NONE


def test_in_real_time_the_same_loop_is_paced_by_the_clock(make_loop):
    clock = RealClock(CONFIG.loop.spin_s)
    loop = make_loop(backend=FlakySim(CONFIG), clock=clock)
    start = time.monotonic()
    assert loop.run_for(0.2) == 200
    assert time.monotonic() - start >= 0.2
    assert loop.stats.summary()["wake_us"]["samples"] == 200
