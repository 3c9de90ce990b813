"""SimBackend: lifecycle, sensor and valve signal chain, pacing, determinism."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controller.config.backend import make_backend, open_backend
from controller.config.load import load
from controller.config.records import ValveCalibration
from hal.base import HalInitializationError, Status
from hal.sim import SimBackend, SimParams

from simrig import read_volts as read
from simrig import sim_backend

CONFIG = load("config/paper.yaml")  # the ideal channel: exact expectations


def backend(config=CONFIG, **params) -> SimBackend:
    return sim_backend(config, **params)


def test_sim_is_the_default_backend_of_the_default_rig():
    sim = open_backend(CONFIG)
    assert isinstance(sim, SimBackend)
    sim.close()


def test_reading_follows_the_sensor_calibration():
    sim = backend(initial_stroke_m=(0.07, -0.14, 0.0, 0.14, 0.028, -0.028))
    expected = (np.array(sim.stroke_m) + 0.140) / 0.028
    assert np.allclose(read(sim), expected, atol=10.0 / 65535)


def test_readings_are_16_bit_codes_over_full_scale():
    sim = backend(initial_stroke_m=(0.0123,) * 6)
    codes = read(sim) / (10.0 / 65535)
    assert np.allclose(codes, np.round(codes), atol=1e-6)


def test_reading_clips_to_full_scale():
    sensors = replace(CONFIG.sensors, offset_m=(-0.20,) * 6)
    sim = backend(replace(CONFIG, sensors=sensors), initial_stroke_m=(0.14,) * 6)
    assert np.all(read(sim) == 10.0)


def test_noise_is_seeded_and_reproducible():
    a = backend(sensor_noise_v=(0.01,) * 6, seed=7)
    b = backend(sensor_noise_v=(0.01,) * 6, seed=7)
    c = backend(sensor_noise_v=(0.01,) * 6, seed=8)
    ra, rb, rc = read(a), read(b), read(c)
    assert np.array_equal(ra, rb) and not np.array_equal(ra, rc)


def test_noise_has_the_configured_standard_deviation():
    sim = backend(sensor_noise_v=(0.01,) * 6)
    samples = np.array([read(sim) for _ in range(2000)])
    assert samples.std(axis=0) == pytest.approx([0.01] * 6, rel=0.1)


def test_positive_command_extends_every_leg():
    sim = backend()
    sim.run(np.full(6, 2.0), 0.2)
    assert all(y > 0.003 for y in sim.stroke_m)


def test_inverted_valve_polarity_is_undone_by_the_calibration():
    valves = ValveCalibration(polarity=(-1,) * 6)
    sim = backend(replace(CONFIG, valves=valves))
    sim.run(np.full(6, -2.0), 0.2)  # the loop sends polarity·command
    assert all(y > 0.003 for y in sim.stroke_m)


def test_wrong_null_calibration_makes_the_legs_drift_at_null():
    sim = backend(valve_null_offset_v=(0.1,) * 6)
    sim.run(np.zeros(6), 1.0)
    assert all(y == pytest.approx(-0.1 * 1.0 * 0.021, rel=0.05) for y in sim.stroke_m)


def test_null_with_the_right_calibration_holds_the_legs():
    valves = ValveCalibration(null_offset_v=(0.2,) * 6)
    sim = backend(replace(CONFIG, valves=valves), valve_null_offset_v=(0.2,) * 6)
    assert sim.write_null() == Status.OK
    sim.run(np.array(sim.rig.valve_null_v), 1.0)
    assert max(abs(y) for y in sim.stroke_m) < 1e-9


def test_write_before_enable_holds_null_and_says_not_enabled():
    sim = make_backend(CONFIG)
    sim.open()
    assert sim.write(np.full(6, 5.0)) == Status.NOT_ENABLED
    assert max(map(abs, sim.stroke_m)) < 1e-12 and sim.time_s == pytest.approx(1e-3)


def test_read_and_write_on_a_closed_backend_report_failure():
    sim = make_backend(CONFIG)
    assert sim.read(np.zeros(6)) == Status.READ_FAILED
    assert sim.write(np.zeros(6)) == Status.WRITE_FAILED


def test_enable_before_open_is_an_initialisation_error():
    with pytest.raises(HalInitializationError):
        make_backend(CONFIG).enable()


def test_each_write_advances_exactly_one_loop_period():
    sim = backend()
    for _ in range(250):
        sim.write(np.zeros(6))
    assert sim.ticks == 250 and sim.time_s == pytest.approx(0.25)


def test_lockstep_runs_are_identical():
    def trace():
        sim = backend(sensor_noise_v=(0.002,) * 6, seed=3)
        rows = []
        for k in range(300):
            sim.write(np.full(6, 3.0 * np.sin(k / 30.0)))
            rows.append(read(sim))
        return np.array(rows)

    assert np.array_equal(trace(), trace())


def test_open_resets_the_plant():
    sim = backend()
    sim.run(np.full(6, 3.0), 0.1)
    sim.close()
    sim.open()
    assert sim.stroke_m == tuple(CONFIG.hal.params.initial_stroke_m) and sim.time_s == 0.0


def test_nan_command_is_treated_as_null():
    sim = backend()
    sim.run(np.full(6, np.nan), 0.1)
    assert max(map(abs, sim.stroke_m)) < 1e-12


def test_sim_params_default_to_table_1():
    assert SimParams().cylinder.mt_kg == 200.0 and SimParams().cylinder.ap_extend_m2 == 1.96e-3


def test_real_time_pacing_gives_the_same_trajectory_as_lockstep():
    import time

    def trace(pause_s: float) -> np.ndarray:
        sim = backend(sensor_noise_v=(0.001,) * 6, seed=5)
        rows = []
        for k in range(40):
            sim.write(np.full(6, 4.0 * np.cos(k / 7.0)))
            if pause_s:
                time.sleep(pause_s)
            rows.append(read(sim))
        return np.array(rows)

    assert np.array_equal(trace(0.0), trace(0.001))


def test_wrong_valve_polarity_on_the_rig_shows_as_motion_the_wrong_way():
    sim = backend(valve_polarity=(-1, 1, 1, 1, 1, 1), coupling=False)
    sim.run(np.full(6, 2.0), 0.2)
    assert sim.stroke_m[0] < -0.003 and sim.stroke_m[1] > 0.003


def test_coupled_legs_stop_at_the_end_stops_without_penetration():
    sim = backend(initial_stroke_m=(0.12,) * 6)
    highest = 0.0
    for _ in range(1000):
        sim.write(np.full(6, 10.0))
        highest = max(highest, *sim.stroke_m)
    assert highest == 0.14 and sim.stroke_m == (0.14,) * 6
    assert max(map(abs, sim.platform.drift_m)) < 1e-6


def test_each_channel_uses_its_own_sensor_calibration():
    gains = (0.028, 0.030, 0.026, -0.028, 0.028, 0.028)
    offsets = (-0.140, -0.150, -0.130, 0.140, -0.100, -0.140)
    sensors = replace(CONFIG.sensors, gain_m_per_v=gains, offset_m=offsets)
    sim = backend(replace(CONFIG, sensors=sensors), initial_stroke_m=(0.02,) * 6)
    expected = [(y - o) / g for y, o, g in zip(sim.stroke_m, offsets, gains, strict=True)]
    assert np.allclose(read(sim), expected, atol=10.0 / 65535)


@pytest.mark.parametrize(
    ("section", "message"),
    [
        (
            {"platform": {"leg_mass_kg": 250.0}},
            "hal.sim.platform.leg_mass_kg: got 250.0; must be <",
        ),
        ({"valve_polarity": 2}, "hal.sim.valve_polarity[0]: got 2; expected 1 or -1"),
        ({"cylinder": {"mt_kg": -1.0}}, "hal.sim.cylinder.mt_kg: got -1.0"),
        ({"platform": {"static_load": "table"}}, "expected one of 'home', 'pose'"),
        ({"couplng": True}, "hal.sim.couplng: unknown key; allowed: seed, coupling"),
    ],
)
def test_bad_sim_parameters_are_clear_config_errors(sim_data, section, message):
    import yaml

    from controller.config.load import load_text
    from controller.config.records import ConfigError

    sim_data["hal"]["sim"] = section
    with pytest.raises(ConfigError) as err:
        load_text(yaml.safe_dump(sim_data), "rig.yaml")
    assert message in str(err.value)


def test_a_legs_valve_gain_scales_its_speed():
    gains = (0.7, 1.0, 1.3, 1.0, 1.0, 1.0)
    sim = backend(valve_gain=gains, coupling=False)
    sim.run(np.full(6, 2.0), 0.5)
    y = sim.stroke_m
    assert y[0] / y[1] == pytest.approx(0.7, rel=0.01)
    assert y[2] / y[1] == pytest.approx(1.3, rel=0.01)


def test_a_valve_gain_fault_multiplies_the_legs_own_gain():
    sim = backend(valve_gain=(0.5,) * 6, coupling=False)
    sim.faults.valve_gain_factor(1, 2.0, at_s=0.0)
    sim.run(np.full(6, 2.0), 0.5)
    assert sim.stroke_m[0] / sim.stroke_m[1] == pytest.approx(2.0, rel=0.01)


def test_a_legs_friction_slows_it_under_the_same_command():
    cylinder = replace(CONFIG.hal.params.cylinder, coulomb_friction_n=0.0)
    sim = backend(cylinder=cylinder, friction_n=(0.0, 2000.0, 0, 0, 0, 0), coupling=False)
    sim.run(np.full(6, 1.0), 0.5)
    assert sim.stroke_m[1] < 0.95 * sim.stroke_m[0]
    assert sim.stroke_m[0] == pytest.approx(sim.stroke_m[2], abs=1e-12)


def test_a_valve_deadband_passes_no_flow_within_it_and_the_rest_of_the_command_beyond():
    db = (0.2, 0.0, 0.2, 0.2, 0.2, 0.2)
    sim = backend(valve_deadband_v=db, coupling=False)
    plain = backend(coupling=False)
    sim.run(np.array([0.19, 0.19, -0.19, 0.7, -0.7, 0.0]), 0.5)
    plain.run(np.array([0.19, 0.19, -0.19, 0.5, -0.5, 0.0]), 0.5)
    assert sim.stroke_m[0] == sim.stroke_m[2] == 0.0 < sim.stroke_m[1] == plain.stroke_m[1]
    assert sim.stroke_m[3:] == pytest.approx(plain.stroke_m[3:], abs=1e-12)


def test_a_valve_deadband_is_centred_on_the_valves_true_null():
    sim = backend(valve_deadband_v=(0.2,) * 6, valve_null_offset_v=(0.3,) * 6, coupling=False)
    sim.run(np.full(6, 0.3 - 0.19), 0.5)  # the file's null is 0: 0.11 V is -0.19 V off true
    assert max(abs(y) for y in sim.stroke_m) == 0.0


def test_friction_defaults_to_the_cylinders_on_every_leg():
    cylinder = replace(CONFIG.hal.params.cylinder, coulomb_friction_n=2000.0)
    a = backend(cylinder=cylinder, coupling=False)
    b = backend(friction_n=(2000.0,) * 6, coupling=False)
    a.run(np.full(6, 1.0), 0.3)
    b.run(np.full(6, 1.0), 0.3)
    assert a.stroke_m == b.stroke_m


def test_the_sensors_true_calibration_can_differ_from_the_rig_files():
    sim = backend(sensor_gain_m_per_v=(0.0308,) * 6, sensor_offset_m=(-0.139,) * 6,
                  initial_stroke_m=(0.05,) * 6)  # fmt: skip
    believed = read(sim) * 0.028 - 0.140  # what the loop computes from the rig file
    assert believed == pytest.approx([(0.05 + 0.139) / 0.0308 * 0.028 - 0.140] * 6, abs=1e-5)
    assert abs(believed[0] - 0.05) > 0.01


@pytest.mark.parametrize(
    ("section", "message"),
    [
        ({"valve_gain": 0.0}, "hal.sim.valve_gain[0]: got 0.0"),
        ({"friction_n": [0, 0, -5, 0, 0, 0]}, "hal.sim.friction_n[2]: got -5"),
        ({"valve_deadband_v": [0, 0, 0, -0.1, 0, 0]}, "hal.sim.valve_deadband_v[3]: got -0.1"),
        ({"valve_deadband_v": 1.5}, "hal.sim.valve_deadband_v[0]: got 1.5"),
        ({"sensor_gain_m_per_v": 0.0}, "hal.sim.sensor_gain_m_per_v[0]: got 0.0; expected a"),
        ({"sensor_offset_m": 3.0}, "hal.sim.sensor_offset_m[0]: got 3.0"),
    ],
)
def test_bad_per_leg_sim_keys_are_clear_config_errors(sim_data, section, message):
    import yaml

    from controller.config.load import load_text
    from controller.config.records import ConfigError

    sim_data["hal"]["sim"] = section
    with pytest.raises(ConfigError) as err:
        load_text(yaml.safe_dump(sim_data), "rig.yaml")
    assert message in str(err.value)
