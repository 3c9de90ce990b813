"""The T-S fuzzy model-reference adaptive law (``fuzzy_mrac``): feedforward, feedback, adapting."""

import math
from dataclasses import replace
from pathlib import Path

import pytest

from controller.config.load import derive, load
from controller.law.channels import make_channels
from controller.law.filters import N_ADAPTIVE
from controller.law.fuzzy_mrac import FuzzyMracChannels, bias_memberships, direction_mixing
from controller.law.fuzzy_mrac.params import (
    ADAPTIVE_NAMES,
    AdaptationSeed,
    FuzzyMracGains,
    kff_bounds,
)
from controller.law.refmodel import RefModel

from simrig import law_allocations

CONFIG = Path(__file__).parents[2] / "config" / "sim.yaml"
T = 1e-3


ON_ITS_OWN = {
    "adaptation_near_ratio": 1.0,
    **{f"{family}_differential_ratio": 1.0 for family in ("feedforward", "bias", "friction")},
    **{f"{family}_direction_ratio": 1.0 for family in ("feedforward", "friction")},
}
"""Every parameter at its full rate, each leg and each direction on its own."""


def channels(seeds=None, **gains) -> FuzzyMracChannels:
    """Six channels of the defaults with ``gains`` changed; the formulas below are checked on
    the raw e (no error filter) and with every parameter adapting on its own at the full rate
    (:data:`ON_ITS_OWN`) unless a test says otherwise."""
    g = replace(FuzzyMracGains(), **{"error_filter_hz": 0.0, **ON_ITS_OWN, **gains})
    return FuzzyMracChannels(
        [g] * 6, 15.0, 1.0, T, [10.0] * 6, half_stroke_m=0.13, speed_max_m_s=(0.1, 0.19),
        seeds=seeds,
    )  # fmt: skip


def test_make_channels_picks_the_adaptive_law_by_default() -> None:
    assert isinstance(make_channels(load(CONFIG)), FuzzyMracChannels)


def test_engaging_at_rest_gives_no_command() -> None:
    law = channels()
    y = [0.1, -0.12, 0.03, 0.0, -0.05, 0.129]
    law.reset(y)
    law.freeze(False)
    u = [9.0] * 6
    for _ in range(50):
        law.update(y, y, u)
        assert u == pytest.approx([0.0] * 6, abs=1e-12)


def test_feedback_slope_at_zero_error_is_kp_whatever_the_far_rule() -> None:
    law = channels(kp_v_per_m=3000.0, kp_far_v_per_m=30000.0, far_error_m=1e-3,
                   kd_v_s_per_m=0.0, prefilter=False)  # fmt: skip
    law.reset([0.0] * 6)
    u = [0.0] * 6
    # r held at 0: y_m stays 0, e = −y; a 1 µm error sees the slope at zero
    law.update([0.0] * 6, [-1e-6] * 6, u)
    assert u[0] == pytest.approx(3000.0 * 1e-6, rel=1e-4)


def test_far_rule_takes_over_at_large_errors() -> None:
    law = channels(kp_v_per_m=1000.0, kp_far_v_per_m=4000.0, far_error_m=1e-4,
                   kd_v_s_per_m=0.0, prefilter=False)  # fmt: skip
    law.reset([0.0] * 6)
    u = [0.0] * 6
    law.update([0.0] * 6, [-1e-3] * 6, u)  # |e| = 10·e_far: λ = 100/101
    lam = 100.0 / 101.0
    assert u[0] == pytest.approx(((1 - lam) * 1000.0 + lam * 4000.0) * 1e-3)


def test_prefilter_makes_the_model_follow_a_slow_sine_without_the_models_lag() -> None:
    law, plain = channels(), RefModel(15.0, 1.0, T)
    law.reset([0.0] * 6)
    plain.reset([0.0] * 6)
    u, ym_plain = [0.0] * 6, [0.0] * 6
    worst_law = worst_plain = 0.0
    for k in range(4000):
        r = [0.05 * math.sin(2 * math.pi * 0.25 * k * T)] * 6
        law.update(r, law.ym_m, u)
        plain.sample_and_step(r, ym_plain)
        if k > 1000:
            worst_law = max(worst_law, abs(law.ym_m[0] - r[0]))
            worst_plain = max(worst_plain, abs(ym_plain[0] - r[0]))
    assert worst_plain > 5e-3  # Gm alone lags ~10 mm on this sine
    assert worst_law < 1e-4


