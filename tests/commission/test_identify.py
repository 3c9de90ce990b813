"""The commissioning fits on synthetic samples: the gain test's steady speeds and line, the
delay, the closed loop's response and bandwidth, the breakaway, the deadband and null from
ramps through null."""

from __future__ import annotations

import numpy as np
import pytest

from controller.commission.identify import (
    Estimate,
    _spool,
    bandwidth,
    breakaway,
    delay_from_force,
    ramp_band,
    response,
    steady_speed,
    velocity_levels,
)


def test_the_steady_speed_is_the_slope_after_the_transient_not_the_mean_speed():
    t = np.arange(0.0, 10.0, 0.001)
    y = 0.006 * (t - 2.0 * (1.0 - np.exp(-t / 2.0)))  # 6 mm/s behind a 2 s lag
    y += np.random.default_rng(1).normal(0.0, 14e-6, len(t))
    v = steady_speed(t, y, 6.0)
    assert v.value == pytest.approx(0.006, rel=0.03)
    assert (y[-1] - y[0]) / 10.0 < 0.9 * v.value  # the run's mean speed is far lower
    assert 0.0 < v.sigma < 1e-5


def test_two_levels_give_the_gain_and_the_friction_command_each_way():
    for sign in (1.0, -1.0):
        u = [sign * 0.8, sign * 1.2]
        v = [Estimate(0.012 * (x - sign * 0.5), 1e-6) for x in u]
        line = velocity_levels(u, v, sign)
        assert line.gain.value == pytest.approx(0.012)
        assert line.friction_v.value == pytest.approx(0.5)


def test_levels_at_one_command_identify_nothing():
    line = velocity_levels([1.0, 1.0], [Estimate(0.004, 1e-6)] * 2, 1.0)
    assert np.isnan(line.gain.value)


@pytest.mark.parametrize("ticks", [0, 1, 3])
def test_the_delay_is_the_phase_of_the_integrated_flow_left_after_valve_and_high_pass(ticks):
    f = np.array([110.0, 140.0, 180.0, 230.0, 290.0])
    w, h = 2 * np.pi * f, 0.001
    z = np.exp(1j * w * h)
    alpha = 1.0 / (1.0 + 2 * np.pi * h)
    hp = alpha * (1 - 1 / z) / (1 - alpha / z)
    modes = 1.0 / (1.0 - (70.0 / f) ** 2 * (1 + 0.2j))  # a resonance below: falls as 1/f^2
    force = 3e4 * np.exp(-1j * w * (ticks + 0.5) * h) * _spool(w, 40.0, 0.7) / (1j * w) * modes
    d = delay_from_force(f, -5e-4 * hp * force, h, 40.0, 0.7, 1.0)
    assert d.value == pytest.approx(ticks, abs=0.1)


def test_the_noise_between_a_periodic_excitations_harmonics_leaves_its_distortion_out():
    # a multisine with a 2 s period, 6 s of it: the output has the lines, a periodic
    # distortion on the 0.5 Hz grid (as a nonlinear loop makes) and white sensor noise
    t = np.arange(6000) * 0.001
    freqs = (5.0, 20.0, 40.0)
    r = sum(np.sin(2 * np.pi * f * t) for f in freqs)
    rng = np.random.default_rng(2)
    grid = [f for f in np.arange(0.5, 100.0, 0.5) if f not in freqs]
    distortion = sum(
        0.3 * np.sin(2 * np.pi * f * t + p)
        for f, p in zip(grid, rng.uniform(0, 6.3, len(grid)), strict=True)
    )
    y = 0.5 * r + distortion + rng.normal(0.0, 0.05, len(t))
    noise = 0.05 * np.sqrt(2.0 / len(t)) / 0.5  # the white noise's error on |h| = 0.5
    _, white = response(t, y, r, freqs)
    h, local = response(t, y, r, freqs, period_s=2.0)
    assert np.allclose(np.abs(h), 0.5, rtol=0.02)
    assert np.all(white > 10.0 * noise)  # the distortion taken for noise
    assert np.all(np.abs(local / noise - 1.0) < 0.5), local / noise


def test_the_bandwidths_sigma_grows_where_the_response_flattens_through_3_db():
    f = np.array([20.0, 30.0, 40.0, 50.0])
    rel = np.full(4, 0.03)
    steep = bandwidth(f, np.array([1.0, 0.9, 0.5, 0.2]), rel)
    flat = bandwidth(f, np.array([1.0, 0.9, 0.68, 0.6]), rel)
    assert 30.0 < steep.value < 40.0 and 38.0 < flat.value < 40.0
    assert 0.0 < steep.sigma < 0.02 * steep.value and flat.sigma > 1.5 * steep.sigma


