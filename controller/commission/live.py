"""Commissioning on the live daemon: the procedure in a process of its own.

The companion (:mod:`controller.companion.commissioning`) spawns :func:`main` by name when
``commission start`` is accepted, and restarts the loop on the commissioning limits with the
region's commissioning table enabled (:mod:`controller.ipc.commission_table`, the loop's
side :mod:`controller.loop.commission`). This process runs
:func:`~controller.commission.procedure.commission` through :class:`LiveSession`, the live
form of :class:`~controller.commission.lockstep.LockstepSession` (``hold``, ``move``,
``run``, ``confirm``): nothing of the procedure runs in the loop, and its maths (the fits,
the plots, the report) never take the companion's CPU or GIL. The session

- reads the loop's telemetry from the region with a reader position of its own (the
  companion's drain is not disturbed);
- writes each test's values into the table ahead of the loop by :data:`FEED_S`, evaluating
  the test's signal, turn and stop conditions on each telemetry row in tick order, as
  :class:`~controller.commission.excite.CommissionChannels` does in the tick (here they act
  up to :data:`FEED_S` later: a leg brakes that much later, well inside the window's guard);
- takes the operator's confirmed strokes from the companion (``commission confirm``), or
  on a simulated rig, where the companion allows it, the rig's true stroke;
- stops at the first fault row (the loop latched: valves null) or when the companion says
  abort, ending the running test first.

Messages on ``conn`` (a multiprocessing pipe): to the companion ``{"config": RigConfig,
"legs": [...], "tests": [...]}`` or ``{"refused": text}`` first, then ``{"status": {...}}``,
``{"confirm": {"leg": n, "near_mm": x}}``, and last ``{"done": {...}}``, ``{"aborted": text}``
or ``{"error": text}``; from it ``{"engaged": true}``, ``{"confirm": [leg, stroke_m]}`` and
``{"abort": text}``. Not real-time.
"""

from __future__ import annotations

import datetime as dt
import math
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from controller.commission.args import parse_legs, parse_tests
from controller.commission.excite import OPEN, SPEED_TICKS, Test, commission_config
from controller.commission.lockstep import ARRIVE_TOLERANCE_M, CommissionAbortedError
from controller.commission.procedure import commission
from controller.commission.report import judge, write
from controller.commission.truth import truth
from controller.config.records import RigConfig
from controller.ipc import commission_table as ct
from controller.ipc.protocol import (
    COL_FAULT,
    COL_TICK,
    COL_TRUE_STROKE,
    COL_Y,
    N_COLUMNS,
    FaultCode,
    fault_message,
)
from controller.ipc.region import Shared
from hal.schema import N_CHANNELS

__all__ = ["FEED_S", "AbortedError", "LiveSession", "main", "prepare"]

FEED_S = 0.15
"""How far ahead of the loop a test's values are written (s): more than a lockstep gate's
step (0.1 s) and several of the companion's polls; a leg's stop condition acts this late."""
POLL_S = 0.002
NO_ROWS_S = 10.0  # no telemetry row for this long (wall): the loop is gone or stopped
WAIT_ENGAGED_S = 120.0
CONFIRM_ROWS = 100  # the rows before an operator's confirmation its measurement is paired with
SETTLED_M, SETTLE_MAX_S = 5e-6, 20.0  # the leg at rest before the operator is asked


class AbortedError(RuntimeError):
    """The companion asked to stop (``commission abort``, or the daemon is leaving)."""


def prepare(config: RigConfig, request: dict[str, Any]) -> dict[str, Any]:
    """The request's legs and tests, and the loop's configuration while commissioning;
    raises ValueError (one line naming the value and what is allowed)."""
    legs = parse_legs(request.get("legs") or "1,2,3,4,5,6")
    tests = parse_tests(request.get("tests") or "all")
    return {"config": commission_config(config), "legs": list(legs), "tests": list(tests)}


class _LoopSeen:
    """``session.loop``: the loop as the newest telemetry row shows it (``y``, m)."""

    def __init__(self) -> None:
        self.y = [0.0] * N_CHANNELS


class _TableChannels:
    """``session.channels``: the commissioning window and the law's adaptation switch."""

    def __init__(self, table: ct.CommissionTable, window_m: float) -> None:
        self._table, self.window_m = table, window_m

    @property
    def adapt(self) -> bool:
        return self._table.word(ct.ADAPT) != 0.0

    @adapt.setter
    def adapt(self, on: bool) -> None:
        self._table.put(ct.ADAPT, 1.0 if on else 0.0)


