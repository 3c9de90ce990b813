"""The live loop's legs while commissioning: one leg runs a test from the table, five hold.

:class:`TableChannels` wraps the law's channels in the loop process of a daemon that is
COMMISSIONING (the companion restarted the loop on the commissioning limits with the
region's commissioning table enabled, :mod:`controller.ipc.commission_table`). It is the
live form of the lockstep :class:`~controller.commission.excite.CommissionChannels`, with
the same behaviour, but nothing of the procedure runs here: a test's signal arrives as one
value a tick that the companion wrote ahead, and its stop conditions are the companion's
verdict (the ``STOP`` word), judged from the telemetry. What the loop judges itself, every
tick: the window (a leg past ``commission.stroke_window_m`` ends its test), the table's end,
and starvation (no value for this tick: the test ends and the leg holds where it is).

While the table is not ``ACTIVE`` or the loop is not ENGAGED (engaging, parking, a fault)
the law follows the sequencer's reference as in any state, and a running test ends. When
``ACTIVE``: every leg holds at its hold position (the companion's ``HOLD`` words, reread
when ``HOLD_SEQ`` changes), ramping there at ``motion.ramp_speed_m_s``; the tested leg runs
its test (open loop: the valve command is ``CENTRE`` + the value, the supervisor's tracking
check sees the leg clamped to the window; closed loop: the value is its reference, and the
inject ring's value is added to the law's command) and,
when it ends, holds where it is until the companion moves it. The supervisor, the
soft-stroke clamp, the valve guard and the e-stop act on this exactly as on any command.

Real-time safe: plain floats in preallocated lists, no allocation that outlives a tick.
"""

from __future__ import annotations

from collections.abc import MutableSequence, Sequence
from typing import TYPE_CHECKING

from controller.ipc import commission_table as ct
from controller.ipc.protocol import LoopState
from hal.schema import N_CHANNELS

if TYPE_CHECKING:
    from controller.config.records import RigConfig
    from controller.ipc.commission_table import CommissionTable
    from controller.law.base import Channels

__all__ = ["TableChannels"]

_ENGAGED = int(LoopState.ENGAGED)