def test_a_response_flat_just_above_3_db_keeps_its_bandwidth_when_two_lines_read_low():
    # rig seed 5's leg 1 at c7fe430 (bench commission --first 5 --rigs 1): the true stroke's
    # lines at 37 and 41 Hz 3-4 % above -3 dB (0.683 is the only one under), the sensor's
    # 2-7 % low; read between the two lines about the last fall, 36.7 Hz against 41.2 Hz
    f = np.array([27.0, 33.0, 37.0, 41.0, 46.0, 51.0, 57.0])
    true = np.array([4.39, 1.467, 0.683, 0.715, 0.550, 0.341, 0.216])
    read = np.array([4.45, 1.472, 0.671, 0.668, 0.538, 0.326, 0.194])
    rel = np.array([0.03, 0.027, 0.066, 0.026, 0.03, 0.064, 0.14])
    est, truth = bandwidth(f, read, rel), bandwidth(f, true, rel)
    assert abs(est.value / truth.value - 1.0) < 0.05, (est, truth)


def _ramp_response(onset):
    t = np.arange(1500) * 0.001
    moved = np.maximum(t - 0.6, 0.0)  # starts to move 0.6 s into the ramp
    noise = np.random.default_rng(3).normal(0.0, 14e-6, len(t))
    return t, onset(moved) + noise


def test_a_leg_that_sticks_and_then_jumps_breaks_away_where_it_jumped():
    est = breakaway(*_ramp_response(lambda d: 0.004 * d))  # off at 4 mm/s at once
    assert abs(est.value - 0.6) < 0.003 and 0.0 < est.sigma < 0.003


def test_a_leg_that_creeps_off_breaks_away_where_its_speed_leaves_zero():
    est = breakaway(*_ramp_response(lambda d: 3.7e-4 * d * d))  # 0.3 mm 0.9 s later
    # late by up to ~0.1 s: its first 0.1 s moves it 4 µm, under the 14 µm of noise
    assert 0.55 < est.value < 0.72 and 0.0 < est.sigma < 0.05, est


def test_a_leg_that_never_moved_has_no_breakaway():
    t, x = _ramp_response(lambda d: 0.0 * d)
    assert np.isnan(breakaway(t, x).value)


def _leg_speed(e, db, sinking, up=0.007, down=0.018):
    """A loaded leg's speed (m/s) at command ``e`` (V about the true null): ``sinking`` in
    the band (its null leakage), a line of slope ``up``/``down`` past each edge."""
    return -sinking + up * np.maximum(e - db, 0.0) + down * np.minimum(e + db, 0.0)


def _sweeps(db, sinking, centre, seed, lag_s=0.015, rate=0.2, top=0.002):
    """The ramps of procedure._ramps on that leg: from ``centre`` out each way at ``rate``
    until the speed reaches ``top`` (m/s) past the band's, then back; 14 µm sensor noise."""
    rng = np.random.default_rng(seed)
    h, out = 0.001, []
    for sign in (1.0, -1.0):
        t = np.arange(0.0, 20.0, h)
        out_e = centre + sign * rate * t
        v_out = _leg_speed(out_e - rate * sign * lag_s, db, sinking)
        k = int(np.argmax(np.abs(v_out + sinking) > top))
        e = np.concatenate([out_e[: k + 1], out_e[k::-1]])
        v = _leg_speed(np.concatenate([np.full(15, e[0]), e[:-15]]), db, sinking)
        x = np.cumsum(v) * h + rng.normal(0.0, 14e-6, len(e))
        out.append((np.arange(len(e)) * h, x, e - centre, k))
    return out


@pytest.mark.parametrize("db", [0.0, 0.1])
def test_a_loaded_legs_deadband_and_null_are_read_between_the_lines_not_at_zero_speed(db):
    # the leg sinks 0.6 mm/s in the band: it holds 0.086 V above the band's top edge
    hold = db + 0.0006 / 0.007
    fit = ramp_band(_sweeps(db, 0.0006, hold, seed=1), 0.001)
    assert fit.deadband_v.value == pytest.approx(db, abs=0.005)  # its floor: 0.02 V
    # the spool's centre; without a band only the slopes' kink shows it (6.5 mV off here)
    assert hold + fit.null_v.value == pytest.approx(0.0, abs=0.005 if db else 0.01)
    assert hold + fit.unbanded_v.value == pytest.approx(0.0006 / 0.007, abs=0.005)
    assert fit.lag_s == pytest.approx(0.015, abs=0.005)
    # where the lines reach zero speed: a band of 27 mV more, which the flat part takes out
    x_up, x_down = db + 0.0006 / 0.007, -db + 0.0006 / 0.018
    assert (x_up - x_down) / 2.0 - db > 0.025


def test_the_deadbands_sigma_covers_its_spread_over_noise_draws():
    fits = [ramp_band(_sweeps(0.1, 0.0006, 0.186, seed=k), 0.001) for k in range(6)]
    spread = np.std([f.deadband_v.value for f in fits], ddof=1)
    sigma = np.mean([f.deadband_v.sigma for f in fits])
    assert spread < sigma < 0.005, (sigma, spread)  # with the lag's rounding of the edges
