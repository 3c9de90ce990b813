"""How the real-time comparison matches the emulator's load in the machine-alone pieces."""

from __future__ import annotations

import os

import pytest

from controller.bench import burner
from controller.bench.backend_realtime import MIN_SHARE, Matcher, Piece


def _piece(emulator_s: float | None, burner_s: float = 0.0, wall_s: float = 12.0) -> Piece:
    return Piece(wall_s, 10.0, child_s=5.0, emulator_s=emulator_s, burner_s=burner_s, busy_s=20.0)


def test_the_loops_share_is_what_it_added_to_the_emulators_own_work_while_ticking() -> None:
    matcher = Matcher(idle_share=0.01)
    matcher.saw_loop(_piece(emulator_s=2.12))  # 0.12 CPU-s of its own in 12 s, 2.0 added in 10 s
    assert matcher.added_share == pytest.approx(0.2)
    assert matcher.busy_us() == pytest.approx(200.0)


def test_the_burner_asks_more_when_it_used_less_than_it_was_asked() -> None:
    matcher = Matcher(idle_share=0.0, added_share=0.2)
    matcher.saw_alone(_piece(emulator_s=0.0, burner_s=1.2), busy_us=200.0)  # 10% of 20% asked
    assert matcher.per_asked == pytest.approx(0.5)
    assert matcher.busy_us() == pytest.approx(400.0)


def test_the_burners_correction_stays_within_half_and_double() -> None:
    matcher = Matcher(idle_share=0.0, added_share=0.2, per_asked=0.1)
    assert matcher.busy_us() == pytest.approx(400.0)
    matcher.per_asked = 9.0
    assert matcher.busy_us() == pytest.approx(100.0)


def test_no_burner_runs_where_the_loop_adds_less_than_the_minimum_share() -> None:
    matcher = Matcher(idle_share=0.07)
    matcher.saw_loop(_piece(emulator_s=0.07 * 12.0 + 10.0 * MIN_SHARE * 0.9))
    assert matcher.busy_us() == 0.0


def test_a_machine_alone_piece_sets_the_emulators_own_share() -> None:
    matcher = Matcher(idle_share=0.0, added_share=0.2)
    text = matcher.saw_alone(_piece(emulator_s=0.6, burner_s=2.4), busy_us=200.0)
    assert matcher.idle_share == pytest.approx(0.05)
    assert text == "the emulator's CPU 5.0% + burner 20.0% (200 µs a ms)"


def test_the_rest_of_the_machine_is_the_busy_time_no_process_of_the_comparison_used() -> None:
    piece = Piece(10.0, 10.0, child_s=4.0, emulator_s=1.0, burner_s=2.0, busy_s=15.0)
    assert piece.rest_share() == pytest.approx(0.8)
    assert piece.rest_text() == ", the child 40%, the rest of the machine 80%"


def test_without_the_emulators_cpu_time_the_report_says_it_is_unknown() -> None:
    matcher = Matcher(idle_share=0.0)
    assert matcher.saw_loop(_piece(emulator_s=None)) == "the emulator's CPU time unknown"
    assert _piece(emulator_s=None).rest_text() == ", the child 42%"


def test_a_process_cpu_time_is_read_from_proc_and_a_missing_one_is_none() -> None:
    before = burner.cpu_s(os.getpid())
    sum(range(2_000_000))
    after = burner.cpu_s(os.getpid())
    assert before is not None and after is not None and after > before
    assert burner.cpu_s(2**22 + 1) is None


def test_a_burner_asked_for_nothing_starts_no_process() -> None:
    with burner.Burner(0.0, os.getpid()) as b:
        assert b._proc is None
    assert b.cpu_s == 0.0
