"""The loop's overruns in the daemon's log: the first of a burst at once, the rest a second.

The loop pushes one OVERRUN event per late tick; on a starved machine the daemon logged one
record each (hundreds a second into the journal, the socket's subscribers and the console).
"""

from __future__ import annotations

from typing import Any

from controller.companion.loop_view import LoopView
from controller.ipc.protocol import EventCode, FaultCode

PERIOD_S = 0.001


class RecordingLog:
    def __init__(self) -> None:
        self.records: list[tuple[str, str, dict[str, Any]]] = []

    def __getattr__(self, level: str) -> Any:
        return lambda event, **fields: self.records.append((level, event, fields))


def starved(view: LoopView, first_tick: int, ticks: int, late_s: float = 0.0012) -> None:
    """``ticks`` late ticks in a row from ``first_tick``, one deadline skipped each."""
    for n in range(ticks):
        view.on_event(first_tick + n, EventCode.OVERRUN, n + 1, 1, late_s)


def overrun_records(log: RecordingLog) -> list[dict[str, Any]]:
    return [fields for _, event, fields in log.records if event == "overrun"]


def test_a_second_of_late_ticks_is_two_records_the_first_at_once_then_the_tally():
    log = RecordingLog()
    view = LoopView(None, None, log, PERIOD_S)
    view.on_event(5000, EventCode.OVERRUN, 1, 40, 0.041)  # a 40 ms stall of the VM
    assert overrun_records(log) == [
        {"tick": 5000, "count": 1, "consecutive": 1, "skipped": 40, "misses": 40, "late_s": 0.041}
    ]
    starved(view, 5001, 998)
    assert len(log.records) == 1  # counted, not logged
    view.flush_overruns(4999)  # the published tick, one behind the event's
    view.flush_overruns(5999)
    assert len(log.records) == 1  # the window is still open at tick 5999
    view.flush_overruns(6000)
    [_, tally] = overrun_records(log)
    assert tally == {"tick": 5998, "count": 998, "consecutive": 998, "skipped": 1, "misses": 998,
                     "late_s": 0.0012, "from_tick": 5001, "window_s": 1.0}  # fmt: skip
    assert [level for level, _, _ in log.records] == ["warning", "warning"]


def test_a_loop_late_every_tick_for_five_seconds_logs_one_record_a_second():
    log = RecordingLog()
    view = LoopView(None, None, log, PERIOD_S)
    starved(view, 1000, 5000)
    view.flush_overruns(6000)
    records = overrun_records(log)
    assert [r["count"] for r in records] == [1, 999, 1000, 1000, 1000, 1000]
    assert sum(r["count"] for r in records) == 5000
    assert sum(r["misses"] for r in records) == 5000


def test_an_overrun_after_a_quiet_second_is_logged_at_once_again():
    log = RecordingLog()
    view = LoopView(None, None, log, PERIOD_S)
    starved(view, 1000, 3)
    view.flush_overruns(2000)
    view.on_event(3000, EventCode.OVERRUN, 1, 7, 0.0075)
    shown = [(r["count"], r["tick"]) for r in overrun_records(log)]
    assert shown == [(1, 1000), (2, 1002), (1, 3000)]


def test_a_fault_in_a_burst_logs_the_tally_before_the_fault():
    log = RecordingLog()
    view = LoopView(None, None, log, PERIOD_S)
    starved(view, 1000, 12)
    view.on_event(1012, EventCode.FAULT, FaultCode.OVERRUN, 0, 0.012)
    assert [(event, fields.get("count")) for _, event, fields in log.records] == [
        ("overrun", 1), ("overrun", 11), ("fault", None)]  # fmt: skip


def test_the_tally_is_logged_when_the_daemon_flushes_at_exit():
    log = RecordingLog()
    view = LoopView(None, None, log, PERIOD_S)
    starved(view, 1000, 5)
    view.flush_overruns()
    assert [r["count"] for r in overrun_records(log)] == [1, 4]
    view.flush_overruns()
    assert len(log.records) == 2


def test_a_loop_restarted_for_new_gains_ticks_from_zero_and_closes_the_window():
    log = RecordingLog()
    view = LoopView(None, None, log, PERIOD_S)
    starved(view, 90_000, 3)
    view.on_event(10, EventCode.OVERRUN, 1, 2, 0.002)  # the new loop's tick 10
    shown = [(r["count"], r["tick"]) for r in overrun_records(log)]
    assert shown == [(1, 90_000), (2, 90_002), (1, 10)]
