"""`stewartd emulate can --inject`: the specs and their schedule."""

from __future__ import annotations

from pathlib import Path

import pytest

from controller.config.load import load
from controller.emulate.can_faults import Injection, Schedule, parse

PARAMS = load(Path(__file__).resolve().parents[2] / "config" / "can-emulated.yaml").hal.params


class _Nodes:
    """Stands in for the emulator: records the fault calls."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def __getattr__(self, name: str):
        return lambda *args: self.calls.append((name, *args))


def test_a_spec_reads_seconds_action_and_arguments_in_decimal_or_hex():
    assert parse("2.5:drop:0x281:30", PARAMS) == Injection(2.5, "drop", (0x281, 30))
    assert parse("0:emcy:2:0x3210", PARAMS) == Injection(0.0, "emcy", (2, 0x3210))
    assert parse("7:bus-off", PARAMS) == Injection(7.0, "bus-off", ())


def test_a_cob_id_that_is_no_tpdo_of_the_map_is_refused_naming_the_tpdos():
    with pytest.raises(ValueError, match=r"0x202 is not a TPDO of the map \(0x281, 0x381\)"):
        parse("1:drop:0x202:3", PARAMS)


def test_a_node_that_is_not_on_the_bus_is_refused_naming_the_nodes():
    with pytest.raises(ValueError, match=r"node 9 is not on the bus \(nodes \[1, 2\]\)"):
        parse("1:silence:9", PARAMS)


def test_an_unknown_action_is_refused_with_the_actions_allowed():
    with pytest.raises(ValueError, match=r"'reboot' is not an action; .*drop:COB:N"):
        parse("1:reboot", PARAMS)


def test_a_missing_argument_is_refused_with_the_action_s_form():
    with pytest.raises(ValueError, match="delay takes delay:COB:SYNCS"):
        parse("1:delay:0x281", PARAMS)


def test_a_time_that_is_not_seconds_is_refused():
    with pytest.raises(ValueError, match="'soon' is not a time in seconds"):
        parse("soon:restart", PARAMS)


def test_the_schedule_applies_each_fault_once_when_its_time_comes_in_time_order():
    nodes = _Nodes()
    schedule = Schedule([parse("2:resume:1", PARAMS), parse("1:silence:1", PARAMS)])
    assert schedule.due(nodes, 0.5) == []
    assert [i.action for i in schedule.due(nodes, 2.0)] == ["silence", "resume"]
    assert schedule.due(nodes, 9.0) == []
    assert nodes.calls == [("silence", 1, True), ("silence", 1, False)]
