"""``stewartd bench console``: overruns with and without the console, in the same run.

Short form by default (two windows of 1 s: the harness works, the page draws ~30 rows/s, its
rate over the window as counted);
``STEWARTD_SOAK=1`` runs the issue's 10 minutes (10 windows of 60 s) and checks that the
windows with the console open have no more overruns than those without. The numbers are a
benchmark's (docs/results.md), not a timed unit test.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest
import yaml

pytest.importorskip("playwright.sync_api", reason="playwright missing: pip install -e '.[test]'")

from controller.console import bench
from controller.console.browser import missing_browser

SIM_YAML = Path(__file__).resolve().parents[2] / "config" / "sim.yaml"
SOAK = os.environ.get("STEWARTD_SOAK") == "1"
WINDOWS, SECONDS = (10, 60.0) if SOAK else (2, 1.0)

# Judged on the page's drawing rate: `make test` runs it alone, after the parallel part.
pytestmark = [
    pytest.mark.serial,
    pytest.mark.skipif(missing_browser() is not None, reason=str(missing_browser())),
]


@pytest.mark.slow
def test_the_console_bench_counts_overruns_with_and_without_the_page_drawing(
    capsys, tmp_path: Path
) -> None:
    # The fastest engage/park ramp allowed: the daemon parks at the end in 2 s, not 9.
    data = yaml.safe_load(SIM_YAML.read_text())
    data["motion"]["ramp_speed_m_s"] = 0.1
    rig = tmp_path / "sim.yaml"
    rig.write_text(yaml.safe_dump(data))
    assert bench.run(str(rig), ["--windows", str(WINDOWS), "--seconds", str(SECONDS)]) == 0
    out = capsys.readouterr().out
    rows = re.findall(r"^\s+\d+\s+(with|without)\s+([\d.]+)\s+(\d+)\s+(\d+)\s+([\d.]+)", out, re.M)
    assert [r[0] for r in rows] == ["without", "with"] * (WINDOWS // 2)
    drawn = [float(r[4]) for r in rows if r[0] == "with"]
    assert min(drawn) > 15.0  # the page really was drawing the traces (~30 rows/s)
    if SOAK:
        overruns = {
            side: sum(int(r[2]) for r in rows if r[0] == side) for side in ("with", "without")
        }
        assert overruns["with"] <= overruns["without"], out


def test_the_drawing_bench_says_not_met_and_exits_non_zero_below_30_frames_a_second(
    capsys,
) -> None:
    def window(console: bool, fps: float, ms: float | None) -> dict:
        return {"console": console, "fps": fps, "animation_fps": 60.0, "rows_s": 60.0,
                "ms_a_frame": ms, "load": 12.0}  # fmt: skip

    fast = [window(False, 0.0, None), window(True, 39.0, 3.5), window(True, 31.0, 4.0)]
    assert bench.draw_verdict(fast) == 0
    assert "median 35.0 frames/s, worst 31.0" in capsys.readouterr().out
    slow = [window(False, 0.0, None), window(True, 29.0, 3.5), window(True, 22.0, 3.5)]
    assert bench.draw_verdict(slow) == 1
    assert "NOT MET" in capsys.readouterr().out
    costly = [window(False, 0.0, None), window(True, 39.0, 7.0)]
    assert bench.draw_verdict(costly) == 1
