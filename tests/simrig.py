"""Test helpers shared by the simulated-rig tests: an open, enabled SimBackend and a read."""

from __future__ import annotations

import tracemalloc
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from controller.config.backend import rig_io
from controller.config.records import RigConfig
from controller.ipc.protocol import Command, LoopState
from controller.loop.clock import SimClock
from controller.loop.cycle import Loop
from hal.base import Status
from hal.sim import SimBackend


def sim_backend(config: RigConfig, **params: object) -> SimBackend:
    """A SimBackend of ``config`` with some ``hal.sim`` parameters replaced, opened, enabled."""
    sim = SimBackend(replace(config.hal.params, **params), rig_io(config))
    sim.open()
    sim.enable()
    return sim


def engaged_loop(config: RigConfig, settle_s: float) -> Loop:
    """The daemon's loop in lockstep on the simulated rig, engaged and ``settle_s`` at home."""
    loop = Loop(config, SimBackend(config.hal.params, rig_io(config)), SimClock(),
                telemetry_rows=32768)  # fmt: skip
    loop.request(Command.ENGAGE)
    assert loop.run_until(lambda: loop.state == LoopState.ENGAGED, 20.0)
    loop.run_for(settle_s)
    return loop


def read_volts(sim: SimBackend) -> np.ndarray:
    """The six sensor voltages now (and the read must succeed)."""
    out = np.zeros(6)
    assert sim.read(out) == Status.OK
    return out


def allocations(
    prepare: Callable[[int], object], step: Callable[[], object], warmup: int, count: int
) -> tuple[int, int]:
    """(bytes retained over ``count`` steps, p99 bytes allocated transiently in one step).

    Each round calls ``prepare(k)`` (new inputs, not measured) then ``step()`` (measured);
    ``warmup`` rounds run under tracing first, so free lists and state settle.
    """
    tracemalloc.start()
    try:
        for k in range(warmup):
            prepare(k)
            step()
        transient = np.zeros(count, dtype=np.int64)  # no int object per entry to trace
        base, _ = tracemalloc.get_traced_memory()
        for k in range(count):
            prepare(k)
            now, _ = tracemalloc.get_traced_memory()
            tracemalloc.reset_peak()
            step()
            transient[k] = tracemalloc.get_traced_memory()[1] - now
        after, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    transient.sort()
    return after - base, int(transient[int(0.99 * count)])


def law_allocations(law: Any) -> tuple[int, int]:
    """:func:`allocations` of six channels' ``update`` over 2000 ticks of changing r and y
    (1000 to warm up), from the state the caller left it in."""
    r, y, u = [0.0] * 6, [0.0] * 6, [0.0] * 6

    def prepare(k: int) -> None:
        r[k % 6] = 0.01 * ((k % 997) / 997.0 - 0.5)
        y[(k + 3) % 6] = 0.005 * ((k % 331) / 331.0 - 0.5)

    return allocations(prepare, lambda: law.update(r, y, u), warmup=1000, count=2000)
