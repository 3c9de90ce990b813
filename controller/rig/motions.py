"""Named reference motions: the demo and the motions of PAPER §6.

A motion is a function of time since its start that writes either an absolute platform pose
(``space="pose"``: home + offset, m and rad) or six leg outputs (``space="legs"``: p_n in m,
0 = mid-stroke). Every motion starts and ends at rest (home / 0) and fades its amplitude in
and out with a raised cosine, so starting one causes no step in the reference; the step and
square motions step on purpose, after the fade-in time. ``sample_into`` is real-time safe:
plain floats, no allocation.
"""

from __future__ import annotations

import math
from collections.abc import Callable, MutableSequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

if TYPE_CHECKING:
    from controller.config.records import RigConfig

TWO_PI = 2.0 * math.pi
FADE_S = 1.0
Sampler = Callable[[float, MutableSequence[float]], None]


@dataclass(frozen=True)
class Motion:
    """A reference trajectory; values outside [0, duration_s] are the rest values."""

    name: str
    space: Literal["pose", "legs"]
    duration_s: float
    description: str
    sample_into: Sampler

    def sample_batch(self, times_s: np.ndarray) -> np.ndarray:
        """Values at many times, shape (N, 6). Not for the cyclic path."""
        out = np.empty((len(times_s), 6))
        row = [0.0] * 6
        for k, t in enumerate(times_s):
            self.sample_into(float(t), row)
            out[k] = row
        return out


def envelope(t: float, duration_s: float, fade_s: float = FADE_S) -> float:
    """0 → 1 raised-cosine fade over ``fade_s`` at both ends of [0, duration_s]."""
    if t <= 0.0 or t >= duration_s:
        return 0.0
    edge = min(t, duration_s - t)
    if edge >= fade_s:
        return 1.0
    return 0.5 - 0.5 * math.cos(math.pi * edge / fade_s)


def _pose_sine(home: tuple[float, ...], amplitude: tuple[float, ...], freq_hz: float,
               duration_s: float) -> Sampler:  # fmt: skip
    w = TWO_PI * freq_hz

    def sample(t: float, out: MutableSequence[float]) -> None:
        s = envelope(t, duration_s) * math.sin(w * t)
        for k in range(6):
            out[k] = home[k] + amplitude[k] * s

    return sample


def _legs_sine(amplitude_m: tuple[float, ...], freq_hz: float, duration_s: float) -> Sampler:
    w = TWO_PI * freq_hz

    def sample(t: float, out: MutableSequence[float]) -> None:
        s = envelope(t, duration_s) * math.sin(w * t)
        for k in range(6):
            out[k] = amplitude_m[k] * s

    return sample


def _legs_square(amplitude_m: tuple[float, ...], period_s: float, duration_s: float) -> Sampler:
    """0 for the first period, then +A for half a period, −A for half a period, ...; 0 at end."""

    def sample(t: float, out: MutableSequence[float]) -> None:
        if t < period_s or t >= duration_s - period_s:
            level = 0.0
        else:
            level = 1.0 if ((t - period_s) % period_s) < 0.5 * period_s else -1.0
        for k in range(6):
            out[k] = amplitude_m[k] * level

    return sample


def _legs_step(amplitude_m: tuple[float, ...], hold_s: float, duration_s: float) -> Sampler:
    """0, then +A after ``hold_s``, back to 0 after 2·``hold_s`` (a step up and a step down)."""

    def sample(t: float, out: MutableSequence[float]) -> None:
        level = 1.0 if hold_s <= t < 2.0 * hold_s and t < duration_s else 0.0
        for k in range(6):
            out[k] = amplitude_m[k] * level

    return sample


