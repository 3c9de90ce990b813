"""Issue 31's "Done when": the real-time commissioning end to end on the emulated DAQ card
and on the emulated CAN nodes. ``stewartd run --service`` in real time on the rig file,
``commission start`` through its socket: the identified null must be the plant's, within
issue 31's 0.02 V (on the DAQ card, and in one CAN test, leg 1's null 0.2 V off what the
rig file says), and the daemon back in READY on its own file. Each run takes ~50-80 s of
real time (two loop restarts, the null hold, the park at the commissioning speed), so they
run with STEWARTD_SOAK=1; the lockstep daemon's short form is in
tests/process/test_commission_daemon.py. The CAN one needs root (a network namespace)."""

from __future__ import annotations

import contextlib
import json
import os
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

import tests.process.test_operator as operator_tests
from controller.bench.can_kill import Peer, netns, netns_problem, rig_copy
from controller.config.load import load
from tests.daqrig import DAQ_EMULATED_YAML, emulator_library
from tests.process.test_commission_daemon import finished, wait_commission
from tests.process.test_operator import ROOT, Rig

SOAK = os.environ.get("STEWARTD_SOAK") == "1"
pytestmark = [
    pytest.mark.slow,
    pytest.mark.serial,  # judged in real time: not beside another worker
    pytest.mark.skipif(not SOAK, reason="~50 s of real time each: STEWARTD_SOAK=1"),
]
PLANT_NULL_SHIFT_V = 0.2
NULL_FLOOR_V = 0.02


def shifted_null(text: str) -> str:
    """The rig file's text with leg 1's valve null moved by :data:`PLANT_NULL_SHIFT_V`."""
    match = re.search(r"null_offset_v: \[([-0-9.]+),", text)
    assert match, "no null_offset_v list"
    first = float(match.group(1)) + PLANT_NULL_SHIFT_V
    return text[: match.start(1)] + f"{first:.3f}" + text[match.end(1) :]


def commission_null(rig: Rig, config_path: Path) -> tuple[dict, float]:
    """``commission start`` of leg 1's null test; the end status and the identified null."""
    reply = rig.ok("commission", action="start", legs=[1], tests="null", quick=True, out="rt")
    assert reply["state"] == "COMMISSIONING"
    end = wait_commission(rig, finished, 300.0)
    assert end["commission"]["last"]["outcome"] == "done", end["commission"]
    result = json.loads((rig.state_dir / "recordings" / "rt" / "result.json").read_text())
    return end, result["legs"][0]["null_offset_v"]["value"]


def test_the_daemon_commissions_leg_1_s_null_in_real_time_on_the_emulated_daq_card(tmp_path):
    text = DAQ_EMULATED_YAML.read_text()
    text = text.replace("build/libcomedi_emu.so", str(emulator_library()))
    text = text.replace("/dev/shm/stewartd-daq-", f"{tmp_path}/card-")
    rig_file = tmp_path / "rig.yaml"
    rig_file.write_text(text)
    plant = tmp_path / "plant.yaml"
    plant.write_text(shifted_null(text))
    emulator = subprocess.Popen(
        [sys.executable, "-m", "controller.cli", "emulate", "daq", "--config", str(plant)],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 30
        while not (tmp_path / "card-pci1723").exists():
            assert emulator.poll() is None and time.monotonic() < deadline, "no emulated cards"
            time.sleep(0.05)
        rig = Rig(tmp_path, config=str(rig_file))
        try:
            end, null_v = commission_null(rig, rig_file)
        finally:
            rig.kill()
    finally:
        emulator.terminate()
        emulator.wait(10)
    truth = load(plant).valves.null_offset_v[0]
    assert abs(null_v - truth) < NULL_FLOOR_V, (null_v, truth)
    assert end["backend"] == "daq" and end["loop"]["realtime"] is not None


@contextlib.contextmanager
def daemon_in(ns: str) -> Iterator[None]:
    """Rig's daemon started inside network namespace ``ns`` (its socket is a file: reached
    from outside)."""
    cli = operator_tests.CLI
    operator_tests.CLI = ["ip", "netns", "exec", ns, *cli]
    try:
        yield
    finally:
        operator_tests.CLI = cli


@pytest.mark.skipif(bool(netns_problem()), reason=netns_problem() or "ok")
def test_the_daemon_commissions_leg_1_s_null_in_real_time_on_the_emulated_can_nodes(tmp_path):
    """The plant behind the CAN peer has the rig file's nulls (the next test shifts one)."""
    rig_file = rig_copy(tmp_path)
    with netns() as ns:
        peer = Peer(ns, rig_file)
        try:
            with daemon_in(ns):
                rig = Rig(tmp_path, config=str(rig_file))
            try:
                end, null_v = commission_null(rig, rig_file)
            finally:
                rig.kill()
        finally:
            peer.close()
    truth = load(rig_file).valves.null_offset_v[0]
    assert abs(null_v - truth) < NULL_FLOOR_V, (null_v, truth)
    assert end["backend"] == "can"


@pytest.mark.skipif(bool(netns_problem()), reason=netns_problem() or "ok")
def test_the_can_commissioning_finds_a_plant_null_0_2_v_off_the_rig_file_s_in_real_time(tmp_path):
    """Leg 1's valve null 0.2 V off the file's in the peer's plant (a real rig's always is
    somewhat): that leg creeps in READY, the engage from there rings the platform's sway
    (~0.7 Hz, ζ ≈ 0.04 on this leaky plant), and while the null hold adapted the law's bias
    that ring grew into a limit cycle and the null came out -3.2 ± 1.8 V (-0.37, -3.46,
    -2.78 V in three runs). Now the hold is frozen until the ring has died (~20-25 s), then
    adapts for 4 s: 0.222-0.223 V against 0.23 V at load ~30 (docs/commissioning.md, "null")."""
    rig_file = rig_copy(tmp_path)
    plant = tmp_path / "plant.yaml"
    plant.write_text(shifted_null(rig_file.read_text()))
    with netns() as ns:
        peer = Peer(ns, plant)
        try:
            with daemon_in(ns):
                rig = Rig(tmp_path, config=str(rig_file))
            try:
                end, null_v = commission_null(rig, rig_file)
            finally:
                rig.kill()
        finally:
            peer.close()
    truth = load(plant).valves.null_offset_v[0]
    assert abs(null_v - truth) < NULL_FLOOR_V, (null_v, truth)
    assert end["backend"] == "can" and end["state"] == "READY"
