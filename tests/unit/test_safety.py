"""The safety supervisor: each check latches its fault, ACK needs the cause gone, clamps."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from controller.config.load import load
from controller.ipc.protocol import FaultCode
from controller.loop.safety import Supervisor
from controller.rig.calibration import ValveCalibrator
from hal.base import Status

CONFIG = load(Path(__file__).resolve().parents[2] / "config" / "sim.yaml")
MID_V = [5.0] * 6  # mid-stroke on the default calibration
AT_REST = [0.0] * 6


@pytest.fixture(params=[True, False], ids=["checks.c", "python"])
def sup(request) -> Supervisor:
    """Each behaviour on both forms of the cyclic checks: checks.c (where gcc builds it) and
    the Python methods, the reference and the fallback."""
    s = Supervisor(CONFIG, compiled=request.param)
    assert not s.check_inputs(Status.OK, MID_V, AT_REST)
    return s


def _with(values: list[float], channel: int, value: float) -> list[float]:
    out = list(values)
    out[channel - 1] = value
    return out


def test_healthy_inputs_latch_nothing(sup):
    assert not sup.check_inputs(Status.OK, MID_V, AT_REST)
    assert sup.fault == FaultCode.NONE and not sup.faulted


def test_a_broken_sensor_wire_latches_sensor_range_with_channel_and_volts(sup):
    assert sup.check_inputs(Status.OK, _with(MID_V, 4, 0.0), AT_REST)
    assert (sup.fault, sup.channel, sup.value) == (FaultCode.SENSOR_RANGE, 4, 0.0)


def test_a_sensor_above_its_valid_range_latches_sensor_range(sup):
    assert sup.check_inputs(Status.OK, _with(MID_V, 2, 9.99), AT_REST)
    assert sup.fault == FaultCode.SENSOR_RANGE and sup.channel == 2


def test_a_nan_reading_latches_sensor_range(sup):
    assert sup.check_inputs(Status.OK, _with(MID_V, 1, math.nan), AT_REST)
    assert sup.fault == FaultCode.SENSOR_RANGE


def test_a_jump_larger_than_max_jump_latches_sensor_jump(sup):
    jump = CONFIG.safety.max_jump_m * 1.5
    assert sup.check_inputs(Status.OK, MID_V, _with(AT_REST, 5, jump))
    assert (sup.fault, sup.channel) == (FaultCode.SENSOR_JUMP, 5)
    assert sup.value == pytest.approx(jump)


def test_a_change_below_max_jump_is_plausible(sup):
    assert not sup.check_inputs(Status.OK, MID_V, _with(AT_REST, 5, 0.9 * CONFIG.safety.max_jump_m))


def test_after_a_stall_the_jump_allowed_grows_with_the_periods_since_the_last_read(sup):
    """The legs move on while the loop stalls: 2.5 max jumps after three periods is motion, in
    that read and the next; one period later only one max jump again."""
    jump = CONFIG.safety.max_jump_m
    sup.periods_since_read = 3
    assert not sup.check_inputs(Status.OK, MID_V, _with(AT_REST, 5, 2.5 * jump))
    sup.periods_since_read = 1  # a reading a period old (CAN) shows the stall a tick late
    assert not sup.check_inputs(Status.OK, MID_V, _with(AT_REST, 5, 5.0 * jump))
    assert sup.check_inputs(Status.OK, MID_V, _with(AT_REST, 5, 6.5 * jump))
    assert sup.fault == FaultCode.SENSOR_JUMP


def _held_for(sup: Supervisor, channel: int, reads: int) -> None:
    """``reads`` reads that repeat ``channel``'s last value (a lost frame's channel)."""
    for k in range(1, reads + 1):
        assert not sup.check_inputs(Status.OK, MID_V, AT_REST, _with([0] * 6, channel, k))


def test_a_channel_held_for_lost_frames_may_move_a_max_jump_for_each_period_since_its_sample(sup):
    jump = CONFIG.safety.max_jump_m
    _held_for(sup, 5, 9)
    assert not sup.check_inputs(Status.OK, MID_V, _with(AT_REST, 5, 9.5 * jump))


def test_a_held_channel_s_new_sample_beyond_that_motion_latches_sensor_jump(sup):
    jump = CONFIG.safety.max_jump_m
    _held_for(sup, 5, 9)
    assert sup.check_inputs(Status.OK, MID_V, _with(AT_REST, 5, 10.5 * jump))
    assert (sup.fault, sup.channel) == (FaultCode.SENSOR_JUMP, 5)


def test_the_read_after_a_held_channel_s_new_sample_allows_one_max_jump_again(sup):
    jump = CONFIG.safety.max_jump_m
    _held_for(sup, 5, 9)
    assert not sup.check_inputs(Status.OK, MID_V, _with(AT_REST, 5, 9.5 * jump))
    assert sup.check_inputs(Status.OK, MID_V, _with(AT_REST, 5, 11.0 * jump))
    assert sup.fault == FaultCode.SENSOR_JUMP


def test_a_channel_sampled_at_every_read_keeps_one_max_jump_while_another_is_held(sup):
    jump = CONFIG.safety.max_jump_m
    _held_for(sup, 5, 9)
    assert sup.check_inputs(Status.OK, MID_V, _with(AT_REST, 2, 1.5 * jump))
    assert (sup.fault, sup.channel) == (FaultCode.SENSOR_JUMP, 2)


HARD = CONFIG.stroke.hard_limit_m
ON_STOP = [-HARD - 2e-5] * 6  # legs resting on their bottom stops read a hair beyond them


def _walk(sup: Supervisor, y: list[float], start: list[float] = AT_REST) -> bool:
    """The legs from ``start`` to ``y`` in 100 steps (under max_jump_m); True if any latched."""
    steps, tripped = 100, False
    for k in range(1, steps + 1):
        at = [a + (b - a) * k / steps for a, b in zip(start, y, strict=True)]
        tripped = sup.check_inputs(Status.OK, MID_V, at) or tripped
    return tripped


def test_a_leg_beyond_the_hard_limit_while_the_law_drives_latches_hard_limit(sup):
    sup.drive(True, AT_REST)
    assert _walk(sup, _with(AT_REST, 6, -HARD - 1e-4))
    assert (sup.fault, sup.channel) == (FaultCode.HARD_LIMIT, 6)


def test_legs_beyond_the_hard_limit_with_the_valves_null_latch_nothing(sup):
    _walk(sup, ON_STOP)
    assert not sup.faulted and not sup.legs_inside


def test_a_leg_beyond_the_hard_limit_when_the_law_starts_driving_is_exempt_until_inside(sup):
    release = 0.5 * (HARD + CONFIG.stroke.soft_limit_m)
    _walk(sup, ON_STOP)
    sup.drive(True, ON_STOP)
    for y in (-HARD - 1e-3, -HARD + 1e-4, -HARD - 1e-4, -HARD + 1.5e-3, -HARD - 1e-4):
        assert not sup.check_inputs(Status.OK, MID_V, [y] * 6), y  # off the stop and back
    assert not _walk(sup, [-release] * 6, [-HARD - 1e-4] * 6)  # inside: armed
    assert _walk(sup, _with([-release] * 6, 2, -HARD - 1e-4), [-release] * 6)
    assert (sup.fault, sup.channel) == (FaultCode.HARD_LIMIT, 2)


def test_a_leg_inside_midway_to_the_hard_limit_when_the_law_starts_driving_is_not_exempt(sup):
    legs = _with([-0.134] * 6, 1, ON_STOP[0])  # only leg 1 is beyond midway
    _walk(sup, legs)
    sup.drive(True, legs)
    assert _walk(sup, [ON_STOP[0]] * 6, legs)
    assert (sup.fault, sup.channel) == (FaultCode.HARD_LIMIT, 2)


def test_the_exemption_is_set_anew_each_time_the_law_starts_driving(sup):
    _walk(sup, ON_STOP)
    sup.drive(True, ON_STOP)
    sup.drive(False, ON_STOP)  # READY again, still on the stops ...
    sup.drive(True, AT_REST)  # ... and the law starts from mid-stroke: nothing is exempt
    assert sup.check_inputs(Status.OK, MID_V, [-HARD - 1e-4] * 6)
    assert sup.fault == FaultCode.HARD_LIMIT


def test_a_leg_the_law_starts_on_its_stop_may_track_from_beyond_the_soft_limit(sup):
    """The reference stops at the soft limit, 10 mm from the stop, the tracking allowance."""
    soft, limit = CONFIG.stroke.soft_limit_m, CONFIG.safety.tracking_error_max_m
    _walk(sup, ON_STOP)
    sup.drive(True, ON_STOP)
    sup.check_inputs(Status.OK, MID_V, ON_STOP)
    assert not sup.check_tracking([-soft] * 6, ON_STOP)  # |r - y| = 10.02 mm
    assert sup.check_tracking(_with([-soft] * 6, 5, -soft + limit + 1e-4), ON_STOP)
    assert (sup.fault, sup.channel) == (FaultCode.TRACKING_ERROR, 5)  # it did not come off


def test_once_inside_a_leg_tracks_within_the_plain_allowance(sup):
    soft, limit = CONFIG.stroke.soft_limit_m, CONFIG.safety.tracking_error_max_m
    _walk(sup, ON_STOP)
    sup.drive(True, ON_STOP)
    release = [-0.5 * (HARD + soft)] * 6  # 5 mm beyond the soft limit
    _walk(sup, release, ON_STOP)  # armed
    assert sup.check_tracking(_with(release, 2, release[0] + limit + 1e-4), release)
    assert (sup.fault, sup.channel) == (FaultCode.TRACKING_ERROR, 2)


def test_a_leg_the_law_starts_on_its_stop_is_lifted_off_by_an_edge_moving_at_the_ramp_speed(sup):
    """The clamp's zone is about an edge that starts at the leg and moves in at
    ``motion.ramp_speed_m_s``: no push at first (it was the full 10 V at the stop), then
    K·(edge travel), never outward; once the edge is at the soft limit, the plain zone."""
    k, step = sup.zone_gain_v_per_m[0], CONFIG.motion.ramp_speed_m_s * CONFIG.loop.period_s
    _walk(sup, ON_STOP)
    sup.drive(True, ON_STOP)
    u = [-1.0] * 6  # the law asks outward: the zone refuses it
    sup.clamp_command(ON_STOP, u)
    assert u == [0.0] * 6
    for _ in range(100):
        sup.drive(True, ON_STOP)  # the leg has not moved yet
    u = [0.0] * 6
    sup.clamp_command(ON_STOP, u)
    assert u[0] == pytest.approx(k * 100 * step)  # 2 V after 0.1 s at 20 mm/s
    for _ in range(1000):
        sup.drive(True, ON_STOP)
    u = [0.0] * 6
    sup.clamp_command(ON_STOP, u)
    assert u == [CONFIG.valves.limit_v[0]] * 6  # the plain zone: full inward at the stop


@pytest.mark.parametrize("legs", ["mid-stroke", "on the stops"])
@pytest.mark.parametrize("driving", [False, True], ids=["valves null", "law drives"])
def test_a_broken_sensor_wire_latches_sensor_range_in_every_state(sup, legs, driving):
    y = AT_REST if legs == "mid-stroke" else ON_STOP
    _walk(sup, y)
    sup.drive(driving, y)
    assert sup.check_inputs(Status.OK, _with(MID_V, 3, 0.0), y)
    assert (sup.fault, sup.channel, sup.value) == (FaultCode.SENSOR_RANGE, 3, 0.0)
    assert not sup.acknowledge()


def test_a_failed_read_latches_hal_read(sup):
    assert sup.check_inputs(Status.READ_FAILED, MID_V, AT_REST)
    assert sup.fault == FaultCode.HAL_READ


def test_a_sensor_fault_read_latches_the_range_fault_of_the_leg_at_the_rail(sup):
    # the DAQ card's open wire: its reading at the range's low end, the read SENSOR_FAULT
    assert sup.check_inputs(Status.SENSOR_FAULT, _with(MID_V, 4, 0.0), AT_REST)
    assert (sup.fault, sup.channel, sup.value) == (FaultCode.SENSOR_RANGE, 4, 0.0)
    assert not sup.acknowledge()  # the cause holds while the wire is open


def test_a_sensor_fault_read_with_every_reading_in_range_still_latches_hal_read(sup):
    assert sup.check_inputs(Status.SENSOR_FAULT, MID_V, AT_REST)
    assert (sup.fault, sup.value) == (FaultCode.HAL_READ, float(Status.SENSOR_FAULT))
    assert not sup.acknowledge()
    sup.check_inputs(Status.OK, MID_V, AT_REST)
    assert sup.acknowledge()


def test_a_failed_write_latches_hal_write(sup):
    assert sup.check_write(Status.WRITE_FAILED)
    assert sup.fault == FaultCode.HAL_WRITE


def test_tracking_error_over_its_limit_latches(sup):
    err = CONFIG.safety.tracking_error_max_m * 1.01
    assert sup.check_tracking(_with(AT_REST, 3, err), AT_REST)
    assert (sup.fault, sup.channel) == (FaultCode.TRACKING_ERROR, 3)


def test_tracking_error_within_its_limit_is_fine(sup):
    assert not sup.check_tracking(
        _with(AT_REST, 3, 0.99 * CONFIG.safety.tracking_error_max_m), AT_REST
    )


def test_a_held_reading_is_not_judged_for_tracking_nor_as_many_ticks_after(sup):
    """Issue 29: a held reading (a late TPDO) is the leg of some ticks ago; the law needs as
    long again to recover once new samples come."""
    far = _with(AT_REST, 3, 2 * CONFIG.safety.tracking_error_max_m)
    for held in (1, 2, 3):
        assert not sup.check_tracking(far, AT_REST, [0, 0, held, 0, 0, 0])
    for _ in range(3):
        assert not sup.check_tracking(far, AT_REST)
    assert sup.check_tracking(far, AT_REST)
    assert (sup.fault, sup.channel) == (FaultCode.TRACKING_ERROR, 3)


def test_a_one_tick_hold_after_a_long_one_does_not_cut_the_long_one_s_grace(sup):
    """Issue 29, the starved peer in real time: after a 40 ms stall its TPDOs come back as a
    backlog, and one that misses a read by a tick (held 1) set the grace to 1 tick, so the leg
    was judged on readings still tens of ms old (TRACKING_ERROR 7 ticks after the stall)."""
    far = _with(AT_REST, 3, 2 * CONFIG.safety.tracking_error_max_m)
    for held in range(1, 41):
        assert not sup.check_tracking(far, AT_REST, [0, 0, held, 0, 0, 0])
    for held in (0, 0, 1, 0):
        assert not sup.check_tracking(far, AT_REST, [0, 0, held, 0, 0, 0])
    for _ in range(37):  # 40 ticks of grace in all, less the three fresh ones above
        assert not sup.check_tracking(far, AT_REST)
    assert sup.check_tracking(far, AT_REST)
    assert (sup.fault, sup.channel) == (FaultCode.TRACKING_ERROR, 3)


def test_a_reference_beyond_the_hard_stroke_is_a_kinematics_fault(sup):
    assert sup.check_reference(_with(AT_REST, 2, 0.2))
    assert sup.fault == FaultCode.KINEMATICS


def test_a_non_finite_reference_is_a_kinematics_fault(sup):
    assert sup.check_reference(_with(AT_REST, 2, math.inf))
    assert sup.fault == FaultCode.KINEMATICS


def test_the_first_fault_stays_latched(sup):
    sup.trip(FaultCode.ESTOP)
    assert not sup.check_inputs(Status.OK, _with(MID_V, 1, 0.0), AT_REST)
    assert sup.fault == FaultCode.ESTOP


def test_ack_is_refused_while_the_wire_is_still_broken(sup):
    sup.check_inputs(Status.OK, _with(MID_V, 4, 0.0), AT_REST)
    sup.check_inputs(Status.OK, _with(MID_V, 4, 0.0), AT_REST)
    assert not sup.acknowledge()
    assert sup.fault == FaultCode.SENSOR_RANGE


def test_ack_clears_once_the_sensor_reads_again(sup):
    sup.check_inputs(Status.OK, _with(MID_V, 4, 0.0), AT_REST)
    sup.check_inputs(Status.OK, MID_V, AT_REST)
    assert sup.acknowledge()
    assert sup.fault == FaultCode.NONE and sup.channel == 0


def test_hard_limit_is_acknowledged_with_the_leg_still_beyond_it_once_the_valves_are_null(sup):
    """Its cause is judged with the valves null (Supervisor.drive): the sensors read."""
    sup.drive(True, AT_REST)
    assert _walk(sup, _with(AT_REST, 1, 0.1405))
    sup.drive(False, AT_REST)  # the latch nulls the valves
    sup.check_inputs(Status.OK, MID_V, _with(AT_REST, 1, 0.1405))
    assert sup.acknowledge() and not sup.faulted


def test_hard_limit_is_not_acknowledged_while_a_sensor_is_faulty(sup):
    sup.drive(True, AT_REST)
    assert _walk(sup, _with(AT_REST, 1, 0.1405))
    sup.drive(False, AT_REST)
    sup.check_inputs(Status.OK, _with(MID_V, 4, 0.0), AT_REST)
    assert not sup.acknowledge()


def test_ack_is_refused_while_overruns_continue(sup):
    sup.trip(FaultCode.OVERRUN)
    sup.overrunning = True
    assert not sup.acknowledge()
    sup.overrunning = False
    assert sup.acknowledge()


def test_an_operator_estop_is_cleared_by_ack(sup):
    sup.trip(FaultCode.ESTOP)
    assert sup.acknowledge()


def test_a_latched_fault_zeroes_every_command(sup):
    sup.trip(FaultCode.TRACKING_ERROR, 2, 0.02)
    u = [3.0, -2.0, 1.0, 10.0, -10.0, 0.5]
    sup.clamp_command(AT_REST, u)
    assert u == [0.0] * 6


def test_the_fault_text_names_code_channel_and_value(sup):
    sup.trip(FaultCode.SENSOR_RANGE, 4, 0.0)
    assert sup.describe().startswith("SENSOR_RANGE on channel 4: sensor voltage out of range")


def test_the_reference_is_limited_to_the_soft_stroke(sup):
    soft = CONFIG.stroke.soft_limit_m
    r = [0.2, -0.2, soft + 1e-6, 0.05, -soft, 0.0]
    sup.clamp_reference(r)
    assert r == [soft, -soft, soft, 0.05, -soft, 0.0]


def test_at_the_soft_limit_extension_is_stopped_and_retraction_allowed(sup):
    soft = CONFIG.stroke.soft_limit_m
    y = [soft, soft, -soft, -soft, 0.0, 0.0]
    u = [5.0, -5.0, -5.0, 5.0, 10.0, -10.0]
    sup.clamp_command(y, u)
    assert u == [0.0, -5.0, 0.0, 5.0, 10.0, -10.0]


def test_beyond_the_soft_limit_the_command_drives_back(sup):
    u = [0.0] * 6
    sup.clamp_command([0.135, -0.135, 0.0, 0.0, 0.0, 0.0], u)
    assert u[0] < 0.0 and u[1] > 0.0


def test_approaching_the_soft_limit_the_allowed_extension_shrinks(sup):
    soft = CONFIG.stroke.soft_limit_m
    u = [10.0] * 6
    sup.clamp_command([soft - 0.008, soft - 0.004, soft - 0.002, 0.0, -soft, 0.0], u)
    assert 10.0 > u[0] > u[1] > u[2] > 0.0
    assert u[3:] == [10.0, 10.0, 10.0]


def test_a_nan_command_passes_the_zone_clamp_to_the_valve_guard_which_nulls_it(sup):
    u, volts, null = [math.nan] + [0.0] * 5, [1.0] * 6, [1.0] * 6
    sup.clamp_command(AT_REST, u)
    valves = ValveCalibrator(CONFIG)
    valves.to_volts_into(u, volts)
    valves.null_into(null)
    assert volts[0] == null[0]


@given(
    y=st.floats(-0.15, 0.15),
    u=st.floats(-1e3, 1e3, allow_nan=False),
)
def test_no_command_extends_past_the_soft_limit_or_exceeds_the_valve_limit(y, u):
    s = Supervisor(CONFIG)
    soft = CONFIG.stroke.soft_limit_m
    cmd = [u] * 6
    s.clamp_command([y] * 6, cmd)
    assert abs(cmd[0]) <= CONFIG.valves.limit_v[0]
    if y >= soft:
        assert cmd[0] <= 0.0
    if y <= -soft:
        assert cmd[0] >= 0.0


# ---- oscillation watch ------------------------------------------------------------------


def _feed(sup: Supervisor, wave, seconds: float, leg: int = 3) -> float | None:
    """Feed ``wave(t)`` (V) on ``leg`` (the others at 0) each tick; the latch time or None."""
    period = CONFIG.loop.period_s
    u = [0.0] * 6
    for k in range(round(seconds / period)):
        u[leg - 1] = wave(k * period)
        if sup.check_oscillation(u):
            return k * period
    return None


def test_a_sustained_valve_limit_cycle_latches_oscillation_on_its_leg(sup):
    # issue 28's measured case: 9.5 Hz, valve σ 8 V (±10 V, clipped)
    at = _feed(sup, lambda t: max(-10.0, min(10.0, 11.3 * math.sin(2 * math.pi * 9.5 * t))), 2.0)
    assert at is not None and at <= CONFIG.safety.oscillation_s + 0.2
    assert (sup.fault, sup.channel) == (FaultCode.OSCILLATION, 3)


def test_a_small_fast_oscillation_latches_by_its_sign_changes_at_amplitude(sup):
    # 3 V at 12 Hz: an RMS (2.1 V) under the power band, but a swing past ±2 V every half cycle
    assert _feed(sup, lambda t: 3.0 * math.sin(2 * math.pi * 12.0 * t), 2.0) is not None
    assert sup.fault == FaultCode.OSCILLATION


def test_noise_dither_at_rest_is_not_an_oscillation(sup):
    import random

    rng = random.Random(1)  # 0.5 V σ: five times the rig's holding ripple, ~500 sign changes/s
    assert _feed(sup, lambda t: 0.1 + rng.gauss(0.0, 0.5), 60.0) is None


def test_a_step_transient_is_not_an_oscillation(sup):
    # a saturated push and a decaying 9 Hz ring after it, as a 10 mm step gives
    def wave(t: float) -> float:
        if t < 0.08:
            return 10.0
        return 6.0 * math.exp(-(t - 0.08) / 0.08) * math.cos(2 * math.pi * 9.0 * (t - 0.08))

    assert _feed(sup, wave, 3.0) is None


def test_a_fast_commanded_motion_is_not_an_oscillation(sup):
    # leg 1 10 mm at 2 Hz needs more than the valve: ±10 V, clipped, at 2 Hz
    assert _feed(sup, lambda t: max(-10.0, min(10.0, 20 * math.sin(4 * math.pi * t))), 5.0) is None


def test_an_oscillation_is_acknowledged_once_latched(sup):
    _feed(sup, lambda t: 8.0 * math.sin(2 * math.pi * 9.5 * t), 2.0)
    assert sup.fault == FaultCode.OSCILLATION and sup.acknowledge()


def test_reset_forgets_the_oscillation_history(sup):
    assert _feed(sup, lambda t: 8.0 * math.sin(2 * math.pi * 9.5 * t), 0.4) is None
    sup.reset_oscillation()
    assert _feed(sup, lambda t: 8.0 * math.sin(2 * math.pi * 9.5 * t), 0.4) is None


def test_the_oscillation_watch_allocates_nothing_that_outlives_a_tick(sup):
    from simrig import allocations

    u = [0.0] * 6

    def prepare(k: int) -> None:
        u[2] = 8.0 * math.sin(k * 0.06)

    retained, transient = allocations(prepare, lambda: sup.check_oscillation(u), 500, 2000)
    assert retained < 1024 and transient < 512


def test_leg_force_from_the_chamber_pressures_over_its_limit_latches_leg_force(sup):
    a1, a2 = CONFIG.pressure.cap_area_m2, CONFIG.pressure.rod_area_m2
    pressures = [2.4e6] * 6 + [4.6e6] * 6
    assert not sup.check_leg_force(Status.OK, pressures)
    assert sup.leg_force_n[0] == pytest.approx(a1 * 2.4e6 - a2 * 4.6e6)
    pressures[4] = 7.0e6  # leg 5: 13.7 kN − 4.6 kN... then the rod side vents
    pressures[10] = 0.0
    assert sup.check_leg_force(Status.OK, pressures)
    assert (sup.fault, sup.channel) == (FaultCode.LEG_FORCE, 5)
    assert sup.value == pytest.approx(a1 * 7.0e6)
    assert not sup.acknowledge()  # still over
    pressures[4], pressures[10] = 2.4e6, 4.6e6
    sup.check_leg_force(Status.OK, pressures)
    assert sup.acknowledge()


def test_pressure_transducers_that_cannot_be_read_latch_hal_read(sup):
    assert sup.check_leg_force(Status.READ_FAILED, [0.0] * 12)
    assert sup.fault == FaultCode.HAL_READ


# ---- drift watch (valves null) ----------------------------------------------------------

DRIFT_TICKS = round(CONFIG.safety.drift_time_s / CONFIG.loop.period_s)


def _drift(sup: Supervisor, speeds, seconds: float, y: list[float] | None = None,
           watching: bool = True) -> list[tuple[int, int, int]]:  # fmt: skip
    """Legs moving at ``speeds(t)`` (m/s each) for ``seconds`` from ``y`` (mid-stroke), the
    watch fed each tick: its changes as (tick, leg, kind), ``y`` moved in place."""
    y, period, out = y if y is not None else [0.0] * 6, CONFIG.loop.period_s, []
    for k in range(round(seconds / period)):
        v = speeds(k * period)
        for n in range(6):
            y[n] += v[n] * period
        change = sup.check_drift(watching, y)
        if change:
            out.append((k, change >> 2, change & 3))
    return out


def _leg(leg: int, speed: float) -> list[float]:
    return [speed if n == leg - 1 else 0.0 for n in range(6)]


def test_a_leg_rising_with_the_valves_null_is_reported_with_where_it_is_and_its_speed(sup):
    changes = _drift(sup, lambda t: _leg(3, 0.003), 1.0)
    assert [(leg, kind) for _, leg, kind in changes] == [(3, 1)]
    tick = changes[0][0]
    assert DRIFT_TICKS <= tick < DRIFT_TICKS + 100  # over 2 mm/s (its filters) for drift_time_s
    at, speed, _ = sup.drift_at(3)
    assert speed == pytest.approx(0.003, rel=0.01)
    assert at == pytest.approx(0.003, abs=1e-4)  # after 1 s, its low-pass 0.06 mm behind
    assert not sup.faulted


def test_a_leg_rising_slower_than_the_drift_speed_is_not_reported(sup):
    assert _drift(sup, lambda t: _leg(3, 0.0015), 2.0) == []


def test_a_leg_sinking_towards_its_bottom_stop_under_the_sink_speed_is_not_reported(sup):
    """Faster than a rising leg may (2 mm/s), slower than drift_sink_speed_m_s (5 mm/s): a rig
    sinking through its cylinders' leakage onto its bottom stops (park is on that side)."""
    assert _drift(sup, lambda t: _leg(3, -0.004), 2.0) == []


