"""`stewartctl estop` reaches the valves whatever the companion is doing (issue 25 §3).

On main the e-stop went through the companion's poll: whatever delayed that poll (a long
file's check, a recording beside CPU hogs, the companion's share of a loaded machine)
delayed the e-stop too (``stewartd bench estop``: p99 51.4 ms and 474 ms). The worst case of
all of them, made on purpose: the companion's main thread gets no CPU (SCHED_IDLE, pinned
to a core a busy process holds), while ``stewartctl estop`` is timed against the real-time
daemon's loop. Its own threads (the stream's, a native pulse) keep their scheduling.
Marked serial: a SCHED_FIFO loop and a CPU hog, run alone by ``make test``.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from test_operator import Rig, another_rig

from controller import ctl

pytestmark = pytest.mark.serial


@pytest.fixture
def engaged(tmp_path: Path) -> Iterator[Rig]:
    rig = Rig(tmp_path, config=another_rig(tmp_path))
    try:
        rig.ok("engage")
        rig.wait_state("ENGAGED")
        yield rig
    finally:
        rig.kill()


@contextlib.contextmanager
def _no_cpu_for(pid: int) -> Iterator[None]:
    """``pid``'s main thread at SCHED_IDLE on one core, a busy process pinned beside it."""
    core = min(os.sched_getaffinity(0))
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    affinity = os.sched_getaffinity(pid)
    policy, param = os.sched_getscheduler(pid), os.sched_getparam(pid)
    try:
        os.sched_setaffinity(hog.pid, {core})
        os.sched_setaffinity(pid, {core})
        os.sched_setscheduler(pid, os.SCHED_IDLE, os.sched_param(0))
        yield
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.sched_setscheduler(pid, policy, param)
            os.sched_setaffinity(pid, affinity)
        hog.kill()
        hog.wait(30)


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to starve another process")
def test_stewartctl_estop_nulls_the_valves_while_the_companion_gets_no_cpu(engaged: Rig, capsys):
    with _no_cpu_for(engaged.proc.pid):
        started = time.monotonic()
        code = ctl.main(["--socket", str(engaged.socket), "estop"])
        took = time.monotonic() - started
    assert code == 0, capsys.readouterr()
    assert "accepted; state FAULT" in capsys.readouterr().out  # latched before the reply
    assert took < 0.5, f"{took:.3f} s"
    assert engaged.wait_state("FAULT")["fault"]["name"] == "ESTOP"
