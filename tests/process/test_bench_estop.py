"""`stewartd bench estop`, short form: a few e-stops per attack on a live real-time daemon.

The floor (p99 <= 50 ms, max <= 100 ms) is the bench's to judge on a quiet machine; here each
e-stop must latch (a finite latency) and come back well inside a second on a busy one. The
rig tolerates a second of late ticks (``loop.overrun_fault_ms``), as the other real-time
operator tests do: the bench gives a row up when OVERRUN latches at two engages running, and
overruns are the soak's to judge. (In the whole suite beside two CPU hogs, 2026-12-23, one row
was not set up; its reason was lost, since the test read the latencies first: it is asserted
first now.)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from controller.bench import estop
from controller.bench.estop import measure, report

SIM = str(Path(__file__).resolve().parents[2] / "config" / "sim.yaml")


def test_every_estop_latches_within_a_second_behind_idle_connections_a_udp_flood_and_a_restart(
    capsys, tmp_path
):
    data = yaml.safe_load(Path(SIM).read_text())
    data["loop"]["overrun_fault_ms"] = 1000.0
    rig = tmp_path / "sim.yaml"
    rig.write_text(yaml.safe_dump(data))
    results = measure(str(rig), ("quiet", "idle", "flood", "restart"), samples=3, big_rows=0)
    for row in results:
        assert "error" not in row, row
        assert np.isfinite(row["latencies_s"]).all(), row
        assert row["latencies_s"].max() < 1.0, row
    report(results)
    assert "40 idle connections per socket" in capsys.readouterr().out


def test_a_daemon_that_never_comes_up_ready_is_killed_not_left_holding_the_rig(
    monkeypatch, tmp_path
):
    """Beside two CPU hogs the bench's daemon once missed READY in 60 s; the bench raised
    and left it running, holding the rig's lock, so every later daemon of that test worker
    was refused ("already driven by a stewartd daemon")."""
    started = []
    popen = estop.subprocess.Popen

    def recording_popen(*args, **kwargs):
        started.append(popen(*args, **kwargs))
        return started[-1]

    def never_ready(self, done, timeout_s, after=""):
        raise RuntimeError("state READY never came")

    monkeypatch.setattr(estop.subprocess, "Popen", recording_popen)
    monkeypatch.setattr(estop.Daemon, "wait", never_ready)
    with pytest.raises(RuntimeError, match="never came"):
        estop.Daemon(tmp_path, SIM)
    assert len(started) == 1 and started[0].poll() is not None
