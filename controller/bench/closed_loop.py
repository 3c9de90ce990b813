"""The one lockstep closed-loop harness: the daemon's own loop on the simulated rig, and metrics.

Not real-time: the tests (tests/closed_loop), the benchmarks (``bench paper``, ``bench
robustness``, ``bench plant``), ``stewartd replay`` and ``tools/tune_control.py`` all run
their closed loops through :func:`run`. It builds the daemon's :class:`~controller.loop.cycle.
Loop` (supervisor, sequencer, inverse kinematics, law, pressure feedback, backend) on a
:class:`~controller.loop.clock.SimClock`, commands it as the companion does (ENGAGE, then PLAY
of the reference as a built-in motion), and reads the trace back from the loop's telemetry
rows, the same rows a recording holds. So a floor measured here is the path the rig runs: a
fault the supervisor would latch shows in :attr:`Trace.fault`, a pose motion goes through the
loop's IK, the law sees exactly the reference the sequencer gives it.
"""

from __future__ import annotations

import gc
import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from controller.config.backend import rig_io
from controller.config.load import derive
from controller.config.records import RigConfig
from controller.ipc.protocol import (
    COL_ADAPT,
    COL_FAULT,
    COL_R,
    COL_T,
    COL_TRUE_STROKE,
    COL_U,
    COL_Y,
    COL_YM,
    Command,
    LoopState,
)
from controller.loop.clock import SimClock
from controller.loop.cycle import Loop
from controller.loop.sequencer import HOME_TOLERANCE_M
from controller.rig.motions import Motion
from hal.schema import N_CHANNELS
from hal.sim import SimBackend

__all__ = [
    "HarnessError",
    "StepMetrics",
    "Trace",
    "motion_reference",
    "run",
    "step_metrics",
    "stream",
    "with_gains",
]

Reference = Callable[[float, list[float]], None]
Schedule = Callable[[SimBackend, float], None]
CHUNK_TICKS = 500
"""Ticks between two reads of the loop's telemetry ring (and of the platform's drift)."""
ENGAGE_TIMEOUT_S = 30.0
"""Loop time allowed for ENGAGE (the ramp home from ``start_m`` and the settling)."""
_ADAPT = slice(COL_ADAPT, COL_TRUE_STROKE)


class HarnessError(RuntimeError):
    """The loop could not be brought to the start of the run (engaged, at home)."""


