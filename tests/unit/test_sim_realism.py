"""The realistic rig's additions: transport delay, spool dynamics, friction, A/D, valve gain."""

from dataclasses import replace

import numpy as np
import pytest

from controller.config.load import load
from hal.sim.cylinder import CylinderParams, Cylinders

from simrig import read_volts, sim_backend

IDEAL = load("config/paper.yaml")
REAL = load("config/sim.yaml")
UNCOUPLED = {"coupling": False, "sensor_noise_v": (0.0,) * 6}


def test_the_realistic_rig_is_the_default_and_the_paper_preset_is_ideal() -> None:
    real, ideal = REAL.hal.params, IDEAL.hal.params
    assert real.delay_ticks == 1 and real.adc_bits == 16 and real.sensor_noise_v[0] == 4.67e-4
    assert real.cylinder.valve_bandwidth_hz > 0 and real.cylinder.coulomb_friction_n > 0
    assert ideal.delay_ticks == 0 and ideal.adc_bits == 16 and ideal.sensor_noise_v[0] == 0.0
    assert ideal.cylinder.valve_bandwidth_hz == 0 and ideal.cylinder.coulomb_friction_n == 0
    assert ideal.cylinder.damping_n_s_per_m == 0 and REAL.controller.law == "fuzzy_mrac"
    assert IDEAL.controller.law == "paper"


@pytest.mark.parametrize("delay", [0, 1, 3])
def test_a_command_takes_effect_after_the_transport_delay(delay: int) -> None:
    sim = sim_backend(IDEAL, delay_ticks=delay, **UNCOUPLED)
    valves = np.full(6, 5.0)
    for _ in range(delay):
        sim.write(valves)
        assert sim.valve_command_v == (0.0,) * 6
        assert sim.stroke_m == (0.0,) * 6
    sim.write(valves)
    assert sim.valve_command_v == pytest.approx((5.0,) * 6)
    assert sim.stroke_m[0] > 0.0


def test_second_order_spool_lags_the_command_and_keeps_the_velocity_gain() -> None:
    table1 = CylinderParams()
    spool = replace(table1, valve_bandwidth_hz=40.0, valve_damping=0.7)
    ideal, lagged = Cylinders(table1, 1e-3, 0.14), Cylinders(spool, 1e-3, 0.14)
    for legs in (ideal, lagged):
        legs.reset([0.0] * 6)
    for k in range(600):
        ideal.step([2.0] * 6, [0.0] * 6)
        lagged.step([2.0] * 6, [0.0] * 6)
        if k == 2:
            assert 0.0 < lagged.spool_v[0] < 1.0  # 3 ms into a 40 Hz spool step: under half way
            assert lagged.y_m[0] < ideal.y_m[0]
    assert lagged.spool_v[0] == pytest.approx(2.0, rel=1e-6)
    assert lagged.v_m_s[0] == pytest.approx(ideal.v_m_s[0], rel=1e-6)


def test_coulomb_friction_slows_a_leg_by_about_fc_times_the_load_sensitivity() -> None:
    free = sim_backend(IDEAL, **UNCOUPLED)
    fc = 500.0
    params = replace(IDEAL.hal.params.cylinder, coulomb_friction_n=fc)
    rubbing = sim_backend(IDEAL, cylinder=params, **UNCOUPLED)
    for sim in (free, rubbing):
        sim.run(np.full(6, 3.0), 1.0)
    lost = free.plant.v_m_s[0] - rubbing.plant.v_m_s[0]
    assert lost == pytest.approx(fc * params.load_sensitivity(True), rel=0.02)


def test_a_12_bit_ad_reads_in_counts_of_68_micrometres() -> None:
    sim = sim_backend(IDEAL, adc_bits=12, **UNCOUPLED)
    sim.reset((0.01,) * 6)
    volts = read_volts(sim)
    lsb = 10.0 / 4095
    assert volts[0] / lsb == pytest.approx(round(volts[0] / lsb), abs=1e-9)
    assert lsb * 0.028 == pytest.approx(68.4e-6, rel=1e-3)


def test_valve_gain_fault_scales_the_leg_speed_from_its_time() -> None:
    nominal = sim_backend(IDEAL, **UNCOUPLED)
    worn = sim_backend(IDEAL, **UNCOUPLED)
    worn.faults.valve_gain_factor(1, 0.6, at_s=0.5)
    for sim in (nominal, worn):
        sim.run(np.full(6, 2.0), 0.4)
    assert worn.plant.v_m_s[0] == nominal.plant.v_m_s[0]
    for sim in (nominal, worn):
        sim.run(np.full(6, 2.0), 0.6)
    assert worn.plant.v_m_s[0] == pytest.approx(0.6 * nominal.plant.v_m_s[0], rel=1e-3)
    assert worn.plant.v_m_s[1] == nominal.plant.v_m_s[1]
