"""``stewartctl commission``: its arguments checked before anything is sent, the start
confirmed by the operator, and the status as the operator reads it."""

from __future__ import annotations

import io

import pytest

from controller.ctl import _parser, _request_of, main, render_commission


def request(*argv: str) -> dict:
    return _request_of(_parser().parse_args(["commission", *argv]))


def test_start_sends_the_legs_tests_out_and_form_asked_for():
    got = request("start", "--legs", "3,1", "--tests", "null,gain", "--out", "rig4", "--quick")
    assert got == {"cmd": "commission", "action": "start", "legs": [1, 3],
                   "tests": "null,gain", "out": "rig4", "quick": True}  # fmt: skip


@pytest.mark.parametrize("legs", ["0", "7", "1,x", ",", "-1"])
def test_start_refuses_legs_that_are_not_1_to_6_naming_them(legs, capsys):
    assert main(["--socket", "/nonexistent", "commission", "start", "--legs", legs, "--yes"]) == 2
    err = capsys.readouterr().err
    assert repr(legs) in err and "expected leg numbers 1-6" in err


def test_confirm_takes_a_leg_and_a_stroke_in_mm():
    got = request("confirm", "2", "-19.98")
    assert got == {"cmd": "commission", "action": "confirm", "leg": 2, "stroke_mm": -19.98}
    for bad in (["confirm", "2"], ["confirm", "9", "1.0"], ["confirm", "2", "nan"],
                ["confirm", "2", "ten"], ["status", "1"], ["abort", "--legs", "1"]):  # fmt: skip
        with pytest.raises(ValueError, match="commission"):
            request(*bad)


def test_start_without_yes_is_refused_when_nobody_can_answer(monkeypatch, capsys):
    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    assert main(["--socket", "/nonexistent", "commission", "start", "--legs", "1"]) == 2
    assert "confirm with --yes" in capsys.readouterr().err  # nothing sent: no daemon needed


def test_start_asks_and_a_no_sends_nothing(monkeypatch):
    tty = io.StringIO("n\n")
    tty.isatty = lambda: True  # type: ignore[method-assign]
    monkeypatch.setattr("sys.stdin", tty)
    assert main(["--socket", "/nonexistent", "commission", "start"]) == 2


def test_the_status_names_the_test_the_leg_and_what_it_waits_for():
    text = render_commission({
        "active": True, "phase": "running", "legs": [1, 3], "tests": ["sensor", "null"],
        "test": "move", "leg": 3, "steps": 7, "loop_time_s": 12.5, "elapsed_s": 14.0,
        "out": "/var/lib/stewartd/recordings/c1", "last": None,
        "waiting_for_confirm": {"leg": 3, "near_mm": -20.0},
    })  # fmt: skip
    assert "commissioning (running): legs 1,3, tests sensor, null" in text
    assert "move on leg 3, step 7" in text
    assert "stewartctl commission confirm 3 STROKE_MM" in text and "-20.0 mm" in text
    done = render_commission(
        {
            "active": False,
            "last": {"outcome": "done", "detail": "report in x", "floors": {"met": 3, "of": 3}},
        }
    )
    assert done == "last commissioning: done: report in x; floors 3/3 met"