def test_a_leg_sinking_faster_than_the_sink_speed_is_reported(sup):
    changes = _drift(sup, lambda t: _leg(5, -0.008), 1.0)
    assert [(leg, kind) for _, leg, kind in changes] == [(5, 1)]
    assert sup.drift_at(5)[1] == pytest.approx(-0.008, rel=0.01)


def test_a_sinking_leg_that_comes_to_rest_on_its_stop_is_not_reported(sup):
    y = [-HARD + 0.001] * 6  # 1 mm above the stops, sinking 0.8 mm/s, then on them
    speeds = lambda t: [-0.0008 if yn > -HARD else 0.0 for yn in y]  # noqa: E731
    assert _drift(sup, speeds, 3.0, y) == []


def test_an_estop_at_speed_as_the_legs_stop_is_not_reported(sup):
    """The legs decelerate from 150 mm/s over ~0.1 s once the valves are null (config/sim.yaml
    e-stopped in the 20° yaw: over 2 mm/s for 0.25 s of the 0.5 s drift_time_s)."""
    assert _drift(sup, lambda t: [0.15 * math.exp(-t / 0.04)] * 6, 1.0) == []


def test_a_reported_leg_that_stops_ends_its_report_with_its_travel(sup):
    changes = _drift(sup, lambda t: _leg(2, 0.004 if t < 1.0 else 0.0), 2.0)
    assert [(leg, kind) for _, leg, kind in changes] == [(2, 1), (2, 2)]
    at, _, travel = sup.drift_at(2)
    assert at == pytest.approx(0.004, abs=1e-4) and 0.001 < travel < 0.003


