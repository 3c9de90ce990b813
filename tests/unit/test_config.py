"""The rig file: one typed immutable object, every mistake reported with file, key and value."""

from __future__ import annotations

import dataclasses
import math
import weakref
from pathlib import Path

import pytest
import yaml

from controller.config.load import load, load_text
from controller.config.records import ConfigError
from hal import schema

ROOT = Path(__file__).resolve().parents[2]


def _errors(data: dict) -> list[str]:
    with pytest.raises(ConfigError) as info:
        load_text(yaml.safe_dump(data), "rig.yaml")
    return info.value.lines


def _set(data: dict, path: str, value: object) -> dict:
    *parents, last = path.split(".")
    node = data
    for key in parents:
        node = node[int(key)] if isinstance(node, list) else node[key]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value
    return data


def _delete(data: dict, path: str) -> dict:
    *parents, last = path.split(".")
    node = data
    for key in parents:
        node = node[key]
    del node[last]
    return data


@pytest.mark.parametrize("name", ["sim.yaml", "daq.yaml", "can.yaml"])
def test_shipped_rig_files_are_valid(name: str) -> None:
    config = load(ROOT / "config" / name)
    assert config.source.endswith(name)


def test_config_is_immutable(sim_config) -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        sim_config.loop.rate_hz = 500.0


def test_scalar_per_channel_value_applies_to_all_six(sim_config) -> None:
    assert sim_config.sensors.gain_m_per_v == (0.030,) * 6


