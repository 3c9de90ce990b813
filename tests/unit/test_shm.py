"""The shared region: commands, setpoint, events, telemetry, heartbeat, across processes."""

from __future__ import annotations

import array
import mmap
import multiprocessing
from collections.abc import Iterator

import numpy as np
import pytest

from controller.ipc import region
from controller.ipc.protocol import (
    COL_ADAPT,
    COL_TICK,
    COL_TRUE_STROKE,
    N_COLUMNS,
    TELEMETRY_COLUMNS,
    Command,
    EventCode,
    FaultCode,
    LoopState,
    fault_message,
)
from controller.ipc.region import CMD_SLOTS, H_ESTOP_SOCKET, H_SP_SEQ, HAL_SLOTS, Shared


@pytest.fixture
def pair() -> Iterator[tuple[Shared, Shared]]:
    """(loop side, companion side) of one small region."""
    owner = Shared.create(telemetry_rows=8, event_slots=4)
    other = Shared.attach(owner.name)
    yield owner, other
    other.close()
    owner.close()
    owner.unlink()


def _row(tick: int) -> array.array:
    row = array.array("d", bytes(8 * N_COLUMNS))
    row[COL_TICK] = tick
    return row


def test_no_command_polls_none(pair):
    loop, _ = pair
    assert loop.poll_command() is None


def test_commands_arrive_once_in_order_with_their_argument(pair):
    loop, companion = pair
    companion.send_command(Command.ENGAGE)
    companion.send_command(Command.PLAY, 3.0)
    assert loop.poll_command() == (Command.ENGAGE, 0.0)
    assert loop.poll_command() == (Command.PLAY, 3.0)
    assert loop.poll_command() is None


def test_a_full_command_queue_refuses_instead_of_overwriting(pair):
    _, companion = pair
    for _ in range(CMD_SLOTS):
        companion.send_command(Command.ACK)
    with pytest.raises(BufferError, match="not taking commands"):
        companion.send_command(Command.ESTOP)


def test_setpoint_is_none_until_written(pair):
    loop, _ = pair
    out = [7.0] * 6
    assert loop.read_setpoint(out) == -1
    assert out == [7.0] * 6


def test_setpoint_round_trips_mode_and_values(pair):
    loop, companion = pair
    companion.write_setpoint(2, [0.01, 0.02, 0.03, 0.04, 0.05, 0.06])
    out = [0.0] * 6
    assert loop.read_setpoint(out) == 2
    assert out == [0.01, 0.02, 0.03, 0.04, 0.05, 0.06]


def test_setpoint_being_written_is_not_read(pair):
    loop, companion = pair
    companion.write_setpoint(1, [1.0] * 6)
    companion._hdr[H_SP_SEQ] += 1  # the writer is half-way through (odd sequence)
    out = [0.0] * 6
    assert loop.read_setpoint(out) == -1
    assert out == [0.0] * 6


def test_setpoint_needs_six_values(pair):
    _, companion = pair
    with pytest.raises(ValueError, match="six values"):
        companion.write_setpoint(2, [0.0] * 5)


def test_events_carry_tick_code_arguments_and_value(pair):
    loop, companion = pair
    loop.push_event(42, EventCode.FAULT, FaultCode.SENSOR_RANGE, 3, 0.0125)
    assert companion.drain_events() == [(42, EventCode.FAULT, FaultCode.SENSOR_RANGE, 3, 0.0125)]
    assert companion.drain_events() == []


def test_a_full_event_ring_drops_the_new_event_and_counts_it(pair):
    loop, companion = pair
    for tick in range(6):
        loop.push_event(tick, EventCode.OVERRUN, 1, 1, 0.0)
    assert [e[0] for e in companion.drain_events()] == [0, 1, 2, 3]
    assert companion.events_dropped() == 2


def test_hal_events_carry_the_tick_and_the_backend_s_four_ints(pair):
    loop, companion = pair
    loop.push_hal_event(812, 4, 2, 0x2310, 3)
    assert companion.drain_hal_events() == [(812, 4, 2, 0x2310, 3)]
    assert companion.drain_hal_events() == []


