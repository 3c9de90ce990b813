"""The companion's side of the drift watch: a leg moving with the valves null (LEG_DRIFT and
LEG_DRIFT_ENDED events) in the log, the systemd status line and the status reply."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest

from controller.companion.loop_view import LoopView
from controller.companion.status import drift_info
from controller.config.load import load_text
from controller.config.records import ConfigError
from controller.ipc.protocol import EventCode, FaultCode, fault_message


class RecordingLog:
    def __init__(self) -> None:
        self.records: list[tuple[str, str, dict[str, Any]]] = []

    def __getattr__(self, level: str) -> Any:
        return lambda event, **fields: self.records.append((level, event, fields))


def test_a_leg_drift_event_is_a_warning_record_with_its_leg_position_and_speed():
    log = RecordingLog()
    view = LoopView(None, None, log, 0.001)
    assert view.on_event(1200, EventCode.LEG_DRIFT, 2, 11640, 0.0036)  # the status changed
    [(level, name, fields)] = log.records
    assert (level, name) == ("warning", "leg_drift")
    assert fields["leg"] == 2 and fields["speed_m_s"] == 0.0036
    assert abs(fields["position_m"] - 0.01164) < 1e-12


def test_a_drifting_leg_is_in_the_status_line_and_reply_until_its_report_ends():
    view = LoopView(None, None, RecordingLog(), 0.001)
    view.on_event(1200, EventCode.LEG_DRIFT, 2, 11640, 0.0036)
    assert "moving with the valves null leg 2 +3.6 mm/s at +11.6 mm" in view.status_text(1, 0)
    assert drift_info(view.drifting) == [{"leg": 2, "position_m": 0.01164, "speed_m_s": 0.0036}]
    assert view.on_event(3000, EventCode.LEG_DRIFT_ENDED, 2, 140000, 0.128)
    assert "valves null" not in view.status_text(1, 0) and drift_info(view.drifting) == []


def test_leg_drift_is_a_fault_with_its_own_name_and_message():
    assert FaultCode.LEG_DRIFT.name == "LEG_DRIFT"
    assert "valves null" in fault_message(FaultCode.LEG_DRIFT)


def _rig_with(key: str, value: object) -> str:
    """config/sim.yaml with ``safety.<key>`` set to ``value`` (its line replaced)."""
    text = (Path(__file__).resolve().parents[2] / "config" / "sim.yaml").read_text()
    new, count = re.subn(rf"^  {key}: .*$", f"  {key}: {value}", text, flags=re.MULTILINE)
    assert count == 1
    return new


def test_a_drift_fault_speed_under_a_reporting_speed_is_refused_in_the_rig_file():
    with pytest.raises(ConfigError, match=r"drift_fault_speed_m_s: got 0.004.*reported drifting"):
        load_text(_rig_with("drift_fault_speed_m_s", 0.004))


OUT_OF_BOUNDS = [("drift_speed_m_s", 0), ("drift_sink_speed_m_s", -0.001), ("drift_time_s", 0.01),
                 ("drift_fault_speed_m_s", 2)]  # fmt: skip


@pytest.mark.parametrize(("key", "value"), OUT_OF_BOUNDS)
def test_a_drift_setting_out_of_its_bounds_is_refused_naming_it(key, value):
    with pytest.raises(ConfigError, match=rf"safety\.{key}: got {value}; expected a number"):
        load_text(_rig_with(key, value))


def test_the_rig_file_s_drift_settings_reach_the_watch():
    config = load_text(_rig_with("drift_time_s", 0.2))
    assert config.safety.drift_time_s == 0.2
