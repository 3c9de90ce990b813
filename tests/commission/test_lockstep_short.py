"""The lockstep commissioning's short form on one perturbed rig: the sensor, null, gain and
bandwidth tests against issue 31's floors (``stewartd bench commission`` runs them on ten
rigs; the delay test does not meet its floor yet, docs/commissioning.md)."""

from __future__ import annotations

import numpy as np
import pytest

from controller.cli import main
from controller.commission.lockstep import LockstepSession
from controller.commission.procedure import commission
from controller.commission.report import judge
from controller.commission.truth import perturbed, truth
from controller.config.load import derive, load
from controller.ipc.protocol import LoopState
from tests.conftest import SIM_YAML as _DEFAULT

# Every test runs on the docking rig (config/sim.yaml), where the floors are judged.
SEED = 3  # leg 4's sensor is 2 % off in gain, leg 1's 0.5 mm in offset; nulls -0.29…+0.30 V


@pytest.fixture(scope="module")
def sensor_run():
    short = {"commission": {"confirm_positions_m": [-0.010, 0.010]}}  # half the moves
    config = perturbed(derive(load(_DEFAULT), short), SEED)  # the docking rig
    with LockstepSession(config) as session:
        result = commission(session, config, (0, 3), ("sensor", "bandwidth", "margin"),
                            quick=True)  # fmt: skip
        state = session.loop.state
        scale = list(session.channels.inner.feedback_scale)
    return config, result, state, scale


@pytest.fixture(scope="module")
def null_run():
    """The null test needs the platform at its true home, so every sensor calibrated first
    (``bench commission`` does that on six legs); here the docking rig with exact sensors,
    then the load test (the legs held at two more poses)."""
    config = perturbed(load(_DEFAULT), SEED, sensors=False)
    with LockstepSession(config) as session:
        result = commission(session, config, tuple(range(6)), ("null", "load"), quick=True)
    return config, result


def test_the_load_sensitivity_is_the_hold_commands_slope_against_the_legs_static_load(null_run):
    config, result = null_run
    for leg, t in zip(result.legs, truth(config), strict=True):
        est = leg.load_sensitivity
        assert 0.0 < est.sigma < 0.25 * abs(est.value), est
        assert abs(est.value - t.load_sensitivity_v_per_n) < 3.0 * est.sigma, (leg.leg, est, t)


DEADBAND_V = 0.1


@pytest.fixture(scope="module")
def gain_run():
    """The gain test on the docking rig's leg 4 (valve gain ×1.02, friction 92 N, null
    -0.16 V, and a deadband of :data:`DEADBAND_V`): its passes are relative to the null
    hold's command, so the null test runs first (exact sensors)."""
    band = {"hal": {"sim": {"valve_deadband_v": [0.0, 0.0, 0.0, DEADBAND_V, 0.0, 0.0]}}}
    config = derive(perturbed(load(_DEFAULT), SEED, sensors=False), band)
    with LockstepSession(config) as session:
        result = commission(session, config, (3,), ("null", "gain", "delay"), quick=True)
    return config, result


def test_the_velocity_gain_meets_its_floor_each_way_from_two_passes_through_home(gain_run):
    config, result = gain_run
    rows = [r for r in judge(result, truth(config)) if r.name.startswith("gain")]
    assert [r.name for r in rows] == ["gain_extend", "gain_retract"]
    assert all(abs(r.error) <= r.floor / 3 for r in rows), rows  # 0.3 % on the rigs measured
    leg = result.legs[0]
    assert all(line.samples == 2 and 0.003 <= min(abs(line.v_m_s)) < 0.007 < max(abs(line.v_m_s))
               for line in (leg.extend, leg.retract))  # fmt: skip


def test_the_breakaway_each_way_is_read_from_slow_ramps_off_rest_against_the_truth(gain_run):
    config, result = gain_run
    t = truth(config)[3]
    assert t.breakaway_v == 0.0  # the simulated seal friction has no static part
    for est in result.legs[0].breakaway_v:  # the lag of the leg behind its ramp: a few mV
        assert 0.0 < est.sigma < 0.01 and abs(est.value - t.breakaway_v) < 0.015, est


