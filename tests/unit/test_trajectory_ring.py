"""The trajectory ring: companion writes ahead, the loop takes one sample a tick."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from controller.ipc.protocol import SetpointMode
from controller.ipc.region import TRJ_SLOTS, Shared


@pytest.fixture
def pair() -> Iterator[tuple[Shared, Shared]]:
    """(loop side, companion side) of one region."""
    owner = Shared.create(telemetry_rows=8, event_slots=4)
    other = Shared.attach(owner.name)
    yield owner, other
    other.close()
    owner.close()
    owner.unlink()


def _samples(n: int, first: int = 0) -> np.ndarray:
    return np.arange(first, first + n, dtype=float)[:, None] * np.ones(6)


def test_samples_come_out_in_order_then_the_end_reads_as_the_end(pair):
    loop, companion = pair
    start = companion.trajectory_open(SetpointMode.LEGS)
    assert companion.trajectory_write(_samples(3), last=True) == 3
    out = [0.0] * 6
    assert loop.trajectory_begin(start, out) == SetpointMode.LEGS and out == [0.0] * 6
    got = []
    while loop.trajectory_next(out) == 1:
        got.append(out[0])
    assert got == [0.0, 1.0, 2.0]
    assert loop.trajectory_next(out) == -1


def test_the_loop_reads_the_next_sample_ahead_without_taking_it(pair):
    loop, companion = pair
    start = companion.trajectory_open(SetpointMode.LEGS)
    companion.trajectory_write(_samples(2), last=True)
    out, ahead = [0.0] * 6, [9.0] * 6
    loop.trajectory_begin(start, out)
    assert loop.trajectory_next(out) == 1 and loop.trajectory_peek(ahead) == 1
    assert ahead[0] == 1.0
    assert loop.trajectory_next(out) == 1 and out[0] == 1.0
    assert loop.trajectory_peek(ahead) == 0 and ahead[0] == 1.0


def test_an_empty_ring_before_the_end_reads_as_dry_not_as_the_end(pair):
    loop, companion = pair
    start = companion.trajectory_open(SetpointMode.POSE)
    companion.trajectory_write(_samples(1))
    out = [0.0] * 6
    loop.trajectory_begin(start, out)
    assert loop.trajectory_next(out) == 1
    assert loop.trajectory_next(out) == 0
    companion.trajectory_write(_samples(1, first=1), last=True)
    assert loop.trajectory_next(out) == 1 and out[0] == 1.0
    assert loop.trajectory_next(out) == -1


def test_the_companion_never_overwrites_samples_the_loop_has_not_taken(pair):
    loop, companion = pair
    start = companion.trajectory_open(SetpointMode.LEGS)
    assert companion.trajectory_write(_samples(TRJ_SLOTS + 10)) == TRJ_SLOTS
    assert companion.trajectory_space() == 0
    out = [0.0] * 6
    loop.trajectory_begin(start, out)
    loop.trajectory_next(out)
    assert companion.trajectory_write(_samples(5, first=TRJ_SLOTS)) == 1


def test_a_start_index_that_was_never_written_is_refused(pair):
    loop, companion = pair
    start = companion.trajectory_open(SetpointMode.LEGS)
    out = [0.0] * 6
    assert loop.trajectory_begin(start, out) == -1  # nothing written yet
    companion.trajectory_write(_samples(2))
    assert loop.trajectory_begin(start + 5, out) == -1


def test_dropping_the_rest_frees_the_ring_for_the_next_trajectory(pair):
    loop, companion = pair
    start = companion.trajectory_open(SetpointMode.LEGS)
    companion.trajectory_write(_samples(100))
    loop.trajectory_begin(start, [0.0] * 6)
    loop.trajectory_drop()
    assert companion.trajectory_level() == 0 and companion.trajectory_space() == TRJ_SLOTS


def test_a_setpoint_is_read_once_when_it_is_new(pair):
    loop, companion = pair
    out = [0.0] * 6
    companion.write_setpoint(SetpointMode.POSE, [1.0] * 6)
    assert loop.read_new_setpoint(out) == SetpointMode.POSE
    assert loop.read_new_setpoint(out) == -1
    companion.write_setpoint(SetpointMode.POSE, [2.0] * 6)
    assert loop.read_new_setpoint(out) == SetpointMode.POSE and out == [2.0] * 6