class LiveSession:
    """The live loop through the region (module doc); ``config`` is the rig's own."""

    def __init__(self, config: RigConfig, shared: Shared, conn: Any, from_truth: bool) -> None:
        self.config = commission_config(config)
        self.period_s = self.config.loop.period_s
        self.shared, self.table, self.conn = shared, shared.commission, conn
        self.from_truth = from_truth
        self.loop = _LoopSeen()
        self.channels = _TableChannels(self.table, self.config.commission.stroke_window_m)
        self.ramp_m_s = self.config.motion.ramp_speed_m_s
        self.holds = [0.0] * N_CHANNELS
        self.ticks = 0
        self.gen = 0
        self.injects = True
        """Runs :attr:`~controller.commission.excite.Test.inject` (the margin test) through
        the table's second ring."""
        self._buf = np.empty((0, N_COLUMNS))
        self._confirmed: list[tuple[int, float]] = []
        self._last_tick = -1
        self._rows_at = time.monotonic()
        self.status: dict[str, Any] = {"test": None, "leg": None, "steps": 0}

    # ---- the protocol of LockstepSession ---------------------------------------------------

    def start(self) -> None:
        """The legs hold where the engaged loop has them (home), the table drives them."""
        self.table.hold(self.holds)
        self.table.put(ct.ACTIVE, 1.0)
        self.hold(0.05)
        self.channels.adapt = False

    def hold(self, seconds: float) -> np.ndarray:
        """Every leg holds at its hold position for ``seconds``; those ticks' rows."""
        self._note("hold")
        return self._take(round(seconds / self.period_s))

    def move(self, leg: int, target_m: float, settle_s: float = 0.2) -> np.ndarray:
        """Leg ``leg``'s hold position ramps to ``target_m``; once there, ``settle_s`` more."""
        self._note("move", leg)
        self.holds[leg] = target_m
        self.table.hold(self.holds)
        limit = round((abs(target_m - self.loop.y[leg]) / self.ramp_m_s + 5.0) / self.period_s)

        def there(row: np.ndarray) -> bool:
            return abs(row[COL_Y + leg] - target_m) < ARRIVE_TOLERANCE_M

        self._until(there, limit)
        return self.hold(settle_s)

    def run(self, test: Test) -> tuple[np.ndarray, str]:
        """Run ``test`` to its end through the table; (its rows, why it ended)."""
        self._note(test.name, test.leg)
        feed = _Feed(test, self.period_s)
        ahead = round(FEED_S / self.period_s)
        values = feed.values(0, ahead)
        gen = self.gen = self.table.begin(test.leg, int(test.mode != OPEN), test.centre_v,
                                          values, feed.injects)  # fmt: skip
        head = len(feed.written)
        if feed.last is not None:
            self.table.finish(feed.last)
        rows: list[np.ndarray] = []
        stopping, seen_to = False, -1
        while True:
            chunk = self._rows(self._pump())
            taken, start = self.table.progress(gen)
            ended = self.table.ended(gen)
            if start >= 0 and len(chunk):
                mine = chunk[chunk[:, COL_TICK] >= start]
                if ended is not None:
                    keep = mine[:, COL_TICK] <= ended[2]
                    self._buf = mine[~keep]
                    mine = mine[keep]
                for row in mine:
                    if not stopping and feed.row(row[COL_TICK] - start, row[COL_Y + test.leg]):
                        stopping = True
                        self.table.stop(gen)
                if len(mine):
                    rows.append(mine)
                    seen_to = int(mine[-1, COL_TICK])
            if ended is None and feed.last is None:
                values = feed.values(head, taken + ahead)
                head = self.table.append(gen, values, head, feed.injects)
                if feed.last is not None:
                    self.table.finish(feed.last)
            self._caught_up()
            if ended is not None and seen_to >= ended[2]:
                break
        why = ct.End(ended[0])
        at = self.table.word(ct.END_AT)
        self.holds[test.leg] = at
        out = np.concatenate(rows)
        self.ticks += len(out)
        reason = {ct.End.TABLE: feed.why, ct.End.STOP: "stop", ct.End.WINDOW: "window",
                  ct.End.STARVED: "starved", ct.End.LEFT: "left"}[why]  # fmt: skip
        return out, reason

    def confirm(self, leg: int, rows: np.ndarray) -> float:
        """The leg's stroke at this hold (m, from mid-stroke): the operator's measurement
        (``commission confirm``), or on a simulated rig its true stroke to the gauge's
        resolution. The operator is asked once the leg is at rest (:meth:`_settled`: a held
        leg creeps the last half millimetre to its hold position for seconds) and measures
        later than ``rows``: what its sensor moved meanwhile (the last
        :data:`CONFIRM_ROWS` rows' mean against ``rows``') is taken off, so the stroke pairs
        with ``rows``' reading."""
        res = self.config.commission.gauge_resolution_m
        if self.from_truth:
            return round(float(np.mean(rows[:, COL_TRUE_STROKE + leg])) / res) * res
        recent = self._settled(leg, float(np.mean(rows[:, COL_Y + leg])))
        self.conn.send({"confirm": {"leg": leg + 1, "near_mm": 1e3 * self.holds[leg]}})
        at = 0
        while True:
            for n, stroke_m in self._confirmed:
                if n == leg:
                    self._confirmed.clear()
                    self.conn.send({"status": self.status})
                    # measured now; the procedure pairs it with ``rows``' sensor reading
                    moved = float(np.mean(recent)) - float(np.mean(rows[:, COL_Y + leg]))
                    return round((stroke_m - moved) / res) * res
            self._confirmed.clear()
            new = self._pump()
            for y in new[-CONFIRM_ROWS:, COL_Y + leg]:
                recent[at % CONFIRM_ROWS] = y
                at += 1
            self._caught_up()

    def _settled(self, leg: int, y0: float) -> np.ndarray:
        """Hold until leg ``leg`` has stopped creeping toward its hold position (two means of
        :data:`CONFIRM_ROWS` rows within :data:`SETTLED_M`; at most :data:`SETTLE_MAX_S` of
        loop time), so the operator measures a leg at rest; its last rows' readings."""
        last = np.full(CONFIRM_ROWS, y0)
        before, rows_seen = math.inf, 0
        while rows_seen < SETTLE_MAX_S / self.period_s:
            block = self._take(CONFIRM_ROWS)[:, COL_Y + leg]
            rows_seen += CONFIRM_ROWS
            mean = float(np.mean(block))
            last = block.copy()
            if abs(mean - before) < SETTLED_M:
                break
            before = mean
        return last

    def stop_test(self) -> None:
        """End the running test now (the leg holds where it is)."""
        if self.gen and self.table.ended(self.gen) is None:
            self.table.stop(self.gen)

    # ---- telemetry ----------------------------------------------------------------------

    def _note(self, what: str, leg: int | None = None) -> None:
        name = what.split()[0]
        if (name, leg) != (self.status["test"], self.status["leg"]):
            self.status = {"test": name, "leg": None if leg is None else leg + 1,
                           "steps": self.status["steps"] + 1,
                           "loop_time_s": round(self.ticks * self.period_s, 1)}  # fmt: skip
            self.conn.send({"status": self.status})

    def _take(self, count: int) -> np.ndarray:
        """The next ``count`` rows."""
        parts, have = [self._rows(np.empty((0, N_COLUMNS)))], 0
        while have < count:
            rows = self._pump()
            parts.append(rows)
            have += len(rows)
            self._caught_up()
        rows = np.concatenate(parts)
        self._buf = rows[count:]
        self.ticks += count
        return rows[:count]

    def _until(self, done: Callable[[np.ndarray], bool], limit: int) -> None:
        """Rows until ``done(row)`` (that row and those before it consumed) or ``limit``."""
        seen = 0
        while seen < limit:
            rows = self._rows(self._pump())
            for k, row in enumerate(rows):
                if done(row) or seen + k + 1 >= limit:
                    self._buf = rows[k + 1 :]
                    self.ticks += seen + k + 1
                    self._caught_up()
                    return
            seen += len(rows)
            self._caught_up()

    def _rows(self, new: np.ndarray) -> np.ndarray:
        """What was put back, then ``new``."""
        buf, self._buf = self._buf, np.empty((0, N_COLUMNS))
        if not len(buf):
            return new
        return np.concatenate([buf, new]) if len(new) else buf

    def _pump(self) -> np.ndarray:
        """New rows (waiting a little when there are none); raises on a fault row or an abort."""
        self._messages()
        rows = self.shared.drain_telemetry()
        now = time.monotonic()
        if not len(rows):
            if now - self._rows_at > NO_ROWS_S:
                raise CommissionAbortedError(f"no telemetry from the loop for {NO_ROWS_S:g} s")
            time.sleep(POLL_S)
            return rows
        self._rows_at = now
        self._last_tick = int(rows[-1, COL_TICK])
        faulted = rows[:, COL_FAULT] != 0
        if np.any(faulted):
            self._caught_up()  # acted on: the session ends (a lockstep gate lets the loop on)
            code = int(rows[np.argmax(faulted), COL_FAULT])
            name = FaultCode(code).name if code in iter(FaultCode) else str(code)
            raise CommissionAbortedError(f"FAULT {name}: {fault_message(code)}")
        self.loop.y[:] = rows[-1, COL_Y : COL_Y + N_CHANNELS].tolist()
        return rows

    def _caught_up(self) -> None:
        """Everything up to the newest row seen is acted on (the lockstep gate waits on it)."""
        if self._last_tick >= 0:
            self.table.put(ct.SEEN, float(self._last_tick))

    def _messages(self) -> None:
        while self.conn.poll():
            message = self.conn.recv()
            if "abort" in message:
                raise AbortedError(str(message["abort"]))
            if "confirm" in message:
                leg, stroke_m = message["confirm"]
                self._confirmed.append((int(leg), float(stroke_m)))


