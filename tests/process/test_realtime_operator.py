"""With the real-time loop: a recording and socket abuse leave the loop and a calm client alone.

The tests share one real-time daemon on the simulated rig, engaged and holding. By default (a
few seconds) they check what does not depend on the machine's load: a recording at 1 kHz is
whole (no row lost, every tick), the abused daemon stays ENGAGED with no fault, the loop kept
ticking and an operator already connected is answered. ``STEWARTD_SOAK=1`` runs the issue's
10-minute recording and a minute of abuse, and adds the comparison of overrun counts: the
phase with the load (a recording; a flooding, connection-hoarding, megabyte-sending,
vanishing client) against a phase of the same length without it, in the same run. A VM stalls
now and then whatever we do, so "unchanged" is read as "no more than the quiet phase plus its
own noise": at most twice the quiet count plus 3 (counts that mean something only on a
machine otherwise quiet: marked serial, `make test` runs them alone).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from test_operator import SIM, Rig

from controller.companion.recorder import read_recording
from controller.ctl import Client
from controller.ipc.protocol import COL_TICK

SOAK = os.environ.get("STEWARTD_SOAK") == "1"
RECORD_S = 600.0 if SOAK else 3.0
ABUSE_S = 60.0 if SOAK else 3.0

# The soak form is judged on overrun counts: `make test` runs it alone, after the parallel part.
# The default form has no timing verdict (whole recording, ENGAGED, the loop at >= half its
# rate, every calm reply): it runs in the parallel part, where its SCHED_FIFO loop's spin
# costs the other worker a share of a core for a few seconds, not the suite those seconds alone.
pytestmark = [pytest.mark.serial] if SOAK else []


def overruns(rig: Rig) -> int:
    return rig.status()["loop"]["overruns"]


def within_noise(loaded: int, quiet: int) -> bool:
    return loaded <= 2 * quiet + 3


def stall_tolerant_rig(tmp_path: Path) -> str:
    """config/sim.yaml with loop.overrun_fault_ms 1000 (default form only): at the start of
    the abuse beside two CPU hogs, a run of late ticks (none later than 5.6 ms) spanned
    50 ms and latched OVERRUN at 0.050 s behind (quiet beside the same hogs: 2 × 15 s, no
    fault). Overruns are the soak's to judge; the default form judges the loop's ticks."""
    data = yaml.safe_load(Path(SIM).read_text())
    data["loop"]["overrun_fault_ms"] = 1000.0
    path = tmp_path / "sim-stall-tolerant.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


@pytest.fixture(scope="module")
def realtime_rig(tmp_path_factory: pytest.TempPathFactory):
    """One engaged daemon for both tests (a daemon's start is two interpreters, ~1 CPU-s):
    each leaves it ENGAGED without a fault, or fails saying why."""
    tmp_path = tmp_path_factory.mktemp("realtime")
    r = Rig(tmp_path) if SOAK else Rig(tmp_path, config=stall_tolerant_rig(tmp_path))
    r.ok("engage")
    r.wait_state("ENGAGED")
    if SOAK:
        time.sleep(1.0)  # overruns of the engage itself are no phase's
    yield r
    r.client.close()
    r.kill()


def engaged_without_fault(rig: Rig) -> None:
    """ENGAGED; else the fault with its value and the daemon's worst stall, for the report."""
    status = rig.status()
    if status["state"] == "ENGAGED":
        return
    records = rig.records()
    faults = [r for r in records if r["event"] == "fault"]
    late = max((r["late_s"] for r in records if r["event"] == "overrun"), default=0.0)
    raise AssertionError(f"{status['state']}: {status.get('fault_text')}; fault records"
                         f" {faults}; the loop's longest stall {1e3 * late:.1f} ms")  # fmt: skip


@pytest.mark.slow
def test_a_recording_at_1_khz_loses_no_row_and_adds_no_overruns(realtime_rig: Rig):
    rig = realtime_rig
    if not SOAK:
        _record(rig, "short.csv.gz")
        engaged_without_fault(rig)
        return
    # Up to three tries of (quiet, recording): one VM stall in one window is not the recording
    # (two tries failed 1 full run in 4: 16 vs 4 then 7 vs 0, with quiet windows of 0-12
    # overruns alone); a recording that disturbs the loop does it in every try. Every try's
    # recording must be whole.
    results = []
    for attempt in range(3):
        start = overruns(rig)
        time.sleep(RECORD_S)
        quiet = overruns(rig) - start
        start = overruns(rig)
        _record(rig, f"soak{attempt}.csv.gz")
        loaded = overruns(rig) - start
        print(f"overruns: {quiet} quiet, {loaded} recording")
        results.append((loaded, quiet))
        if within_noise(loaded, quiet):
            break
    assert within_noise(*results[-1]), results
    engaged_without_fault(rig)


def _record(rig: Rig, name: str) -> None:
    """Record RECORD_S of loop time into ``name`` (the daemon's record_dir, the only place it
    records) and check the file: every row, every tick, nothing lost."""
    out = rig.state_dir / "recordings" / name
    rig.ok("record", action="start", file=name)
    # until RECORD_S of rows are in (the recording's own count, not the wall clock: a loaded
    # companion drains the loop's ring up to ~0.5 s late), with a wall-clock guard
    deadline = time.monotonic() + 60 + 2 * RECORD_S
    while (now := rig.status()["recording"])["rows"] < RECORD_S * 1000:
        assert time.monotonic() < deadline, now
        time.sleep(0.1)
    info = rig.ok("record", action="stop")
    print(f"recording: {info['rows']} rows, {info['lost']} lost")
    assert info["lost"] == 0
    assert info["rows"] >= RECORD_S * 1000
    _, rows = read_recording(out)
    assert len(rows) == info["rows"]
    assert np.all(np.diff(rows[:, COL_TICK]) == 1)


def _flood(path: Path, stop: threading.Event) -> None:
    """Requests as fast as the socket takes them, replies never read."""
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.connect(str(path))
    sock.settimeout(0.05)
    burst = b'{"v": 1, "cmd": "status"}\n' * 200
    while not stop.is_set():
        with contextlib.suppress(TimeoutError, BlockingIOError, BrokenPipeError, OSError):
            sock.send(burst)
    sock.close()


def _abuse(path: Path, stop: threading.Event) -> None:
    """100 idle connections, a 1 MB line, and clients that vanish mid-request, repeatedly."""
    hoard = []
    for _ in range(100):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        with contextlib.suppress(OSError):
            s.connect(str(path))
            hoard.append(s)
    big = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    big.connect(str(path))
    big.settimeout(5)
    with contextlib.suppress(OSError):
        big.sendall(b'{"v": 1, "cmd": "play", "motion": "' + b"x" * (1 << 20) + b'"}\n')
    while not stop.is_set():
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        with contextlib.suppress(OSError):
            s.connect(str(path))
            s.send(b'{"v": 1, "cmd": "sta')
        s.close()
        time.sleep(0.01)
    for s in [*hoard, big]:
        s.close()


def _calm_latencies(client: Client, seconds: float) -> list[float]:
    """Reply times of a status request every 0.1 s from an operator already connected."""
    out = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        t = time.monotonic()
        assert client.request("status")["ok"]
        out.append(time.monotonic() - t)
        time.sleep(0.1)
    return out


@pytest.mark.slow
def test_socket_abuse_disturbs_neither_the_loop_nor_a_calm_client(realtime_rig: Rig):
    rig = realtime_rig
    path = rig.socket
    if not SOAK:
        ticks = rig.status()["loop"]["ticks"]
        _, _, latency, wall_s = _abuse_trial(rig, path, quiet=False)
        engaged_without_fault(rig)
        # The loop kept its rate (a stall of the VM costs ms, a starved loop seconds), and
        # the operator was answered all along: _calm_latencies asserts every reply, each
        # within the client's 30 s (a wedged or refusing companion fails there). How fast is
        # the soak's verdict: on a loaded machine (load 13, daemons at nice -10 beside it)
        # the replies took 2-10 s, against < 1 s quiet.
        assert rig.status()["loop"]["ticks"] - ticks >= 0.5 * wall_s * 1000
        print(f"calm replies during the abuse: {latency}")
        return
    # Two tries of (quiet, abused): one VM stall (4-25 ms here) in one window is not the
    # abuse; abuse that disturbs the loop does it in both.
    results = []
    for _ in range(2):
        quiet, loaded, abused_latency, _ = _abuse_trial(rig, path)
        assert max(abused_latency) < 1.0
        engaged_without_fault(rig)
        results.append((loaded, quiet))
        if within_noise(loaded, quiet):
            break
    assert within_noise(*results[-1]), results


def _abuse_trial(rig: Rig, path: Path, quiet: bool = True) -> tuple[int, int, list[float], float]:
    """(overruns quiet, overruns abused, calm reply times abused, abused wall seconds) of one
    pair of windows (the abused one alone if not ``quiet``)."""
    calm = Client(path, timeout_s=30)  # the operator connected before the abuse starts
    start = overruns(rig)
    quiet_latency = _calm_latencies(calm, ABUSE_S) if quiet else [math.nan]
    quiet_count = overruns(rig) - start
    stop = threading.Event()
    threads = [threading.Thread(target=f, args=(path, stop), daemon=True) for f in (_flood, _abuse)]
    start, began = overruns(rig), time.monotonic()
    for t in threads:
        t.start()
    try:
        abused_latency = _calm_latencies(calm, ABUSE_S)
    finally:
        stop.set()
        for t in threads:
            t.join(30)
        calm.close()
    wall_s = time.monotonic() - began
    loaded = overruns(rig) - start
    print(json.dumps({"overruns_quiet": quiet_count, "overruns_abused": loaded,
                      "calm_p50_ms_quiet": 1e3 * float(np.median(quiet_latency)),
                      "calm_p50_ms_abused": 1e3 * float(np.median(abused_latency)),
                      "calm_max_ms_abused": 1e3 * max(abused_latency)}))  # fmt: skip
    return quiet_count, loaded, abused_latency, wall_s
