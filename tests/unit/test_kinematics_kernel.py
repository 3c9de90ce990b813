"""The inverse kinematics in C (hal/kinematics.c) against kinematics.py's, the reference."""

from __future__ import annotations

import array
import random
import tracemalloc
from pathlib import Path

import pytest

from controller.config.load import load
from hal import kinematics
from hal.kinematics import Kinematics

CONFIGS = ("sim.yaml", "sim-upright.yaml", "paper.yaml")
ROOT = Path(__file__).parents[2] / "config"

needs_gcc = pytest.mark.skipif(kinematics.load_kernel() is None, reason="no C compiler")


def pair(name: str) -> tuple[Kinematics, Kinematics]:
    geometry = load(ROOT / name).geometry
    return Kinematics(geometry), Kinematics(geometry, compiled=False)


@needs_gcc
@pytest.mark.parametrize("name", CONFIGS)
def test_compiled_leg_outputs_equal_the_python_statements_bit_for_bit(name) -> None:
    compiled, reference = pair(name)
    assert compiled.compiled and not reference.compiled
    rnd = random.Random(name)
    home = compiled.home
    for _ in range(20000):
        pose = [h + rnd.uniform(-0.2, 0.2) for h in home]
        a, b = [0.0] * 6, [0.0] * 6
        compiled.leg_outputs_into(pose, a)
        reference.leg_outputs_into(pose, b)
        assert a == b, pose


@needs_gcc
def test_compiled_leg_outputs_take_tuples_and_buffers_of_doubles() -> None:
    compiled, reference = pair("sim.yaml")
    pose = tuple(h + 0.01 for h in compiled.home)
    want = reference.leg_outputs(pose)
    out = array.array("d", bytes(48))
    compiled.leg_outputs_into(array.array("d", pose), out)
    assert list(out) == want
    compiled.leg_outputs_into(pose, out)
    assert list(out) == want


@needs_gcc
def test_a_short_or_non_numeric_pose_is_an_error_not_a_crash() -> None:
    compiled, _ = pair("sim.yaml")
    with pytest.raises(ValueError):
        compiled.leg_outputs_into([0.0] * 5, [0.0] * 6)
    with pytest.raises(TypeError):
        compiled.leg_outputs_into(["x"] * 6, [0.0] * 6)
    with pytest.raises(ValueError):
        compiled.leg_outputs_into([0.0] * 6, [0.0] * 3)


@needs_gcc
def test_compiled_leg_outputs_allocate_nothing_that_outlives_the_call() -> None:
    compiled, _ = pair("sim.yaml")
    pose, out = list(compiled.home), [0.0] * 6
    compiled.leg_outputs_into(pose, out)
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot()
        for k in range(2000):
            pose[2] = compiled.home[2] + 1e-5 * k
            compiled.leg_outputs_into(pose, out)
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename") if s.size_diff > 0)
    assert grown < 1024
