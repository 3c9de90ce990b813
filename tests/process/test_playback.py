"""Motion files played from the trajectory ring, the loop in lockstep on the simulated rig.

The companion's feeder and the loop share one region; the test interleaves them as the
daemon does (the feeder polls every 20 ticks) and stalls the feeder on purpose.
"""

from __future__ import annotations

import math
import tracemalloc
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from controller.companion.feeder import MotionFeeder
from controller.config.load import load
from controller.ipc.protocol import (
    BUFFER_MOTION,
    COL_MOTION,
    COL_R,
    COL_TICK,
    COL_U,
    BufferEnd,
    Command,
    EventCode,
    FaultCode,
    LoopState,
)
from controller.loop.cycle import Loop
from controller.rig.calibration import ValveCalibrator

from simrig import engaged_loop

SIM_YAML = Path(__file__).resolve().parents[2] / "config" / "sim.yaml"
CONFIG = load(SIM_YAML)
DT = CONFIG.loop.period_s
POLL_TICKS = 20  # the companion polls every 20 ms
NULL_V = [0.0] * 6
ValveCalibrator(CONFIG).null_into(NULL_V)
V_MAX = CONFIG.motion.extend_speed_max_m_s


@pytest.fixture
def loop() -> Iterator[Loop]:
    loop = engaged_loop(CONFIG, 0.5)
    loop.telemetry(), loop.events()
    yield loop
    loop.close()


def _legs_file(path: Path, duration_s: float, rate_hz: float = 500.0, amp_m: float = 0.02,
               offset_m: float = 0.0) -> Path:  # fmt: skip
    """All six legs: offset + a sine of 0.5 Hz (peak speed 0.063 m/s at 20 mm)."""
    lines = ["t_s," + ",".join(f"leg{n}_m" for n in range(1, 7))]
    for k in range(round(duration_s * rate_hz) + 1):
        t = k / rate_hz
        p = offset_m + amp_m * math.sin(math.pi * t)
        lines.append(f"{t:.6f}," + ",".join([f"{p:.9f}"] * 6))
    path.write_text("\n".join(lines) + "\n")
    return path


def _play(loop: Loop, feeder: MotionFeeder, seconds: float,
          stall: tuple[float, float] | None = None) -> None:  # fmt: skip
    """Tick the loop; the feeder polls every 20 ticks except during ``stall`` (from, length)."""
    for k in range(round(seconds / DT)):
        t = k * DT
        stalled = stall is not None and stall[0] <= t < stall[0] + stall[1]
        if k % POLL_TICKS == 0 and not stalled:
            feeder.poll()
        loop.run(max_ticks=1)


def _done(events: list) -> list[int]:
    """The BufferEnd reasons of every ring playback that ended."""
    return [b for _, c, a, b, _ in events if c == EventCode.MOTION_DONE and a == BUFFER_MOTION]


def _start(loop: Loop, path: Path, lead_s: float | None = None) -> MotionFeeder:
    feeder = MotionFeeder(CONFIG, loop.shared, lead_s=lead_s)
    feeder.load(str(path))
    feeder.start()
    return feeder


def test_a_leg_file_plays_from_the_ring_and_ends_at_its_last_sample(loop, tmp_path):
    feeder = _start(loop, _legs_file(tmp_path / "m.csv", 3.0))
    _play(loop, feeder, 3.5)
    rows, events = loop.telemetry(), loop.events()
    assert _done(events) == [BufferEnd.END]
    r = rows[:, COL_R : COL_R + 6]
    first = int(np.argmax(rows[:, COL_MOTION] == BUFFER_MOTION))  # takes sample 0
    t = np.arange(3000) * DT
    after_blend = t >= 0.5
    want = 0.02 * np.sin(math.pi * t[after_blend])
    assert np.max(np.abs(r[first : first + 3000][after_blend, 0] - want)) < 1e-6
    assert loop.state == LoopState.ENGAGED and loop.fault == FaultCode.NONE
    # It ends moving (-0.063 m/s): decelerates to rest beyond the last sample, then holds.
    assert np.ptp(r[-200:], axis=0).max() < 1e-9
    assert r[-1, 0] == pytest.approx(-0.5 * 0.02 * math.pi * 1.5 * 0.02 * math.pi, rel=0.02)


