"""The supervisor's cyclic checks in C (controller/loop/checks.c) against safety.py's methods."""

from __future__ import annotations

import array
import math
import random
import struct
import tracemalloc
from collections import Counter
from dataclasses import replace
from pathlib import Path

import pytest

from controller.config.load import load
from controller.ipc.protocol import FaultCode
from controller.loop import safety
from controller.loop.safety import HoldBias, Supervisor
from hal.base import NEVER_HELD, Status

CONFIG = load(Path(__file__).resolve().parents[2] / "config" / "sim.yaml")
STATE = ("fault", "channel", "value", "read_ok", "sensors_ok", "legs_inside", "_have_prev",
         "_prev_y", "_span", "_sample_periods", "_grace", "_o_tick", "_o_prev", "_o_h1",
         "_o_h2", "_o_power", "_o_sign", "_o_last", "_o_start", "_o_quiet", "driving",
         "_exempt", "_edge", "_lifting", "_d_state", "_d_primed", "drifting")  # fmt: skip

needs_gcc = pytest.mark.skipif(safety.load_kernel() is None, reason="no C compiler")


def bits(x: object) -> object:
    """Floats as their bit patterns (NaN equals NaN), lists element by element."""
    if isinstance(x, float):
        return struct.pack("<d", x)
    if isinstance(x, list | tuple | array.array | memoryview):
        return [bits(v) for v in x]
    return x


def state(sup: Supervisor) -> dict:
    return {name: bits(getattr(sup, name)) for name in STATE}


