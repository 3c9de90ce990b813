"""`stewartd emulate can` across processes: python-can's socketcand client against the emulator."""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from controller.config.backend import rig_io
from controller.config.load import load
from hal.base import Status
from hal.can import CanBackend

from canrig import short_park

ROOT = Path(__file__).resolve().parents[2]
EMULATED = ROOT / "config" / "can-emulated.yaml"
CLI = [sys.executable, "-c", "import sys; from controller.cli import main; sys.exit(main())"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def _emulator(tmp_path: Path, *options: str) -> Iterator[tuple[Path, subprocess.Popen]]:
    """A copy of config/can-emulated.yaml on a free port, its emulator running with
    ``options``. The engage and park ramps at the fastest allowed, 0.1 m/s, and the park 30 mm
    below home, not 120 (the park from home is 0.5 s, not 9.4 at the file's 0.02 m/s; the
    emulated rig parks so, exit 0): the daemon test checks the CAN path and how the run ends,
    not the ramp. The emulator runs at SCHED_FIFO where allowed, so its answers to SYNC do
    not wait behind the other test workers (the backend, in this process, ages the TPDOs in
    SYNCs it sent, so its own waits never count).
    A daemon's loop runs without its spin before each deadline (``loop.spin_s: 0``): these
    judge what crosses the bus, not when, and the spin held ~30 % of a core for nothing."""
    port = _free_port()
    rig = tmp_path / "can-emulated.yaml"
    text = EMULATED.read_text().replace("port: 29536", f"port: {port}")
    text = text.replace("\nloop:\n", "\nloop:\n  spin_s: 0.0\n", 1)
    assert "spin_s: 0.0" in text
    short_park(rig, text)
    cmd = [*CLI, "emulate", "can", "--config", str(rig), "--rt-priority", "40", *options]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    banner = proc.stdout.readline()
    while banner.startswith("emulate can: cannot set SCHED_FIFO"):
        banner = proc.stdout.readline()
    assert f"socketcand on 127.0.0.1:{port}" in banner, banner
    assert "49 % nominal" in banner
    try:
        yield rig, proc
    finally:
        proc.terminate()
        proc.wait(10)


@pytest.fixture
def emulated(tmp_path: Path) -> Iterator[Path]:
    with _emulator(tmp_path) as (rig, _):
        yield rig


def _ticks(backend: CanBackend, count: int, valve_v: np.ndarray) -> list[Status]:
    volts, statuses = np.zeros(6), []
    for _ in range(count):
        statuses.append(backend.read(volts) | backend.write(valve_v))
        time.sleep(0.001)
    return statuses


def _open_backend(rig: Path) -> CanBackend:
    config = load(rig)
    backend = CanBackend(config.hal.params, rig_io(config))
    backend.open()
    backend.enable()
    return backend


def test_the_backend_drives_the_emulated_rig_over_python_can_s_socketcand_client(emulated):
    backend = _open_backend(emulated)
    try:
        volts = np.zeros(6)
        assert backend.read(volts) == Status.OK
        start = volts.copy()
        extend = np.array(backend.rig.valve_null_v) + 2.0
        statuses = _ticks(backend, 300, extend)
        assert statuses.count(Status.OK) > 250
        backend.read(volts)
        assert np.all(volts - start > 0.05)  # every leg extended: commands and sensors flow
    finally:
        backend.close()


def test_the_backend_on_the_socketcand_client_starts_no_thread_in_the_loop_process(emulated):
    config = load(emulated)
    backend = CanBackend(config.hal.params, rig_io(config))
    threads, tasks = threading.active_count(), len(os.listdir("/proc/self/task"))
    backend.open()
    try:
        backend.enable()
        _ticks(backend, 50, np.array(backend.rig.valve_null_v))
        assert threading.active_count() == threads
        assert len(os.listdir("/proc/self/task")) == tasks
    finally:
        backend.close()


def test_emulate_can_refuses_a_rig_file_that_is_not_on_socketcand():
    result = subprocess.run([*CLI, "emulate", "can", "--config", "config/can.yaml"], cwd=ROOT,
                            capture_output=True, text=True, timeout=60)  # fmt: skip
    assert result.returncode == 2
    assert "hal.backend must be can with interface: socketcand" in result.stderr


def test_emulate_can_refuses_a_bad_fault_spec_naming_the_rig_file_and_what_is_wrong():
    result = subprocess.run([*CLI, "emulate", "can", "--config", "config/can-emulated.yaml",
                             "--inject", "1:drop:0x202:3"], cwd=ROOT, capture_output=True,
                            text=True, timeout=60)  # fmt: skip
    assert result.returncode == 2
    assert result.stderr.strip() == (
        "emulate can: config/can-emulated.yaml: --inject '1:drop:0x202:3': 0x202 is not a "
        "TPDO of the map (0x281, 0x381)"
    )


def test_the_daemon_runs_on_the_can_path_against_the_emulator_and_ends_with_valves_null(
    emulated,
):
    """Real time across three processes on a shared VM: a stall of the emulator (other jobs'
    real-time loops, RT throttling) can end the run in a fault at any point; the lockstep
    closed-loop tests hold the tracking figures. It must run on CAN and end null either way,
    and the backend's bus load at open is in the log.
    """
    result = subprocess.run([*CLI, "run", "--config", str(emulated), "--motion", "demo",
                             "--duration", "1"], cwd=ROOT, capture_output=True, text=True,
                            timeout=120)  # fmt: skip
    out = result.stdout
    assert "backend can" in out, out + result.stderr
    assert '"event": "loop_running"' in result.stderr + out
    notes = [json.loads(x)["text"] for x in out.splitlines() if '"event": "backend_note"' in x]
    assert any(n.startswith("bus load at 1000 kbit/s and 1000 Hz: 49 % nominal") for n in notes)
    last = out.strip().splitlines()[-1]
    if result.returncode == 0:
        assert last == "result: parked; valves null, exit 0"
    else:
        assert result.returncode == 1 and last.startswith("result: FAULT"), out
        assert last.endswith("valves null, exit 1")


def test_an_injected_emcy_reaches_the_backend_as_a_read_fault_naming_it(tmp_path):
    with _emulator(tmp_path, "--inject", "0.2:emcy:2:0x3210") as (rig, proc):
        backend = _open_backend(rig)
        try:
            statuses = _ticks(backend, 600, np.array(backend.rig.valve_null_v))
        finally:
            backend.close()
    assert statuses[0] & Status.READ_FAILED == 0
    assert statuses[-1] & Status.READ_FAILED
    assert "EMCY from node 2" in backend.last_error()
    assert "emulate can: injected 0.2 s: emcy:2:0x3210" in proc.stdout.read()


def test_injected_lost_tpdos_hold_their_channels_short_of_a_timeout(tmp_path):
    with _emulator(tmp_path, "--inject", "0.1:drop:0x381:20") as (rig, _):
        backend = _open_backend(rig)
        volts, held, statuses = np.zeros(6), [], []
        try:
            for _ in range(500):
                statuses.append(backend.read(volts))
                held.append(list(backend.held_reads))
                backend.write(np.array(backend.rig.valve_null_v))
                time.sleep(0.001)
        finally:
            backend.close()
    longest = np.max(held, axis=0)
    assert np.all(longest[4:] >= 20) and np.all(longest[:4] < 20)  # TPDO3: channels 5 and 6
    assert not any(status & Status.TIMEOUT for status in statuses), backend.errors()


def test_a_client_that_closes_cleanly_is_not_reported_as_dropped(tmp_path):
    """Issue 29: `client dropped: [Errno 32] Broken pipe` on every clean exit of the daemon."""
    with _emulator(tmp_path) as (rig, proc):
        backend = _open_backend(rig)
        _ticks(backend, 50, np.array(backend.rig.valve_null_v))
        backend.close()
        time.sleep(0.5)  # heartbeats to the closed socket: EPIPE at the emulator
        proc.terminate()
        out, _ = proc.communicate(10)
    assert "client dropped" not in out, out
    assert "SYNCs served" in out
