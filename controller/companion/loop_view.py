"""What the companion knows of the loop: its state, fault, motion and verdicts, from its events.

:class:`LoopView` is fed by the fan-out (:mod:`.fanout`): each event the loop pushed
becomes a log record and updates the view; the newest telemetry row is kept for
``status``. The run plan waits on it, the operator answers from it; it sends nothing.
Not real-time.
"""

from __future__ import annotations

import collections
import math
import time
from typing import TYPE_CHECKING, Any

from controller.companion.events import OverrunTally, Record, enum_name, event_record, motion_name
from controller.ipc.protocol import (
    BUFFER_MOTION,
    COL_TICK,
    BufferEnd,
    Command,
    EventCode,
    FaultCode,
    LoopState,
    fault_message,
)

if TYPE_CHECKING:
    import numpy as np

    from controller.companion.feeder import MotionFeeder
    from controller.companion.hal_log import HalLog

__all__ = ["LoopView"]

_DETAILED = (FaultCode.HAL_READ, FaultCode.HAL_WRITE, FaultCode.SENSOR_FOLLOWS)
"""Faults whose text carries the detail (the backend's words, or the channels)."""
_WARNINGS = (EventCode.VALVE_BIAS, EventCode.LEG_DRIFT, EventCode.LEG_DRIFT_ENDED)
"""Events that change the status line's warnings."""


