"""Every event the loop sends reaches the companion's log under its own name and fields."""

from __future__ import annotations

import pytest

from controller.companion.events import event_record
from controller.ipc.protocol import BufferEnd, EventCode


@pytest.mark.parametrize("code", list(EventCode), ids=lambda c: c.name)
def test_every_event_code_has_a_named_record(code: EventCode) -> None:
    level, name, fields = event_record(int(code), 1, 2, 0.5)
    assert level in ("info", "warning", "error")
    assert name != "event", f"{code.name} is logged as an unnamed event"
    assert fields


def test_a_starved_file_playback_halting_is_a_warning_naming_why() -> None:
    level, name, fields = event_record(EventCode.BUFFER_HALT, BufferEnd.STARVED, 812, 0.25)
    assert (level, name) == ("warning", "buffer_halt")
    assert fields["reason"] == "starved" and fields["samples_played"] == 812
    assert fields["halt_s"] == 0.25


def test_an_unknown_event_code_is_logged_not_raised() -> None:
    assert event_record(99, 1, 2, 3.0) == (
        "warning",
        "event",
        {"code": 99, "a": 1, "b": 2, "value": 3.0},
    )