def test_a_full_hal_event_ring_drops_the_new_event_and_counts_it(pair):
    loop, companion = pair
    for tick in range(HAL_SLOTS + 3):
        loop.push_hal_event(tick, 1, 0x281, 3, 0)
    drained = companion.drain_hal_events()
    assert [e[0] for e in drained] == list(range(HAL_SLOTS))
    assert companion.hal_events_dropped() == 3


def test_telemetry_rows_drain_oldest_first_as_a_copy(pair):
    loop, companion = pair
    for tick in range(3):
        loop.write_telemetry(_row(tick))
    rows = companion.drain_telemetry()
    assert rows.shape == (3, N_COLUMNS)
    assert list(rows[:, COL_TICK]) == [0, 1, 2]
    loop.write_telemetry(_row(99))
    assert rows[0, COL_TICK] == 0
    assert list(companion.drain_telemetry()[:, COL_TICK]) == [99]


def test_telemetry_the_reader_missed_is_counted_not_returned_stale(pair):
    loop, companion = pair
    for tick in range(20):
        loop.write_telemetry(_row(tick))
    rows = companion.drain_telemetry()
    assert list(rows[:, COL_TICK]) == list(range(20 - len(rows), 20))
    assert companion.dropped_rows == 20 - len(rows)
    assert len(rows) >= 7


def test_telemetry_row_view_then_commit(pair):
    loop, companion = pair
    view = loop.telemetry_row()
    view[COL_TICK] = 5.0
    del view
    loop.commit_telemetry()
    assert companion.drain_telemetry()[0, COL_TICK] == 5.0


def test_heartbeat_and_state_are_seen_by_the_other_side(pair):
    loop, companion = pair
    loop.beat()
    loop.beat()
    loop.set_state(LoopState.FAULT, FaultCode.ESTOP)
    assert companion.heartbeat() == 2
    assert companion.state() == (LoopState.FAULT, FaultCode.ESTOP)


def test_exit_code_is_none_until_the_loop_exits(pair):
    loop, companion = pair
    assert companion.exit_code() is None
    loop.mark_exited(4)
    assert companion.exit_code() == 4
    assert companion.state()[0] == LoopState.EXITED


def test_messages_are_kept_line_by_line(pair):
    loop, companion = pair
    loop.post_message("SCHED_FIFO refused")
    loop.post_message("mlockall refused\n")
    assert companion.read_messages() == ["SCHED_FIFO refused", "mlockall refused"]


def test_attach_refuses_a_region_that_is_not_ours():
    from multiprocessing import shared_memory

    foreign = shared_memory.SharedMemory(create=True, size=4096)
    try:
        with pytest.raises(ValueError, match="not a stewartd"):
            Shared.attach(foreign.name)
    finally:
        foreign.close()
        foreign.unlink()


def test_every_fault_code_has_a_message():
    for code in FaultCode:
        assert fault_message(code) and "unknown" not in fault_message(code)
    assert "unknown fault code 99" in fault_message(99)


def test_telemetry_columns_are_named_once_each():
    assert len(set(TELEMETRY_COLUMNS)) == N_COLUMNS == len(TELEMETRY_COLUMNS)


def test_stats_block_is_shared_in_place(pair):
    loop, companion = pair
    loop.stats_block.record_wake(3_500)
    assert companion.stats()["wake_us"]["samples"] == 1
    assert companion.stats()["wake_us"]["p50"] == 4.0


def _child(name: str) -> None:
    shared = Shared.attach(name)
    cmd = shared.poll_command()
    shared.push_event(1, EventCode.STATE, int(cmd[0]), 0, cmd[1])
    for _ in range(10):
        shared.beat()
    shared.close()


