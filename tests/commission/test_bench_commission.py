"""``stewartd bench commission``'s sine and step floors with the applied patch (the short form
of its ten rigs), and how it reads the step's settling: between ticks, and per leg the
median over draws of the sensor noise (a leg enters the ±2 % band at ~2.5 mm/s, so 1 % of
the settling time is ~10 µm of stroke, about what one draw of the noise moves it)."""

from __future__ import annotations

import numpy as np
import pytest

from controller.bench import commission as bench
from controller.commission import patch
from controller.commission.identify import Estimate, VelocityLine
from controller.commission.procedure import LegResult, Result
from controller.commission.truth import perturbed, truth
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


@pytest.fixture(scope="module")
def rig_and_patch():
    """Rig seed 1 with the patch its commissioning proposes, made of the simulated rig's
    truth instead of a commissioning run (that is ~500 s of loop time; the identification's
    own floors are tests/commission/test_lockstep_short.py's): every figure exact but the
    sensor calibration, which is what the sensor test gets from the operator's gauge at its
    resolution (10 µm) at the two confirmation strokes."""
    config = perturbed(load(SIM_YAML), 1)
    c, gf, of = config.commission, config.sensors.gain_m_per_v, config.sensors.offset_m
    u = np.array([0.5, 1.0])

    def line(gain: float, friction: float) -> VelocityLine:
        return VelocityLine(Estimate(gain, 1e-5), Estimate(friction, 1e-3), friction, 0.0, 2,
                            u, gain * (u - friction))  # fmt: skip

    legs = []
    for n, t in enumerate(truth(config)):
        volts = [(m - of[n]) / gf[n] for m in c.confirm_positions_m]
        gauge = [round((t.sensor_gain_m_per_v * v + t.sensor_offset_m) / c.gauge_resolution_m)
                 * c.gauge_resolution_m for v in volts]  # fmt: skip
        gain = (gauge[1] - gauge[0]) / (volts[1] - volts[0])
        legs.append(LegResult(
            n, null_v=Estimate(t.null_v, 1e-3),
            extend=line(t.gain_extend_m_v_s, t.friction_extend_v),
            retract=line(t.gain_retract_m_v_s, t.friction_retract_v),
            sensor_gain_m_per_v=Estimate(gain, 1e-5),
            sensor_offset_m=Estimate(gauge[0] - gain * volts[0], 1e-5),
        ))  # fmt: skip
    return config, bench.patched(config, Result(config, False, ("null", "gain", "sensor"), legs))


@pytest.fixture(scope="module")
def sines(rig_and_patch):
    """The bench's sine on rig seed 1 with the shipped file and with the patch."""
    config, patched = rig_and_patch
    return bench.sine_trace(config), bench.sine_trace(patched)


def test_with_the_patch_the_six_leg_sines_worst_error_is_at_least_30_percent_lower(sines):
    shipped, mended = (bench.worst_error_m(t) for t in sines)
    assert mended <= (1.0 - bench.SINE_FLOOR) * shipped, (shipped, mended)  # 5.62 -> 1.55 mm


def test_the_patch_lets_a_speed_limited_leg_take_its_full_valve_from_a_motions_first_tick(
    rig_and_patch,
):
    config, patched = rig_and_patch
    gains = patched.controller.channel_gains["fuzzy_mrac"]
    # rig seed 1: legs 1 and 4 reach 74.7 and 81.6 mm/s at 10 V, below the 90 mm/s a motion
    # may ask (motion.extend_speed_max_m_s × preview_speed_ratio); the others 92.5-116.5
    accel = [g.prefilter_accel_max_m_s2 for g in gains]
    shipped = config.controller.channel_gains["fuzzy_mrac"][0].prefilter_accel_max_m_s2
    assert accel == [patch.SPEED_LIMITED_ACCEL_M_S2, shipped, shipped,
                     patch.SPEED_LIMITED_ACCEL_M_S2, shipped, shipped], accel  # fmt: skip


@pytest.fixture(scope="module")
def bound(rig_and_patch):
    return bench.valve_bound(rig_and_patch[1])


def test_no_law_gets_below_the_lag_of_a_leg_at_full_valve_from_the_sines_first_tick(sines, bound):
    mended = sines[1]
    lag = float(np.max(mended.r_m[:, bound.leg] - mended.stroke_m[:, bound.leg]))
    assert bound.leg == 0, bound  # valve x0.78
    # 1.328 mm: the valve's delay, spool and chambers, far more than an ideal leg at its steady
    # full-valve speed (74.7 mm/s) from t = 0 would lag (0.51 mm); the law's 1.384 mm
    assert 1.1e-3 < bound.lag_m <= lag < bound.lag_m + 0.3e-3, (bound, lag)


def test_with_the_patch_the_legs_settle_within_1_percent_of_each_other(rig_and_patch):
    _, patched = rig_and_patch
    step = bench.settling_s(patched)
    assert bench.spread(step.settle_s) <= bench.STEP_FLOOR, step  # 0.53 %
    assert np.ptp(step.final_m) < 2e-5, step.final_m  # the gauge's resolution, twice


def test_a_forced_leg_that_takes_the_loops_own_command_runs_the_sine_as_the_loop_does(
    rig_and_patch, sines
):
    _, patched = rig_and_patch
    passed = bench.forced_quarter(patched, {0: lambda _k, volts: volts})
    ticks = len(passed.t_s)
    assert np.array_equal(passed.stroke_m, sines[1].stroke_m[:ticks])


def test_a_leg_whose_valve_dips_below_its_limit_stays_behind_the_full_valve_at_every_tick(
    rig_and_patch, bound
):
    _, patched = rig_and_patch
    limit = patched.hal.params.cylinder.input_limit_v
    dipped = bench.forced_quarter(patched, {bound.leg: lambda k, _v: 0.0 if 5 <= k < 10 else limit})
    behind = bound.stroke_m - dipped.stroke_m[:, bound.leg]
    assert behind.min() >= 0.0 and behind.max() > 0.2e-3, (behind.min(), behind.max())


def test_deadband_rigs_draw_a_band_per_leg_and_leave_the_issues_draws_as_they_are():
    base = perturbed(load(SIM_YAML), 4)
    rig = bench.with_deadband(base, "0.05..0.2", 4)
    band = rig.hal.params.valve_deadband_v
    assert all(0.05 <= b <= 0.2 for b in band) and len(set(band)) == 6
    assert truth(rig)[2].deadband_v == band[2]
    same = ("valve_gain", "valve_null_offset_v", "friction_n", "sensor_gain_m_per_v", "seed")
    assert all(getattr(rig.hal.params, k) == getattr(base.hal.params, k) for k in same)
    assert bench.with_deadband(base, "0.1", 4).hal.params.valve_deadband_v == (0.1,) * 6


def test_a_deadband_option_out_of_range_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as stop:
        bench.run(SIM_YAML, ["--deadband-v", "0.2..0.1"])
    assert stop.value.code == 2
    assert "--deadband-v '0.2..0.1': expected 0 <= LO <= HI <= 1 V" in capsys.readouterr().err
