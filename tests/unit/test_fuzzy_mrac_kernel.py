"""fuzzy_mrac's compiled tick (kernel.c) against law.py's Python passes, the reference."""

import array
import math
import random
from dataclasses import replace
from pathlib import Path

import pytest

from controller.bench.closed_loop import with_gains
from controller.bench.law_passes import PASSES, law_passes
from controller.config.load import load
from controller.law.channels import make_channels
from controller.law.fuzzy_mrac import kernel
from controller.law.fuzzy_mrac.kernel import CompiledChannels
from controller.law.fuzzy_mrac.law import FuzzyMracChannels
from controller.law.fuzzy_mrac.params import FuzzyMracGains

from simrig import law_allocations

CONFIG = Path(__file__).parents[2] / "config" / "sim.yaml"
T = 1e-3
STATES = (
    "ym_m", "e_m", "e_filtered_m", "edot_m_s", "edot1_m_s", "r_prev_m", "rdot_prev_m_s",
    "rdot1_m_s", "rdot2_m_s", "rddot_m_s2", "r_model_m", "w_m_s", "a_m_s2", "moved_m_s",
    "c_filtered", "stroke_ratio", "rho", "u_fb_v", "gate_m", "feedback_scale", "_adapting",
)  # fmt: skip


def gains_per_leg() -> list[FuzzyMracGains]:
    """Six different legs (a wrong index in the kernel shows), one without the prefilter, a
    margin watch that fires on this test's oscillation, dead zones from none to 0.1 mm, and the
    friction learning at every speed or at half rate from 4 to 20 mm/s."""
    g = FuzzyMracGains()
    return [
        replace(g, kp_v_per_m=3000.0 + 300.0 * n, kd_v_s_per_m=30.0 + 4.0 * n,
                kff_extend_v_s_per_m=90.0 + n, gamma_bias=800.0 + 50.0 * n,
                prefilter=n != 4, margin_amplitude_v=1.0 + 0.1 * n,
                adaptation_dead_zone_m=2e-5 * n, margin_period_ratio=0.2 + 0.2 * n,
                friction_learn_speed_m_s=0.004 * n)
        for n in range(6)
    ]  # fmt: skip


def pair(**kwargs):
    args = (gains_per_leg(), 15.0, 1.0, T, [10.0, 9.0, 8.0, 10.0, 7.0, 10.0])
    kw = {"half_stroke_m": 0.13, "speed_max_m_s": (0.1, 0.19), **kwargs}
    return FuzzyMracChannels(*args, **kw), CompiledChannels(*args, **kw)