def test_another_process_sees_the_same_region():
    with Shared.create(telemetry_rows=4, event_slots=4) as shared:
        shared.send_command(Command.PARK, 1.5)
        proc = multiprocessing.get_context("spawn").Process(target=_child, args=(shared.name,))
        proc.start()
        proc.join(30)
        assert proc.exitcode == 0
        assert shared.heartbeat() == 10
        assert shared.drain_events() == [(1, EventCode.STATE, Command.PARK, 0, 1.5)]


def test_drained_telemetry_is_float64():
    with Shared.create(telemetry_rows=4, event_slots=4) as shared:
        shared.write_telemetry(_row(1))
        assert shared.drain_telemetry().dtype == np.float64


def test_publish_ends_a_tick_with_row_state_tick_and_heartbeat(pair):
    loop, companion = pair
    row = _row(7)
    for k in range(N_COLUMNS):
        row[k] += 0.5 + k  # every column its own value: a shifted or dropped one shows
    adapt = row[COL_ADAPT:COL_TRUE_STROKE]
    loop.publish(LoopState.ENGAGED, FaultCode.NONE, 7, adapt, *row[:COL_ADAPT],
                 *row[COL_TRUE_STROKE:])  # fmt: skip
    assert list(companion.drain_telemetry()[0]) == list(row)
    assert companion.state() == (LoopState.ENGAGED, FaultCode.NONE)
    assert (companion.tick(), companion.heartbeat()) == (7, 1)


def test_close_does_not_raise_while_a_row_view_is_still_held():
    shared = Shared.create(telemetry_rows=4, event_slots=4)
    view = shared.telemetry_row()
    shared.close()
    shared.unlink()
    del view


def test_the_region_size_in_docs_operating_is_the_size_the_daemon_allocates():
    """Issue 25 §5: the docs said 16 MB of a 43 MiB region. The default region (65 536
    telemetry rows, 1024 event slots, as the daemon creates it) against the figures there."""
    import re
    from pathlib import Path

    from controller.ipc import region
    from controller.ipc.protocol import N_COLUMNS

    layout = region._layout(65536, 1024)
    text = (Path(__file__).resolve().parents[2] / "docs" / "operating.md").read_text()
    said = re.search(r"region between the two processes \((\d+) MiB at the default (\d+)", text)
    assert said, "docs/operating.md no longer states the region's size"
    assert int(said[1]) == round(layout["end"] / 2**20) and int(said[2]) == N_COLUMNS
    ring = re.search(r"telemetry ring is ([\d.]+) MiB", text)
    assert float(ring[1]) == round((layout["stats"] - layout["tel"]) / 2**20, 1)


def _bump_estop_socket_word(name: str) -> None:
    """What the e-stop socket's listener does: its own mapping of the header, one word +1."""
    with open(name, "r+b") as f, mmap.mmap(f.fileno(), mmap.PAGESIZE) as m:
        hdr = memoryview(m).cast("q")
        hdr[H_ESTOP_SOCKET] += 1
        hdr.release()


def test_an_estop_socket_request_is_taken_once_by_the_loop(pair):
    loop, _ = pair
    assert not loop.take_estop()
    _bump_estop_socket_word(loop.name)
    assert loop.take_estop()
    assert not loop.take_estop()


def test_an_estop_socket_request_made_while_no_loop_ran_is_taken_by_the_next_loop(pair):
    """A set_gains restart: the request lands between two loops; the new one latches it at
    its first tick, and a request the old loop took is not taken again."""
    old, companion = pair
    _bump_estop_socket_word(old.name)
    assert old.take_estop()
    _bump_estop_socket_word(old.name)  # no loop ticks now
    new = Shared.attach(companion.name)
    try:
        assert new.take_estop()
        assert not new.take_estop()
        again = Shared.attach(companion.name)
        assert not again.take_estop()
        again.close()
    finally:
        new.close()


def test_the_header_words_are_distinct_and_inside_the_header():
    """Two changes that each add a header word must not silently share one."""
    words = {name: value for name, value in vars(region).items()
             if name.startswith("H_") and isinstance(value, int)}  # fmt: skip
    assert len(set(words.values())) == len(words), words
    assert max(words.values()) < region.HEADER_WORDS
