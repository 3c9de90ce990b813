"""The legs while commissioning: one leg runs a test, the other five hold under the rig's law.

:class:`CommissionChannels` wraps the law's :class:`~controller.law.base.Channels` and is what
the daemon's :class:`~controller.loop.cycle.Loop` drives while commissioning, so the
supervisor, the soft-stroke clamp (the commissioning window: :func:`commission_config`), the
valve limit and the e-stop act exactly as in any state. The law's adaptation is frozen
during the tests (its seeds are what they identify) and the null hold, and runs only
while ``adapt`` is set (engaging).

One :class:`Test` runs at a time on one leg (:meth:`CommissionChannels.start`); when it ends
(its time, its stop condition, or the leg leaving the window) the leg holds where it is until
the next. A test is either open loop (the valve command is the test's, relative to the
leg's centre command ``centre_v``: the command that held it still) or closed loop (the
reference is the test's, the law drives, and ``Test.inject`` may add a signal to the law's
command: the open loop broken at the valve, for the phase margin). In open loop the
supervisor's tracking check sees the leg's position clamped to the window, so a leg that
runs past the window by more than ``safety.tracking_error_max_m`` latches TRACKING_ERROR
like any other.

Per tick: plain floats and preallocated lists, no allocation (the tests' signals are
closures over floats, built before they start).
"""

from __future__ import annotations

import math
from collections.abc import Callable, MutableSequence, Sequence
from dataclasses import dataclass

from controller.config.load import derive
from controller.config.records import RigConfig
from controller.law.base import Channels
from hal.schema import N_CHANNELS

__all__ = ["CommissionChannels", "Test", "commission_config", "multisine"]

OPEN, CLOSED = 0, 1
GUARD_M = 0.020
"""The supervisor's guard zone beyond the window while commissioning (its "hard limit"): the
command tapers to zero over it, as it does between the rig's soft and hard limits."""
PARKED_M = 0.005
"""The guard zone reaches this far past the rig's own park position: every shipped rig parks
at -120 mm, the window's 100 mm and its guard's end; a parked leg a few micrometres past it
latched HARD_LIMIT when the commissioning loop started, with its cause present for good (the
guard zone admits only inward commands, so the engage ramp brings it in)."""
SPEED_TICKS = 10
"""Ticks over which a test's stop condition measures the leg's speed."""


@dataclass
class Test:
    """One test on one leg (0-5): ``signal(t_s)`` is the valve command relative to the leg's
    centre (V, ``mode`` OPEN) or the reference (m, CLOSED) ``t_s`` after the start; it ends
    after ``duration_s``, or when ``stop(t_s, y_m, speed_m_s)`` says so, or at the window."""

    name: str
    leg: int
    mode: int
    duration_s: float
    signal: Callable[[float], float]
    stop: Callable[[float, float, float], bool] | None = None
    centre_v: float = 0.0
    turn: Callable[[float, float, float], bool] | None = None
    """Once true, the signal runs back in time (a ramp up becomes the same ramp down) and the
    test ends when it is back at its start."""
    inject: Callable[[float], float] | None = None
    """``CLOSED`` only: added to the law's command (V) ``t_s`` after the start, before the
    pressure feedback and the supervisor's clamp (the open loop broken at the valve)."""


def commission_config(config: RigConfig) -> RigConfig:
    """``config`` with the commissioning limits in place of the rig's: the valve limit, the
    stroke window as the soft limit (the park position inside it, the guard zone
    :data:`GUARD_M` beyond it, and at least to the rig's own park position and
    :data:`PARKED_M`: a parked rig engages from there), the test speed as the leg speed
    limits (the moves between tests at ``commission.move_speed_m_s``, the engage ramp too)."""
    c = config.commission
    speed = min(c.speed_max_m_s, c.move_speed_m_s)
    park = math.copysign(min(abs(config.stroke.park_m), 0.9 * c.stroke_window_m),
                         config.stroke.park_m)  # fmt: skip
    guard = max(c.stroke_window_m + GUARD_M, abs(config.stroke.park_m) + PARKED_M)
    return derive(config, {
        "valves": {"limit_v": [c.valve_limit_v] * N_CHANNELS},
        "stroke": {"soft_limit_m": c.stroke_window_m, "park_m": park,
                   "hard_limit_m": min(config.stroke.hard_limit_m, guard)},
        "motion": {"extend_speed_max_m_s": c.speed_max_m_s,
                   "retract_speed_max_m_s": c.speed_max_m_s, "ramp_speed_m_s": speed},
    })  # fmt: skip