def test_a_companion_stall_of_100_ms_never_starves_the_loop_with_200_ms_ahead(loop, tmp_path):
    feeder = _start(loop, _legs_file(tmp_path / "m.csv", 3.0), lead_s=0.2)
    _play(loop, feeder, 3.5, stall=(1.0, 0.1))
    assert _done(loop.events()) == [BufferEnd.END]


def test_a_stall_longer_than_the_lead_lets_the_ring_run_dry_into_a_starved_halt(loop, tmp_path):
    feeder = _start(loop, _legs_file(tmp_path / "m.csv", 3.0), lead_s=0.2)
    _play(loop, feeder, 3.0, stall=(1.0, 0.25))
    assert _done(loop.events()) == [BufferEnd.STARVED]


def test_a_dry_ring_is_a_smooth_halt_to_rest_without_a_jump(loop, tmp_path):
    feeder = _start(loop, _legs_file(tmp_path / "m.csv", 3.0), lead_s=0.5)
    _play(loop, feeder, 3.0, stall=(0.6, 10.0))  # the feeder never comes back
    rows, events = loop.telemetry(), loop.events()
    assert _done(events) == [BufferEnd.STARVED]
    r = rows[:, COL_R : COL_R + 6]
    speed = np.diff(r, axis=0) / DT
    accel = np.diff(speed, axis=0) / DT
    assert np.abs(speed).max() < V_MAX
    assert np.abs(accel).max() < 1.5 * CONFIG.motion.halt_decel_m_s2
    assert np.abs(speed[-500:]).max() < 1e-9  # at rest and holding
    halt_tick = next(tick for tick, c, *_ in events if c == EventCode.BUFFER_HALT)
    k = int(np.searchsorted(rows[:, COL_TICK], halt_tick))
    du = np.abs(np.diff(rows[:, COL_U : COL_U + 6], axis=0)).max(axis=1)
    # the valves see no jump: through the halt (its 0.2 s) no more than a quarter above the
    # largest tick-to-tick change while playing (0.52 against 0.51 V; a jump of r by 1 mm alone
    # would be ~7 V through the far rule); the 1.9 s at rest after it are noise alone
    assert du[k - 5 : k + 200].max() <= 1.25 * du[: k - 5].max()
    assert loop.fault == FaultCode.NONE


def test_a_file_that_starts_away_from_the_held_pose_blends_in_without_a_jump(loop, tmp_path):
    feeder = _start(loop, _legs_file(tmp_path / "m.csv", 3.0, offset_m=0.01))
    _play(loop, feeder, 1.5)
    r = loop.telemetry()[:, COL_R : COL_R + 6]
    speed = np.diff(r, axis=0) / DT
    assert np.abs(speed).max() < V_MAX
    assert np.abs(np.diff(speed, axis=0)).max() / DT < 1.0  # speed continuous too
    assert r[-1, 0] == pytest.approx(0.01 + 0.02 * math.sin(math.pi * (1.5 - DT)), abs=1e-3)


def test_stop_blends_home_from_the_files_speed_without_a_jump(loop, tmp_path):
    feeder = _start(loop, _legs_file(tmp_path / "m.csv", 3.0))
    _play(loop, feeder, 2.0)  # the sine's steepest point: 0.063 m/s
    feeder.stop()
    _play(loop, feeder, 3.0)
    rows, events = loop.telemetry(), loop.events()
    assert _done(events) == [BufferEnd.STOPPED]
    r = rows[:, COL_R : COL_R + 6]
    assert r[-1] == pytest.approx(loop.seq.home_legs, abs=1e-12)
    speed = np.diff(r, axis=0)[round(1.9 / DT) :] / DT  # from just before the stop
    assert np.abs(speed).max() < 0.0635  # never faster than the file was
    assert np.abs(np.diff(speed, axis=0)).max() / DT <= 1.0001 * CONFIG.motion.halt_decel_m_s2
    assert np.abs(speed[-300:]).max() < 1e-9


