"""Volts ↔ SI at the rig's edge."""

from __future__ import annotations

import dataclasses
import math

from controller.config.records import ValveCalibration
from controller.rig.calibration import SensorCalibrator, ValveCalibrator


def test_default_sensor_maps_0_to_10_volts_past_the_stops_at_either_end(sim_config) -> None:
    out = [0.0] * 6
    SensorCalibrator(sim_config).to_metres_into([0.0, 5.0, 10.0, 2.5, 7.5, 5.0], out)
    assert [round(v, 12) for v in out] == [-0.15, 0.0, 0.15, -0.075, 0.075, 0.0]  # stops ±0.14


def test_sensor_inverse_map_round_trips(sim_config) -> None:
    cal = SensorCalibrator(sim_config)
    out = [0.0] * 6
    cal.to_metres_into([cal.to_volts(0.0123, n) for n in range(6)], out)
    assert all(math.isclose(v, 0.0123) for v in out)


def _valves(sim_config, **changes) -> ValveCalibrator:
    valves = dataclasses.replace(ValveCalibration(), **changes)
    return ValveCalibrator(dataclasses.replace(sim_config, valves=valves))


def test_valve_polarity_and_null_offset_are_applied(sim_config) -> None:
    cal = _valves(sim_config, polarity=(1, -1, 1, 1, 1, 1), null_offset_v=(0.1,) * 6)
    out = [0.0] * 6
    cal.to_volts_into([2.0, 2.0, 0.0, 0.0, 0.0, 0.0], out)
    assert [round(v, 12) for v in out[:3]] == [2.1, -2.1, 0.1]


def test_valve_output_is_clamped_to_its_limit(sim_config) -> None:
    cal = _valves(sim_config, limit_v=(5.0,) * 6)
    out = [0.0] * 6
    cal.to_volts_into([20.0, -20.0, 4.0, 0.0, 0.0, 0.0], out)
    assert out[:3] == [5.0, -5.0, 4.0]


def test_nan_valve_command_becomes_the_null_command(sim_config) -> None:
    cal = _valves(sim_config, null_offset_v=(0.05,) * 6)
    out = [9.0] * 6
    cal.to_volts_into([math.nan] * 6, out)
    null = [0.0] * 6
    cal.null_into(null)
    assert out == null == [0.05] * 6
