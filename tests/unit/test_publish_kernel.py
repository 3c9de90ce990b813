"""The telemetry row and the tick's statistics in C (controller/ipc/publish.c) against the
Python statements of Shared.publish_tick and Stats.record_tick."""

from __future__ import annotations

import array
import ctypes
import math
import random

import numpy as np
import pytest

from controller.ipc import kernel
from controller.ipc import stats as stats_mod
from controller.ipc.region import Shared
from controller.ipc.stats import N_STAGES, Stats

from simrig import allocations

needs_gcc = pytest.mark.skipif(kernel.load_kernel() is None, reason="no C compiler")


@pytest.fixture
def regions():
    made = [Shared.create(telemetry_rows=64), Shared.create(telemetry_rows=64)]
    made[1].set_compiled(False)
    yield made
    for s in made:
        s.close()
        s.unlink()


def _vector(rnd: random.Random, kind: int):
    """Six floats as the loop hands them: a list, a tuple, array('d') or a ctypes view."""
    v = [rnd.choice((rnd.gauss(0.0, 0.1), math.nan, -math.inf, 0.0, -0.0, 1e300)) for _ in range(6)]
    if kind == 0:
        return v
    if kind == 1:
        return tuple(v)
    if kind == 2:
        return array.array("d", v)
    return (ctypes.c_double * 6)(*v)


def _tick_args(rnd: random.Random, tick: int) -> tuple:
    adapt = array.array("d", [rnd.gauss(0.0, 1.0) for _ in range(42)])
    vectors = [_vector(rnd, rnd.randrange(4)) for _ in range(6)]
    return (rnd.randrange(6), rnd.randrange(40), tick, adapt, tick * 1e-3, rnd.randrange(-1, 9),
            rnd.random() * 1e-4, rnd.choice((rnd.random() * 1e-4, math.nan)), *vectors)  # fmt: skip


@needs_gcc
def test_the_compiled_row_equals_the_python_row_bit_for_bit(regions) -> None:
    compiled, reference = regions
    assert compiled.compiled and not reference.compiled
    rnd = random.Random(3)
    for tick in range(200):  # three times round the ring of 64
        args = _tick_args(rnd, tick)
        for s in regions:
            s.publish_tick(*args)
        assert bytes(compiled._hdr) == bytes(reference._hdr), tick
        assert compiled._tel.tobytes() == reference._tel.tobytes(), tick


@needs_gcc
def test_the_compiled_record_tick_equals_the_python_statements_word_for_word() -> None:
    compiled, reference = Stats(), Stats(compiled=False)
    assert compiled.compiled and not reference.compiled
    rnd = random.Random(5)
    for _ in range(5000):
        t = rnd.randrange(10**15)
        stamps = [t]
        for _ in range(N_STAGES):  # 0 ns, inside the bins, past the last bin of either
            t += rnd.choice((0, rnd.randrange(3000), rnd.randrange(700_000), 3_000_000))
            stamps.append(t)
        plant = rnd.choice((0, rnd.randrange(stamps[-1] - stamps[0] + 1), 10**7))
        compiled.record_tick(stamps, plant)
        reference.record_tick(stamps, plant)
    assert np.array_equal(compiled.words(), reference.words())
    assert compiled.words()[stats_mod._COMPUTE + stats_mod.COMPUTE_BINS - 1] > 0  # overflow bin


@needs_gcc
def test_a_kernel_whose_layout_differs_from_the_region_s_is_refused() -> None:
    module = kernel.load_kernel()
    assert kernel.fits(module, {"N_COLUMNS": module.N_COLUMNS}) is module
    assert kernel.fits(module, {"N_COLUMNS": module.N_COLUMNS + 1}) is None
    assert kernel.fits(module, {"A_NEW_COLUMN": 3}) is None


@needs_gcc
def test_the_compiled_row_and_statistics_keep_nothing_from_a_tick(regions) -> None:
    shared = regions[0]
    rnd = random.Random(9)
    ticks = [_tick_args(rnd, k) for k in range(400)]
    stamps = [[k * 1000 + 37 * j for j in range(N_STAGES + 1)] for k in range(400)]
    current: list[int] = [0]

    def prepare(k: int) -> None:
        current[0] = k

    def step() -> None:  # positional arguments as the loop passes them (no tuple)
        k = current[0]
        a = ticks[k]
        shared.publish_tick(a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], a[8], a[9], a[10],
                            a[11], a[12], a[13])  # fmt: skip
        shared.stats_block.record_tick(stamps[k], 0)

    retained, transient_p99 = allocations(prepare, step, warmup=50, count=350)
    assert retained < 1024  # one object kept a tick would be 350 x 16 bytes or more
    assert transient_p99 <= 96  # the header's counters past 256 as ints, as publish's
