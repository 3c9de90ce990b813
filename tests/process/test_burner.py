"""The burner of the real-time comparison runs as a process placed as the emulator is."""

from __future__ import annotations

import os
import subprocess
import time

from controller.bench import backend_realtime
from controller.bench.burner import Burner


def test_a_burner_takes_the_cpu_set_of_the_process_it_stands_in_for_and_uses_cpu_time() -> None:
    cpu = min(os.sched_getaffinity(0))
    stand_in = subprocess.Popen(["sleep", "30"])
    try:
        os.sched_setaffinity(stand_in.pid, {cpu})
        with Burner(500.0, stand_in.pid) as b:
            time.sleep(0.5)
            assert os.sched_getaffinity(b._proc.pid) == {cpu}
    finally:
        stand_in.kill()
        stand_in.wait()
    assert b.cpu_s > 0.0
    assert b._proc is None


def test_a_pieces_child_cpu_time_is_what_the_child_reports_without_the_burner() -> None:
    """The real-time child is a fork server's (timing._context), not ours: its CPU time is
    the one it sends back, and the burner, our child, stays out of it."""

    def run() -> dict:
        time.sleep(0.5)
        return {"busy_s": None, "cpu_s": 0.25}

    out = backend_realtime._accounted(run, 0.5, os.getpid(), Burner(500.0, os.getpid()))
    piece = out["piece"]
    assert piece.burner_s > 0.0
    assert piece.child_s == 0.25
