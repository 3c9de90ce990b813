"""Loop statistics: preallocated histograms and counters, summarised off the real-time path.

Everything lives in one flat block of int64 words (a ``bytearray`` in-process, or a slice of
the shared region so the companion reads it without copying through the loop). The loop
only increments words through a ``memoryview`` (``record_*``: real-time safe, no allocation
beyond transient ints; ``record_tick``, nine stages a tick, by publish.c where gcc builds it:
:mod:`controller.ipc.kernel`); :func:`summarise` turns a block into percentiles and is not
real-time.

Histogram bins are 1 µs wide; the last bin of each collects everything beyond it. The
percentile of a bin is reported as its upper edge (a conservative figure).

Counters: ``ticks`` (ticks run), ``overruns`` (ticks that ended after the next deadline),
``misses`` (deadlines at which no tick started because the loop skipped ahead). The setpoint
age histogram: from a streamed datagram's arrival to the tick that took it (packet →
reference, ``stewartd bench stream``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from controller.ipc import kernel

STAGES = (
    "read",
    "convert",
    "safety",
    "setpoint",
    "kinematics",
    "law",
    "clamp",
    "write",
    "telemetry",
)
N_STAGES = len(STAGES)
WAKE_BINS = 2001  # 0…2000 µs, then overflow
COMPUTE_BINS = 2001
STAGE_BINS = 501  # 0…500 µs, then overflow
SETPOINT_BINS = 20001  # 0…20 ms, then overflow

# Word offsets inside the block.
TICKS, OVERRUNS, MISSES, WAKE_MAX_NS, COMPUTE_MAX_NS, CONSECUTIVE, SETPOINT_MAX_NS = range(7)
_STAGE_SUM = 8
_STAGE_MAX = _STAGE_SUM + N_STAGES
_WAKE = _STAGE_MAX + N_STAGES
_COMPUTE = _WAKE + WAKE_BINS
_STAGE_HIST = _COMPUTE + COMPUTE_BINS
_SETPOINT = _STAGE_HIST + N_STAGES * STAGE_BINS
N_WORDS = _SETPOINT + SETPOINT_BINS
NBYTES = 8 * N_WORDS
LAYOUT = {
    "N_STAGES": N_STAGES, "STAGE_SUM": _STAGE_SUM, "STAGE_MAX": _STAGE_MAX, "WAKE": _WAKE,
    "WAKE_BINS": WAKE_BINS, "COMPUTE": _COMPUTE, "COMPUTE_BINS": COMPUTE_BINS,
    "STAGE_HIST": _STAGE_HIST, "STAGE_BINS": STAGE_BINS, "TICKS": TICKS,
    "COMPUTE_MAX_NS": COMPUTE_MAX_NS,
}  # fmt: skip
"""The words publish.c's ``record_tick`` writes, where this module places them."""
_STAGE_SLOTS = tuple(
    (_STAGE_SUM + k, _STAGE_MAX + k, _STAGE_HIST + k * STAGE_BINS) for k in range(N_STAGES)
)


