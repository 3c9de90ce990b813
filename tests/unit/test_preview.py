"""The built-in motion seen ahead (controller/loop/preview.py): exact derivatives, and the lead
of half what the motion asks beyond the valve, built over the window before it."""

import math
from pathlib import Path

import pytest

from controller.config.load import load
from controller.loop.preview import MotionPreview
from controller.rig.motions import Motion
from hal.kinematics import Kinematics

from simrig import allocations

CONFIG = load(Path(__file__).parents[2] / "config" / "sim.yaml")
T = 1e-3
LIMITS = (0.1, 0.19)
RATIO = 0.9  # the legs reach 0.09 m/s extending, 0.171 m/s retracting


def preview(window_s: float = 0.1) -> MotionPreview:
    return MotionPreview(T, window_s, LIMITS, RATIO, 0.13, Kinematics(CONFIG.geometry))


def legs(sample) -> Motion:
    def into(t: float, out: list[float]) -> None:
        value = sample(t)
        for n in range(6):
            out[n] = value * (n + 1) / 6.0

    return Motion("test", "legs", 10.0, "", into)


def play(p: MotionPreview, motion: Motion, ticks: int, on_tick=None) -> list[float]:
    p.start(motion)
    r = [0.0] * 6
    for k in range(ticks):
        p.step(k, r)
        if on_tick:
            on_tick(k, r)
    return r


def test_a_motion_within_the_valve_reaches_the_law_unchanged_with_its_exact_derivatives():
    w, amp = 2.0 * math.pi * 0.5, 0.02  # 0.063 m/s at most, within 0.09
    p = preview()
    worst = [0.0, 0.0, 0.0]

    def check(k: int, r: list[float]) -> None:
        t = k * T
        assert p.r == r
        for n in range(6):
            scale = (n + 1) / 6.0
            worst[0] = max(worst[0], abs(r[n] - scale * amp * math.sin(w * t)))
            worst[1] = max(worst[1], abs(p.v[n] - scale * amp * w * math.cos(w * t)))
            worst[2] = max(worst[2], abs(p.a[n] + scale * amp * w * w * math.sin(w * t)))

    play(p, legs(lambda t: amp * math.sin(w * t)), 3000, check)
    assert worst[0] < 1e-15
    assert worst[1] < 2e-7  # m/s: central differences, Aω³T²/6 (3 ppm of the peak speed)
    assert worst[2] < 1e-6  # m/s²


def ramp(t: float) -> float:
    """At rest, then 0.15 m/s from 0.3 s to 0.4 s (0.06 m/s beyond the leg's 0.09), then rest."""
    return 0.15 * min(max(t - 0.3, 0.0), 0.1)


@pytest.mark.parametrize(("tick", "lead_mm"), [(150, 0.0), (250, 1.5), (300, 3.0), (350, 1.5)])
def test_the_law_is_led_by_half_the_excess_in_the_window_ahead(tick: int, lead_mm: float):
    p = preview()
    r = play(p, legs(ramp), tick + 1)
    assert p.r[5] - r[5] == pytest.approx(lead_mm * 1e-3, abs=1e-9)
    assert p.r[0] == r[0]  # leg 1 asks 0.025 m/s: within the valve, no lead


def test_after_the_stretch_the_law_gets_the_motion_again_exactly():
    p = preview()
    r = play(p, legs(ramp), 401)
    assert p.r == r and p.lead == [0.0] * 6


def test_a_step_is_not_led():
    p = preview()
    seen = []

    def led(k: int, r: list[float]) -> None:
        seen.append(max(abs(a - b) for a, b in zip(p.r, r, strict=True)))

    play(p, legs(lambda t: 0.01 if t >= 0.2 else 0.0), 400, led)
    assert max(seen) == 0.0


def test_a_skipped_tick_starts_the_window_again_from_there():
    p = preview()
    p.start(legs(ramp))
    r = [0.0] * 6
    for k in range(290):
        p.step(k, r)
    assert p.r[5] > r[5]
    p.step(295, r)
    assert p.r == r  # no lead: the window starts empty
    for k in range(296, 300):
        p.step(k, r)
    assert 0.0 < p.r[5] - r[5] < 1e-3  # and fills again, two samples a tick


def test_a_tick_of_the_preview_keeps_no_memory():
    p = preview()
    p.start(legs(ramp))
    r, tick = [0.0] * 6, [0]

    def prepare(k: int) -> None:
        tick[0] = k

    retained, transient_p99 = allocations(prepare, lambda: p.step(tick[0], r), 300, 600)
    assert retained < 500
    assert transient_p99 <= 256  # the floats of a tick (the sampler's, the window's), freed