def test_the_valves_deadband_and_null_are_read_from_slow_ramps_through_null(gain_run):
    config, result = gain_run
    t = truth(config)[3]
    rows = {r.name: r for r in judge(result, truth(config))}
    assert t.deadband_v == DEADBAND_V
    assert abs(rows["deadband_v"].error) < 0.005 and rows["deadband_v"].sigma < 0.005
    assert abs(rows["valve_null_v"].error) < 0.005  # the band's centre: the spool's
    # the loaded leg holds at the band's edge: the null the patch proposes, judged there
    assert abs(rows["null_v"].error) < 0.005 and t.null_v - t.valve_null_v > DEADBAND_V


def test_the_io_delay_is_within_a_fifth_of_a_tick_from_the_chamber_force(gain_run):
    config, result = gain_run
    (row,) = [r for r in judge(result, truth(config)) if r.name == "delay_ticks"]
    assert row.truth == 1 and abs(row.error) < 0.2 and row.sigma < 0.2, row


def test_the_perturbed_rig_has_the_sensor_errors_the_test_is_for(sensor_run):
    config, *_ = sensor_run
    t = truth(config)
    assert t[3].sensor_gain_m_per_v == pytest.approx(0.030 * 0.98)
    assert t[0].sensor_offset_m == pytest.approx(-0.1505)


def test_sensor_gain_and_offset_meet_their_floors_from_two_confirmed_strokes(sensor_run):
    config, result, *_ = sensor_run
    rows = [r for r in judge(result, truth(config)) if r.name.startswith("sensor")]
    assert [r.name for r in rows] == ["sensor_gain", "sensor_offset_m"] * 2
    assert all(r.met for r in rows), rows
    file_error = abs(0.030 / truth(config)[3].sensor_gain_m_per_v - 1.0)
    assert file_error > 10 * max(abs(r.error) for r in rows if r.name == "sensor_gain")


def test_the_closed_loop_bandwidth_meets_its_floor_against_the_true_stroke(sensor_run):
    config, result, *_ = sensor_run
    rows = [r for r in judge(result, truth(config)) if r.name == "bandwidth"]
    assert len(rows) == 2 and all(20.0 < r.truth < 60.0 for r in rows), rows
    assert all(r.met for r in rows), rows


def test_the_valve_nulls_meet_their_floor_where_the_rig_file_is_far_off(null_run):
    config, result = null_run
    rows = judge(result, truth(config))
    assert [r.name for r in rows] == ["null_v"] * 6
    assert sum(abs(r.truth) > 0.1 for r in rows) >= 3  # the file's 0 V misses by > 5 floors
    assert all(r.met for r in rows), rows


def test_the_loop_stays_engaged_and_unfaulted_through_the_tests(sensor_run):
    assert sensor_run[2] == LoopState.ENGAGED


def test_the_phase_margin_is_read_at_the_open_loops_crossover_with_its_uncertainty(sensor_run):
    _, result, *_ = sensor_run
    for leg in result.legs:
        pm, fc = leg.phase_margin_deg, leg.crossover_hz
        assert 40.0 < pm.value < 120.0 and 0.0 < pm.sigma < 12.0, pm
        assert 2.0 < fc.value < 40.0, fc
        f, loop = leg.loop_gain
        k = np.searchsorted(f, fc.value)
        assert abs(loop[k - 1]) >= 1.0 > abs(loop[k])


def test_the_bandwidth_multisine_does_not_trip_the_laws_margin_watch(sensor_run):
    # at 0.3 mm/sqrt(f) the watch took it for a limit cycle and cut the feedback for good
    assert sensor_run[3] == [1.0] * 6


def test_a_leg_number_out_of_range_is_a_usage_error(capsys):
    assert main(["commission", "--lockstep", "--legs", "7"]) == 2
    assert "--legs '7': expected leg numbers 1-6" in capsys.readouterr().err


def test_without_lockstep_it_points_to_stewartctl_commission_on_a_running_daemon(capsys):
    assert main(["commission"]) == 2
    assert "stewartctl commission start" in capsys.readouterr().err
