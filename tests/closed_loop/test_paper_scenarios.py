"""The scenarios of ``stewartd bench paper`` (PAPER §6) in short form, as correctness tests.

Lockstep is deterministic, so these check results, not timing. The floors are the issue's,
for ``fuzzy_mrac`` on the paper preset: the 10 mm step settles (2 % band) in < 0.8 s with
< 2 % overshoot and < 0.1 % steady error both ways, up and down within 10 %; under 2000 N its
steady error is below PID's (or it holds where PID latches a fault); on the six-leg 50 mm /
0.25 Hz sine max |y − y_m| < 0.5 mm.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from controller.bench import paper
from controller.config.load import load

ROOT = Path(__file__).resolve().parents[2]
PRESET = ROOT / "config" / "paper.yaml"
REALISTIC = ROOT / "config" / "sim.yaml"
SCENARIOS = {s.name: s for s in paper.SCENARIOS}
LAWS = paper.available_laws()


def _run(name: str, law: str, path: Path = PRESET, scale: float = 1.0) -> dict:
    job = paper.Job(name, law, "paper", str(path), 2.0, scale)
    return paper.run_job(job)


@pytest.fixture(scope="module")
def steps() -> list[dict]:
    rows = [_run(n, law) for n in ("step_up_10mm", "step_down_10mm") for law in LAWS]
    paper.add_asymmetry(rows)
    return rows


def _fuzzy(rows: list[dict], name: str) -> dict:
    return next(r for r in rows if r["scenario"] == name and r["law"] == "fuzzy_mrac")


@pytest.mark.parametrize("name", ["step_up_10mm", "step_down_10mm"])
def test_the_10mm_step_settles_within_0_8_s(steps, name) -> None:
    assert _fuzzy(steps, name)["settling_time_s"] < 0.8


@pytest.mark.parametrize("name", ["step_up_10mm", "step_down_10mm"])
def test_the_10mm_step_overshoots_less_than_2_percent(steps, name) -> None:
    assert _fuzzy(steps, name)["overshoot_pct"] < 2.0


@pytest.mark.parametrize("name", ["step_up_10mm", "step_down_10mm"])
def test_the_10mm_step_steady_error_is_below_0_1_percent(steps, name) -> None:
    assert _fuzzy(steps, name)["steady_state_error_pct"] < 0.1


def test_up_and_down_settling_times_are_within_10_percent_of_each_other(steps) -> None:
    assert _fuzzy(steps, "step_up_10mm")["asymmetry_pct"] <= 10.0
    assert _fuzzy(steps, "step_up_10mm")["asymmetry_pct"] == pytest.approx(
        _fuzzy(steps, "step_down_10mm")["asymmetry_pct"]
    )


def test_the_step_floors_are_judged_passed_in_the_report(steps) -> None:
    for name in ("step_up_10mm", "step_down_10mm"):
        ok, _ = paper.verdict(steps, SCENARIOS[name], "paper")
        assert ok is True


def test_under_2000n_fuzzy_mrac_holds_where_pid_latches_a_tracking_fault_at_the_step() -> None:
    """Through the daemon's loop, pid (judged against r) sags 1.3 mm under the load, so the
    raw 10 mm step puts it past the 10 mm tracking limit; fuzzy_mrac holds without a fault,
    at 0.27 % steady error (PID 13.2 % in the old harness, which had no supervisor)."""
    rows = [_run("load_step_2000n", law) for law in ("fuzzy_mrac", "pid")]
    fuzzy, pid = rows
    assert fuzzy["fault"] is None and fuzzy["steady_state_error_pct"] < 1.0
    assert pid["fault"].startswith("TRACKING_ERROR")
    assert paper.verdict(rows, SCENARIOS["load_step_2000n"], "paper")[0] is True


def test_the_six_leg_50mm_sine_follows_the_model_within_half_a_millimetre_on_every_leg() -> None:
    row = _run("six_sine_50mm_0.25hz", "fuzzy_mrac", scale=0.5)
    assert max(row["_leg_model_error_mm"]) < 0.5
    assert np.ptp(row["_plot"]["r_mm"]) > 95.0  # it really asked for ±50 mm


def test_the_square_wave_is_judged_on_both_its_up_and_its_down_steps() -> None:
    row = _run("square_10mm", "fuzzy_mrac")
    assert all(t > 0.0 for t in row["_up_settle_s"] + row["_down_settle_s"])
    rows = [row]
    paper.add_asymmetry(rows)
    assert 0.0 <= rows[0]["asymmetry_pct"] < 100.0


@pytest.mark.parametrize("law", LAWS)
@pytest.mark.parametrize("name", [s.name for s in paper.SCENARIOS if s.kind == "track"])
def test_every_motion_scenario_runs_in_short_form_on_the_realistic_rig(name, law) -> None:
    row = _run(name, law, REALISTIC, scale=0.25)
    hard_mm = load(REALISTIC).stroke.hard_limit_m * 1e3
    values = [row[k] for k in paper.FIELDS if k.endswith("_mm") and row[k] is not None]
    assert all(np.isfinite(values))
    assert max(abs(y) for y in row["_plot"]["y_mm"]) <= hard_mm + 1.0


def test_the_report_writes_exactly_the_issue_fields_and_a_table_with_pass_fail(tmp_path) -> None:
    rigs = {"paper": str(PRESET), "realistic": str(REALISTIC)}
    # one child: the report is judged here, not the pool (a second interpreter: ~1 CPU-s)
    results, meta = paper.run_all(rigs, 1, 1.0, ["step_up_10mm", "step_down_10mm"])
    paper.write(results, meta, tmp_path)
    doc = json.loads((tmp_path / "paper.json").read_text())
    assert len(doc["results"]) == 2 * 2 * len(LAWS)
    for entry in doc["results"]:
        assert list(entry) == [*paper.FIELDS, "asymmetry_pct"]
    text = (tmp_path / "paper.md").read_text()
    assert "settles < 0.8 s" in text and "| step_down_10mm | realistic |" in text
    assert "pass" in text or "FAIL" in text


def test_the_yaw_runs_at_the_largest_amplitude_check_motion_passes_to_a_tenth_of_a_degree():
    deg, why = paper.yaw_amplitude(str(REALISTIC), 10.0)
    config = load(REALISTIC)
    assert paper.check_motion(config, paper._yaw_motion(config, deg, 10.0)).ok
    assert not paper.check_motion(config, paper._yaw_motion(config, deg + 0.1, 10.0)).ok
    assert deg == pytest.approx(5.6) and why.startswith("5.7° refused: leg ")


def test_the_held_load_is_judged_on_its_peak_and_its_error_half_a_second_later() -> None:
    hold = SCENARIOS["hold_load_2000n"]
    row = {"scenario": hold.name, "law": "fuzzy_mrac", "rig": "realistic", "fault": None,
           "peak_load_error_mm": 0.23, "steady_state_error_pct": 0.039}  # fmt: skip
    assert paper.verdict([row], hold, "realistic")[0] is False
    row["steady_state_error_pct"] = 0.015
    assert paper.verdict([row], hold, "realistic")[0] is True
    assert paper._cell(row, hold) == "peak 0.23 mm / 0.015 % from 0.5 s after"


def test_a_2000n_load_arriving_while_holding_is_off_by_at_most_0_02_percent_half_a_second_later():
    row = _run("hold_load_2000n", "fuzzy_mrac", REALISTIC)
    assert row["fault"] is None
    assert row["peak_load_error_mm"] <= 0.5
    assert row["steady_state_error_pct"] <= 0.02
