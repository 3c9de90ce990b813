"""The loop's events as log records: one table, EventCode → (level, record name, fields).

The fields of each event (``a``, ``b``, ``value``) mean what
:class:`~controller.ipc.protocol.EventCode` says; here they get names and units.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from controller.ipc.protocol import (
    BUFFER_MOTION,
    HOME_MOTION,
    BufferEnd,
    Command,
    EventCode,
    FaultCode,
    LoopState,
    Reject,
    fault_message,
)
from controller.rig.motions import MOTION_NAMES

__all__ = [
    "COMMAND_SOURCES",
    "OVERRUN_WINDOW_S",
    "OverrunTally",
    "Record",
    "enum_name",
    "event_record",
    "log_command",
    "motion_name",
]

# The run plan, a stop signal, the operator socket, a restart of the loop for new gains.
COMMAND_SOURCES = ("run", "signal", "socket", "set_gains", "commission")

Record = tuple[str, str, dict[str, Any]]


def motion_name(index: int) -> str:
    """The name of built-in motion ``index`` (``file``: the ring, ``home``), else the number."""
    if index == BUFFER_MOTION:
        return "file"
    if index == HOME_MOTION:
        return "home"
    return MOTION_NAMES[index] if 0 <= index < len(MOTION_NAMES) else str(index)


# EventCode → (level, record name, fields) of its log record (a, b, value: controller.ipc).
_EVENT_RECORDS: dict[int, Callable[[int, int, float], tuple[str, str, dict[str, Any]]]] = {
    EventCode.STATE: lambda a, b, v: (
        "info", "state", {"state": enum_name(LoopState, a), "previous": enum_name(LoopState, b)}
    ),
    EventCode.FAULT: lambda a, b, v: (
        "error", "fault",
        {"code": enum_name(FaultCode, a), "message": fault_message(a), "leg": b, "value": v},
    ),
    EventCode.OVERRUN: lambda a, b, v: (
        "warning", "overrun", {"consecutive": a, "skipped": b, "late_s": v}
    ),
    EventCode.MOTION_STARTED: lambda a, b, v: (
        "info", "motion_started", {"motion": motion_name(a), "duration_s": v}
    ),
    EventCode.MOTION_DONE: lambda a, b, v: (
        "info", "motion_done", {"motion": motion_name(a), "reason": enum_name(BufferEnd, b).lower()}
    ),
    EventCode.REJECTED: lambda a, b, v: (
        "warning", "command_rejected",
        {"command": enum_name(Command, a), "reason": enum_name(Reject, b), "arg": v},
    ),
    EventCode.FAULT_CLEARED: lambda a, b, v: (
        "info", "fault_cleared", {"code": enum_name(FaultCode, a)}
    ),
    EventCode.LOOP_STARTED: lambda a, b, v: (
        "info", "loop_running", {"realtime": bool(a), "period_s": v}
    ),
    EventCode.LOOP_EXIT: lambda a, b, v: ("info", "loop_exiting", {"exitcode": a}),
    EventCode.SHUTDOWN_TIMEOUT: lambda a, b, v: ("error", "shutdown_timeout", {"parking_s": v}),
    EventCode.VALVE_BIAS: lambda a, b, v: (
        "warning" if b else "info", "valve_bias",
        {"leg": a, "raised": bool(b), "mean_v": v,
         "meaning": "mean valve command while holding: drifting null or leaking seal"},
    ),
    EventCode.LEG_DRIFT: lambda a, b, v: (
        "warning", "leg_drift",
        {"leg": a, "position_m": b * 1e-6, "speed_m_s": v,
         "meaning": "the leg moves with the valves null: a drifted null, a stuck spool, a leak"},
    ),
    EventCode.LEG_DRIFT_ENDED: lambda a, b, v: (
        "info", "leg_drift_ended", {"leg": a, "position_m": b * 1e-6, "travel_m": v}
    ),
    EventCode.BUFFER_HALT: lambda a, b, v: (
        "warning" if a in (BufferEnd.STARVED, BufferEnd.FAULT) else "info", "buffer_halt",
        {"reason": enum_name(BufferEnd, a).lower(), "samples_played": b, "halt_s": v,
         "meaning": "the motion file's playback decelerates to rest"},
    ),
}  # fmt: skip


def enum_name(enum: type, value: int) -> str:
    try:
        return enum(value).name
    except ValueError:
        return str(value)


def event_record(code: int, a: int, b: int, value: float) -> Record:
    """(level, record name, fields) of one event; unknown codes are logged, not raised."""
    make = _EVENT_RECORDS.get(code)
    if make is None:
        return "warning", "event", {"code": code, "a": a, "b": b, "value": value}
    return make(a, b, value)


OVERRUN_WINDOW_S = 1.0
"""A burst of overruns is logged as one record per this much loop time (seconds)."""


class OverrunTally:
    """The loop's OVERRUN events (one per late tick) as at most one log record a second.

    The first overrun after a quiet second is logged at once (``count`` 1), so a stall shows
    when it happens; the ones after it in the next ``window_s`` of loop time are one record
    at the window's end: ``count`` overruns, ``misses`` deadlines skipped in all, the worst
    ``skipped`` and ``late_s``, the longest run of ``consecutive`` late ticks, ``from_tick``.
    A starved loop overran every tick, and one record each flooded the journal and the
    console (hundreds a second). Windows are counted in ticks, so lockstep runs tally alike.
    """

    def __init__(self, period_s: float, window_s: float = OVERRUN_WINDOW_S) -> None:
        self.window_ticks = max(1, round(window_s / period_s))
        self.window_s = window_s
        self._until: int | None = None  # the open window ends at this tick
        self._last_tick: int | None = None
        self._clear()

    def _clear(self) -> None:
        self.count = self.misses = self.skipped = self.consecutive = 0
        self.late_s, self.from_tick, self.to_tick = 0.0, 0, 0

    def add(self, tick: int, consecutive: int, skipped: int, late_s: float) -> list[Record]:
        """The records to log for one OVERRUN event at ``tick``, oldest first (often none)."""
        out = self.due(tick)
        last, self._last_tick = self._last_tick, tick
        if self._until is None:
            self._until = tick + self.window_ticks
            quiet = last is None or not 0 <= tick - last < self.window_ticks
            if quiet:
                fields = {"tick": tick, "count": 1, "consecutive": consecutive,
                          "skipped": skipped, "misses": skipped, "late_s": late_s}  # fmt: skip
                return [*out, ("warning", "overrun", fields)]
        if not self.count:
            self.from_tick = tick
        self.count += 1
        self.misses += skipped
        self.skipped = max(self.skipped, skipped)
        self.consecutive = max(self.consecutive, consecutive)
        self.late_s = max(self.late_s, late_s)
        self.to_tick = tick
        return out

    def due(self, tick: int) -> list[Record]:
        """The window's record if the loop is at ``tick`` past its end, or a window back (a
        new loop process counts from 0). The published tick may be one behind the events'."""
        if self._until is None or self._until - 2 * self.window_ticks <= tick < self._until:
            return []
        return self.flush()

    def flush(self) -> list[Record]:
        """Close the window now (before another event, at exit): its record, if it counted."""
        self._until = None
        if not self.count:
            return []
        fields = {"count": self.count, "consecutive": self.consecutive, "skipped": self.skipped,
                  "misses": self.misses, "late_s": self.late_s, "from_tick": self.from_tick,
                  "window_s": self.window_s}  # fmt: skip
        record = ("warning", "overrun", {"tick": self.to_tick, **fields})
        self._clear()
        return [record]


def log_command(log: Any, command: int, arg: float = 0.0, *, source: str, **fields: Any) -> None:
    """The record of one command sent to the loop, saying who asked for it.

    ``source`` is one of :data:`COMMAND_SOURCES` (the run plan, a signal, the operator
    socket); ``fields`` add context (e.g. the socket peer). Every path that writes the
    command ring logs through here, so the log says who asked for what.
    """
    if source not in COMMAND_SOURCES:
        raise ValueError(f"command source {source!r}; allowed: {', '.join(COMMAND_SOURCES)}")
    name = enum_name(Command, int(command))
    log.info("command", command=name, arg=arg, source=source, **fields)
