"""The adaptive law (``fuzzy_mrac``) on the realistic rig: the floors of issue 9 §3, short form.

Lockstep, coupled platform, config/sim.yaml as shipped (spool 40 Hz, one tick of delay,
0.5 mV noise, 16-bit A/D, friction), worst of six legs, every run through
:mod:`controller.bench.robustness` (``stewartd bench robustness`` prints the whole matrix).
Deterministic, so these are correctness tests. Floors the law does not meet today are
marked ``xfail(strict=True)`` with the measured numbers, so they fail loudly once met.
"""

import os
from pathlib import Path

import pytest

from controller.bench import closed_loop as cl
from controller.bench import robustness as rb
from controller.config.load import load

SOAK = os.environ.get("STEWARTD_SOAK") == "1"
CONFIG = cl.with_gains(load(Path(__file__).parents[2] / "config" / "sim.yaml"), "fuzzy_mrac")
CREEP = (
    "the last 0.5 s of a 2 s hold are still ~30 µm off (0.31 %, floor 0.05 %): near rest the "
    "smoothed Coulomb friction (150 N, tanh over 1 mm/s) acts as 1.5e5 N·s/m of damping, "
    "whose pressure the valve's Kc leaks, so the leg creeps in with ~1/7 of its loop gain and "
    "the bias integrator and Kp = 2000 V/m leave a slow ~1 Hz mode; Kp ≈ 8000 V/m meets "
    "it on the coupled rig but makes a single retracting leg limit-cycle (docs/control.md)"
)


def _by_name(checks: list[rb.Check]) -> dict[str, rb.Check]:
    return {c.name: c for c in checks}


@pytest.fixture(scope="module")
def step() -> dict[str, rb.Check]:
    return _by_name(rb.step_checks(CONFIG, None, "nominal", True))


def test_10mm_steps_settle_within_half_a_second(step) -> None:
    assert step["step settling (2 %)"].ok, step["step settling (2 %)"].line()


def test_10mm_steps_overshoot_less_than_2_percent(step) -> None:
    assert step["step overshoot"].ok, step["step overshoot"].line()


def test_holding_after_a_step_the_valves_ripple_less_than_half_a_volt(step) -> None:
    assert step["valve ripple holding (u RMS)"].ok, step["valve ripple holding (u RMS)"].line()


@pytest.mark.xfail(strict=True, reason=CREEP)
def test_10mm_step_steady_error_of_the_reading_is_below_0_05_percent(step) -> None:
    assert step["step steady error (measured y)"].ok


def test_on_12_bit_sensors_a_step_holds_within_one_ad_count_without_chatter() -> None:
    config, setup, _ = rb.variants(CONFIG)[rb.QUANTISED_ROW]
    checks = _by_name(rb.step_checks(config, setup, rb.QUANTISED_ROW, False))
    for name in ("step steady error (measured y)", "step steady error (true stroke)",
                 "valve ripple holding (u RMS)", "step settling (2 %)"):  # fmt: skip
        assert checks[name].ok, checks[name].line()


@pytest.mark.parametrize("force_n", [-500.0, 500.0])
def test_a_single_leg_holds_quietly_on_either_valve_side_with_the_feedback_slopes_raised(
    force_n: float,
) -> None:
    """A gain margin the coupled platform and friction cannot hide: one uncoupled leg (its
    Table 1 mass), no noise or friction, a load step held on the cap side (+) or the rod side
    (−, twice the speed per volt), with the slope at e = 0 raised by half and the far rule's
    by a fifth (its large-signal margin on the rod side is the smaller one: docs/control.md).
    Kp = 8000 V/m fails this by limit-cycling at ±3 V."""
    g = CONFIG.controller.fuzzy_mrac
    bare = rb._cylinder(
        rb._sim(CONFIG, coupling=False, sensor_noise_v=(0.0,) * 6), coulomb_friction_n=0.0
    )
    config = cl.with_gains(bare, "fuzzy_mrac", kp_v_per_m=1.5 * g.kp_v_per_m,
                           kp_far_v_per_m=1.2 * g.kp_far_v_per_m)  # fmt: skip
    trace = cl.run(config, rb.sine(0.0), 3.0, force_n=force_n, force_from_s=0.5)
    holding = trace.u_v[trace.t_s >= 2.5]
    assert abs(holding.mean()) > 1.0  # the valve really holds the load on that side
    assert holding.std(axis=0).max() < 0.05


def test_50mm_sine_on_all_legs_follows_the_command_within_a_millimetre() -> None:
    check = rb.sine_checks(CONFIG, None, "nominal", 0.05, 1.0)[0]
    assert check.ok, check.line()


def test_2000n_step_while_holding_is_rejected() -> None:
    error, peak = rb.load_checks(CONFIG)
    assert error.ok, error.line()
    assert peak.ok, peak.line()


@pytest.mark.parametrize("row", ["delay 2 ticks", "valve gain ×1.5", "payload ×1.5"])
def test_robustness_rows_settle_quietly_and_follow_the_sine(row: str) -> None:
    config, setup, amplitude = rb.variants(CONFIG)[row]
    checks = _by_name(rb.step_checks(config, setup, row, False))
    assert checks["step settling (2 %)"].ok, checks["step settling (2 %)"].line()
    assert checks["valve ripple holding (u RMS)"].ok
    sine = rb.sine_checks(config, setup, row, amplitude, 2.0)[0]
    assert sine.ok, sine.line()


@pytest.mark.xfail(
    strict=True,
    reason="after Ku ×0.6 mid-motion |y − y_m| is 0.61 mm 2 s later (floor 0.2 mm): the "
    "feedforward gains adapt, but at γ_ff = 2e5 too slowly (faster adaptation destabilised "
    "the sine with the bias adapting too)",
)
def test_after_valve_gain_drops_mid_motion_the_model_is_followed_within_0_2mm_in_2s() -> None:
    assert rb.adaptation_recovery(CONFIG).ok


def test_random_feasible_motion_keeps_every_adaptive_parameter_in_its_bounds() -> None:
    check, trace = rb.random_motion_bounds(CONFIG, 20.0)
    assert check.ok, check.line()
    assert (trace.theta_max - trace.theta_min).max() > 0.0  # it really adapted


@pytest.mark.slow
@pytest.mark.skipif(not SOAK, reason="10 simulated minutes: STEWARTD_SOAK=1 (short form above)")
def test_ten_simulated_minutes_of_random_motion_keep_the_parameters_in_bounds() -> None:
    check, _ = rb.random_motion_bounds(CONFIG, 600.0)
    assert check.ok, check.line()
