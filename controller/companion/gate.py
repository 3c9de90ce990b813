"""The companion's end of lockstep's gate (the loop's end: :mod:`controller.loop.gate`).

A lockstep loop stops before each limit and says so on ``reached``. The daemon's poll sees
that as one more readable descriptor, drains what the loop published (all of it: the loop
stands still), and lets the run plan and the socket decide; their commands wait in
:class:`~.commands.LoopCommands` meanwhile. At the next poll :meth:`LockstepGate.open`
puts them in the ring and raises the limit by :data:`STEP_S` of loop time (less when the
plan asked to act at an earlier tick, :meth:`stop_at`): so a command takes effect at the
first tick after the gate at which it was decided, the same tick in every run.

Until the loop's first message the gate is inactive and commands go straight to the ring (a
test's stand-in loop that takes no gate). A loop with nothing to do (READY, or ENGAGED or FAULT
only holding where it is: the companion's ``at_rest``, :meth:`~.commands.LoopCommands.
open_gate`; no command held, no e-stop asked, no step of the run plan due) runs at most
:data:`IDLE_SPEED` times the wall clock, not as fast as the CPU allows: left READY or
ENGAGED between a test's requests it held a core of the 2-core machine for nothing. Where
the gate stops it stays the same: only the wall time between two gates changes, never the
tick at which anything takes effect. Not real-time.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import time
from collections.abc import Callable
from typing import Any

from controller.loop.gate import pack_ticks, unpack_ticks

__all__ = ["IDLE_SPEED", "STEP_S", "LockstepGate"]

STEP_S = 0.1  # loop time the companion lets a lockstep loop run between two looks
IDLE_SPEED = 2.0  # loop seconds per wall second, at most, of a loop with nothing to do
# (a READY daemon on config/sim.yaml: 17 % of a core at 5x, 6 % at 1x; the tests' daemons wait
# READY most of their lives, and nothing that runs, plays or is held is slowed by it)


class LockstepGate:
    """Pipes to one lockstep loop: where it stands, and the limit it may run to."""

    def __init__(
        self,
        heartbeat: Callable[[], int],
        rate_hz: float,
        wall: Callable[[], float] = time.monotonic,
    ) -> None:
        self._heartbeat, self._wall = heartbeat, wall
        self.step = max(1, round(STEP_S * rate_hz))
        reached_r, reached_w = multiprocessing.Pipe(duplex=False)
        limits_r, limits_w = multiprocessing.Pipe(duplex=False)
        self._reached, self._limits = reached_r, limits_w
        self.loop_ends: tuple[Any, Any] | None = (reached_w, limits_r)
        self.active = False  # the loop has stopped at the gate at least once
        self.waiting = False  # it stands at the gate now
        self.at_hb = 0  # its heartbeat there
        self._ran = 0  # ticks it had run there
        self._limit_hb = 0  # the heartbeat it may run to
        self._stop_hb: int | None = None
        self._idle_wait_s = self.step / rate_hz / IDLE_SPEED  # wall time between idle steps
        self._opened_at = -float("inf")  # the wall clock at the last open

    def started(self) -> None:
        """The loop process has its ends: close ours of them (EOF if it dies)."""
        for end in self.loop_ends or ():
            end.close()
        self.loop_ends = None

    def reader(self) -> Any:
        return self._reached

    def take(self) -> None:
        """After the poll found :meth:`reader` readable: note where the loop stopped."""
        try:
            while self._reached.poll():
                self._ran = unpack_ticks(self._reached.recv_bytes())
                self.active = self.waiting = True
        except (EOFError, OSError):
            self.waiting = False
            return
        self.at_hb = self._heartbeat()

    def decided_hb(self) -> int:
        """The heartbeat after which a command decided now takes effect."""
        if not self.active:
            return self._heartbeat()
        return self.at_hb if self.waiting else self._limit_hb

    def stop_at(self, hb: int) -> None:
        """Stop the loop at heartbeat ``hb`` too (a run plan's step ends there)."""
        if self._stop_hb is None or hb < self._stop_hb:
            self._stop_hb = hb

    def open(self, flush: Callable[[], None], idle: bool = False) -> None:
        """If the loop waits: ``flush`` the held commands into the ring, then let it run on;
        ``idle`` (nothing held, READY): not before :data:`IDLE_SPEED` allows, unless a step
        of the run plan is due."""
        if not self.waiting:
            return
        now = self._wall()
        if idle and self._stop_hb is None and now < self._opened_at + self._idle_wait_s:
            return
        self._opened_at = now
        flush()
        ticks, stop = self.step, self._stop_hb
        if stop is not None and stop <= self.at_hb + ticks:
            ticks = max(1, stop - self.at_hb)
            self._stop_hb = None
        self.waiting = False
        self._limit_hb = self.at_hb + ticks
        with contextlib.suppress(OSError):  # the loop is gone: the poll's sentinel says how
            self._limits.send_bytes(pack_ticks(self._ran + ticks))

    def close(self) -> None:
        self.started()
        self._reached.close()
        self._limits.close()
