"""The README's sample of ``make run``'s summary is what ``stewartd run`` prints (issue 30 §3)."""

from __future__ import annotations

import itertools
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from controller.companion.plan import Plan, run_report
from controller.companion.report import ChannelError, TelemetrySummary

README = (Path(__file__).resolve().parents[2] / "README.md").read_text()


def shape(lines: list[str]) -> list[str]:
    """Each line with its numbers (and the spaces before them) as " #", a run of alike lines
    (the legs; the README elides legs 2-6 as "...") as one."""
    masked = (re.sub(r"\s*[+-]?\d+(\.\d+)?", " #", line) for line in lines if line.strip() != "...")
    return [line for line, _ in itertools.groupby(masked)]


def test_the_readmes_make_run_sample_is_what_run_prints_line_for_line(sim_config) -> None:
    sample = re.search(r"```\n(stewartd run: .*?)\n```", README, re.S)
    assert sample, "the README has no sample of make run's summary"
    leg = ChannelError(1, 0.186, 0.762, 0.686, 0.174)
    summary = TelemetrySummary()  # what run sums, with a run's figures in place of rows
    summary.tracked_rows, summary.rows, summary.pose_samples = 10033, 19420, 1003
    summary.pose_error_max = (0.000237, 0.000403)
    summary.adaptation = np.full_like(summary.adaptation, 0.5)
    summary.tracking = lambda: [leg] * 6
    summary.timing_us = lambda: {"wake_p50_us": 2, "wake_p99_us": 25, "compute_p50_us": 134,
                                 "compute_p99_us": 322}  # fmt: skip
    stats = {"ticks": 19420, "overruns": 82, "misses": 90, "telemetry_dropped": 0}
    view = SimpleNamespace(fault_text=None, fault=0)
    printed = run_report(Plan("demo", None), sim_config, view, summary, stats,
                         lockstep=False, signal_name=None, code=0)  # fmt: skip
    assert shape(sample.group(1).splitlines()) == shape(printed.splitlines())
