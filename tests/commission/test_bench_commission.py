"""``stewartd bench commission``'s step-settling figure: read between ticks, and per leg the
median over draws of the sensor noise (a leg enters the ±2 % band at ~2.5 mm/s, so 1 % of
the settling time is ~10 µm of stroke, about what one draw of the noise moves it)."""

from __future__ import annotations

import numpy as np

from controller.bench import commission as bench
from controller.config.load import load
from tests.conftest import SIM_YAML


def test_the_settling_time_is_where_the_band_edge_is_crossed_between_two_ticks():
    t = np.arange(0.0, 0.5, 0.001)
    y = 0.010 - 0.004 * np.exp(-t / 0.1)  # 4 mm short, closing in: enters ±0.2 mm at 0.2996 s
    settle = bench.settle_time_s(t, y, 0.010, 0.0002)
    assert abs(settle - 0.1 * np.log(20.0)) < 1e-5, settle


def test_a_response_from_above_that_never_leaves_or_never_enters_the_band():
    t = np.arange(0.0, 0.1, 0.001)
    assert bench.settle_time_s(t, np.full_like(t, 0.0101), 0.010, 0.0002) == 0.0
    assert bench.settle_time_s(t, np.full_like(t, 0.0105), 0.010, 0.0002) == t[-1]


class _Trace:
    def __init__(self, enters_s: float):
        self.t_s = np.arange(0.0, bench.STEP_S, 0.001)
        after = np.clip(self.t_s - bench.STEP_AT_S, 0.0, None)
        self.stroke_m = np.outer(
            bench.STEP_M * np.where(after >= enters_s, 1.0, after / enters_s * 0.9), np.ones(6)
        )


def test_each_legs_settling_is_the_median_over_draws_of_the_sensor_noise(monkeypatch):
    config = load(SIM_YAML)
    seeds = []
    enters = {0: 0.30, 1000: 0.40, 2000: 0.35, 3000: 0.39, 4000: 0.31}

    def closed_loop(run, reference, seconds):
        seeds.append(run.hal.params.seed)
        return _Trace(enters[run.hal.params.seed - config.hal.params.seed])

    monkeypatch.setattr(bench, "closed_loop", closed_loop)
    times = bench.settling_s(config).settle_s
    assert sorted(s - config.hal.params.seed for s in seeds) == sorted(enters)
    assert np.allclose(times, 0.35, atol=1e-3), times
