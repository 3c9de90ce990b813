"""Dynamic pressure feedback: damping of the hydraulic mode from the chamber pressures.

Per leg, u ← u − K_pf·HP(A1·P1 − A2·P2): the leg's force through a first-order high-pass at
``pressure.feedback_highpass_hz`` times ``pressure.feedback_v_per_n``. A valve opening
against a rising force is a leak on the oil spring's force: Kc_eff = Ku·K_pf·A (m⁵/(N·s)),
which damps the closed-chamber mode (ζ ≈ k·Kc_eff/(2·A²·ω_h), k the oil stiffness), and the
high-pass keeps it off the static load, so a held load still sits on closed chambers (the
linear model's Kc leaked every load; this leaks only its changes). docs/control.md, "The
nonlinear cylinder", says what it buys. Real-time safe: plain floats, no allocation.

The feedback's own loop (valve → chamber flow → force → valve) has a gain in proportion to
the oil stiffness k(y) = β·(A1²/V1 + A2²/V2), which grows several times towards a stop as a
chamber empties (V1 = V0 + A1·(L + y), V2 = V0 + A2·(L − y)); a gain that damps the mode at
mid-stroke then drives its own ~40 Hz limit cycle through the valve's lag near the retracted
end. With ``pressure.feedback_dead_volume_m3`` (V0) > 0 the gain is scheduled with each leg's
measured stroke y by k(0)/k(y), which keeps that loop's gain at its mid-stroke value.

:meth:`PressureFeedback.apply` runs pressure_feedback.c where gcc builds it (:mod:`hal.native`):
the same statements, bit-identical (tests/unit/test_pressure_feedback_kernel.py); the Python
method stays the reference and the fallback.
"""

from __future__ import annotations

import functools
import math
import struct
from collections.abc import MutableSequence, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

from hal import native
from hal.schema import N_CHANNELS

SOURCE = Path(__file__).with_name("pressure_feedback.c")


@functools.cache
def load_kernel(cc: str = "gcc") -> ModuleType | None:
    """pressure_feedback.c built on first use (:func:`hal.native.build_module`); None
    without gcc."""
    return native.build_module(SOURCE, "pressure_feedback_kernel", cc)


class PressureFeedback:
    """The per-leg feedback term; :meth:`apply` adds it to the six commands (V)."""

    def __init__(
        self, cap_area_m2: float, rod_area_m2: float, gain_v_per_n: float, highpass_hz: float,
        period_s: float, half_stroke_m: float = 0.0, dead_volume_m3: float = 0.0, *,
        compiled: bool = True,
    ) -> None:  # fmt: skip
        self.a1, self.a2, self.gain = cap_area_m2, rod_area_m2, gain_v_per_n
        self.half_stroke, self.dead_volume = half_stroke_m, dead_volume_m3
        self._k0 = self._stiffness(0.0) if dead_volume_m3 > 0.0 else 0.0
        self.alpha = 1.0 / (1.0 + 2.0 * math.pi * highpass_hz * period_s)
        self._last = [0.0] * N_CHANNELS
        self._hp = [0.0] * N_CHANNELS
        self._primed = False
        self.compiled = False
        """:meth:`apply` runs pressure_feedback.c (False: the Python statements below)."""
        self.set_compiled(compiled)

    def set_compiled(self, on: bool) -> None:
        """pressure_feedback.c's apply where gcc builds it (``on``), else the Python one."""
        kernel = load_kernel() if on else None
        self.compiled = kernel is not None
        if kernel is None:
            self.__dict__.pop("apply", None)
            return
        self._k = kernel.apply
        self._k_consts = struct.pack("7d", self.a1, self.a2, self.gain, self.alpha, self._k0,
                                     self.half_stroke, self.dead_volume)  # fmt: skip
        self.apply = self._apply_c  # type: ignore[method-assign]

    def _apply_c(
        self, pressures_pa: Sequence[float], u_v: MutableSequence[float],
        y_m: Sequence[float] | None = None,
    ) -> None:  # fmt: skip
        """:meth:`apply` by pressure_feedback.c. RT safe."""
        self._k(self._k_consts, self._primed, pressures_pa, u_v, y_m, self._last, self._hp)
        self._primed = True

    def _stiffness(self, y_m: float) -> float:
        """k(y)/β: A1²/V1 + A2²/V2 at stroke ``y_m`` (clamped to the stroke)."""
        lim = self.half_stroke
        y = lim if y_m > lim else (-lim if y_m < -lim else y_m)
        v0 = self.dead_volume
        return self.a1 * self.a1 / (v0 + self.a1 * (lim + y)) + self.a2 * self.a2 / (
            v0 + self.a2 * (lim - y)
        )

    def reset(self) -> None:
        """Forget the force history: the next tick's force is the baseline (no step)."""
        self._primed = False

    def apply(
        self, pressures_pa: Sequence[float], u_v: MutableSequence[float],
        y_m: Sequence[float] | None = None,
    ) -> None:  # fmt: skip
        """``pressures_pa``: cap sides of legs 1–6, then rod sides (Pa); ``y_m``: the legs'
        measured strokes (m from mid-stroke), which schedule the gain. RT safe."""
        a1, a2, gain, alpha, last, hp = (
            self.a1,
            self.a2,
            self.gain,
            self.alpha,
            self._last,
            self._hp,
        )
        primed, k0 = self._primed, self._k0
        for n in range(N_CHANNELS):
            f = a1 * pressures_pa[n] - a2 * pressures_pa[6 + n]
            h = alpha * (hp[n] + f - last[n]) if primed else 0.0
            hp[n], last[n] = h, f
            if k0 > 0.0 and y_m is not None:
                u_v[n] -= gain * h * k0 / self._stiffness(y_m[n])
            else:
                u_v[n] -= gain * h
        self._primed = True


def make_pressure_feedback(config: Any) -> PressureFeedback | None:
    """The rig file's feedback (``pressure``), or None where it has none."""
    p = config.pressure
    if not (p.transducers and p.feedback_v_per_n > 0.0):
        return None
    return PressureFeedback(p.cap_area_m2, p.rod_area_m2, p.feedback_v_per_n,
                            p.feedback_highpass_hz, config.loop.period_s,
                            config.stroke.hard_limit_m, p.feedback_dead_volume_m3)  # fmt: skip