def test_per_channel_list_is_kept_in_channel_order(sim_data) -> None:
    _set(sim_data, "valves.null_offset_v", [0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    config = load_text(yaml.safe_dump(sim_data))
    assert config.valves.null_offset_v == (0.1, 0.2, 0.3, 0.4, 0.5, 0.6)


def test_channel_override_changes_only_that_channel(sim_data) -> None:
    sim_data["controller"]["channel_overrides"] = {3: {"fuzzy_mrac": {"kp_v_per_m": 123.0}}}
    config = load_text(yaml.safe_dump(sim_data))
    gains = [g.kp_v_per_m for g in config.controller.channel_gains["fuzzy_mrac"]]
    shared = config.controller.fuzzy_mrac.kp_v_per_m
    assert gains == [shared, shared, 123.0, shared, shared, shared]


@pytest.mark.parametrize(
    ("path", "value", "expected"),
    [
        ("loop.rate_hz", "fast", "loop.rate_hz: got 'fast'; expected a number"),
        ("loop.rate_hz", float("nan"), "loop.rate_hz: got nan; expected a number"),
        ("loop.rate_hz", float("inf"), "(finite)"),
        ("loop.rate_hz", 50, "loop.rate_hz: got 50; expected a number >= 100 and <= 5000 Hz"),
        ("loop.rt_priority", 80.5, "loop.rt_priority: got 80.5; expected an integer"),
        (
            "loop.require_realtime",
            "yes",
            "loop.require_realtime: got 'yes'; expected true or false",
        ),
        ("stroke.soft_limit_m", 0.15, "stroke.soft_limit_m: got 0.15; must be < hard_limit_m"),
        ("stroke.park_m", -0.135, "stroke.park_m: got -0.135; must be within ±soft_limit_m"),
        ("valves.polarity", 2, "valves.polarity[0]: got 2; expected 1 or -1"),
        ("valves.limit_v", 12.0, "valves.limit_v[0]: got 12.0; expected a number > 0 and <= 10 V"),
        ("sensors.gain_m_per_v", [0.028] * 5, "sensors.gain_m_per_v: got [0.028"),
        ("sensors.gain_m_per_v", 0.0, "sensors.gain_m_per_v[0]: got 0.0; must be non-zero"),
        ("geometry.base_joints_m.2", [1.0, 2.0], "geometry.base_joints_m[2]: got [1.0, 2.0]"),
        (
            "controller.law",
            "lqr",
            "controller.law: got 'lqr'; expected one of 'paper', 'fuzzy_mrac', 'pid'",
        ),
        ("hal.backend", "dq", "hal.backend: got 'dq'; unknown backend; allowed backends: can, daq"),
    ],
)
def test_bad_value_is_reported_with_key_value_and_allowed(path, value, expected, sim_data) -> None:
    lines = _errors(_set(sim_data, path, value))
    assert any(line.startswith("rig.yaml: ") and expected in line for line in lines), lines


def test_unknown_key_is_rejected_with_the_allowed_keys(sim_data) -> None:
    sim_data["loop"]["rate"] = 1000
    (line,) = _errors(sim_data)
    assert "loop.rate: unknown key; allowed: rate_hz, rt_priority" in line


def test_missing_required_key_is_reported(sim_data) -> None:
    (line,) = _errors(_delete(sim_data, "geometry.platform_joints_m"))
    assert line == "rig.yaml: geometry.platform_joints_m: missing required key"


def test_every_problem_is_reported_at_once(sim_data) -> None:
    _set(sim_data, "loop.rate_hz", -1)
    _set(sim_data, "safety.max_jump_m", 0)
    sim_data["stroke"]["typo"] = 1
    lines = _errors(sim_data)
    assert len(lines) == 3


def test_leg_not_at_mid_stroke_at_home_is_an_error_naming_the_leg(sim_data) -> None:
    _set(sim_data, "geometry.mid_stroke_length_m", [1.200311] * 5 + [1.200311 + 0.002])
    (line,) = _errors(sim_data)
    assert "geometry.mid_stroke_length_m[5]" in line
    assert "got 1.202311; leg 6 is -2.000 mm" in line and "mm from mid-stroke" in line


def test_duplicate_joints_are_an_error(sim_data) -> None:
    joints = sim_data["geometry"]["platform_joints_m"]
    joints[4] = list(joints[1])
    lines = _errors(sim_data)
    assert any("platform_joints_m[4]" in line and "equals joint 2" in line for line in lines)


def test_channel_override_of_unknown_channel_is_an_error(sim_data) -> None:
    sim_data["controller"]["channel_overrides"] = {7: {"pid": {"kp_v_per_m": 1.0}}}
    (line,) = _errors(sim_data)
    assert "controller.channel_overrides.7" in line and "1 to 6" in line


def test_channel_override_with_bad_gain_names_the_full_path(sim_data) -> None:
    sim_data["controller"]["channel_overrides"] = {2: {"pid": {"kp_v_per_m": -5.0}}}
    (line,) = _errors(sim_data)
    assert "controller.channel_overrides.2.pid.kp_v_per_m: got -5.0" in line


def test_yaml_syntax_error_names_the_line() -> None:
    with pytest.raises(ConfigError) as info:
        load_text("loop:\n  rate_hz: [1000\n", "rig.yaml")
    assert info.value.lines[0].startswith("rig.yaml: YAML syntax error")
    assert "line 3" in info.value.lines[0]


def test_duplicate_yaml_key_is_an_error() -> None:
    with pytest.raises(ConfigError) as info:
        load_text("loop:\n  rate_hz: 1000\n  rate_hz: 500\n", "rig.yaml")
    assert "duplicate key 'rate_hz'" in info.value.lines[0]


def test_top_level_must_be_a_mapping() -> None:
    with pytest.raises(ConfigError) as info:
        load_text("- 1\n- 2\n", "rig.yaml")
    assert "expected a mapping" in info.value.lines[0]


def test_unreadable_file_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        load(tmp_path / "missing.yaml")
    assert "cannot read" in info.value.lines[0]


def test_unknown_hal_section_is_rejected(sim_data) -> None:
    sim_data["hal"]["daq"] = {"device": "/dev/comedi0"}
    lines = _errors(sim_data)
    assert any(line.startswith("rig.yaml: hal.daq: unknown key") for line in lines)


def test_loop_period_follows_rate(sim_config) -> None:
    assert math.isclose(sim_config.loop.period_s, 1e-3)


def test_a_spin_longer_than_half_the_period_is_refused_with_the_largest_allowed(sim_data) -> None:
    _set(sim_data, "loop.rate_hz", 2000)
    _set(sim_data, "loop.spin_s", 0.0003)
    (line,) = _errors(sim_data)
    assert line.startswith("rig.yaml: loop.spin_s: got 0.0003;")
    assert "set loop.spin_s to 0.00025 or less" in line


def test_a_spin_of_half_the_period_is_accepted(sim_data) -> None:
    _set(sim_data, "loop.rate_hz", 2000)
    _set(sim_data, "loop.spin_s", 0.00025)
    assert load_text(yaml.safe_dump(sim_data), "rig.yaml").loop.spin_s == 0.00025


def test_the_overrun_fault_is_a_time_in_ms_and_the_tick_count_is_gone(sim_data) -> None:
    assert load_text(yaml.safe_dump(sim_data), "rig.yaml").loop.overrun_fault_ms == 50.0
    sim_data["loop"]["overrun_fault_count"] = 5
    (line,) = _errors(sim_data)
    assert "loop.overrun_fault_count: unknown key" in line


def test_a_companion_timeout_the_can_nodes_guard_time_cannot_hold_is_refused_naming_both():
    """Issue 29: a killed companion's valves must be null within the output nodes' consumer
    time (30 ms by default at 1 kHz); seen after the timeout and one 5 ms check."""
    data = yaml.safe_load((ROOT / "config" / "can.yaml").read_text())
    assert load_text(yaml.safe_dump(_set(data, "loop.companion_timeout_ms", 25)), "rig.yaml")
    (line,) = _errors(_set(data, "loop.companion_timeout_ms", 26))
    assert line.startswith("rig.yaml: loop.companion_timeout_ms: got 26")
    assert "(31 ms)" in line and "consumer time (30 ms, hal.can.host_heartbeat_timeout_s)" in line


def test_a_companion_timeout_under_five_pulse_periods_is_refused_with_its_reason(sim_data):
    (line,) = _errors(_set(sim_data, "loop.companion_timeout_ms", 5))
    assert "loop.companion_timeout_ms: got 5" in line and "one late beat would trip" in line


def test_each_record_types_field_types_are_resolved_once_not_at_every_load(monkeypatch):
    """typing.get_type_hints evaluates every annotation string again: ~14 % of a load."""
    resolved = []
    real = schema.typing.get_type_hints

    def counted(cls):
        resolved.append(cls)
        return real(cls)

    monkeypatch.setattr(schema.typing, "get_type_hints", counted)
    monkeypatch.setattr(schema, "_HINTS", weakref.WeakKeyDictionary())
    first = load(ROOT / "config" / "sim.yaml")
    assert len(resolved) > 10 and len(resolved) == len(set(resolved))
    once = set(resolved)
    resolved.clear()
    assert load(ROOT / "config" / "sim.yaml") == first
    # only a type made for that load (the controller section's, from the registered laws)
    assert len(resolved) <= 1 and not once & set(resolved), resolved