def test_a_reported_leg_ends_its_report_when_the_law_drives_it(sup):
    _drift(sup, lambda t: _leg(2, 0.004), 1.0)
    assert sup.drifting == 1
    assert sup.check_drift(False, [0.0] * 6) == 4 * 2 + 2
    assert sup.drifting == 0 and sup.check_drift(False, [0.0] * 6) == 0


def test_legs_the_law_drives_are_not_watched(sup):
    assert _drift(sup, lambda t: [0.05] * 6, 1.0, watching=False) == []


def test_a_leg_heading_for_a_stop_at_speed_latches_leg_drift_after_its_report(sup):
    changes = _drift(sup, lambda t: _leg(4, 0.03), 0.6)
    assert [(leg, kind) for _, leg, kind in changes] == [(4, 1), (4, 3)]
    assert (sup.fault, sup.channel) == (FaultCode.LEG_DRIFT, 4)
    assert sup.value == pytest.approx(0.03, rel=0.01)


def test_leg_drift_is_acknowledged_once_the_legs_are_at_rest(sup):
    y = [0.0] * 6
    _drift(sup, lambda t: _leg(4, -0.05), 0.6, y)
    assert sup.fault == FaultCode.LEG_DRIFT
    assert not sup.acknowledge()  # still running to its stop
    _drift(sup, lambda t: [0.0] * 6, 0.3, y)  # on its stop
    assert sup.acknowledge()


def test_the_drift_watch_allocates_nothing_that_outlives_a_tick(sup):
    from simrig import allocations

    y = [0.0] * 6

    def prepare(k: int) -> None:  # leg 2 reported, then ending, then again
        y[1] += (0.004 if (k // 700) % 2 == 0 else 0.0) * 1e-3

    retained, transient = allocations(prepare, lambda: sup.check_drift(True, y), 500, 2000)
    assert retained < 1024 and transient < 512