class LoopView:
    """The loop as its events and telemetry tell it (``period_s``: one tick, seconds)."""

    def __init__(self, feeder: MotionFeeder, hal: HalLog, log: Any, period_s: float) -> None:
        self.feeder, self.hal, self.log, self.period_s = feeder, hal, log, period_s
        self.state, self.fault = int(LoopState.OFF), int(FaultCode.NONE)
        self.fault_text: str | None = None
        self.fault_leg, self.fault_value = 0, math.nan
        self.fault_detail: str | None = None  # the backend's words for a HAL fault
        self.latched = False
        self.motion: tuple[str, int, float] | None = None  # name, start tick, duration (s)
        self.motion_done = False
        self.last_motion: dict[str, str] | None = None  # the last MOTION_DONE: name, reason
        self.rejected: tuple[int, int] | None = None
        self.rejections: collections.deque[tuple[int, int, int]] = collections.deque(maxlen=64)
        self.drained_hb = 0  # the heartbeat when the events were last drained
        self.last_row: np.ndarray | None = None
        self.engaged_at: float | None = None
        self.diagnostics: dict[int, float] = {}  # leg → mean valve command while holding (V)
        self.drifting: dict[int, tuple[float, float]] = {}
        """Legs reported moving with the valves null: leg → (position m, speed m/s)."""
        self.warnings: list[str] = []
        self.overruns = OverrunTally(period_s)

    def on_state(self, state: int, fault: int) -> None:
        if state == LoopState.ENGAGED and self.state != LoopState.ENGAGED:
            self.engaged_at = time.monotonic()
        self.state, self.fault = state, fault

    def loop_restarting(self) -> None:
        """set_gains: a new loop process starts; its READY is news again."""
        self.state = int(LoopState.OFF)

    def loop_gone(self, fault_text: str) -> None:
        """The supervisor found the loop dead or hung (valves nulled)."""
        self.state, self.fault = int(LoopState.FAULT), int(FaultCode.LOOP_DIED)
        self.fault_text = fault_text

    def since_engage_s(self) -> float | None:
        if self.state != LoopState.ENGAGED or self.engaged_at is None:
            return None
        return time.monotonic() - self.engaged_at

    def motion_progress_s(self, row: np.ndarray) -> float:
        return (float(row[COL_TICK]) - self.motion[1]) * self.period_s

    def on_event(self, tick: int, code: int, a: int, b: int, value: float) -> bool:
        """One event from the loop: logged, and the view updated; True if a warning of the
        status line changed (VALVE_BIAS, LEG_DRIFT, LEG_DRIFT_ENDED).

        Overruns are tallied (:class:`OverrunTally`); any other event logs the tally first,
        so the records stay in the loop's order."""
        if code == EventCode.OVERRUN:
            self._log(self.overruns.add(tick, a, b, value))
            return False
        self.flush_overruns()
        detail, motion = None, self.motion
        if code == EventCode.VALVE_BIAS:
            if b:
                self.diagnostics[a] = value
            else:
                self.diagnostics.pop(a, None)
        elif code == EventCode.LEG_DRIFT:
            self.drifting[a] = (b * 1e-6, value)
        elif code == EventCode.LEG_DRIFT_ENDED:
            self.drifting.pop(a, None)
        elif code == EventCode.FAULT_CLEARED:
            self.latched = False
            self.fault_text = self.fault_detail = None  # ack: status no longer shows it
        elif code == EventCode.FAULT:
            detail = self._on_fault(tick, a, b, value)
        elif code == EventCode.MOTION_DONE:
            self.motion_done = True
            name = self.motion[0] if self.motion is not None else motion_name(a)
            self.last_motion = {"motion": name, "reason": enum_name(BufferEnd, b).lower()}
            self.motion = None
            self.feeder.ended()
        elif code == EventCode.MOTION_STARTED:
            self.motion = motion = self._motion_started(a, tick, value)
        elif code == EventCode.REJECTED:
            if a == Command.PLAY_BUFFER:
                self.feeder.ended()
            self.rejected = (a, b)
            self.rejections.append((self.drained_hb, a, b))
        level, name, fields = event_record(code, a, b, value)
        if detail:
            fields["detail"] = detail
        if code == EventCode.MOTION_DONE:
            fields["motion"] = self.last_motion["motion"]
        elif code == EventCode.MOTION_STARTED and motion is not None:
            fields["motion"] = motion[0]  # a file motion by its file name, not BUFFER_MOTION
        getattr(self.log, level)(name, tick=tick, **fields)
        return code in _WARNINGS

    def flush_overruns(self, heartbeat: int | None = None) -> None:
        """Log the overruns tallied so far: at once, or (``heartbeat``: the loop's tick) only
        once their window has passed."""
        tally = self.overruns
        self._log(tally.flush() if heartbeat is None else tally.due(heartbeat))

    def _log(self, records: list[Record]) -> None:
        for level, name, fields in records:
            getattr(self.log, level)(name, **fields)

    def _on_fault(self, tick: int, code: int, leg: int, value: float) -> str | None:
        self.latched = True
        on_leg = f" (leg {leg})" if leg else ""
        self.fault_text = f"FAULT {enum_name(FaultCode, code)}{on_leg}: {fault_message(code)}"
        self.fault_leg, self.fault_value = leg, value
        detail = self.hal.cause(tick) if code in (FaultCode.HAL_READ, FaultCode.HAL_WRITE) else None
        if code == FaultCode.SENSOR_FOLLOWS and 1 <= leg <= 6 and 1 <= value <= 6:
            followed = int(value)
            detail = (
                f"leg {leg}'s reading ({self.hal.sensor_label(leg - 1)}) follows leg "
                f"{followed}'s ({self.hal.sensor_label(followed - 1)}): its wire is likely "
                "open (no pull-down), reading the channel converted before it"
            )
        if detail:
            self.fault_text += f": {detail}"
        self.fault_detail = detail
        return detail

    def _motion_started(self, index: int, tick: int, value: float) -> tuple[str, int, float]:
        """(name, start tick, duration) of what MOTION_STARTED announces (ring: the file)."""
        loaded = self.feeder.loaded
        if index == BUFFER_MOTION and loaded is not None:
            return loaded.name, tick, loaded.duration_s
        return motion_name(index), tick, value

    def status_text(self, ticks: int, overruns: int) -> str:
        """systemd's STATUS= line: the state (and fault), ticks, drift and valve-bias warnings."""
        text = enum_name(LoopState, self.state)
        if self.state == LoopState.FAULT:
            text += f" {enum_name(FaultCode, self.fault)}: {fault_message(self.fault)}"
            if self.fault_detail and self.fault in _DETAILED:
                text += f": {self.fault_detail}"
        text = f"{text} · {ticks} ticks, {overruns} overruns"
        if self.drifting:
            legs = ", ".join(f"leg {n} {v * 1e3:+.1f} mm/s at {y * 1e3:+.1f} mm"
                             for n, (y, v) in sorted(self.drifting.items()))  # fmt: skip
            text += f" · warning: moving with the valves null {legs}"
        if not self.diagnostics:
            return text
        legs = ", ".join(f"leg {n} {v:+.2f} V" for n, v in sorted(self.diagnostics.items()))
        return f"{text} · warning: valve mean while holding {legs} (null drift or leaking seal?)"
