"""The reference shaper: speed and acceleration within limits, goals reached without overshoot."""

from __future__ import annotations

import random
import tracemalloc

import pytest

from controller.loop import shaper as shaper_mod
from controller.loop.shaper import ReferenceShaper

DT = 1e-3
UP, DOWN, ACCEL = 0.100, 0.190, 1.0


@pytest.fixture(autouse=True, params=["shaper.c", "python"])
def form(request, monkeypatch) -> None:
    """Each behaviour on both forms of the step: shaper.c (where gcc builds it) and the
    Python statements, the reference and the fallback."""
    if request.param == "python":
        monkeypatch.setattr(shaper_mod, "load_kernel", lambda cc="gcc": None)


def _run(shaper: ReferenceShaper, goals, ticks: int) -> list[list[float]]:
    out, trace = [0.0] * 6, []
    for k in range(ticks):
        shaper.aim(goals(k) if callable(goals) else goals)
        shaper.step(out)
        trace.append(list(out))
    return trace


def _speeds(trace: list[list[float]], start: list[float]) -> list[list[float]]:
    prev, speeds = start, []
    for row in trace:
        speeds.append([(b - a) / DT for a, b in zip(prev, row, strict=True)])
        prev = row
    return speeds


def _check_limits(trace: list[list[float]], start: list[float]) -> None:
    speeds = _speeds(trace, start)
    tol = 1e-9
    for row in speeds:
        assert max(row) <= UP + tol and min(row) >= -DOWN - tol
    prev = [0.0] * 6
    for row in speeds:
        assert max(abs(b - a) for a, b in zip(prev, row, strict=True)) <= ACCEL * DT + tol
        prev = row


def test_a_far_goal_is_approached_within_the_speed_and_acceleration_limits():
    shaper = ReferenceShaper(DT, UP, DOWN, ACCEL)
    shaper.reset([0.0] * 6)
    goal = [0.1, -0.1, 0.05, -0.05, 0.001, 0.0]
    trace = _run(shaper, goal, 3000)
    _check_limits(trace, [0.0] * 6)
    assert trace[-1] == goal and shaper.at_rest


def test_a_goal_reached_from_rest_is_never_passed():
    shaper = ReferenceShaper(DT, UP, DOWN, ACCEL)
    shaper.reset([0.0] * 6)
    goal = [0.02, -0.03, 1e-5, -1e-6, 0.11, -0.12]
    trace = _run(shaper, goal, 3000)
    for n, g in enumerate(goal):
        worst = max(row[n] for row in trace) if g > 0 else -min(row[n] for row in trace)
        assert worst <= abs(g) + ACCEL * DT * DT / 8


def test_a_goal_that_stops_while_followed_is_not_passed():
    """A stream at 77 mm/s that halts: the reference stops on the last goal, not beyond it."""
    shaper = ReferenceShaper(DT, UP, DOWN, ACCEL)
    shaper.reset([0.0] * 6)
    speed = 0.077

    def goals(k: int) -> list[float]:
        t = min(k, 1000) * DT
        return [speed * t, -speed * t, speed * t, -speed * t, speed * t, -speed * t]

    trace = _run(shaper, goals, 2000)
    _check_limits(trace, [0.0] * 6)
    last = goals(1000)
    for n in range(6):
        passed = (
            max(r[n] - last[n] for r in trace)
            if last[n] > 0
            else max(last[n] - r[n] for r in trace)
        )
        assert passed <= ACCEL * DT * DT / 8
    assert shaper.at_rest and trace[-1] == last


def test_following_a_moving_goal_lags_by_the_stopping_distance():
    shaper = ReferenceShaper(DT, UP, DOWN, ACCEL)
    shaper.reset([0.0] * 6)
    speed = 0.05
    trace = _run(shaper, lambda k: [speed * k * DT] * 6, 1000)
    lag = speed * 999 * DT - trace[-1][0]
    assert lag == pytest.approx(speed**2 / (2 * ACCEL) + speed * DT / 2, rel=0.05)


def test_a_jumping_goal_never_steps_the_speed():
    shaper = ReferenceShaper(DT, UP, DOWN, ACCEL)
    shaper.reset([0.0] * 6)
    rng = random.Random(25)
    goals = [[rng.uniform(-0.1, 0.1) for _ in range(6)] for _ in range(40)]
    trace = _run(shaper, lambda k: goals[k // 50], 2000)
    _check_limits(trace, [0.0] * 6)


def test_reset_with_a_speed_decelerates_from_it():
    shaper = ReferenceShaper(DT, UP, DOWN, ACCEL)
    shaper.reset([0.0] * 6, [0.077] * 6)
    trace = _run(shaper, [0.0] * 6, 1000)
    first = trace[0][0] / DT
    assert first == pytest.approx(0.077 - ACCEL * DT)
    assert max(r[0] for r in trace) == pytest.approx(0.077**2 / (2 * ACCEL), rel=0.05)


def test_a_tick_allocates_nothing():
    shaper = ReferenceShaper(DT, UP, DOWN, ACCEL)
    shaper.reset([0.0] * 6)
    out, goal = [0.0] * 6, [0.05] * 6
    shaper.aim(goal)
    shaper.step(out)
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for _ in range(1000):
        shaper.aim(goal)
        shaper.step(out)
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    # only the package's own code: tracemalloc traces every thread, and an xdist worker's
    # execnet thread that takes a message meanwhile allocated 1986 B here beside two CPU hogs
    keep = [tracemalloc.Filter(True, "*/controller/*"), tracemalloc.Filter(True, "*/hal/*")]
    diff = after.filter_traces(keep).compare_to(before.filter_traces(keep), "filename")
    grown = sum(s.size_diff for s in diff if s.size_diff > 0)
    assert grown < 1024, [str(s) for s in diff[:5]]


def test_limits_that_are_not_positive_are_refused():
    with pytest.raises(ValueError, match="must be > 0"):
        ReferenceShaper(DT, UP, DOWN, 0.0)


def test_an_approach_time_makes_the_last_part_of_an_approach_exponential():
    tau = 0.05
    shaper = ReferenceShaper(DT, UP, DOWN, ACCEL, approach_s=tau)
    shaper.reset([0.0] * 6)
    speed = 0.03
    trace = _run(shaper, lambda k: [speed * min(k, 1000) * DT] * 6, 3000)
    _check_limits(trace, [0.0] * 6)
    assert speed * 999 * DT - trace[999][0] == pytest.approx(speed * tau, rel=0.05)
    last = speed * 1000 * DT
    assert max(r[0] for r in trace) <= last
    assert trace[-1][0] == last and shaper.at_rest


def test_a_negative_approach_time_is_refused():
    with pytest.raises(ValueError, match="approach_s"):
        ReferenceShaper(DT, UP, DOWN, ACCEL, approach_s=-1.0)
