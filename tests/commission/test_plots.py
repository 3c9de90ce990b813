"""Commissioning's plots: drawn with the optional plot extra, said to be missing without it."""

from __future__ import annotations

import numpy as np
import pytest

from controller.commission.identify import Estimate, RampBand, VelocityLine
from controller.commission.procedure import LegResult, Result
from controller.commission.report import write
from controller.config.load import load
from tests.conftest import SIM_YAML


def _result() -> Result:
    f = np.array([1.0, 2.0, 4.0, 8.0])
    h = 1.0 / (1.0 + 1j * f / 3.0)
    u = np.linspace(0.5, 3.0, 50)
    line = VelocityLine(Estimate(0.01, 1e-4), Estimate(0.4, 0.01), 0.5, 0.02, 50, u,
                        0.01 * (u - 0.4), 0.05)  # fmt: skip
    leg = LegResult(2, extend=line, bandwidth_hz=Estimate(3.0, 0.1), closed_loop=(f, h, h))
    return Result(load(SIM_YAML), True, ("gain", "bandwidth"), [leg])


def test_the_bode_and_gain_plots_are_written_with_the_plot_extra(tmp_path):
    pytest.importorskip("matplotlib")
    write(tmp_path, _result(), None, "a test")
    assert (tmp_path / "bode_leg3.png").stat().st_size > 1000
    assert (tmp_path / "gain_leg3.png").stat().st_size > 1000
    assert "Plots: `bode_leg3.png`, `gain_leg3.png`" in (tmp_path / "report.md").read_text()


def test_the_ramps_plot_shows_the_speed_against_the_command_with_the_fitted_band(tmp_path):
    pytest.importorskip("matplotlib")
    result = _result()
    e = np.linspace(-0.4, 0.3, 200)
    v = -0.0006 + 0.007 * np.maximum(e + 0.09, 0.0) + 0.018 * np.minimum(e + 0.29, 0.0)
    result.legs[0].ramp = RampBand(Estimate(0.1, 0.001), Estimate(-0.19, 0.001),
                                   Estimate(-0.1, 0.001), (-0.29, -0.09), -0.0006,
                                   (0.007, 0.018), 0.012, 6e-5, (e, v))  # fmt: skip
    write(tmp_path, result, None, "a test")
    assert (tmp_path / "ramps_leg3.png").stat().st_size > 1000
    assert "`ramps_leg3.png`" in (tmp_path / "report.md").read_text()


def test_without_matplotlib_the_report_says_how_to_get_the_plots(tmp_path, no_matplotlib):
    write(tmp_path, _result(), None, "a test")
    assert not list(tmp_path.glob("*.png"))
    assert "pip install 'stewartd[plot]'" in (tmp_path / "report.md").read_text()


def test_the_open_loop_plot_marks_the_phase_margin_where_the_margin_test_ran(tmp_path):
    pytest.importorskip("matplotlib")
    result = _result()
    f = np.array([4.0, 10.0, 20.0, 40.0])
    result.legs[0].loop_gain = (f, 15.0 / (1j * f * (1.0 + 1j * f / 30.0)))
    result.legs[0].phase_margin_deg = Estimate(70.0, 2.0)
    result.legs[0].crossover_hz = Estimate(13.0, 1.0)
    write(tmp_path, result, None, "a test")
    assert (tmp_path / "open_leg3.png").stat().st_size > 1000
    assert "`open_leg3.png`" in (tmp_path / "report.md").read_text()