class Stats:
    """Histograms of wake latency and tick compute time, per-stage times, counters.

    ``buffer`` is a writable buffer of at least :data:`NBYTES` bytes (zeroed by the owner);
    ``None`` allocates a private one.
    """

    def __init__(self, buffer: Any = None, *, compiled: bool = True) -> None:
        if buffer is None:
            buffer = bytearray(NBYTES)
        self._mv = memoryview(buffer).cast("B")[:NBYTES].cast("q")
        self.compiled = False
        """:meth:`record_tick` runs publish.c (False: its Python statements)."""
        self.set_compiled(compiled)

    def set_compiled(self, on: bool) -> None:
        """publish.c's ``record_tick`` where it builds (``on``), else the Python one. Not RT."""
        k = kernel.fits(kernel.load_kernel(), LAYOUT) if on else None
        self.compiled = k is not None
        if k is not None:
            self._k_record = k.record_tick
            self.record_tick = self._record_tick_c  # type: ignore[method-assign]
        else:
            self.__dict__.pop("record_tick", None)

    def release(self) -> None:
        """Drop the view of the buffer (needed before a shared region can close)."""
        self._mv.release()

    def reset(self) -> None:
        """Zero every counter and histogram. Not real-time (numpy fill)."""
        self.words()[:] = 0

    def words(self) -> np.ndarray:
        """The block as an int64 array view (for summaries and tests)."""
        return np.frombuffer(self._mv, dtype=np.int64)

    def record_wake(self, latency_ns: int) -> None:
        """One wake-up, ``latency_ns`` after its deadline. Real-time safe."""
        mv = self._mv
        us = latency_ns // 1000
        mv[_WAKE + (us if 0 <= us < WAKE_BINS else WAKE_BINS - 1)] += 1
        if latency_ns > mv[WAKE_MAX_NS]:
            mv[WAKE_MAX_NS] = latency_ns

    def record_setpoint_age(self, age_ns: int) -> None:
        """A streamed setpoint taken by the loop ``age_ns`` after its datagram arrived (the
        kernel's receive stamp). Real-time safe."""
        mv = self._mv
        us = age_ns // 1000
        mv[_SETPOINT + (us if 0 <= us < SETPOINT_BINS else SETPOINT_BINS - 1)] += 1
        if age_ns > mv[SETPOINT_MAX_NS]:
            mv[SETPOINT_MAX_NS] = age_ns

    def record_tick(self, stamps_ns: Sequence[int], plant_ns: int) -> None:
        """One tick from its N_STAGES + 1 stage boundary times. Real-time safe.

        ``plant_ns`` is time spent inside the backend that is not the controller's (the
        simulated plant and sensors run inside ``read``/``write``); it is removed from the
        compute figure.
        """
        mv = self._mv
        mv[TICKS] += 1
        prev = stamps_ns[0]
        for k, (total, worst, hist) in enumerate(_STAGE_SLOTS):
            now = stamps_ns[k + 1]
            dt = now - prev
            prev = now
            mv[total] += dt
            if dt > mv[worst]:
                mv[worst] = dt
            us = dt // 1000
            mv[hist + (0 if us < 0 else (us if us < STAGE_BINS else STAGE_BINS - 1))] += 1
        compute = prev - stamps_ns[0] - plant_ns
        us = compute // 1000
        mv[_COMPUTE + (us if 0 <= us < COMPUTE_BINS else COMPUTE_BINS - 1)] += 1
        if compute > mv[COMPUTE_MAX_NS]:
            mv[COMPUTE_MAX_NS] = compute

    def _record_tick_c(self, stamps_ns: Sequence[int], plant_ns: int) -> None:
        """:meth:`record_tick` by publish.c. Real-time safe."""
        self._k_record(self._mv, stamps_ns, plant_ns)

    def record_overrun(self, skipped: int) -> int:
        """A tick ended after the next deadline; ``skipped`` deadlines were passed over.

        Returns the number of consecutive overruns so far. Real-time safe.
        """
        mv = self._mv
        mv[OVERRUNS] += 1
        mv[MISSES] += skipped
        mv[CONSECUTIVE] += 1
        return mv[CONSECUTIVE]

    def record_on_time(self) -> None:
        """A tick ended before the next deadline. Real-time safe."""
        self._mv[CONSECUTIVE] = 0

    def counter(self, index: int) -> int:
        return self._mv[index]

    def summary(self) -> dict[str, Any]:
        """Percentiles and counters (see :func:`summarise`). Not real-time."""
        return summarise(self.words())


def percentile_us(hist: np.ndarray, q: float) -> float:
    """Upper edge (µs) of the bin holding the q-th percentile (0 < q ≤ 100); NaN if empty."""
    total = int(hist.sum())
    if total == 0:
        return float("nan")
    rank = max(1, int(np.ceil(total * q / 100.0)))
    return float(np.searchsorted(np.cumsum(hist), rank) + 1)


def summarise(words: np.ndarray) -> dict[str, Any]:
    """Counters and percentiles of one stats block (a copy is taken first). Not real-time."""
    w = np.array(words[:N_WORDS], dtype=np.int64)
    wake = w[_WAKE:_COMPUTE]
    compute = w[_COMPUTE:_STAGE_HIST]
    setpoint = w[_SETPOINT:N_WORDS]
    ticks = int(w[TICKS])
    stages = {}
    for k, name in enumerate(STAGES):
        hist = w[_STAGE_HIST + k * STAGE_BINS : _STAGE_HIST + (k + 1) * STAGE_BINS]
        stages[name] = {
            "mean_us": float(w[_STAGE_SUM + k]) / ticks / 1e3 if ticks else float("nan"),
            "p50_us": percentile_us(hist, 50),
            "p99_us": percentile_us(hist, 99),
            "max_us": float(w[_STAGE_MAX + k]) / 1e3,
        }
    return {
        "ticks": ticks,
        "overruns": int(w[OVERRUNS]),
        "misses": int(w[MISSES]),
        "wake_us": {
            "p50": percentile_us(wake, 50),
            "p99": percentile_us(wake, 99),
            "p99.9": percentile_us(wake, 99.9),
            "max": float(w[WAKE_MAX_NS]) / 1e3,
            "samples": int(wake.sum()),
        },
        "compute_us": {
            "p50": percentile_us(compute, 50),
            "p99": percentile_us(compute, 99),
            "p99.9": percentile_us(compute, 99.9),
            "max": float(w[COMPUTE_MAX_NS]) / 1e3,
        },
        "setpoint_age_us": {
            "p50": percentile_us(setpoint, 50),
            "p99": percentile_us(setpoint, 99),
            "max": float(w[SETPOINT_MAX_NS]) / 1e3,
            "samples": int(setpoint.sum()),
        },
        "stages": stages,
    }