def _model_error_on_a_2hz_sine(known: bool) -> float:
    """max |y_m − r| after the first second, 8 mm at 2 Hz (0.1 m/s, 1.26 m/s²: within the
    limits), r̃ built from filtered differences or from the exact ṙ, r̈."""
    law, u, w, worst = channels(), [0.0] * 6, 2 * math.pi * 2.0, 0.0
    law.reset([0.0] * 6)
    for k in range(2000):
        t = k * T
        r = [0.008 * math.sin(w * t)] * 6
        if known:
            law.known_reference(r, [0.008 * w * math.cos(w * t)] * 6,
                                [-0.008 * w * w * math.sin(w * t)] * 6)  # fmt: skip
        law.update(r, law.ym_m, u)
        if k > 1000:
            worst = max(worst, abs(law.ym_m[0] - r[0]))
    return worst


def test_with_the_references_exact_derivatives_the_model_follows_a_fast_sine_exactly() -> None:
    assert _model_error_on_a_2hz_sine(known=False) > 1e-3  # the filters' lag: 1.3 mm
    assert _model_error_on_a_2hz_sine(known=True) < 1e-4  # the ZOH's half tick: ṙ·T/2 = 50 µm


def test_a_known_reference_holds_for_one_update_only() -> None:
    law, u = channels(), [0.0] * 6
    law.reset([0.0] * 6)
    law.known_reference([0.001] * 6, [0.0] * 6, [0.0] * 6)
    law.update([0.0] * 6, [0.0] * 6, u)
    assert law.r_model_m == [0.001] * 6 and law.known == [0.0]
    law.update([0.0] * 6, [0.0] * 6, u)
    assert law.r_prev_m == [0.0] * 6  # the r passed to update again


def test_a_known_jump_is_a_step_for_the_model_not_a_speed() -> None:
    law, u = channels(), [0.0] * 6
    law.reset([0.0] * 6)
    law.known_reference([0.01] * 6, [5.0] * 6, [1e4] * 6)  # 10 mm in two ticks
    law.update([0.01] * 6, [0.0] * 6, u)
    assert law.r_model_m == [0.01] * 6 and law.rdot1_m_s == [0.0] * 6


def test_a_known_motion_that_starts_at_speed_reaches_it_at_the_acceleration_bound() -> None:
    law, u = channels(), [0.0] * 6  # a_max 2 m/s²: 2 mm/s a tick
    law.reset([0.0] * 6)
    for k in range(3):  # a sine from rest at its peak speed, 78.5 mm/s
        law.known_reference([0.0785 * (k + 1) * T] * 6, [0.0785] * 6, [0.0] * 6)
        law.update([0.0] * 6, [0.0] * 6, u)
    assert law.rdot1_m_s == pytest.approx([3 * 2.0 * T] * 6)
    assert law.rddot_m_s2 == [2.0] * 6


