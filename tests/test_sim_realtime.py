"""read/write are real-time safe: nothing retained, no per-tick lists or arrays."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest

from controller.config import load
from hal.sim import SimBackend

CONFIG = load("config/sim.yaml")


@pytest.mark.parametrize("noise", [0.0, 0.001])
def test_read_and_write_allocate_nothing_in_steady_state(noise):
    from dataclasses import replace

    from controller.config import HalConfig

    params = replace(CONFIG.hal.params, sensor_noise_v=(noise,) * 6)
    sim = SimBackend(replace(CONFIG, hal=HalConfig("sim", params)))
    sim.open()
    sim.enable()
    sim.faults.external_force(2, 500.0, at_s=0.5)
    volts, valves = np.zeros(6), np.zeros(6)
    tracemalloc.start()
    try:
        for k in range(200):  # warm-up under tracing
            valves[k % 6] = 2.0 * math.sin(k * 1e-2)
            sim.read(volts)
            sim.write(valves)
        transient = [0] * 800
        base, _ = tracemalloc.get_traced_memory()
        for k in range(800):
            valves[k % 6] = 2.0 * math.sin(k * 1e-2)
            now, _ = tracemalloc.get_traced_memory()
            tracemalloc.reset_peak()
            sim.read(volts)
            sim.write(valves)
            transient[k] = tracemalloc.get_traced_memory()[1] - now
        after, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # One object kept per tick would be >= 72 kB; only free lists may move.
    assert after - base < 2400
    transient.sort()
    # Loop iterators and float temporaries only (160 B measured); a new six-float list per
    # leg or a numpy array would add at least 104 B each.
    assert transient[int(0.99 * len(transient))] <= 200
