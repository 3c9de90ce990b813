"""What a run did, from the telemetry the companion drains: tracking error and loop timing.

:class:`TelemetrySummary` folds rows (:data:`~controller.ipc.protocol.TELEMETRY_COLUMNS`) into
running sums and 1 µs histograms as they are drained, so memory stays bounded however long the
daemon runs. Tracking error is taken only in ENGAGED (the engage and park ramps are not tracking
tasks): e = r − y, the leg reference minus the measured leg output, and the
model-following error y_m − y that the supervisor limits (``safety.tracking_error_max_m``).
The platform's pose error (issue 27 §4) is the forward kinematics of the measured legs
against that of the leg references, every :data:`POSE_EVERY` engaged rows, warm-started
(where the summary is given the rig's :class:`~hal.kinematics.Kinematics`).
The adaptive parameters of ``fuzzy_mrac`` are taken from the last row drained (zeros for the
other laws). Not real-time: companion process only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from controller.ipc import protocol as shm
from controller.ipc.stats import percentile_us
from hal.kinematics import Kinematics
from hal.schema import N_CHANNELS

__all__ = ["ChannelError", "TelemetrySummary", "format_report"]

HIST_BINS = 20001  # 0…20 ms in 1 µs bins, then overflow
POSE_EVERY = 10  # engaged rows between two forward-kinematics samples of the pose error


@dataclass(frozen=True)
class ChannelError:
    """Tracking error of one channel over the motion (mm)."""

    channel: int
    rms_mm: float
    max_mm: float
    model_max_mm: float
    model_rms_mm: float


class TelemetrySummary:
    """Running statistics over every drained telemetry row."""

    def __init__(self, kin: Kinematics | None = None, home: tuple[float, ...] = ()) -> None:
        self.kin, self._home = kin, list(home)
        self._measured, self._commanded = list(home), list(home)
        self._pose_skip = 0
        self.pose_samples = 0
        self.pose_error_max = (0.0, 0.0)  # |Δ position| m, |Δ angles| rad
        self.rows = 0
        self.tracked_rows = 0
        self._sum_sq = np.zeros(N_CHANNELS)
        self._model_sum_sq = np.zeros(N_CHANNELS)
        self._max = np.zeros(N_CHANNELS)
        self._model_max = np.zeros(N_CHANNELS)
        self.adaptation = np.zeros((N_CHANNELS, shm.N_ADAPT_PER_LEG))
        self._wake = np.zeros(HIST_BINS, dtype=np.int64)
        self._compute = np.zeros(HIST_BINS, dtype=np.int64)

    def add(self, rows: np.ndarray) -> None:
        """Fold rows of shape (n, N_COLUMNS) in."""
        if len(rows) == 0:
            return
        self.rows += len(rows)
        last = rows[-1, shm.COL_ADAPT : shm.COL_ADAPT + N_CHANNELS * shm.N_ADAPT_PER_LEG]
        self.adaptation[:] = last.reshape(N_CHANNELS, shm.N_ADAPT_PER_LEG)
        _histogram_into(self._wake, rows[:, shm.COL_WAKE])
        _histogram_into(self._compute, rows[:, shm.COL_COMPUTE])
        tracked = rows[rows[:, shm.COL_STATE] == shm.LoopState.ENGAGED]
        if len(tracked) == 0:
            return
        y = tracked[:, shm.COL_Y : shm.COL_Y + N_CHANNELS]
        e = tracked[:, shm.COL_R : shm.COL_R + N_CHANNELS] - y
        e_model = tracked[:, shm.COL_YM : shm.COL_YM + N_CHANNELS] - y
        self.tracked_rows += len(tracked)
        self._sum_sq += np.sum(e * e, axis=0)
        self._model_sum_sq += np.sum(e_model * e_model, axis=0)
        self._max = np.maximum(self._max, np.max(np.abs(e), axis=0))
        self._model_max = np.maximum(self._model_max, np.max(np.abs(e_model), axis=0))
        if self.kin is not None:
            self._pose_error(tracked)

    def _pose_error(self, tracked: np.ndarray) -> None:
        """Fold FK(y) − FK(r) of every :data:`POSE_EVERY`-th engaged row into the maximum."""
        kin, first = self.kin, (-self._pose_skip) % POSE_EVERY
        assert kin is not None
        worst_m, worst_rad = self.pose_error_max
        for row in tracked[first::POSE_EVERY]:
            y = _forward(kin, row[shm.COL_Y : shm.COL_Y + N_CHANNELS], self._measured, self._home)
            r = _forward(kin, row[shm.COL_R : shm.COL_R + N_CHANNELS], self._commanded, self._home)
            if y is None or r is None:
                continue
            d = [a - b for a, b in zip(y, r, strict=True)]
            worst_m = max(worst_m, math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2))
            worst_rad = max(worst_rad, math.sqrt(d[3] ** 2 + d[4] ** 2 + d[5] ** 2))
            self.pose_samples += 1
        self._pose_skip += len(tracked)
        self.pose_error_max = (worst_m, worst_rad)

    def tracking(self) -> list[ChannelError]:
        """Per-channel RMS and max of r − y and of y_m − y (mm); empty if never engaged."""
        if self.tracked_rows == 0:
            return []
        rms = np.sqrt(self._sum_sq / self.tracked_rows) * 1e3
        model_rms = np.sqrt(self._model_sum_sq / self.tracked_rows) * 1e3
        return [
            ChannelError(
                n + 1, float(rms[n]), self._max[n] * 1e3, self._model_max[n] * 1e3,
                float(model_rms[n]),
            )
            for n in range(N_CHANNELS)
        ]  # fmt: skip

    def timing_us(self) -> dict[str, float]:
        """Wake latency and tick compute p50/p99 (µs, upper bin edge) over every row."""
        return {
            "wake_p50_us": percentile_us(self._wake, 50),
            "wake_p99_us": percentile_us(self._wake, 99),
            "compute_p50_us": percentile_us(self._compute, 50),
            "compute_p99_us": percentile_us(self._compute, 99),
        }


def _forward(
    kin: Kinematics, legs_m: Any, pose: list[float], home: list[float]
) -> list[float] | None:
    """The pose of ``legs_m`` warm-started from ``pose`` (updated), else from ``home``; None
    where neither converges."""
    legs = [float(v) for v in legs_m]
    for start, iterations in ((pose, 20), (home, 50)):
        guess = list(start)
        if kin.forward(legs, guess, max_iterations=iterations).converged:
            pose[:] = guess
            return guess
    return None


def _histogram_into(hist: np.ndarray, seconds: np.ndarray) -> None:
    """Add durations (s) to a 1 µs histogram; the last bin takes everything longer."""
    us = seconds[np.isfinite(seconds)] * 1e6
    counts = np.bincount(np.clip(us, 0, HIST_BINS - 1).astype(np.int64))
    hist[: len(counts)] += counts


def _us(value: float) -> str:
    return f"{value:.0f} µs" if math.isfinite(value) else "n/a"


def format_report(
    title: str, summary: TelemetrySummary, stats: dict[str, Any], lockstep: bool = False
) -> str:
    """The human summary ``stewartd run`` prints: tracking table and loop statistics.

    In lockstep the clock is simulated, so wake latency is not a measurement and is omitted.
    """
    lines = [title]
    errors = summary.tracking()
    if errors:
        lines.append(f"tracking over {summary.tracked_rows} engaged ticks, mm:")
        lines.append("  leg   y_m - y (the law's error)   r - y (from the command)")
        lines.append("            rms       max               rms       max")
        lines += [
            f"  {e.channel:>3} {e.model_rms_mm:>9.3f} {e.model_max_mm:>9.3f}"
            f"         {e.rms_mm:>9.3f} {e.max_mm:>9.3f}"
            for e in errors
        ]
        if summary.pose_samples:
            m, rad = summary.pose_error_max
            lines.append(
                f"  pose error (FK of y − FK of r, every {POSE_EVERY} ticks): "
                f"max {m * 1e3:.3f} mm, {rad * 1e3:.3f} mrad"
            )
    else:
        lines.append("tracking error: never engaged")
    if np.any(summary.adaptation):
        lines.append("adaptive parameters at the end (fuzzy_mrac):")
        lines.append(
            "  leg   k+ V·s/m   k- V·s/m   bias retracted / mid / extended, V   friction +/-, V"
        )
        lines += [
            f"  {n + 1:>3} {a[0]:>10.2f} {a[1]:>10.2f}   {a[2]:+8.3f} {a[3]:+8.3f} {a[4]:+8.3f}"
            f"        {a[5]:6.3f} {a[6]:6.3f}"
            for n, a in enumerate(summary.adaptation)
        ]
    t = summary.timing_us()
    lines.append(
        f"loop: {stats.get('ticks', 0)} ticks, {stats.get('overruns', 0)} overruns, "
        f"{stats.get('misses', 0)} missed deadlines"
    )
    wake = (
        "wake latency not measured (lockstep)"
        if lockstep
        else f"wake latency p50 {_us(t['wake_p50_us'])}, p99 {_us(t['wake_p99_us'])}"
    )
    lines.append(
        f"  {wake}; tick compute p50 {_us(t['compute_p50_us'])}, "
        f"p99 {_us(t['compute_p99_us'])} "
        f"({summary.rows} telemetry rows, {stats.get('telemetry_dropped', 0)} dropped)"
    )
    return "\n".join(lines)
