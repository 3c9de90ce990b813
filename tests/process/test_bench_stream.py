"""``stewartd bench stream``: the packet → reference bench runs, reports and judges its floor."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import yaml

from controller.bench.stream import FLOOR_P99_US, report

ROOT = Path(__file__).resolve().parents[2]
COUNTS = {"frames_ok": 900, "superseded": 100, "malformed": 0, "stale": 0, "jumped": 0,
          "rejected": 0}  # fmt: skip
ALONE = {"packets": 1000, "p50_us": 500.0, "p99_us": 990.0, "max_us": 1200.0}


def _daemon(p99_us: float, sent: int = 1000) -> dict:
    return {"packets": 900, "p50_us": 600.0, "p99_us": p99_us, "max_us": 2500.0, "sent": sent,
            "counters": COUNTS}  # fmt: skip


def test_a_p99_over_the_floor_is_not_met():
    lines, met = report(ALONE, _daemon(FLOOR_P99_US + 1))
    assert not met and any("NOT MET" in line and "p99" in line for line in lines)


def test_no_packet_reaching_the_loop_is_not_met():
    assert not report(ALONE, _daemon(math.nan))[1]


def test_a_datagram_never_judged_is_not_met():
    lines, met = report(ALONE, _daemon(1500.0, sent=1001))
    assert not met and "(1000 of 1001)" in lines[-1]


def test_within_both_floors_is_met():
    assert report(ALONE, _daemon(1500.0))[1]


def test_the_bench_runs_against_a_live_daemon_and_exits_by_its_floors(tmp_path: Path):
    """The short form: 0.5 s a row (500 datagrams each: the bench's whole path, its p99 the
    5th worst). Its verdict depends on the machine's load (exit 0 or 1), so the test judges
    only that the verdict and the exit agree; 2 would be a bench that could not run. The
    fastest park ramp allowed: the daemon parks at the end in about 2 s, not 9 (the ramp is
    no part of the bench)."""
    data = yaml.safe_load((ROOT / "config" / "sim.yaml").read_text())
    data["motion"]["ramp_speed_m_s"] = 0.1
    rig = tmp_path / "sim.yaml"
    rig.write_text(yaml.safe_dump(data))
    run = subprocess.run([sys.executable, "-m", "controller.cli", "bench", "stream", "--config",
                          str(rig), "--seconds", "0.5"],
                         capture_output=True, text=True, timeout=600)  # fmt: skip
    assert run.returncode in (0, 1), run.stdout + run.stderr
    assert "machine alone" in run.stdout and "stewartd" in run.stdout
    assert ("NOT MET" in run.stdout) == (run.returncode == 1)