def drive(laws, ticks: int, on_tick=None) -> int:
    """Both laws through the same ``ticks``: a demo-like motion, 30 mm steps that saturate, a
    5 Hz ring (the margin watch), noise, frozen spells, and spells of a known reference
    (``known_reference``: speeds within, beyond and past twice the limits, accelerations
    past a_max); u compared every tick. Saturated ticks."""
    rnd = random.Random(3)
    known = random.Random(5)
    y = [0.002 * n for n in range(6)]
    for law in laws:
        law.reset(y)
        law.freeze(False)
    outs = [[0.0] * 6 for _ in laws]
    saturated = 0
    for k in range(ticks):
        step = 0.03 if (k // 900) % 2 else 0.0
        r = [0.04 * math.sin(2e-3 * k + n) + step for n in range(6)]
        ring = 0.002 * math.sin(2.0 * math.pi * 5.0 * k * T) if 1500 < k < 2500 else 0.0
        y = [y[n] + 0.03 * (r[n] - y[n]) + ring + rnd.gauss(0.0, 3e-5) for n in range(6)]
        frozen = 3000 <= k < 3200
        exact = (k // 250) % 3 == 1
        if exact:
            rk = [x + known.gauss(0.0, 1e-3) for x in r]
            vk = [known.gauss(0.0, 0.15) for _ in r]
            ak = [known.gauss(0.0, 3.0) for _ in r]
        for law, u in zip(laws, outs, strict=True):
            law.freeze(frozen)
            if exact:
                law.known_reference(rk, vk, ak)
            law.update(r, y, u)
        assert outs[0] == outs[1], f"tick {k}"
        saturated += sum(abs(v) in (10.0, 9.0, 8.0, 7.0) for v in outs[0])
        if on_tick:
            on_tick(k)
    return saturated


def test_the_compiled_tick_equals_the_python_passes_bit_for_bit() -> None:
    py, c = pair()
    assert c.compiled
    saturated = drive((py, c), 4000)
    assert saturated > 100, "the steps saturate some legs (no adaptation on those ticks)"
    assert min(py.feedback_scale) < 1.0, "the ring backed the margin watch off"
    assert [list(t) for t in c.theta] == [list(t) for t in py.theta]
    assert any(t != list(t0) for t, t0 in zip(py.theta, py.theta0, strict=True))
    for name in STATES:
        assert [float(x) for x in getattr(c, name)] == [float(x) for x in getattr(py, name)], name
    assert list(c.model.y_m) == py.model.y_m and list(c.model.v_m_s) == py.model.v_m_s
    assert [list(b) for b in c._band] == py._band


class CtypesCall(CompiledChannels):
    """The compiled tick called through ctypes, as before call.c."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.__dict__.pop("update")  # the class's update: ctypes


def test_the_kernel_called_through_call_c_equals_the_ctypes_call_bit_for_bit() -> None:
    args = (gains_per_leg(), 15.0, 1.0, T, [10.0, 9.0, 8.0, 10.0, 7.0, 10.0])
    kw = {"half_stroke_m": 0.13, "speed_max_m_s": (0.1, 0.19)}
    fast, slow = CompiledChannels(*args, **kw), CtypesCall(*args, **kw)
    assert kernel.load_call() is not None and fast.update == fast._update_call
    assert slow.update == slow.__class__.update.__get__(slow)
    drive((fast, slow), 3000)
    assert [list(t) for t in fast.theta] == [list(t) for t in slow.theta]
    for name in STATES:
        assert [float(x) for x in getattr(fast, name)] == [float(x) for x in getattr(slow, name)]


def test_reset_and_seeds_read_the_kernels_numbers() -> None:
    py, c = pair()
    drive((py, c), 1200)
    assert c.seeds() == py.seeds()
    start = [0.01, -0.02, 0.0, 0.03, -0.04, 0.05]
    py.reset(start)
    c.reset(start)
    assert [list(t) for t in c.theta] == py.theta0 and list(c.ym_m) == start
    assert list(c.tracked_m) == start and list(c.edot_m_s) == [0.0] * 6
    u_py, u_c = [0.0] * 6, [0.0] * 6
    py.update(start, start, u_py)
    c.update(start, start, u_c)
    assert u_c == u_py


def test_without_a_compiler_the_python_passes_run(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))  # no library built there yet
    py, _ = pair()
    c = CompiledChannels(
        gains_per_leg(), 15.0, 1.0, T, [10.0, 9.0, 8.0, 10.0, 7.0, 10.0], half_stroke_m=0.13,
        speed_max_m_s=(0.1, 0.19), cc="no-such-compiler",
    )  # fmt: skip
    assert not c.compiled and kernel.load_library("no-such-compiler") is None
    drive((py, c), 300)


def test_the_rig_files_law_runs_the_compiled_tick() -> None:
    law = make_channels(load(CONFIG))
    assert isinstance(law, CompiledChannels) and law.compiled


def test_the_compiled_update_allocates_nothing() -> None:
    law = make_channels(load(CONFIG))
    law.reset([0.0] * 6)
    law.freeze(False)
    retained, transient_p99 = law_allocations(law)
    assert retained < 2400
    assert transient_p99 <= 32


@pytest.mark.parametrize("cc", ["gcc"])
def test_the_kernels_layout_names_only_lists_the_law_has(cc: str) -> None:
    lib = kernel.load_library(cc)
    assert lib is not None
    fields = kernel.layout(lib)
    assert [n for _, _, n in fields if n not in (1, 6)] == [42, 18, 18] + [42] * 7
    law, _ = pair()
    skip = {"r_in", "y_in", "u_out", *CompiledChannels._scalars(law)}
    for name, _, _ in fields:
        owner, attr = kernel._RENAMED.get(name, ("", name))
        if name not in skip:
            assert hasattr(getattr(law, owner) if owner else law, attr), name


def test_adaptation_into_copies_theta_into_a_buffer_of_doubles_or_a_list() -> None:
    py, c = pair()
    drive((py, c), 600)
    want = [0.0] * 44
    py.adaptation_into(want, 2)
    into_buffer, into_list = array.array("d", bytes(8 * 44)), [0.0] * 44
    c.adaptation_into(into_buffer, 2)
    c.adaptation_into(into_list, 2)
    assert list(into_buffer) == want and into_list == want
    assert want[:2] == [0.0, 0.0] and want[2:9] == py.theta[0]


def test_bench_timings_law_table_feeds_both_laws_the_demos_inputs() -> None:
    cost = law_passes(load(CONFIG), seconds=0.3)
    assert cost is not None and cost["compiled"] and cost["ticks"] == 300
    assert cost["max_abs_difference_v"] == 0.0
    assert list(cost["python_pass_us"]) == list(PASSES)
    assert law_passes(with_gains(load(CONFIG), law="pid")) is None
