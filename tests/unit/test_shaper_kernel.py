"""The reference shaper's step in C (controller/loop/shaper.c) against shaper.py's."""

from __future__ import annotations

import math
import random
import struct

import pytest

from controller.loop import shaper as shaper_mod
from controller.loop.shaper import ReferenceShaper

needs_gcc = pytest.mark.skipif(shaper_mod.load_kernel() is None, reason="no C compiler")
DT = 1e-3


def bits(values) -> list[bytes]:
    return [struct.pack("<d", v) for v in values]


def pair(approach_s: float) -> tuple[ReferenceShaper, ReferenceShaper]:
    made = tuple(ReferenceShaper(DT, 0.1, 0.19, 1.0, approach_s, compiled=c) for c in (True, False))
    assert made[0].compiled and not made[1].compiled
    return made


@needs_gcc
@pytest.mark.parametrize("approach_s", [0.0, 0.05])
def test_the_compiled_step_equals_the_python_step_bit_for_bit(approach_s) -> None:
    rnd = random.Random(11)
    shapers, outs = pair(approach_s), ([0.0] * 6, [0.0] * 6)
    for tick in range(20000):
        if tick % 1500 == 0:  # start over from somewhere moving, as the homing does
            r = [rnd.uniform(-0.1, 0.1) for _ in range(6)]
            v = [rnd.uniform(-0.19, 0.1) for _ in range(6)]
            for s in shapers:
                s.reset(r, v)
        if rnd.random() < 0.02:  # a jump, a slow drift, a goal held: every branch
            goal = [rnd.uniform(-0.13, 0.13) for _ in range(6)]
        elif rnd.random() < 0.5:
            goal = [g + rnd.gauss(0.0, 5e-5) for g in shapers[1].goal]
        else:
            goal = list(shapers[1].goal)
        for s, out in zip(shapers, outs, strict=True):
            s.aim(goal)
            s.step(out)
        assert bits(outs[0]) == bits(outs[1]), tick
        assert bits(shapers[0].x + shapers[0].v) == bits(shapers[1].x + shapers[1].v), tick


@needs_gcc
def test_a_nan_goal_raises_as_python_s_int_does_with_the_legs_before_it_stepped() -> None:
    shapers, outs = pair(0.0), ([9.0] * 6, [9.0] * 6)
    goal = [0.01, 0.02, math.nan, 0.0, 0.0, 0.0]
    for s, out in zip(shapers, outs, strict=True):
        s.aim(goal)
        with pytest.raises(ValueError, match="NaN"):
            s.step(out)
    assert bits(outs[0]) == bits(outs[1])
    assert bits(shapers[0].x + shapers[0].v) == bits(shapers[1].x + shapers[1].v)