def multisine(amplitudes: Sequence[float], freqs_hz: Sequence[float], fade_s: float):
    """Σ aₖ·sin(2π fₖ t + φₖ) with Schroeder phases (a low crest factor), faded in over
    ``fade_s``; returns the signal function."""
    k = len(freqs_hz)
    terms = tuple(
        (float(a), 2.0 * math.pi * f, -math.pi * i * (i + 1) / k)
        for i, (a, f) in enumerate(zip(amplitudes, freqs_hz, strict=True))
    )

    def signal(t_s: float) -> float:
        s = 0.0
        for a, w, p in terms:
            s += a * math.sin(w * t_s + p)
        return s * (t_s / fade_s if t_s < fade_s else 1.0)

    return signal


class CommissionChannels:
    """The law's channels with one leg under test (see the module doc). Channels protocol."""

    def __init__(self, inner: Channels, config: RigConfig) -> None:
        self.inner = inner
        self.ym_m = inner.ym_m
        self.tracked_m = [0.0] * N_CHANNELS
        self.period_s = config.loop.period_s
        self.window_m = config.commission.stroke_window_m
        self.hold_m = [0.0] * N_CHANNELS
        """Where each leg holds (m) when no test runs on it."""
        self.ramp_m_s = config.motion.ramp_speed_m_s
        self._r = [0.0] * N_CHANNELS
        self._ref = [0.0] * N_CHANNELS  # the held references, ramping to hold_m
        self._speed_y = [0.0] * SPEED_TICKS
        self.test: Test | None = None
        self.ticks = 0  # of the running test
        self.turned_s = -1.0  # when the running test turned back (-1: not yet)
        self.ended = ""  # why the last test ended: "time", "stop", "window"
        self.tick_count = 0  # every update
        self.adapt = True
        """Let the law adapt (engaging); the null hold and the tests clear it."""

    # ---- set-up (not real-time) ----------------------------------------------------------

    def start(self, test: Test) -> None:
        """Run ``test`` from the next tick (the leg's hold position is where it ends)."""
        self.test, self.ticks, self.ended, self.turned_s = test, 0, "", -1.0

    @property
    def running(self) -> bool:
        return self.test is not None

    # ---- Channels ------------------------------------------------------------------------

    def reset(self, y_m: Sequence[float]) -> None:
        self.inner.reset(y_m)
        for n in range(N_CHANNELS):
            self._ref[n] = y_m[n]
            self.tracked_m[n] = y_m[n]

    def freeze(self, frozen: bool) -> None:
        self.inner.freeze(frozen or not self.adapt)

    def adaptation_into(self, out: MutableSequence[float], start: int) -> None:
        self.inner.adaptation_into(out, start)

    def update(
        self, r_m: Sequence[float], y_m: Sequence[float], out_u_v: MutableSequence[float]
    ) -> None:
        """One tick: the held legs' references ramp to ``hold_m``; the tested leg runs its
        test. Real-time safe."""
        self.tick_count += 1
        r, ref, step = self._r, self._ref, self.ramp_m_s * self.period_s
        for n in range(N_CHANNELS):
            d = self.hold_m[n] - ref[n]
            ref[n] += step if d > step else (-step if d < -step else d)
            r[n] = ref[n]
        test = self.test
        leg = -1 if test is None else test.leg
        if test is not None:
            t = self.ticks * self.period_s
            y = y_m[leg]
            k = self.ticks % SPEED_TICKS
            speed = (y - self._speed_y[k]) / (SPEED_TICKS * self.period_s)
            self._speed_y[k] = y
            moving = self.ticks >= SPEED_TICKS
            if moving and self.turned_s < 0.0 and test.turn is not None and test.turn(t, y, speed):
                self.turned_s = t
            ts = t if self.turned_s < 0.0 else 2.0 * self.turned_s - t
            value = test.signal(ts)
            r[leg] = y if test.mode == OPEN else value
            if moving and test.stop is not None and test.stop(t, y, speed):
                self.ended = "stop"
            elif self.turned_s >= 0.0 and ts <= 0.0:
                self.ended = "turned"
            elif abs(y) > self.window_m:
                self.ended = "window"
            elif t >= test.duration_s:
                self.ended = "time"
        self.inner.update(r, y_m, out_u_v)
        for n in range(N_CHANNELS):
            self.tracked_m[n] = self.inner.tracked_m[n]
        if test is None:
            return
        if test.mode == OPEN:
            w = self.window_m
            y = y_m[leg]
            self.tracked_m[leg] = w if y > w else (-w if y < -w else y)
            out_u_v[leg] = test.centre_v + value
        elif test.inject is not None:
            out_u_v[leg] += test.inject(ts)
        self.ticks += 1
        if self.ended:
            self.test = None
            y = y_m[leg]
            self.hold_m[leg] = self._ref[leg] = max(-self.window_m, min(self.window_m, y))
            if test.mode == CLOSED:
                self._ref[leg] = r[leg]
