"""The platform's pose error (issue 27 §4): FK of the measured legs against FK of the leg
references, in the run summary, the status reply and `bench paper`."""

from __future__ import annotations

import numpy as np
import pytest

from controller.bench import closed_loop as harness
from controller.bench.paper import pose_error as paper_pose_error
from controller.companion.report import TelemetrySummary, format_report
from controller.companion.status import pose_error
from controller.ipc import protocol as shm
from hal.kinematics import Kinematics


def _engaged_rows(kin: Kinematics, measured: list[float], commanded: list[float], n: int):
    rows = np.zeros((n, shm.N_COLUMNS))
    rows[:, shm.COL_STATE] = shm.LoopState.ENGAGED
    rows[:, shm.COL_Y : shm.COL_Y + 6] = kin.leg_outputs(measured)
    rows[:, shm.COL_R : shm.COL_R + 6] = kin.leg_outputs(commanded)
    return rows


def test_the_run_summary_reports_the_pose_error_of_the_measured_legs(sim_config) -> None:
    kin = Kinematics(sim_config.geometry)
    home = list(sim_config.geometry.home.as_tuple())
    off = list(home)
    off[0] += 0.0005  # 0.5 mm sway
    off[5] += 0.002  # 2 mrad yaw
    summary = TelemetrySummary(kin, tuple(home))
    summary.add(_engaged_rows(kin, off, home, 25))
    m, rad = summary.pose_error_max
    assert summary.pose_samples == 3  # rows 0, 10, 20
    assert m == pytest.approx(0.0005, abs=1e-8)
    assert rad == pytest.approx(0.002, abs=1e-8)
    assert "pose error (FK of y − FK of r, every 10 ticks): max 0.500 mm, 2.000 mrad" in (
        format_report("run", summary, {})
    )


def test_the_summary_samples_every_tenth_engaged_row_across_drains(sim_config) -> None:
    kin = Kinematics(sim_config.geometry)
    home = list(sim_config.geometry.home.as_tuple())
    summary = TelemetrySummary(kin, tuple(home))
    for _ in range(5):
        summary.add(_engaged_rows(kin, home, home, 7))  # 35 rows: 0, 10, 20, 30
    assert summary.pose_samples == 4
    assert summary.pose_error_max == pytest.approx((0.0, 0.0), abs=1e-9)


def test_the_status_pose_error_is_the_distance_of_measured_from_commanded() -> None:
    error = pose_error([0.003, 0.004, 1.0, 0.0, 0.0, 0.001], [0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    assert error == pytest.approx({"mm": 5.0, "mrad": 1.0})
    assert pose_error(None, [0.0] * 6) is None


def test_bench_paper_reports_the_worst_pose_error_of_a_run(sim_config) -> None:
    trace = harness.run(sim_config, harness.step_reference(0.05, 0.0, 0.002), 0.3)
    mm, mrad = paper_pose_error(sim_config, trace)
    assert 0.5 < mm < 3.0  # the 2 mm heave step, before the legs follow it
    assert mrad < 1.0
