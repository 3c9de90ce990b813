"""``bench soak`` (issue 28): the demo back to back, and the truth it judges the learned
feedforward gains against.

Short form by default (two demos on the nominal rig); ``STEWARTD_SOAK=1`` runs the issue's
10 minutes on every row of ``bench robustness``.
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controller.bench import closed_loop as cl
from controller.bench import soak as sk
from controller.bench.robustness import sine
from controller.config.load import load
from controller.ipc.protocol import COL_Y
from hal.schema import N_CHANNELS

SOAK = os.environ.get("STEWARTD_SOAK") == "1"
ROOT = Path(__file__).resolve().parents[2]
CONFIG = load(ROOT / "config" / "sim-upright.yaml")  # the rig its soaks were measured on
DOCKING = load(ROOT / "config" / "sim.yaml")


@pytest.mark.parametrize("path", ["config/can.yaml", "config/no-such-rig.yaml"])
def test_a_soak_of_a_rig_that_is_not_a_loadable_simulated_one_is_refused_naming_it(
    path: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert sk.run(str(ROOT / path), ["--minutes", "0.01"]) == 2
    out = capsys.readouterr().out
    assert path in out and ("needs hal.backend: sim" in out or "cannot read" in out)


def test_the_unloaded_nonlinear_leg_moves_at_the_papers_speed_per_volt() -> None:
    cyl = DOCKING.hal.params.cylinder
    extend, retract = sk.nonlinear_speed_gain(DOCKING, 0.0)
    assert extend == pytest.approx(cyl.ku_m3_per_v_s / cyl.ap_extend_m2, rel=1e-9)
    assert retract == pytest.approx(cyl.ku_m3_per_v_s / cyl.ap_retract_m2, rel=1e-9)


def test_a_load_against_extension_slows_extending_and_speeds_retracting() -> None:
    extend0, retract0 = sk.nonlinear_speed_gain(DOCKING, 0.0)
    extend, retract = sk.nonlinear_speed_gain(DOCKING, 2000.0)
    assert extend < 0.95 * extend0 and retract > 1.05 * retract0


def test_the_truth_of_each_legs_feedforward_gain_is_inverse_to_its_valve_gain() -> None:
    gains = (0.85, 1.15, 0.95, 1.05, 0.9, 1.1)
    rig = replace(DOCKING, hal=replace(DOCKING.hal, params=replace(DOCKING.hal.params,
                                                                   valve_gain=gains)))  # fmt: skip
    load_n = np.full(N_CHANNELS, 1500.0)
    nominal, truth = sk.truth(DOCKING, None, load_n), sk.truth(rig, None, load_n)
    assert truth[:, :2] == pytest.approx(nominal[:, :2] / np.array(gains)[:, None])


def test_stream_hands_over_the_rows_that_run_traces() -> None:
    seen: list[np.ndarray] = []
    fault, _ = cl.stream(CONFIG, sine(0.02), 1.5, lambda rows: seen.append(rows.copy()))
    trace = cl.run(CONFIG, sine(0.02), 1.5)
    streamed = np.concatenate(seen)[:, COL_Y : COL_Y + N_CHANNELS]
    assert fault == "" and streamed.shape == trace.y_m.shape
    assert np.array_equal(streamed, trace.y_m)


def test_a_short_soak_reports_each_demo_and_every_legs_learned_gains_against_truth() -> None:
    result = sk.soak(CONFIG, 2 * 10.0 / 60.0)
    assert result.fault == "" and len(result.demo_max_m) == 2
    assert 0.0 < result.demo_max_m.min() < 2e-3
    assert np.all((result.lo <= result.theta_end) & (result.theta_end <= result.hi))
    assert sk.truth_table(result).count("    leg ") == N_CHANNELS


@pytest.mark.slow
@pytest.mark.skipif(not SOAK, reason="10 simulated minutes a row: STEWARTD_SOAK=1")
@pytest.mark.parametrize("row", list(sk.rows(CONFIG)))
def test_a_10_minute_soak_of_the_demo_meets_its_floors(row: str) -> None:
    config, schedule = sk.rows(CONFIG)[row]
    result = sk.soak(config, 10.0, row, schedule)
    failed = [c.line() for c in sk.soak_checks(result) if not c.ok]
    assert failed == [], sk.truth_table(result)
