"""The platform's step in C (hal/sim/platform.c) against platform.py's, the reference."""

from __future__ import annotations

import functools
import random
import tracemalloc
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controller.config.backend import rig_io
from controller.config.load import load
from hal.kinematics import rotation
from hal.sim import SimBackend, platform
from hal.sim import backend as sim_backend
from hal.sim.platform import Platform

ROOT = Path(__file__).parents[2] / "config"
CONFIGS = ("sim.yaml", "sim-upright.yaml", "paper.yaml")

needs_gcc = pytest.mark.skipif(platform.load_kernel() is None, reason="no C compiler")


class Legs:
    """What Platform.step reads of the cylinders after their ``prepare``, set at random (a
    zero dv_dF: a leg held rigid at a stop or jammed); ``finish`` keeps the forces it gets."""

    def __init__(self, rnd: random.Random) -> None:
        self.y_m = [rnd.uniform(-0.2, 0.2) for _ in range(6)]
        self.v_m_s = [rnd.uniform(-0.3, 0.3) for _ in range(6)]
        self.v_free_m_s = [rnd.uniform(-0.3, 0.3) for _ in range(6)]
        self.dv_dF = [0.0 if rnd.random() < 0.15 else rnd.uniform(-1e-5, -1e-9) for _ in range(6)]
        self.total: list[float] = []

    def prepare(self, u_v: object) -> None:
        pass

    def finish(self, force_n: list[float]) -> None:
        self.total = list(force_n)


def state(p: Platform) -> tuple:
    return (p.position_m, p.rotation, p.twist, p.load_force_n, p.dynamic_force_n, p.drift_m)


@needs_gcc
@pytest.mark.parametrize("name", CONFIGS)
@pytest.mark.parametrize("load_", [("pose", False), ("home", False), ("pose", True)])
def test_a_compiled_step_equals_the_python_statements_bit_for_bit(name, load_) -> None:
    """``load_``: (static_load, carries_weight), as the linear and the nonlinear legs have it."""
    static_load, carries_weight = load_
    config = load(ROOT / name)
    plat = replace(config.hal.params.platform, static_load=static_load)
    params = replace(config.hal.params, platform=plat)
    args = (config.geometry, config.loop.period_s, params, carries_weight)
    compiled, reference = Platform(*args), Platform(*args, compiled=False)
    assert compiled.compiled and not reference.compiled
    rnd = random.Random(f"{name}{static_load}{carries_weight}")
    for _ in range(700):
        pose = [h + rnd.uniform(-0.05, 0.05) for h in compiled.kin.home]
        twist = [rnd.uniform(-0.5, 0.5) for _ in range(6)]
        if rnd.random() < 0.1:
            twist = [0.0] * 6  # no rotation this tick: the pose's early return
        legs = Legs(rnd)
        external = [rnd.uniform(-2e3, 2e3) for _ in range(6)] if rnd.random() < 0.7 else (0.0,) * 6
        for p in (compiled, reference):
            p.position_m[:] = pose[:3]
            p.rotation[:] = rotation(*pose[3:])
            p.twist[:] = twist
        want_legs = Legs(random.Random(0))
        for attr in ("y_m", "v_m_s", "v_free_m_s", "dv_dF"):
            setattr(want_legs, attr, list(getattr(legs, attr)))
        for _ in range(2):  # a second tick from the first one's state
            compiled.step(legs, [0.0] * 6, external)
            reference.step(want_legs, [0.0] * 6, external)
            assert state(compiled) == state(reference), (pose, twist)
            assert legs.total == want_legs.total


@needs_gcc
@pytest.mark.parametrize("name", ["sim.yaml", "sim-upright.yaml"])
def test_the_simulated_rig_reads_the_same_with_the_compiled_step(name, monkeypatch) -> None:
    config = load(ROOT / name)
    compiled = SimBackend(config.hal.params, rig_io(config))
    monkeypatch.setattr(sim_backend, "Platform", functools.partial(Platform, compiled=False))
    reference = SimBackend(config.hal.params, rig_io(config))
    assert compiled.platform.compiled and not reference.platform.compiled
    rnd = random.Random(name)
    a, b, u = np.zeros(6), np.zeros(6), np.zeros(6)
    for sim in (compiled, reference):
        sim.open()
        sim.enable()
    for k in range(1500):
        if k % 50 == 0:
            u[:] = [rnd.uniform(-3.0, 3.0) for _ in range(6)]
        compiled.write(u)
        reference.write(u)
        compiled.read(a)
        reference.read(b)
        assert a.tolist() == b.tolist(), k
    assert state(compiled.platform) == state(reference.platform)


@needs_gcc
def test_a_compiled_step_allocates_nothing_that_outlives_it() -> None:
    config = load(ROOT / "sim.yaml")
    sim = SimBackend(config.hal.params, rig_io(config))
    sim.open()
    sim.enable()
    u = np.full(6, 0.5)
    sim.run(u, 0.2)
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot()
        sim.run(u, 1.0)
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename") if s.size_diff > 0)
    assert grown < 4096