def _demo(home: tuple[float, ...], duration_s: float) -> Sampler:
    """Heave 20 mm at 0.25 Hz, roll 2° at 0.2 Hz and yaw 6° at 0.1 Hz, faded in and out.

    Sized for the docking rig (config/sim.yaml): 0.081 m/s at most on a leg, 81 % of the
    valve under the 1000 kg payload, so it plays with a margin (30 mm and 8° asked 0.105 m/s).
    """
    amp = (0.0, 0.0, 0.020, math.radians(2.0), 0.0, math.radians(6.0))
    freq = (0.0, 0.0, 0.25, 0.2, 0.0, 0.1)

    def sample(t: float, out: MutableSequence[float]) -> None:
        e = envelope(t, duration_s)
        for k in range(6):
            out[k] = home[k] + e * amp[k] * math.sin(TWO_PI * freq[k] * t)

    return sample


_ALL = (1.0,) * 6
_ONE = (1.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def _scaled(shape: tuple[float, ...], amplitude: float) -> tuple[float, ...]:
    return tuple(amplitude * s for s in shape)


def _catalogue(config: RigConfig) -> dict[str, Motion]:
    home = config.geometry.home.as_tuple()
    yaw = (0.0, 0.0, 0.0, 0.0, 0.0, math.radians(20.0))
    return {
        m.name: m
        for m in (
            Motion("demo", "pose", 10.0, "heave 20 mm + roll 2° + yaw 6°", _demo(home, 10.0)),
            Motion("yaw_20deg_0.5hz", "pose", 10.0, "yaw ±20° at 0.5 Hz (PAPER Figs 17-19)",
                   _pose_sine(home, yaw, 0.5, 10.0)),
            Motion("yaw_20deg_0.25hz", "pose", 12.0, "yaw ±20° at 0.25 Hz (within the valves)",
                   _pose_sine(home, yaw, 0.25, 12.0)),
            Motion("sine_50mm_0.25hz", "legs", 12.0, "all six legs 50 mm at 0.25 Hz (Figs 21-22)",
                   _legs_sine(_scaled(_ALL, 0.050), 0.25, 12.0)),
            Motion("leg1_sine_30mm_0.5hz", "legs", 8.0, "leg 1, 30 mm at 0.5 Hz (Fig 25)",
                   _legs_sine(_scaled(_ONE, 0.030), 0.5, 8.0)),
            Motion("leg1_sine_10mm_2hz", "legs", 5.0, "leg 1, 10 mm at 2 Hz (Fig 26)",
                   _legs_sine(_scaled(_ONE, 0.010), 2.0, 5.0)),
            Motion("step_10mm", "legs", 4.0, "all legs +10 mm at 1 s, back at 2 s (Fig 12)",
                   _legs_step(_scaled(_ALL, 0.010), 1.0, 4.0)),
            Motion("leg1_square_10mm", "legs", 10.0, "leg 1 square ±10 mm, 2 s period (Fig 23)",
                   _legs_square(_scaled(_ONE, 0.010), 2.0, 10.0)),
        )
    }  # fmt: skip


MOTION_NAMES: tuple[str, ...] = (
    "demo",
    "yaw_20deg_0.5hz",
    "yaw_20deg_0.25hz",
    "sine_50mm_0.25hz",
    "leg1_sine_30mm_0.5hz",
    "leg1_sine_10mm_2hz",
    "step_10mm",
    "leg1_square_10mm",
)


def make_motion(name: str, config: RigConfig) -> Motion:
    """The motion called ``name`` for this rig; ``KeyError`` lists the known names."""
    motions = _catalogue(config)
    if name not in motions:
        raise KeyError(f"unknown motion {name!r}; known: {', '.join(MOTION_NAMES)}")
    return motions[name]


def motion_index(name: str) -> int:
    """Position of ``name`` in :data:`MOTION_NAMES` (what the PLAY command carries)."""
    return MOTION_NAMES.index(name)


def all_motions(config: RigConfig) -> tuple[Motion, ...]:
    """Every built-in motion for this rig, in :data:`MOTION_NAMES` order (PLAY's index)."""
    motions = _catalogue(config)
    return tuple(motions[name] for name in MOTION_NAMES)
