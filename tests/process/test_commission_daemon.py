"""The daemon's COMMISSIONING state through the command socket (controller/companion/
commissioning.py): a lockstep ``stewartd run --service`` on the simulated rig, commissioned
with ``commission start`` and brought back to READY on its own rig file. The short form
(one leg, the null test) runs by default; abort, e-stop and the operator's confirmations
are slow-marked."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from controller.commission.procedure import TESTS
from tests.process.test_operator import ROOT, Rig

UPRIGHT = str(ROOT / "config" / "sim-upright.yaml")

SOAK = os.environ.get("STEWARTD_SOAK") == "1"
SLOW = pytest.mark.skipif(
    not SOAK, reason="a daemon's commissioning run: STEWARTD_SOAK=1 (short form above)"
)


def wait_commission(rig: Rig, done, timeout_s: float = 240.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        status = rig.status()
        if done(status):
            return status
        time.sleep(0.05)
    raise AssertionError(f"not done within {timeout_s} s: {rig.status()}")


def finished(status: dict[str, Any]) -> bool:
    c = status["commission"]
    return status["state"] == "READY" and c is not None and not c["active"]


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    daemon = Rig(tmp_path_factory.mktemp("commission"), "--lockstep", config=UPRIGHT)
    yield daemon
    daemon.kill()


def recordings(rig: Rig) -> Path:
    return rig.state_dir / "recordings"


def test_commission_start_refuses_unknown_tests_naming_them_and_changes_nothing(rig):
    reply = rig.ask("commission", action="start", legs=[1], tests="null,bogus", out="refused")
    assert not reply["ok"] and reply["error"]["code"] == "out_of_range"
    message = reply["error"]["message"]
    assert "'null,bogus'" in message and ", ".join(TESTS) in message
    assert not (recordings(rig) / "refused").exists()
    status = rig.status()
    assert status["state"] == "READY" and status["commission"] is None


def test_commission_start_refuses_an_out_directory_outside_record_dir(rig):
    reply = rig.ask("commission", action="start", out="../escape")
    assert not reply["ok"] and reply["error"]["code"] == "bad_request"
    assert "'..' is not allowed" in reply["error"]["message"]
    assert not (rig.state_dir / "escape").exists()


def test_commission_confirm_and_abort_are_refused_when_nothing_runs(rig):
    for args in ({"action": "confirm", "leg": 1, "stroke_mm": 1.0}, {"action": "abort"}):
        reply = rig.ask("commission", **args)
        assert not reply["ok"] and reply["error"]["code"] == "wrong_state"
        assert "no commissioning runs" in reply["error"]["message"]


def test_the_quick_null_test_runs_on_the_live_daemon_and_it_is_back_in_ready(rig):
    reply = rig.ok("commission", action="start", legs=[1], tests="null", quick=True,
                   from_truth=True, out="quick1")  # fmt: skip
    assert reply["state"] == "COMMISSIONING"
    assert reply["commission"]["legs"] == [1] and reply["commission"]["tests"] == ["null"]
    busy = rig.ask("commission", action="start", legs=[2], tests="null")
    assert not busy["ok"] and busy["error"]["code"] in ("busy", "wrong_state")
    refused = rig.ask("engage")
    assert not refused["ok"] and "COMMISSIONING" in refused["error"]["message"]
    seen = wait_commission(rig, lambda s: (s["commission"] or {}).get("test") == "hold")
    assert seen["state"] == "COMMISSIONING" and seen["commission"]["phase"] == "running"
    end = wait_commission(rig, finished)
    last = end["commission"]["last"]
    assert last["outcome"] == "done", last
    assert last["floors"] == {"met": 1, "of": 1}  # the null within 0.02 V of the truth
    out = recordings(rig) / "quick1"
    assert {p.name for p in out.iterdir()} >= {"report.md", "result.json", "rig.patch.yaml"}
    legs = json.loads((out / "result.json").read_text())["legs"]
    assert [leg["leg"] for leg in legs] == [1]
    names = [r.get("event") for r in rig.records()]
    assert names.count("loop_started") >= 2  # on the commissioning limits, then the rig's own
    assert "commission_end" in names
    rig.ok("engage")  # the rig file's loop again: it engages as before
    rig.wait_state("ENGAGED")
    rig.ok("park")
    rig.wait_state("READY", 120)


@pytest.mark.slow
@SLOW
def test_commission_abort_ends_it_with_the_legs_home_and_the_daemon_back_in_ready(rig):
    rig.ok("commission", action="start", legs=[1], tests="gain", quick=True, from_truth=True,
           out="aborted1")  # fmt: skip
    wait_commission(rig, lambda s: (s["commission"] or {}).get("test") in ("travel", "gain"))
    reply = rig.ok("commission", action="abort")
    assert reply["state"] == "COMMISSIONING"
    end = wait_commission(rig, finished)
    assert end["commission"]["last"]["outcome"] == "aborted"
    assert "by the operator" in end["commission"]["last"]["detail"]


@pytest.mark.slow
@SLOW
def test_an_estop_while_commissioning_latches_and_after_ack_the_rig_file_loop_is_back(rig):
    rig.ok("commission", action="start", legs=[1], tests="null", quick=True, from_truth=True,
           out="estopped1")  # fmt: skip
    wait_commission(rig, lambda s: (s["commission"] or {}).get("phase") == "running")
    rig.ok("estop")
    faulted = rig.wait_state("FAULT")
    assert faulted["fault"]["name"] == "ESTOP" and faulted["commission"]["active"]
    wait_commission(rig, lambda s: s["commission"]["phase"] == "faulted")
    rig.ok("ack")
    end = wait_commission(rig, finished)
    assert end["commission"]["last"]["outcome"] == "aborted"
    assert "fault" in end["commission"]["last"]["detail"]


@pytest.mark.slow
@SLOW
def test_the_sensor_test_takes_the_operators_confirmed_strokes(rig):
    rig.ok("commission", action="start", legs=[2], tests="sensor", quick=True, out="sensor1")
    for _ in range(2):
        asked = wait_commission(rig, lambda s: (s["commission"] or {}).get("waiting_for_confirm"))
        leg = asked["commission"]["waiting_for_confirm"]["leg"]
        assert leg == 2
        wrong = rig.ask("commission", action="confirm", leg=3, stroke_mm=0.0)
        assert not wrong["ok"] and "leg 2's stroke is waiting" in wrong["error"]["message"]
        stroke_mm = 1e3 * asked["true_stroke_m"][leg - 1]  # the gauge at the leg
        rig.ok("commission", action="confirm", leg=leg, stroke_mm=stroke_mm)
    end = wait_commission(rig, finished)
    last = end["commission"]["last"]
    assert last["outcome"] == "done" and last["floors"]["met"] == last["floors"]["of"], last


@pytest.mark.slow
@SLOW
def test_the_live_daemon_reads_a_valves_deadband_from_the_ramps_and_proposes_their_null(
    tmp_path,
):
    data = yaml.safe_load((ROOT / "config" / "sim.yaml").read_text())
    data["hal"]["sim"]["valve_deadband_v"] = [0.1, 0.0, 0.0, 0.0, 0.0, 0.0]
    rig_file = tmp_path / "rig.yaml"
    rig_file.write_text(yaml.safe_dump(data))
    daemon = Rig(tmp_path, "--lockstep", config=str(rig_file))
    try:
        daemon.ok("commission", action="start", legs=[1], tests="null,gain", quick=True,
                  out="deadband")  # fmt: skip
        wait_commission(daemon, finished, 600.0)
        leg = json.loads((recordings(daemon) / "deadband" / "result.json").read_text())["legs"][0]
    finally:
        daemon.kill()
    assert abs(leg["deadband_v"]["value"] - 0.1) < 0.005  # 0.0995 ± 0.0005 at 11:46 UTC
    assert abs(leg["valve_null_offset_v"]["value"]) < 0.02  # the file's, and the sim's: 0 V
    # the loaded leg holds at the band's edge, and that is the null proposed
    assert leg["proposed_null_offset_v"] == leg["null_offset_v"]
    assert leg["null_offset_v"]["value"] - leg["valve_null_offset_v"]["value"] > 0.15
