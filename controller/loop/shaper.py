"""Reference shaper: six leg references moved toward a target within speed and acceleration limits.

Per leg, independently (LinuxCNC ``limit3`` in spirit): position x, speed v, a goal g that may
jump or move. Each tick the speed is steered toward the fastest speed from which the leg can
still stop on the goal decelerating by a·T a tick (the discrete time-optimal profile: with
d = |g − x| and m the whole number of ticks of deceleration that fit, m(m+1)/2·a·T² ≤ d,
that speed is d/((m+1)·T) + m·a·T/2; m = 0 arrives this tick), clamped to ``+extend`` /
``−retract`` (m/s), and changed by at most a·T per tick. So:

- the speed never exceeds the limits and never changes by more than a·T in a tick, whatever
  the goal does (a goal far away or a jump of the goal is approached, never stepped to);
- a goal that stops is never passed when the leg was approaching it no faster than that
  speed (from rest, and when following a goal that moves within the limits): it is reached
  exactly, then held;
- following a goal that moves at speed u, the leg lags it by its stopping distance,
  ≈ u²/(2a) + u·T/2 (0.1 m/s at 1 m/s²: 5 mm). This is the price of stopping on the last goal
  without overshoot whenever the goal stops (a halted stream).

``approach_s`` = τ > 0 also caps the speed at |g − x|/τ: the last part of every approach is an
exponential of time constant τ, whose jerk is small, and a goal followed at speed u lags by
max(u·τ, the stopping distance). Why: the fuzzy MRAC law's prefilter leads its reference model
by low-passed ṙ and r̈ (PAPER §4, docs/control.md); a reference that stops with a step of its
acceleration, as the time-optimal profile ends, makes that lead lag and y_m pass the goal (a
halt from 77 mm/s: 1.0 mm at 2 m/s², however large a). With τ = 50 ms y_m does not pass it
and the leg passes it by < 0.05 mm (tests/closed_loop/test_stream_halt.py), at 3.9 mm (50 ms)
of lag at 77 mm/s.

Interface (all real-time safe: plain floats in lists allocated here, no allocation per tick):

    shaper = ReferenceShaper(period_s, extend_m_s, retract_m_s, accel_m_s2, approach_s=0.0)
    shaper.reset(r_m)          # start from these positions at rest (or ``v_m_s`` given)
    shaper.aim(goal_m)         # set the goal (copied; keep calling it as the goal moves)
    shaper.step(out_m)         # one tick: advance and write the six positions into out_m
    shaper.at_rest             # True once every leg sits on its goal with zero speed

``x``, ``v`` and ``goal`` are the shaper's own lists (read them, do not rebind them).
Units SI: m, m/s, m/s². Signs: positive speed extends the leg.
"""

from __future__ import annotations

import functools
import math
import struct
from collections.abc import MutableSequence, Sequence
from pathlib import Path
from types import ModuleType

from hal import native
from hal.schema import N_CHANNELS

__all__ = ["ARRIVE_M", "ReferenceShaper"]

ARRIVE_M = 1e-6
"""Within this of the goal the exponential tail gives way to the time-optimal rule, which lands
on the goal exactly (1 µm: a fiftieth of a 12-bit A/D count over 280 mm)."""


SOURCE = Path(__file__).with_name("shaper.c")


@functools.cache
def load_kernel(cc: str = "gcc") -> ModuleType | None:
    """shaper.c built on first use (:func:`hal.native.build_module`); None without gcc."""
    return native.build_module(SOURCE, "shaper_kernel", cc)