@dataclass(frozen=True)
class Trace:
    """One run, sampled every tick from the start of the motion, shape (k, 6): time (s), r,
    measured y, y_m (m), u (V, after the supervisor's clamp), the true stroke behind the
    sensors (m); the platform's worst leg drift, sampled every :data:`CHUNK_TICKS` (m, 0
    uncoupled); the wall-clock and CPU seconds the traced ticks took; the law's adaptive
    parameters (the telemetry's adaptive columns per leg, shape (6, 5): smallest and largest
    over the run and their final values; zeros for a law without any); and the first fault
    the supervisor latched during the run (``fault`` its description, "" if none, at
    ``fault_at_s``).
    """

    t_s: np.ndarray
    r_m: np.ndarray
    y_m: np.ndarray
    ym_m: np.ndarray
    u_v: np.ndarray
    stroke_m: np.ndarray
    drift_m: np.ndarray
    wall_s: float
    cpu_s: float
    theta_min: np.ndarray
    theta_max: np.ndarray
    theta_end: np.ndarray
    fault: str = ""
    fault_at_s: float = math.nan

    @property
    def speed(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.t_s.size * _dt(self.t_s) / self.wall_s if self.wall_s > 0 else math.inf

    @property
    def cpu_speed(self) -> float:
        """Simulated seconds per CPU second of this process (insensitive to a busy machine)."""
        return self.t_s.size * _dt(self.t_s) / self.cpu_s if self.cpu_s > 0 else math.inf


def _dt(t_s: np.ndarray) -> float:
    return float(t_s[1] - t_s[0]) if t_s.size > 1 else 0.0


@dataclass(frozen=True)
class StepMetrics:
    """Settling (2 % band, s after the step), overshoot and mean error 1.5–2 s after (in %)."""

    settle_s: float
    overshoot_pct: float
    steady_error_pct: float


def with_gains(config: RigConfig, law: str | None = None, **changes: Any) -> RigConfig:
    """``config`` running ``law`` with gains of that law replaced on every channel (its
    channel overrides dropped); ``wn_rad_s`` and ``zeta`` go to the reference model. Through
    the loader's checks (:func:`~controller.config.load.derive`): a gain out of its bounds
    raises :class:`~controller.config.records.ConfigError`."""
    law = law or config.controller.law
    gains = {k: v for k, v in changes.items() if k not in ("wn_rad_s", "zeta")}
    model = {k: v for k, v in changes.items() if k in ("wn_rad_s", "zeta")}
    changes = {"law": law, law: gains, "reference_model": model, "channel_overrides": None}
    return derive(config, {"controller": changes})


def run(
    config: RigConfig,
    reference: Reference | Motion,
    seconds: float,
    *,
    start_m: float = 0.0,
    force_n: float = 0.0,
    force_from_s: float = 0.0,
    backend: SimBackend | None = None,
    schedule: Schedule | None = None,
) -> Trace:
    """``seconds`` of ``reference`` through the daemon's loop on the simulated rig.

    ``reference`` is ``reference(t_s, out_r)`` writing the six leg references (m), or a
    :class:`Motion` (a pose motion goes through the loop's IK); either is played as a
    built-in motion from the tick the trace starts, and must start at home (within the
    sequencer's 0.5 mm, as PLAY asks). Before it: the legs at rest at ``start_m`` (every
    leg), ENGAGE (the ramp home, the law reset, adaptation from ENGAGED on), exactly as the
    daemon runs. ``force_n``: an external load on every leg (> 0 opposes extension) from
    ``force_from_s`` of the trace. ``backend``: a simulated rig built by the caller
    (parameters changed; the loop opens it); ``schedule(sim, t0_s)``: called once engaged,
    before the first traced tick, to schedule faults of ``sim.faults``, a fault at trace time
    t going at ``at_s = t0_s + t``. Raises :class:`HarnessError` if the loop does not engage.
    """
    with _playing(
        config,
        reference,
        seconds,
        start_m=start_m,
        force_n=force_n,
        force_from_s=force_from_s,
        backend=backend,
        schedule=schedule,
    ) as (loop, sim):
        return _traced(loop, sim, round(seconds / config.loop.period_s))


def stream(
    config: RigConfig,
    reference: Reference | Motion,
    seconds: float,
    on_rows: Callable[[np.ndarray], None],
    *,
    backend: SimBackend | None = None,
    schedule: Schedule | None = None,
) -> tuple[str, float]:
    """:func:`run` for runs too long to keep every tick (a soak of minutes): ``on_rows(rows)``
    gets each chunk of the loop's telemetry rows (``TELEMETRY_COLUMNS``, time from the trace's
    start) as it comes and nothing is kept. The run ends with the chunk in which the supervisor
    latched a fault. Returns that fault (description, "" if none) and its trace time (s, nan
    if none)."""
    ticks = round(seconds / config.loop.period_s)
    with _playing(config, reference, seconds, backend=backend, schedule=schedule) as (loop, _):
        done, t0, fault, fault_at = 0, 0.0, "", math.nan
        while done < ticks:
            loop.run(max_ticks=min(CHUNK_TICKS, ticks - done))
            rows = loop.telemetry()
            if len(rows) == 0:
                raise HarnessError(f"the loop stopped after {done} of {ticks} ticks")
            if done == 0:
                t0 = float(rows[0, COL_T])
            rows[:, COL_T] -= t0
            latched = np.nonzero(rows[:, COL_FAULT])[0]
            if not fault and len(latched):
                fault, fault_at = loop.supervisor.describe(), float(rows[latched[0], COL_T])
            on_rows(rows)
            done += len(rows)
            if fault:
                break
        return fault, fault_at


@contextmanager
def _playing(
    config: RigConfig,
    reference: Reference | Motion,
    seconds: float,
    *,
    start_m: float = 0.0,
    force_n: float = 0.0,
    force_from_s: float = 0.0,
    backend: SimBackend | None = None,
    schedule: Schedule | None = None,
) -> Iterator[tuple[Loop, SimBackend]]:
    """The loop engaged at home with ``reference``'s PLAY queued (:func:`run`'s arguments)."""
    period = config.loop.period_s
    if round(seconds / period) < 1:
        raise ValueError(f"a run is at least one tick ({period:g} s), not {seconds:g} s")
    sim = backend or SimBackend(config.hal.params, rig_io(config))
    motion = _as_motion(reference, seconds + 2.0 * period)
    loop = Loop(config, sim, SimClock(), motions=(motion,), telemetry_rows=2 * CHUNK_TICKS)
    try:
        sim.reset((start_m,) * N_CHANNELS)
        _engage(loop, motion)
        t0_s = sim.time_s
        if force_n:
            for ch in range(1, N_CHANNELS + 1):
                sim.faults.external_force(ch, force_n, at_s=t0_s + force_from_s)
        if schedule is not None:
            schedule(sim, t0_s)
        loop.telemetry()
        loop.request(Command.PLAY, 0)
        yield loop, sim
    finally:
        loop.close()


def _as_motion(reference: Reference | Motion, duration_s: float) -> Motion:
    if isinstance(reference, Motion):
        return reference
    return Motion("harness", "legs", duration_s, "the harness's reference", reference)


def _engage(loop: Loop, motion: Motion) -> None:
    """ENGAGE and wait for ENGAGED; the motion must start where PLAY will find the legs."""
    loop.request(Command.ENGAGE)
    if not loop.run_until(lambda: loop.state != LoopState.ENGAGING and loop.ticks > 1,
                          ENGAGE_TIMEOUT_S):  # fmt: skip
        raise HarnessError(f"the loop did not engage in {ENGAGE_TIMEOUT_S:g} s of loop time")
    if loop.state != LoopState.ENGAGED:
        raise HarnessError(f"the loop did not engage: {loop.supervisor.describe()}")
    first = [0.0] * N_CHANNELS
    motion.sample_into(0.0, first)
    if motion.space == "pose":
        first = loop.kin.leg_outputs(first)
    home = loop.seq.home_legs
    far = max(abs(a - b) for a, b in zip(first, home, strict=True))
    if far > HOME_TOLERANCE_M:
        raise HarnessError(
            f"the reference starts {far * 1e3:.3f} mm from home; a motion starts at home "
            f"(within {HOME_TOLERANCE_M * 1e3:g} mm)"
        )


def _traced(loop: Loop, sim: SimBackend, ticks: int) -> Trace:
    """Run ``ticks`` ticks from the PLAY just queued, reading the telemetry as it comes."""
    cols = {k: np.empty((ticks, N_CHANNELS)) for k in ("r", "y", "ym", "u", "stroke")}
    starts = {"r": COL_R, "y": COL_Y, "ym": COL_YM, "u": COL_U, "stroke": COL_TRUE_STROKE}
    t = np.empty(ticks)
    platform = sim.platform
    drift = []
    theta_lo = theta_hi = theta_end = None
    fault, fault_at = "", math.nan
    done = 0
    with _collector_off():
        wall, cpu = time.perf_counter(), time.process_time()
        while done < ticks:
            loop.run(max_ticks=min(CHUNK_TICKS, ticks - done))
            rows = loop.telemetry()
            n = len(rows)
            if n == 0:
                raise HarnessError(f"the loop stopped after {done} of {ticks} ticks")
            t[done : done + n] = rows[:, COL_T]
            for key, col in starts.items():
                cols[key][done : done + n] = rows[:, col : col + N_CHANNELS]
            theta = rows[:, _ADAPT]
            lo, hi = theta.min(axis=0), theta.max(axis=0)
            theta_lo = lo if theta_lo is None else np.minimum(theta_lo, lo)
            theta_hi = hi if theta_hi is None else np.maximum(theta_hi, hi)
            theta_end = theta[-1]
            drift.append(max(map(abs, platform.drift_m)) if platform is not None else 0.0)
            latched = np.nonzero(rows[:, COL_FAULT])[0]
            if not fault and len(latched):
                fault, fault_at = loop.supervisor.describe(), float(rows[latched[0], COL_T])
            done += n
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    t0 = t[0] if ticks else 0.0
    per_leg = (N_CHANNELS, -1)
    return Trace(
        t - t0,
        cols["r"],
        cols["y"],
        cols["ym"],
        cols["u"],
        cols["stroke"],
        np.array(drift),
        wall,
        cpu,
        theta_lo.reshape(per_leg),
        theta_hi.reshape(per_leg),
        theta_end.reshape(per_leg),
        fault,
        fault_at - t0 if fault else math.nan,
    )


@contextmanager
def _collector_off() -> Iterator[None]:
    """The cyclic garbage collector off inside the block (restored after): no pass of it lands
    in the traced ticks' wall and CPU time. Not a full collection before them, as this did:
    in a test process's heap that costs ~0.1 s of CPU each run (162 runs in tests/: 18.9 s)."""
    was_on = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_on:
            gc.enable()


def motion_reference(motion: Motion) -> Motion:
    """``motion`` repeated forever, in its own space (a pose motion goes through the loop's IK)."""
    period = motion.duration_s

    def sample(t_s: float, out: list[float]) -> None:
        motion.sample_into(t_s % period, out)

    return Motion(f"{motion.name} (repeated)", motion.space, math.inf, motion.description, sample)


def step_reference(at_s: float, before_m: float, after_m: float) -> Reference:
    """r = ``before_m`` until ``at_s``, then ``after_m``, on every channel."""

    def ref(t_s: float, out: list[float]) -> None:
        value = after_m if t_s >= at_s else before_m
        for n in range(6):
            out[n] = value

    return ref


def step_metrics(trace: Trace, at_s: float, before_m: float, after_m: float) -> list[StepMetrics]:
    """Per channel: settling into ±2 % of the step, overshoot, mean error 1.5–2 s after."""
    size = after_m - before_m
    sign = 1.0 if size > 0 else -1.0
    after = trace.t_s >= at_s
    t, y = trace.t_s[after] - at_s, trace.y_m[after]
    window = (t >= 1.5) & (t < 2.0)
    out = []
    for n in range(6):
        outside = np.nonzero(np.abs(y[:, n] - after_m) > 0.02 * abs(size))[0]
        settle = float(t[outside[-1]] + (t[1] - t[0])) if len(outside) else 0.0
        over = max(0.0, float(np.max(sign * (y[:, n] - after_m)))) / abs(size) * 100.0
        err = abs(float(np.mean(y[window, n])) - after_m) / abs(size) * 100.0
        out.append(StepMetrics(settle, over, err))
    return out


def tracking_error_m(trace: Trace, after_s: float) -> np.ndarray:
    """max |y − y_m| per channel after ``after_s`` (m)."""
    keep = trace.t_s >= after_s
    return np.max(np.abs(trace.y_m[keep] - trace.ym_m[keep]), axis=0)