class _Feed:
    """A test's values, tick by tick, and its stop and turn conditions judged on its rows in
    order (the companion's form of ``CommissionChannels.update`` for one leg)."""

    def __init__(self, test: Test, period_s: float) -> None:
        self.test, self.h = test, period_s
        self.n = math.ceil(test.duration_s / period_s - 1e-9) + 1
        self.written: list[float] = []
        self.injects: np.ndarray | None = None
        """What the last :meth:`values` add to the law's command (``Test.inject``), or None."""
        self.last: int | None = None
        self.why = "time"
        self.turned_s = -1.0
        self._speed = [0.0] * SPEED_TICKS

    def values(self, start: int, stop: int) -> np.ndarray:
        """Values ``start`` up to ``stop`` (fewer at the test's end: ``last`` is then set)."""
        out, add = [], []
        inject = self.test.inject
        for k in range(start, stop):
            if k >= self.n:
                self.last = k
                break
            t = k * self.h
            ts = t if self.turned_s < 0.0 else 2.0 * self.turned_s - t
            if self.turned_s >= 0.0 and ts <= 0.0:
                self.last, self.why = k, "turned"
                break
            out.append(self.test.signal(ts))
            if inject is not None:
                add.append(inject(ts))
        self.written += out
        self.injects = None if inject is None else np.asarray(add, dtype=np.float64)
        return np.asarray(out, dtype=np.float64)

    def row(self, k: float, y: float) -> bool:
        """Row ``k`` of the test (its leg at ``y``): whether it must stop now."""
        k = int(k)
        test, t = self.test, k * self.h
        j = k % SPEED_TICKS
        speed = (y - self._speed[j]) / (SPEED_TICKS * self.h)
        self._speed[j] = y
        if k < SPEED_TICKS:
            return False
        if self.turned_s < 0.0 and test.turn is not None and test.turn(t, y, speed):
            self.turned_s = t
        return test.stop is not None and test.stop(t, y, speed)


