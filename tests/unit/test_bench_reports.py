"""The judging and reporting logic of ``bench paper`` and ``bench timing`` (no runs)."""

from __future__ import annotations

from dataclasses import replace

import pytest

from controller.bench import backend_realtime, paper, robustness, timing
from hal.schema import CrossFieldError

STEP = next(s for s in paper.SCENARIOS if s.name == "step_up_10mm")


def _row(law: str, **values: float) -> dict:
    base = {**dict.fromkeys(paper.FIELDS[3:], 1.0), "fault": None}
    return {"scenario": STEP.name, "law": law, "rig": "paper", **base, **values}


def test_the_report_says_in_words_where_pid_settles_faster_than_fuzzy_mrac() -> None:
    rows = [_row("fuzzy_mrac", settling_time_s=0.4), _row("pid", settling_time_s=0.1)]
    (sentence,) = paper.beats(rows, STEP, "paper")
    assert "`pid` beats `fuzzy_mrac`" in sentence and "settles in 0.1 s" in sentence


def test_the_report_is_silent_where_fuzzy_mrac_is_as_good_or_better() -> None:
    rows = [_row("fuzzy_mrac", settling_time_s=0.1), _row("pid", settling_time_s=0.4)]
    assert paper.beats(rows, STEP, "paper") == []


def test_asymmetry_is_the_worst_legs_settling_difference_over_the_slower() -> None:
    assert paper.asymmetry_pct([0.4] * 6, [0.4] * 5 + [0.5]) == pytest.approx(20.0)


def _run(misses: int, p999: float, p99: float = 5.0, compute: float = 100.0) -> dict:
    return {"misses": misses, "wake_us": {"p99.9": p999, "p99": p99},
            "compute_us": {"p99": compute}}  # fmt: skip


def test_the_loop_may_miss_as_many_deadlines_as_the_machine_alone_and_no_more() -> None:
    assert all(ok for _, ok in timing.floors(_run(30, 200.0), _run(30, 300.0)))
    checks = dict(timing.floors(_run(31, 200.0), _run(30, 300.0)))
    assert list(checks.values()).count(False) == 1


def test_a_wake_p99_9_above_the_machine_alones_fails_its_floor() -> None:
    checks = timing.floors(_run(0, 400.0), _run(0, 300.0))
    assert [ok for text, ok in checks if "p99.9" in text] == [False]


def test_without_a_machine_alone_run_the_miss_floor_is_not_met() -> None:
    assert not timing.floors(_run(0, 1.0), None)[0][1]


def test_the_sweep_gives_the_top_of_the_unbroken_run_from_the_lowest_rate() -> None:
    rows = [{"rate_hz": r, "within": ok} for r, ok in
            ((1000.0, True), (2000.0, True), (4000.0, False), (8000.0, True))]  # fmt: skip
    assert timing.highest_rate(rows) == 2000.0
    assert timing.highest_rate([{"rate_hz": 1000.0, "within": False}]) is None


def test_the_sweep_spin_fits_the_period_at_every_rate(sim_config) -> None:
    for rate in timing.SWEEP_RATES_HZ:
        config = timing.at_rate(sim_config, rate, timing.SPIN_FRACTION / rate)
        assert config.loop.spin_s < config.loop.period_s / 2


def test_a_spin_longer_than_half_the_period_is_refused_when_the_rate_changes(sim_config) -> None:
    with pytest.raises(CrossFieldError, match=r"set loop\.spin_s to 0\.000125 or less"):
        replace(sim_config.loop, rate_hz=4000.0)


def test_pyfuzzylite_evaluates_the_same_system_as_the_compiled_fis(sim_config) -> None:
    pytest.importorskip("fuzzylite")
    cost = timing.fuzzy_cost(sim_config, count=50)
    assert cost is not None and cost["max_abs_difference"] < 1e-12


def test_the_backend_real_time_comparison_splits_into_equal_pieces_of_about_the_chunk() -> None:
    assert backend_realtime.pieces(60.0, 10.0) == (6, 10.0)
    assert backend_realtime.pieces(25.0, 10.0) == (2, 12.5)
    assert backend_realtime.pieces(3.0, 10.0) == (1, 3.0)


def test_the_backend_real_time_pairs_alternate_which_piece_runs_first() -> None:
    assert [backend_realtime.loop_first(k) for k in range(4)] == [True, False, True, False]


def test_the_chance_of_an_overrun_split_is_the_binomial_tail_at_one_half() -> None:
    assert backend_realtime.split_chance(0, 0) == 1.0
    assert backend_realtime.split_chance(1, 1) == 0.75
    assert backend_realtime.split_chance(3, 0) == 0.125
    assert backend_realtime.split_chance(0, 5) == 1.0


def test_a_real_time_piece_names_its_longest_tick_and_the_stage_with_the_longest_call() -> None:
    stages = {"read": {"max_us": 1049.0}, "law": {"max_us": 40.0}, "write": {"max_us": 757.0}}
    run = {"compute_us": {"max": 1502.0}, "stages": stages}
    assert backend_realtime._longest(run) == "1502 µs; read up to 1049 µs"


def _stages(tick_us: float, law_us: float) -> dict:
    return {"compute_us": {"p50": tick_us}, "stages": {"law": {"mean_us": law_us}}}


def test_the_tick_and_the_law_are_judged_as_ratios_to_the_compiled_fis_of_the_same_run() -> None:
    (tick, law) = timing.ratio_floors(_stages(50.0, 20.0), 10.0)
    assert tick[1] and law[1] and "5.00x" in tick[0] and "2.00x" in law[0]
    (tick, law) = timing.ratio_floors(_stages(51.0, 21.0), 10.0)
    assert not tick[1] and not law[1]


def test_an_infeasible_robustness_check_is_reported_and_not_counted_as_met() -> None:
    checks = [
        robustness.Check("row", "sine", 3.0, 1.0, "mm", infeasible="leg 3: too fast"),
        robustness.Check("row", "step", 0.5, 1.0, "%"),
    ]
    text = robustness.report("fuzzy_mrac", checks)
    assert "n/a " in text and "infeasible: leg 3: too fast" in text
    assert "1 of 1 floors met; 1 infeasible on their rig, not judged" in text


def test_the_12_bit_row_runs_the_law_with_a_dead_zone_of_one_count(sim_config) -> None:
    rig, _, _ = robustness.variants(sim_config)[robustness.QUANTISED_ROW]
    lo, hi = rig.sensors.full_scale_v
    count = (hi - lo) / 4095 * max(abs(g) for g in rig.sensors.gain_m_per_v)
    assert rig.controller.fuzzy_mrac.adaptation_dead_zone_m == pytest.approx(count)