def test_the_end_of_a_file_halts_smoothly_and_holds_where_it_rests(loop, tmp_path):
    feeder = _start(loop, _legs_file(tmp_path / "m.csv", 2.0))  # ends at its steepest point
    _play(loop, feeder, 3.0)
    rows, events = loop.telemetry(), loop.events()
    assert _done(events) == [BufferEnd.END]
    r = rows[:, COL_R : COL_R + 6]
    speed = np.diff(r, axis=0) / DT
    assert np.abs(np.diff(speed, axis=0)).max() / DT < 1.5 * CONFIG.motion.halt_decel_m_s2
    assert np.abs(speed[-300:]).max() < 1e-9
    assert r[-1, 0] > 0.001  # beyond the last sample (0): v·T/2, held there


def test_an_estop_during_ring_playback_nulls_the_valves_in_the_same_tick(loop, tmp_path):
    feeder = _start(loop, _legs_file(tmp_path / "m.csv", 3.0))
    _play(loop, feeder, 1.2)
    loop.request(Command.ESTOP)
    loop.run(max_ticks=1)
    assert loop.fault == FaultCode.ESTOP and loop.state == LoopState.FAULT
    assert list(loop.valve_v) == NULL_V
    assert _done(loop.events()) == [BufferEnd.FAULT]


def test_play_buffer_is_refused_outside_engaged_and_with_an_empty_ring(loop, tmp_path):
    loop.request(Command.PLAY_BUFFER, float(loop.shared.trajectory_open(2)))
    loop.run(max_ticks=1)
    rejected = [b for _, c, a, b, _ in loop.events() if c == EventCode.REJECTED]
    assert rejected and loop.seq.playing == -1


def test_ring_playback_allocates_nothing_that_outlives_a_tick(loop, tmp_path):
    feeder = _start(loop, _legs_file(tmp_path / "m.csv", 6.0), lead_s=0.5)
    _play(loop, feeder, 1.0)
    tracemalloc.start()
    try:
        _play(loop, feeder, 0.2)
        before = tracemalloc.take_snapshot()
        _play(loop, feeder, 1.0)  # one object kept per tick would be ≥ 1000 × 16 bytes
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    keep = [tracemalloc.Filter(True, "*/controller/loop/*"), tracemalloc.Filter(True, "*/ipc/*")]
    diff = after.filter_traces(keep).compare_to(before.filter_traces(keep), "lineno")
    grown = [d for d in diff if d.size_diff > 0]
    assert sum(d.size_diff for d in grown) < 1024, grown[:5]


def test_a_file_longer_than_the_ring_plays_to_its_end_and_so_does_the_next(loop, tmp_path):
    """A full prefill (8192 samples) used to be refused, and every later file with it."""
    long_file = _legs_file(tmp_path / "long.csv", 10.0, rate_hz=100.0)
    for _ in range(2):
        feeder = _start(loop, long_file)
        _play(loop, feeder, 10.6)
        assert _done(loop.events()) == [BufferEnd.END]
    assert loop.state == LoopState.ENGAGED and loop.fault == FaultCode.NONE


def test_a_refused_play_buffer_leaves_the_ring_empty_for_the_next_file(loop, tmp_path):
    start = loop.shared.trajectory_open(2)
    loop.shared.trajectory_write(np.zeros((100, 6)))
    loop.request(Command.PLAY_BUFFER, float(start + 5000))  # never written: refused
    loop.run(max_ticks=1)
    assert [a for _, c, a, _, _ in loop.events() if c == EventCode.REJECTED] == [
        Command.PLAY_BUFFER
    ]
    assert loop.shared.trajectory_level() == 0