class Scenario:
    """A tick's inputs: a leg walk with jumps, held readings, stalls, out-of-range and NaN
    volts, faulty reads, tracking errors, a ringing command, references past the stroke; the
    law driving half the time, and a leg on its stop (beyond the hard limit) as it starts."""

    def __init__(self, seed: int) -> None:
        self.rnd = random.Random(seed)
        self.y = [0.0] * 6
        self.back = [0] * 6
        self.t = 0

    def tick(self) -> dict:
        rnd, hard = self.rnd, CONFIG.stroke.hard_limit_m
        self.t += 1
        ringing = (self.t // 700) % 3 == 2  # a 10 Hz ring on one leg, no other fault
        odd = 0.0 if ringing else 1.0
        for n in range(6):
            self.y[n] += rnd.gauss(0.0, 2e-4)
            if rnd.random() < 0.003 * odd:
                self.y[n] += rnd.choice((-1, 1)) * rnd.uniform(0.002, 0.05)
            if rnd.random() < 0.002 * odd:  # to the hard limit, across it for a while
                self.y[n] = rnd.choice((-1, 1)) * hard
                self.back[n] = self.t + 40
            if self.back[n] == self.t:
                self.y[n] = 0.0
        driving = (self.t // 250) % 2 == 1
        if self.t % 250 == 249 and not driving:  # a leg resting on its stop as the law starts
            n = rnd.randrange(6)
            self.y[n] = rnd.choice((-1, 1)) * (hard + rnd.uniform(0.0, 5e-5))
            self.back[n] = self.t + rnd.randint(2, 80)
        volts = [5.0 + 30.0 * v for v in self.y]
        if rnd.random() < 0.005 * odd:
            volts[rnd.randrange(6)] = rnd.choice((11.0, -1.0, math.nan))
        status = 0
        if rnd.random() < 0.01 * odd:
            status = rnd.choice((Status.SENSOR_FAULT, 4, 1))
        held = NEVER_HELD if rnd.random() < 0.5 else [int(rnd.random() < 0.2) * rnd.randint(1, 5)
                                                       for _ in range(6)]  # fmt: skip
        tracked = [v + rnd.gauss(0.0, 0.004 * odd) for v in self.y]
        if rnd.random() < 0.003 * odd:
            tracked[rnd.randrange(6)] = math.nan
        ring = 6.0 * math.sin(2 * math.pi * 10.0 * self.t * 1e-3) * (1.0 - odd)
        leg = (self.t // 2100) % 6
        u = [rnd.gauss(0.0, 0.3) + ring * (n == leg) for n in range(6)]
        u[rnd.randrange(6)] *= rnd.choice((1.0, 1.0, 1.0 + 19.0 * odd))
        r = [rnd.gauss(0.0, 0.05) for _ in range(6)]
        if rnd.random() < 0.01 * odd:
            r[rnd.randrange(6)] = rnd.choice((math.inf, -math.inf, math.nan, 2 * hard))
        periods = rnd.choice((1,) * 20 + (2, 4))
        return {"status": status, "volts": volts, "y": list(self.y), "held": held,
                "tracked": tracked, "u": u, "r": r, "periods": periods,
                "driving": driving}  # fmt: skip


def one_tick(sup: Supervisor, k: dict) -> tuple:
    """The loop's order of the checks on one supervisor; what each returned and wrote."""
    sup.periods_since_read = k["periods"]
    got = [sup.check_inputs(k["status"], k["volts"], k["y"], k["held"])]
    r, u = list(k["r"]), list(k["u"])
    got.append(sup.check_reference(r))
    got.append(sup.limit_reference(r))
    got.append(sup.check_tracking(k["tracked"], k["y"], k["held"]))
    sup.clamp_command(k["y"], u)
    got.append(sup.check_oscillation(u))
    sup.drive(k["driving"], k["y"])
    got.append(sup.check_drift(not k["driving"], k["y"]))
    return got, bits(r), bits(u)


@needs_gcc
@pytest.mark.parametrize("seed", [1, 2])
def test_compiled_checks_equal_the_python_methods_bit_for_bit(seed) -> None:
    config = replace(CONFIG, safety=replace(CONFIG.safety, drift_time_s=0.05))  # in 250 ticks
    compiled, reference = Supervisor(config), Supervisor(config, compiled=False)
    assert compiled.compiled and not reference.compiled
    scenario, seen = Scenario(seed), Counter()
    for tick in range(6000):
        k = scenario.tick()
        got = one_tick(compiled, k)
        assert got == one_tick(reference, k), tick
        assert state(compiled) == state(reference), tick
        seen[FaultCode(compiled.fault).name] += 1
        seen["exempt"] += any(compiled._exempt)
        seen[("drift", got[0][-1] & 3)] += 1
        if tick % 10 == 0:
            assert compiled.acknowledge() == reference.acknowledge()
        if tick % 2000 == 1999:
            compiled.reset_oscillation()
            reference.reset_oscillation()
    assert seen["exempt"] > 100  # ticks with a leg exempt from HARD_LIMIT
    assert all(seen["drift", kind] for kind in (1, 2, 3))  # reported, ended, latched
    latched = {name for name in seen if isinstance(name, str) and name not in ("NONE", "exempt")}
    assert {"SENSOR_RANGE", "HAL_READ", "SENSOR_JUMP", "HARD_LIMIT", "TRACKING_ERROR",
            "OSCILLATION", "KINEMATICS", "LEG_DRIFT"} <= latched  # fmt: skip


@needs_gcc
def test_compiled_checks_take_the_compiled_law_s_buffers_and_tuples() -> None:
    compiled, reference = Supervisor(CONFIG), Supervisor(CONFIG, compiled=False)
    y = array.array("d", [0.001, -0.002, 0.0, 0.003, 0.0, 0.0])
    tracked = (0.001, -0.002, 0.02, 0.003, 0.0, 0.0)
    for sup in (compiled, reference):
        assert not sup.check_inputs(Status.OK, array.array("d", [5.0] * 6), y)
        assert sup.check_tracking(tracked, y)
    assert state(compiled) == state(reference)
    assert compiled.channel == 3


@needs_gcc
def test_compiled_checks_allocate_nothing_that_outlives_a_tick() -> None:
    sup, scenario = Supervisor(CONFIG), Scenario(9)
    ticks = [scenario.tick() for _ in range(600)]
    for k in ticks[:100]:
        one_tick(sup, k)
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot()
        for k in ticks[100:]:
            one_tick(sup, k)
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    here = str(Path(safety.__file__))
    grown = sum(s.size_diff for s in after.compare_to(before, "filename")
                if s.size_diff > 0 and s.traceback[0].filename == here)  # fmt: skip
    assert grown == 0


@needs_gcc
def test_the_compiled_hold_bias_equals_the_python_update_bit_for_bit() -> None:
    config = replace(CONFIG, safety=replace(CONFIG.safety, hold_bias_time_s=0.01))  # settles
    compiled, reference = HoldBias(config), HoldBias(config, compiled=False)
    assert compiled.compiled and not reference.compiled
    rnd, r, limit = random.Random(4), [0.0] * 6, config.safety.hold_bias_max_v
    seen = Counter()
    for tick in range(20000):
        engaged = rnd.random() > 0.002
        if rnd.random() < 0.003:  # a move: the hold restarts
            r = [x + rnd.gauss(0.0, 1e-3) for x in r]
        bias = 2.5 * limit if (tick // 400) % 2 else 0.1 * limit  # raised, then cleared
        u = [rnd.gauss(0.0, 0.05) + bias * (n == (tick // 800) % 6) for n in range(6)]
        got = compiled.update(engaged, list(r), u)
        assert got == reference.update(engaged, list(r), u), tick
        seen[got & 1 if got else -1] += 1
        for name in ("mean_v", "warned", "_prev_r", "_held_ticks"):
            assert bits(getattr(compiled, name)) == bits(getattr(reference, name)), (tick, name)
    assert seen[1] > 0 and seen[0] > 0  # warnings raised and cleared


@needs_gcc
def test_the_compiled_leg_force_check_equals_the_python_method_bit_for_bit() -> None:
    compiled, reference = Supervisor(CONFIG), Supervisor(CONFIG, compiled=False)
    rnd, seen = random.Random(6), Counter()
    for tick in range(5000):
        rod = [rnd.uniform(0.0, 1.0e7) for _ in range(6)]
        force = [rnd.uniform(-1.02, 1.02) * compiled.leg_force_max_n for _ in range(6)]
        p = [(compiled.rod_area_m2 * b + f) / compiled.cap_area_m2
             for b, f in zip(rod, force, strict=True)] + rod  # fmt: skip
        if rnd.random() < 0.01:
            p[rnd.randrange(12)] = rnd.choice((math.nan, math.inf, 1e9))
        status = rnd.choice((0,) * 50 + (Status.READ_FAILED,))
        got = compiled.check_leg_force(status, p)
        assert got == reference.check_leg_force(status, p), tick
        assert state(compiled) == state(reference), tick
        assert bits(compiled.leg_force_n) == bits(reference.leg_force_n), tick
        seen[FaultCode(compiled.fault).name] += 1
        if tick % 7 == 0:
            assert compiled.acknowledge() == reference.acknowledge()
    assert {"LEG_FORCE", "HAL_READ"} <= set(seen)
