"""read/write are real-time safe: nothing retained, no per-tick lists or arrays."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.config.load import load

from simrig import allocations, sim_backend

CONFIG = load("config/sim.yaml")


@pytest.mark.parametrize(("noise", "fidelity"), [(0.0, "linear"), (0.001, "linear"),
                                                 (0.001, "nonlinear")])  # fmt: skip
def test_read_and_write_allocate_nothing_in_steady_state(noise, fidelity):
    sim = sim_backend(CONFIG, sensor_noise_v=(noise,) * 6, fidelity=fidelity)
    sim.faults.external_force(2, 500.0, at_s=0.5)
    volts, valves = np.zeros(6), np.zeros(6)

    def prepare(k: int) -> None:
        valves[k % 6] = 2.0 * math.sin(k * 1e-2)

    def step() -> None:
        sim.read(volts)
        sim.write(valves)

    retained, transient_p99 = allocations(prepare, step, warmup=200, count=800)
    # One object kept per tick would be >= 72 kB; only free lists may move.
    assert retained < 2400
    # Loop iterators and float temporaries only (160 B measured); a new six-float list per
    # leg or a numpy array would add at least 104 B each. The nonlinear legs' ctypes calls
    # pass their arguments through temporaries, freed in the call.
    if fidelity == "linear":
        assert transient_p99 <= 200


@pytest.mark.parametrize("fidelity", ["linear", "nonlinear"])
def test_read_pressures_reports_the_plant_s_chambers_and_keeps_nothing(fidelity):
    sim = sim_backend(CONFIG, fidelity=fidelity)  # sim.yaml names transducers
    plant, out, valves = sim.plant, np.zeros(12), np.zeros(6)
    cap = getattr(plant, "p1_pa", plant.p_pa)
    rod = getattr(plant, "p2_pa", None)

    def prepare(k: int) -> None:
        valves[k % 6] = 2.0 * math.sin(k * 1e-2)
        sim.write(valves)

    def step() -> None:
        sim.read_pressures(out)

    retained, transient_p99 = allocations(prepare, step, warmup=50, count=400)
    assert list(out[:6]) == list(cap)
    assert list(out[6:]) == ([0.0] * 6 if rod is None else list(rod))
    assert retained < 1024
    assert transient_p99 <= 200  # a slice and the float temporaries, freed in the call