def main(config: RigConfig, shared_name: str, conn: Any, request: dict[str, Any]) -> int:
    """The commissioning process (module doc); its exit code: 0 done, 1 aborted or failed."""
    try:
        plan = prepare(config, request)
    except ValueError as exc:
        conn.send({"refused": f"commission start: {exc}"})
        return 1
    conn.send(plan)
    deadline = time.monotonic() + WAIT_ENGAGED_S
    while not conn.poll(0.1):
        if time.monotonic() > deadline:
            return 1
    message = conn.recv()
    if "engaged" not in message:
        conn.send({"aborted": str(message.get("abort", "not engaged"))})
        return 1
    shared = Shared.attach(shared_name)
    session = LiveSession(config, shared, conn, bool(request.get("from_truth")))
    try:
        return _commission(session, config, plan, request, conn)
    finally:
        session.stop_test()
        shared.close()


def _commission(session: LiveSession, config: RigConfig, plan: dict[str, Any],
                request: dict[str, Any], conn: Any) -> int:  # fmt: skip
    try:
        session.start()
        result = commission(session, config, plan["legs"], plan["tests"], bool(request["quick"]))
        session.stop_test()
        session.channels.adapt = True
        rows = judge(result, truth(config)) if config.hal.backend == "sim" else None
        when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC") + ", live"
        out = Path(request["out"])
        write(out, result, rows, when)
    except CommissionAbortedError as exc:
        conn.send({"aborted": f"the loop latched a fault: {exc}"})
        return 1
    except AbortedError as exc:
        conn.send({"aborted": str(exc)})
        return 1
    except Exception as exc:
        last = traceback.format_exception_only(exc)[-1].strip()
        conn.send({"error": f"commissioning failed: {last}"})
        return 1
    floors = None if rows is None else {"met": sum(r.met for r in rows), "of": len(rows)}
    conn.send({"done": {"out": str(out), "loop_time_s": round(session.ticks * session.period_s, 1),
                        "floors": floors}})  # fmt: skip
    return 0
