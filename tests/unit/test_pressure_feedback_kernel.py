"""The pressure feedback in C (controller/law/pressure_feedback.c) against its Python apply."""

from __future__ import annotations

import random
import struct

import pytest

from controller.law import pressure_feedback as pf
from controller.law.pressure_feedback import PressureFeedback

needs_gcc = pytest.mark.skipif(pf.load_kernel() is None, reason="no C compiler")
A1, A2 = 3.0e-3, 1.5e-3


def bits(values) -> list[bytes]:
    return [struct.pack("<d", v) for v in values]


@needs_gcc
@pytest.mark.parametrize("dead_volume_m3", [0.0, 3.0e-5])  # fixed gain; scheduled by k(0)/k(y)
def test_the_compiled_feedback_equals_the_python_apply_bit_for_bit(dead_volume_m3) -> None:
    args = (A1, A2, 5e-4, 1.0, 1e-3, 0.14, dead_volume_m3)
    compiled, reference = PressureFeedback(*args), PressureFeedback(*args, compiled=False)
    assert compiled.compiled and not reference.compiled
    rnd = random.Random(2)
    for tick in range(5000):
        if tick % 1000 == 0:
            compiled.reset()
            reference.reset()
        p = [rnd.uniform(0.0, 2.0e7) for _ in range(12)]
        y = [rnd.uniform(-0.2, 0.2) for _ in range(6)]  # past the stroke too: clamped
        u = [rnd.gauss(0.0, 1.0) for _ in range(6)]
        outs = []
        for fb in (compiled, reference):
            out = list(u)
            fb.apply(p, out, None if tick % 3 == 0 else y)
            outs.append(bits(out + fb._last + fb._hp))
        assert outs[0] == outs[1], tick