class ReferenceShaper:
    """Speed- and acceleration-limited tracking of a goal, arriving without overshoot."""

    def __init__(
        self,
        period_s: float,
        extend_m_s: float,
        retract_m_s: float,
        accel_m_s2: float,
        approach_s: float = 0.0,
        *,
        compiled: bool = True,
    ) -> None:
        if not (period_s > 0.0 and extend_m_s > 0.0 and retract_m_s > 0.0 and accel_m_s2 > 0.0):
            raise ValueError("ReferenceShaper: period, speeds and acceleration must be > 0")
        if not approach_s >= 0.0:
            raise ValueError("ReferenceShaper: approach_s must be >= 0")
        self.dt = period_s
        self.approach_s = approach_s
        self._inv_tau = 1.0 / approach_s if approach_s > 0.0 else 0.0
        self.extend_m_s, self.retract_m_s, self.accel_m_s2 = extend_m_s, retract_m_s, accel_m_s2
        self._dv = accel_m_s2 * period_s  # largest speed change in a tick (m/s)
        self._k = 8.0 / (accel_m_s2 * period_s * period_s)  # 8/(a·T²), for n(|e|)
        self.x = [0.0] * N_CHANNELS
        self.v = [0.0] * N_CHANNELS
        self.goal = [0.0] * N_CHANNELS
        self.compiled = False
        """:meth:`step` runs shaper.c (False: the Python statements below, the reference)."""
        self.set_compiled(compiled)

    def set_compiled(self, on: bool) -> None:
        """shaper.c's step where gcc builds it (``on``), else the Python one. Not RT."""
        kernel = load_kernel() if on else None
        self.compiled = kernel is not None
        if kernel is None:
            self.__dict__.pop("step", None)
            return
        consts = struct.pack("6d", self.dt, self._dv, self._k, self.extend_m_s,
                             -self.retract_m_s, self._inv_tau)  # fmt: skip
        c_step, x, v, goal = kernel.step, self.x, self.v, self.goal

        def step(out_m: MutableSequence[float]) -> None:
            c_step(consts, x, v, goal, out_m)

        step.__doc__ = "The step below, by shaper.c. RT safe."
        self.step = step  # type: ignore[method-assign]

    def reset(self, r_m: Sequence[float], v_m_s: Sequence[float] | None = None) -> None:
        """Start from positions ``r_m`` (m) and speeds ``v_m_s`` (m/s, default at rest); the
        goal becomes ``r_m`` (hold there until :meth:`aim`)."""
        for n in range(N_CHANNELS):
            self.x[n] = self.goal[n] = r_m[n]
            self.v[n] = 0.0 if v_m_s is None else v_m_s[n]

    def aim(self, goal_m: Sequence[float]) -> None:
        """Set the goal of every leg (m), copied."""
        goal = self.goal
        for n in range(N_CHANNELS):
            goal[n] = goal_m[n]

    def step(self, out_m: MutableSequence[float]) -> None:
        """Advance one period toward the goal and write the six positions into ``out_m``."""
        x, v, goal, dt, dv, k = self.x, self.v, self.goal, self.dt, self._dv, self._k
        up, down, inv_tau = self.extend_m_s, -self.retract_m_s, self._inv_tau
        for n in range(N_CHANNELS):
            e = goal[n] - x[n]
            d = e if e >= 0.0 else -e
            # the fastest speed this tick from which decelerating by a·T a tick stops within d
            m = int(0.5 * (math.sqrt(1.0 + k * d) - 1.0))
            want = d / (dt * (m + 1)) + 0.5 * dv * m
            arrive = m == 0
            if inv_tau and d > ARRIVE_M and d * inv_tau < want:  # the tail (approach_s)
                want, arrive = d * inv_tau, False
            if e < 0.0:
                want = -want
            if want > up or want < down:
                want, arrive = (up if want > up else down), False
            vn = v[n]
            change = want - vn
            if -dv <= change <= dv:
                v[n] = want
                x[n] = goal[n] if arrive else x[n] + want * dt
            else:
                vn += dv if change > 0.0 else -dv
                v[n] = vn
                x[n] += vn * dt
            out_m[n] = x[n]

    @property
    def at_rest(self) -> bool:
        """Every leg on its goal with zero speed."""
        x, v, goal = self.x, self.v, self.goal
        return all(v[n] == 0.0 and x[n] == goal[n] for n in range(N_CHANNELS))