class TableChannels:
    """The law's ``inner`` channels under the commissioning table (see the module doc)."""

    def __init__(self, inner: Channels, config: RigConfig, table: CommissionTable) -> None:
        self.inner, self.table = inner, table
        self.ym_m = inner.ym_m
        self.tracked_m = [0.0] * N_CHANNELS
        self.period_s = config.loop.period_s
        self.window_m = config.commission.stroke_window_m
        self.step_m = config.motion.ramp_speed_m_s * self.period_s
        self._r = [0.0] * N_CHANNELS
        self._ref = [0.0] * N_CHANNELS  # the held references, ramping to _target
        self._target = [0.0] * N_CHANNELS
        self._hold_seq = table.word(ct.HOLD_SEQ)
        self._gen = table.word(ct.GEN)
        self._running = False
        self._leg, self._open, self._centre, self._index = 0, True, 0.0, 0
        self._value = self._inject = 0.0
        self._active = False

    @property
    def compiled(self) -> bool | None:
        return getattr(self.inner, "compiled", None)

    # ---- Channels ------------------------------------------------------------------------

    def reset(self, y_m: Sequence[float]) -> None:
        self.inner.reset(y_m)
        for n in range(N_CHANNELS):
            self._ref[n] = self._target[n] = self.tracked_m[n] = y_m[n]

    def freeze(self, frozen: bool) -> None:
        self.inner.freeze(frozen or (self._active and self.table.word(ct.ADAPT) == 0.0))

    def adaptation_into(self, out: MutableSequence[float], start: int) -> None:
        self.inner.adaptation_into(out, start)

    def update(
        self, r_m: Sequence[float], y_m: Sequence[float], out_u_v: MutableSequence[float]
    ) -> None:
        """One tick (module doc). Real-time safe."""
        table = self.table
        if table.word(ct.ACTIVE) == 0.0 or table.loop_state() != _ENGAGED:
            self._follow(r_m, y_m, out_u_v)
            return
        self._active = True
        self._hold(y_m)
        r = self._r
        if self._running:
            self._next(y_m)
        leg = self._leg
        if self._running:
            r[leg] = y_m[leg] if self._open else self._value
        self.inner.update(r, y_m, out_u_v)
        tracked, inner = self.tracked_m, self.inner.tracked_m
        for n in range(N_CHANNELS):
            tracked[n] = inner[n]
        if not self._running:
            return
        if self._open:
            w, y = self.window_m, y_m[leg]
            tracked[leg] = w if y > w else (-w if y < -w else y)
            out_u_v[leg] = self._centre + self._value
        else:
            out_u_v[leg] += self._inject
        self._index += 1
        table.set(ct.TAKEN, float(self._index))

    # ---- the parts of a tick (real-time safe) ---------------------------------------------

    def _follow(self, r_m: Sequence[float], y_m: Sequence[float], out: MutableSequence[float]):
        """Not active: the law on the sequencer's reference; a running test ends."""
        if self._running:
            self._end(ct.End.LEFT, y_m)
        self._active = False
        self._gen = self.table.word(ct.GEN)  # a test asked meanwhile does not start later
        for n in range(N_CHANNELS):
            self._ref[n] = self._target[n] = r_m[n]
        self._hold_seq = self.table.word(ct.HOLD_SEQ)
        self.inner.update(r_m, y_m, out)
        tracked, inner = self.tracked_m, self.inner.tracked_m
        for n in range(N_CHANNELS):
            tracked[n] = inner[n]

    def _hold(self, y_m: Sequence[float]) -> None:
        """New hold positions if the companion wrote some; a test asked for starts; every
        held reference ramps one step to its target."""
        table, target, ref, r, step = self.table, self._target, self._ref, self._r, self.step_m
        seq = table.word(ct.HOLD_SEQ)
        if seq != self._hold_seq:
            self._hold_seq = seq
            w = self.window_m
            for n in range(N_CHANNELS):
                x = table.word(ct.HOLD + n)
                target[n] = w if x > w else (-w if x < -w else x)
        gen = table.word(ct.GEN)
        if gen != self._gen:
            self._gen = gen
            self._start(gen)
        for n in range(N_CHANNELS):
            d = target[n] - ref[n]
            ref[n] += step if d > step else (-step if d < -step else d)
            r[n] = ref[n]

    def _start(self, gen: float) -> None:
        table = self.table
        self._running = True
        self._leg = int(table.word(ct.LEG))
        self._open = table.word(ct.MODE) == float(ct.Mode.OPEN)
        self._centre, self._index = table.word(ct.CENTRE), 0
        table.set(ct.TAKEN, 0.0)
        table.set(ct.START_TICK, float(table.loop_tick()))
        table.set(ct.STARTED, gen)

    def _next(self, y_m: Sequence[float]) -> None:
        """This tick's value of the running test, or its end."""
        table, i, y = self.table, self._index, y_m[self._leg]
        last = table.word(ct.LAST)
        if table.word(ct.STOP) == self._gen:
            self._end(ct.End.STOP, y_m)
        elif 0.0 <= last <= i:
            self._end(ct.End.TABLE, y_m)
        elif y > self.window_m or y < -self.window_m:
            self._end(ct.End.WINDOW, y_m)
        elif i >= table.word(ct.HEAD):
            self._end(ct.End.STARVED, y_m)
        else:
            self._value = table.value(i)
            self._inject = table.inject(i)

    def _end(self, why: int, y_m: Sequence[float]) -> None:
        """The test ends: its leg holds where it is (closed loop: at its last reference)."""
        table, leg, w = self.table, self._leg, self.window_m
        self._running = False
        y = y_m[leg]
        at = w if y > w else (-w if y < -w else y)
        self._target[leg] = at
        last = self._value if not self._open and self._index else at
        self._ref[leg] = w if last > w else (-w if last < -w else last)
        table.set(ct.END_AT, at)
        table.set(ct.WHY, float(why))
        table.set(ct.END_TICK, float(table.loop_tick()))
        table.set(ct.ENDED, self._gen)