def _largest_command_step(law: FuzzyMracChannels, frame_ticks: int) -> float:
    """Largest tick-to-tick change of u following a 40 mm/s ramp sampled every ``frame_ticks``."""
    law.reset([0.0] * 6)
    u, last, worst = [0.0] * 6, 0.0, 0.0
    for k in range(1500):
        held = (k // frame_ticks) * frame_ticks * T
        r = [0.04 * held] * 6
        law.update(r, law.ym_m, u)
        if k > 200:
            worst = max(worst, abs(u[0] - last))
        last = u[0]
    return worst


def test_a_setpoint_staircase_slower_than_the_loop_is_not_differentiated_into_valve_steps() -> None:
    smooth = _largest_command_step(channels(), 1)
    staircase = _largest_command_step(channels(), 4)  # a host stream at 250 Hz
    unfiltered = _largest_command_step(
        channels(prefilter_speed_filter_hz=2500.0, prefilter_accel_filter_hz=2500.0), 4
    )
    assert staircase < 0.2
    assert unfiltered > 10 * staircase
    assert smooth < 0.01


def test_feedforward_uses_the_direction_gain_of_the_model_velocity() -> None:
    law = channels(kp_v_per_m=0.0, kp_far_v_per_m=0.0, kd_v_s_per_m=0.0, feedforward_lead_s=0.0,
                   prefilter=False, friction_extend_v=0.0,
                   friction_retract_v=0.0)  # fmt: skip
    law.reset([0.0] * 6)
    u = [0.0] * 6
    r = [0.01, -0.01, 0.0, 0.0, 0.0, 0.0]
    law.update(r, [0.0] * 6, u)  # model at rest on the first tick: w = 0
    law.update(r, [0.0] * 6, u)
    v = law.model.v_m_s
    assert v[0] > 0 > v[1]
    # u = k±·ẏ_m[k], the model velocity sampled this tick (before the model step)
    assert u[0] > 0.0 and u[1] < 0.0
    assert u[0] / u[1] == pytest.approx(-93.3 / 47.6, rel=1e-9)


def test_bias_integrates_a_constant_error_while_holding() -> None:
    law = channels(gamma_bias=1e4, sigma_per_s=0.0)
    law.reset([0.0] * 6)
    law.freeze(False)
    u = [0.0] * 6
    y = [-1e-4] * 6  # held 0.1 mm below the model at mid-stroke
    for _ in range(1000):
        law.update([0.0] * 6, y, u)
    # each b_i grows by γ·μ_i(y)·e·T each tick: over 1 s, 1e4 · 1e-4 · μ_i = μ_i volts
    mu = bias_memberships(-1e-4, 0.13)
    assert law.theta[0][2:5] == pytest.approx(list(mu), rel=1e-9)
    assert law.theta[0][3] > 0.99
    g = FuzzyMracGains()  # no motion: the friction gains learn nothing
    assert law.theta[0][5:] == [g.friction_extend_v, g.friction_retract_v]


def test_the_bias_learns_the_legs_mean_in_full_and_their_differences_at_the_ratio() -> None:
    """One leg 0.1 mm low, the others on the model: the mean (1/6 of it) adapts every leg at
    γ, the difference (5/6 on that leg, −1/6 on the others) at κ·γ."""
    law = channels(gamma_bias=1e4, bias_differential_ratio=0.1, sigma_per_s=0.0)
    law.reset([0.0] * 6)
    law.freeze(False)
    u = [0.0] * 6
    y = [-1e-4, 0.0, 0.0, 0.0, 0.0, 0.0]
    for _ in range(1000):
        law.update([0.0] * 6, y, u)
    mid = bias_memberships(-1e-4, 0.13)[1] * 1e4 * 1e-4  # γ·μ·e over 1 s: the full-rate volts
    assert law.theta[0][3] == pytest.approx(mid * (1 / 6 + 0.1 * 5 / 6), rel=1e-9)
    for leg in range(1, 6):
        assert law.theta[leg][3] == pytest.approx(mid * (1 / 6) * (1 - 0.1), rel=1e-9)


def test_adaptation_runs_at_the_near_ratio_for_small_errors_and_in_full_for_large() -> None:
    def rate(error_m: float) -> float:  # V/s per m of error, over 10 ticks of holding
        law = channels(gamma_bias=4e4, adaptation_near_ratio=0.025, sigma_per_s=0.0,
                       far_error_m=2e-4, kp_v_per_m=0.0, kp_far_v_per_m=0.0,
                       kd_v_s_per_m=0.0)  # fmt: skip
        law.reset([0.0] * 6)
        law.freeze(False)
        u = [0.0] * 6
        for _ in range(10):
            law.update([0.0] * 6, [-error_m] * 6, u)
        return law.theta[0][3] / (10 * T * error_m * bias_memberships(-error_m, 0.13)[1])

    assert rate(2e-6) == pytest.approx(1e3, rel=0.01)  # λ(1 % of e_far) ≈ 1e-4
    assert rate(2e-4) == pytest.approx(0.5 * (1e3 + 4e4), rel=0.01)  # λ(e_far) = ½
    assert rate(2e-3) == pytest.approx(1e3 + 100 / 101 * 3.9e4, rel=0.01)


def behind_the_model(law: FuzzyMracChannels, lags_m: list[float]) -> list[float]:
    """Leg outputs ``lags_m`` behind where the law's model will be after this tick's step
    (the law steps its model before it takes e = y_m − y), the model moving steadily."""
    return [law.ym_m[n] + law.model.v_m_s[n] * T - lags_m[n] for n in range(6)]


def ramp_lagging(lags_m: list[float], **gains: float) -> FuzzyMracChannels:
    """The law after 0.6 s of every leg's model extending at 20 mm/s, frozen, then
    10 ticks adapting with leg n ``lags_m[n]`` behind its model; no feedback."""
    law = channels(**{"gamma_ff": 1e5, "sigma_per_s": 0.0, "kp_v_per_m": 0.0,
                      "kp_far_v_per_m": 0.0, "kd_v_s_per_m": 0.0, "prefilter": False,
                      "feedforward_lead_s": 0.0, "far_error_m": 2e-4, **gains})  # fmt: skip
    law.reset([0.0] * 6)
    u = [0.0] * 6
    for k in range(610):  # 0.6 s: the model (ωn = 15 rad/s) is within 0.2 % of the ramp's speed
        law.freeze(k < 600)
        law.update([0.02 * k * T] * 6, behind_the_model(law, lags_m), u)
    return law


def feedforward_learnt(error_m: float, **gains: float) -> tuple[float, float]:
    """k⁺ and k⁻ of leg 1 less their seeds after :func:`ramp_lagging` with every leg
    ``error_m`` behind."""
    law = ramp_lagging([error_m] * 6, **gains)
    g = FuzzyMracGains()
    return law.theta[0][0] - g.kff_extend_v_s_per_m, law.theta[0][1] - g.kff_retract_v_s_per_m


def test_what_one_direction_learns_moves_the_other_along_the_seeds_ratio() -> None:
    alone = feedforward_learnt(1e-3)
    coupled = feedforward_learnt(1e-3, feedforward_direction_ratio=0.1)
    assert alone[1] == 0.0  # each direction on its own: retracting learns nothing extending
    seeds = FuzzyMracGains().kff_extend_v_s_per_m, FuzzyMracGains().kff_retract_v_s_per_m
    # M_d·(x, 0): along the seeds the full rate, across them κ = 0.1 of it
    norm2 = seeds[0] ** 2 + seeds[1] ** 2
    assert coupled[0] == pytest.approx(alone[0] * (0.1 + 0.9 * seeds[0] ** 2 / norm2), rel=1e-9)
    assert coupled[1] == pytest.approx(alone[0] * 0.9 * seeds[0] * seeds[1] / norm2, rel=1e-9)


def test_the_feedforward_gains_learn_only_from_the_error_beyond_the_dead_zone() -> None:
    zone = {"adaptation_dead_zone_m": 4e-5, "gamma_friction": 1e4}
    inside = ramp_lagging([3e-5] * 6, **zone)
    g = FuzzyMracGains()
    seeds = [g.kff_extend_v_s_per_m, g.kff_retract_v_s_per_m]
    assert inside.theta[0][:2] == seeds and inside.theta[0][5:] == [
        g.friction_extend_v,
        g.friction_retract_v,
    ]
    beyond = feedforward_learnt(1e-4, **zone)
    assert beyond[0] > 0.0
    assert beyond[0] == pytest.approx(feedforward_learnt(6e-5, gamma_friction=1e4)[0], rel=1e-9)


def _swung(intervals_ticks: list[int], **gains: float) -> list[float]:
    """The feedback scales after the law's command jumps between ±3 V (Kp alone on a held
    model) at these intervals, over and over for 3 s."""
    law = channels(kp_v_per_m=3000.0, kp_far_v_per_m=3000.0, kd_v_s_per_m=0.0, prefilter=False,
                   gamma_ff=0.0, gamma_bias=0.0, gamma_friction=0.0, **gains)  # fmt: skip
    law.reset([0.0] * 6)
    u = [0.0] * 6
    sign, k, until = 1.0, 0, intervals_ticks[0]
    for tick in range(3000):
        if tick == until:
            sign, k = -sign, k + 1
            until += intervals_ticks[k % len(intervals_ticks)]
        law.update([0.0] * 6, [sign * 1e-3] * 6, u)  # e = −y: u = ∓3 V
    return law.feedback_scale


def test_a_periodic_swing_backs_the_feedback_off() -> None:
    assert _swung([50]) == [pytest.approx(FuzzyMracGains().margin_min_ratio)] * 6


def test_with_a_period_ratio_swings_that_keep_no_period_do_not_back_the_feedback_off() -> None:
    # every gap within 0.15 s, but never one period
    assert _swung([30, 120], margin_period_ratio=0.4) == [1.0] * 6


def test_the_bias_learns_from_an_error_inside_the_dead_zone() -> None:
    law = channels(gamma_bias=1e4, sigma_per_s=0.0, adaptation_dead_zone_m=1e-4)
    law.reset([0.0] * 6)
    law.freeze(False)
    u = [0.0] * 6
    for _ in range(1000):
        law.update([0.0] * 6, [-5e-5] * 6, u)  # held 50 µm below the model: inside the zone
    assert law.theta[0][3] == pytest.approx(1e4 * 5e-5 * bias_memberships(-5e-5, 0.13)[1],
                                            rel=1e-9)  # fmt: skip


def test_the_friction_pair_is_coupled_along_its_own_seeds() -> None:
    law = ramp_lagging([1e-3] * 6, friction_direction_ratio=0.4, friction_extend_v=0.3,
                       friction_retract_v=0.6)  # fmt: skip
    extend, retract = law.theta[0][5] - 0.3, law.theta[0][6] - 0.6
    assert extend > 0.0  # extending, the leg lagging: k_c⁺ learns, and k_c⁻ along with it
    norm2 = 0.3**2 + 0.6**2
    assert retract / extend == pytest.approx(
        0.6 * 0.3 * 0.6 / norm2 / (0.4 + 0.6 * 0.3**2 / norm2), rel=1e-9
    )


def test_direction_mixing_keeps_the_seeds_ratio_at_the_full_rate_and_the_rest_at_kappa() -> None:
    m00, m01, m11 = direction_mixing(3.0, 4.0, 0.2)
    along, across = (0.6, 0.8), (-0.8, 0.6)
    for (x, y), eigen in ((along, 1.0), (across, 0.2)):
        assert m00 * x + m01 * y == pytest.approx(eigen * x, abs=1e-12)
        assert m01 * x + m11 * y == pytest.approx(eigen * y, abs=1e-12)
    assert direction_mixing(0.0, 0.0, 0.2) == (1.0, 0.0, 1.0)  # no seeds: no direction to keep


def test_the_feedforward_learns_the_legs_mean_in_full_and_their_differences_at_the_ratio() -> None:
    """Leg 1 alone lags its moving model (the others move on theirs): k⁺ of leg 1 adapts at
    (1/6 + κ·5/6) of the full rate, every other leg's at (1 − κ)/6 of it."""
    law = ramp_lagging([1e-3, 0.0, 0.0, 0.0, 0.0, 0.0], feedforward_differential_ratio=0.25)
    learnt = [t[0] - FuzzyMracGains().kff_extend_v_s_per_m for t in law.theta]
    assert learnt[0] > 0.0
    for leg in range(1, 6):
        assert learnt[leg] == pytest.approx(learnt[0] * (1 - 0.25) / 6 / (1 / 6 + 0.25 * 5 / 6),
                                            rel=1e-3)  # fmt: skip


def test_friction_feedforward_pushes_the_way_the_model_moves_and_is_zero_at_rest() -> None:
    law = channels(kp_v_per_m=0.0, kp_far_v_per_m=0.0, kd_v_s_per_m=0.0, feedforward_lead_s=0.0,
                   prefilter=False, kff_extend_v_s_per_m=1e-6, kff_retract_v_s_per_m=1e-6,
                   friction_extend_v=0.8, friction_retract_v=1.5, friction_speed_m_s=0.001,
                   friction_filter_hz=2500.0)  # fmt: skip  # c's low-pass off (a = 1 − 1.5e-7)
    law.reset([0.0] * 6)
    u = [0.0] * 6
    law.update([0.0] * 6, [0.0] * 6, u)
    assert u == [0.0] * 6
    r = [0.01, -0.01, 0.0, 0.0, 0.0, 0.0]
    for _ in range(20):
        law.update(r, [0.0] * 6, u)
    v = law.model.v_m_s[0]  # w this tick: the model's velocity before its step
    law.update(r, [0.0] * 6, u)
    assert v > 0.01  # well past w_c: c = w/(|w| + w_c) is close to ±1
    assert u[0] == pytest.approx(0.8 * v / (v + 0.001), rel=1e-3)
    assert u[1] == pytest.approx(-1.5 / 0.8 * u[0], rel=1e-6)  # the rod side's own gain
    assert u[2:] == [0.0] * 4


def test_friction_gain_learns_from_a_lag_in_motion_and_not_while_holding() -> None:
    law = channels(gamma_friction=1e4, sigma_per_s=0.0, friction_extend_v=0.2,
                   friction_retract_v=0.2)  # fmt: skip
    law.reset([0.0] * 6)
    law.freeze(False)
    u = [0.0] * 6
    for k in range(300):  # leg 1's model extends, leg 2's retracts; each leg 0.1 mm behind
        r = [0.02 * k * T, -0.02 * k * T, 0.0, 0.0, 0.0, 0.0]
        y = [law.ym_m[0] - 1e-4, law.ym_m[1] + 1e-4, 0.0, 0.0, 0.0, 0.0]
        law.update(r, y, u)
    learnt = 0.2 + 0.5 * 1e4 * 1e-4 * 0.25  # ≥ half of γ·e·T·ticks, |c| ≈ 1
    assert law.theta[0][5] > learnt and law.theta[0][6] == 0.2
    assert law.theta[1][6] > learnt and law.theta[1][5] == 0.2
    assert law.theta[2][5:] == [0.2, 0.2]


def test_friction_gain_learns_at_half_rate_where_the_model_moves_at_the_learn_speed() -> None:
    def learnt(learn_speed_m_s: float) -> float:
        """k_c⁺ learnt over ticks 200–300 of a 20 mm/s ramp with leg 1 0.1 mm behind."""
        law = channels(gamma_friction=1e4, sigma_per_s=0.0, friction_extend_v=0.2,
                       friction_retract_v=0.2,
                       friction_learn_speed_m_s=learn_speed_m_s)  # fmt: skip
        law.reset([0.0] * 6)
        law.freeze(False)
        u, start = [0.0] * 6, 0.0
        for k in range(300):
            if k == 200:
                start = law.theta[0][5]
            r = [0.02 * k * T, 0.0, 0.0, 0.0, 0.0, 0.0]
            law.update(r, [law.ym_m[0] - 1e-4, 0.0, 0.0, 0.0, 0.0, 0.0], u)
        assert law.w_m_s[0] == pytest.approx(0.02, rel=0.02)  # the model moves at the ramp's speed
        return law.theta[0][5] - start

    assert learnt(0.02) == pytest.approx(0.5 * learnt(0.0), rel=0.03)
    assert learnt(0.002) == pytest.approx(learnt(0.0) / 101.0, rel=0.05)


def test_the_bias_waits_bias_hold_s_after_the_model_stops_before_it_learns() -> None:
    def bias_after_stop(hold_s: float) -> float:
        law = channels(gamma_bias=1e4, sigma_per_s=0.0, bias_hold_s=hold_s, bias_speed_m_s=1e-3)
        law.reset([0.0] * 6)
        law.freeze(False)
        u = [0.0] * 6
        for _ in range(600):  # a 10 mm step: the model moves, then comes to rest
            law.update([0.01] * 6, [law.ym_m[0]] * 6, u)
        before = law.theta[0][3]
        for _ in range(100):  # at rest, the leg 0.1 mm short
            law.update([0.01] * 6, [law.ym_m[0] - 1e-4] * 6, u)
        return law.theta[0][3] - before

    assert bias_after_stop(0.0) > 0.08  # γ·e·T·100 = 0.1 V with nothing remembered
    assert bias_after_stop(0.3) < 0.5 * bias_after_stop(0.0)


def test_nothing_adapts_while_frozen() -> None:
    law = channels()
    law.reset([0.0] * 6)
    law.freeze(True)
    u = [0.0] * 6
    before = [list(t) for t in law.theta]
    for k in range(500):
        law.update([0.01 * math.sin(k * 1e-2)] * 6, [-1e-4] * 6, u)
    assert law.theta == before


def test_nothing_adapts_on_a_tick_whose_command_saturates() -> None:
    law = channels(kp_v_per_m=1e6, kp_far_v_per_m=1e6)
    law.reset([0.0] * 6)
    law.freeze(False)
    u = [0.0] * 6
    before = [list(t) for t in law.theta]
    law.update([0.0] * 6, [-0.01] * 6, u)
    assert u == [10.0] * 6
    assert law.theta == before


def test_projection_keeps_every_parameter_inside_its_bounds() -> None:
    g = replace(FuzzyMracGains(), gamma_ff=1e12, gamma_bias=1e9, gamma_friction=1e9)
    law = channels(gamma_ff=1e12, gamma_bias=1e9, gamma_friction=1e9, kp_v_per_m=0.0,
                   kp_far_v_per_m=0.0, kd_v_s_per_m=0.0)  # fmt: skip
    law.reset([0.0] * 6)
    law.freeze(False)
    u = [0.0] * 6
    (elo, ehi), (rlo, rhi) = kff_bounds(g)
    for k in range(3000):
        r = [0.05 * math.sin(2 * math.pi * 0.5 * k * T)] * 6
        law.update(r, [0.0 if k % 2 else 0.001] * 6, u)
        for t in law.theta:
            assert elo <= t[0] <= ehi and rlo <= t[1] <= rhi
            assert all(abs(b) <= g.bias_limit_v for b in t[2:5])
            assert all(0.0 <= k <= g.friction_limit_v for k in t[5:])


def test_reset_on_engage_returns_to_the_seeds() -> None:
    seeds = [AdaptationSeed(100.0, 50.0, (0.1, 0.2, 0.3), (0.4, 0.5))] * 6
    law = channels(seeds=seeds)
    law.reset([0.0] * 6)
    law.freeze(False)
    u = [0.0] * 6
    for _ in range(200):
        law.update([0.0] * 6, [-1e-4] * 6, u)
    assert law.theta[0] != [100.0, 50.0, 0.1, 0.2, 0.3, 0.4, 0.5]
    law.reset([0.0] * 6)
    assert law.theta[0] == [100.0, 50.0, 0.1, 0.2, 0.3, 0.4, 0.5]
    assert law.seeds()[0] == seeds[0]


def test_adaptation_into_writes_seven_parameters_per_leg_in_order() -> None:
    law = channels(seeds=[AdaptationSeed(90.0 + n, 45.0 + n, (n, -n, 2 * n)) for n in range(6)])
    law.reset([0.0] * 6)
    out = [0.0] * (3 + N_ADAPTIVE)
    law.adaptation_into(out, 3)
    assert len(ADAPTIVE_NAMES) == 7 and N_ADAPTIVE == 42
    g = FuzzyMracGains()  # a seed without friction_v: the rig file's
    assert out[3 + 7 * 2 : 3 + 7 * 3] == [92.0, 47.0, 2.0, -2.0, 4.0, g.friction_extend_v,
                                          g.friction_retract_v]  # fmt: skip


@pytest.mark.parametrize("law_name", ["paper", "pid"])
def test_laws_without_adaptation_publish_zeros(law_name: str) -> None:
    config = load(CONFIG)
    law = make_channels(derive(config, {"controller": {"law": law_name}}))
    out = [7.0] * N_ADAPTIVE
    law.freeze(False)
    law.adaptation_into(out, 0)
    assert out == [0.0] * N_ADAPTIVE


def test_bias_memberships_are_a_partition_of_unity_over_the_stroke() -> None:
    for y in (-0.2, -0.13, -0.05, 0.0, 0.04, 0.13, 0.3):
        mu = bias_memberships(y, 0.13)
        assert sum(mu) == pytest.approx(1.0) and min(mu) >= 0.0
    assert bias_memberships(0.0, 0.13) == (0.0, 1.0, 0.0)


def test_update_allocates_nothing_while_adapting() -> None:
    law = make_channels(load(CONFIG))
    law.reset([0.0] * 6)
    law.freeze(False)
    retained, transient_p99 = law_allocations(law)
    assert retained < 2400
    assert transient_p99 <= 48
