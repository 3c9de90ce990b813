"""The loop's watch on its companion (controller/loop/parent.py): the pulse word, the parent."""

from __future__ import annotations

import ctypes
import os
import shutil
import time
from pathlib import Path

import pytest

from controller.companion import pulse as pulse_module
from controller.companion.pulse import PERIOD_S as PULSE_S
from controller.companion.pulse import CompanionPulse
from controller.config.load import load
from controller.ipc.region import Shared
from controller.loop.parent import CompanionWatch

SIM = load(Path(__file__).resolve().parents[2] / "config" / "sim.yaml")

PERIOD_S = 0.001


@pytest.fixture
def shared():
    with Shared.create(telemetry_rows=16, event_slots=16) as region:
        yield region


def _word(shared: Shared) -> ctypes.c_int64:
    return ctypes.c_int64.from_address(shared.pulse_address())


def _watch(shared: Shared, timeout_s: float = 0.02, **kw) -> CompanionWatch:
    return CompanionWatch(shared, os.getppid(), PERIOD_S, timeout_s, **kw)


def test_a_pulse_that_stops_is_silent_after_its_timeout_of_checks_and_not_before(shared):
    word = _word(shared)
    word.value = 1
    watch = _watch(shared, 0.02)
    assert watch.every == 5 and watch.quiet_limit == 4  # 4 checks of 5 ms = 20 ms
    for beat in range(2, 50):  # a beat between any two checks: never silent
        word.value = beat
        assert not watch.check()
    verdicts = [watch.check() for _ in range(4)]
    assert verdicts == [False, False, False, True]
    assert watch.silent and not watch.gone
    assert watch.silent_s == pytest.approx(0.02)


def test_a_stall_of_the_whole_machine_is_not_silence_one_late_check_counts_once(shared):
    """Time is counted in the loop's checks: after a stall of both processes the first check
    sees the old word (the pulse had no CPU either), the next one a new beat."""
    word = _word(shared)
    word.value = 7
    watch = _watch(shared, 0.01)
    assert not watch.check()  # after a 200 ms stall of everything: the same word, one check
    word.value = 8
    assert not watch.check() and not watch.silent


def test_a_word_never_written_is_not_judged_no_pulse_no_verdict(shared):
    watch = _watch(shared, 0.01)
    assert not any(watch.check() for _ in range(100))
    assert not watch.silent


def test_silence_ends_when_the_pulse_beats_again(shared):
    word = _word(shared)
    word.value = 1
    watch = _watch(shared, 0.01)
    while not watch.check():
        pass
    assert watch.silent
    word.value = 2
    assert watch.check() and not watch.silent


def test_a_parent_that_is_not_the_companion_is_gone_at_the_first_check(shared):
    watch = CompanionWatch(shared, os.getpid(), PERIOD_S, 0.02)  # we are nobody's parent here
    assert watch.check() and watch.gone


def test_in_lockstep_the_pulse_is_not_judged_only_the_parent(shared):
    _word(shared).value = 1
    watch = _watch(shared, 0.01, judge_pulse=False)
    assert not any(watch.check() for _ in range(100))


def _beats(shared: Shared, n: int, timeout_s: float = 10.0) -> list[int]:
    """The next ``n`` distinct values of the pulse word (fewer if it stops for timeout_s)."""
    seen = [shared.pulse_ns()]
    end = time.monotonic() + timeout_s
    while len(seen) <= n and time.monotonic() < end:
        if shared.pulse_ns() != seen[-1]:
            seen.append(shared.pulse_ns())
    return seen[1:]


@pytest.mark.skipif(shutil.which("gcc") is None, reason="the pulse is compiled with gcc")
def test_the_pulse_stamps_the_monotonic_clock_until_stopped_then_never_again(
    shared, tmp_path, monkeypatch
):
    monkeypatch.setenv("STEWARTD_CACHE_DIR", str(tmp_path / "cache"))
    pulse = CompanionPulse(shared, SIM)
    pulse.start()
    try:
        beats = _beats(shared, 5)
        assert len(beats) == 5 and beats == sorted(beats)
        assert abs(beats[-1] - time.monotonic_ns()) < 1e9  # CLOCK_MONOTONIC, ns
    finally:
        pulse.stop()
    last = shared.pulse_ns()
    assert not pulse.running
    assert _beats(shared, 1, timeout_s=10 * PULSE_S) == [] and shared.pulse_ns() == last


def test_without_a_compiled_pulse_the_word_stays_zero_and_start_says_why(shared, monkeypatch):
    """No gcc, or no cache private to this user (hal/native.py refuses to load from it)."""
    monkeypatch.setattr(pulse_module.native, "build", lambda *a, **k: None)
    pulse = CompanionPulse(shared, SIM)
    warning = pulse.start()
    assert warning is not None and "no compiled pulse" in warning and "hal/native.py" in warning
    assert not pulse.running and shared.pulse_ns() == 0


@pytest.mark.skipif(shutil.which("gcc") is None, reason="the pulse is compiled with gcc")
def test_a_pulse_library_in_a_cache_others_may_write_is_never_loaded(shared, tmp_path, monkeypatch):
    """Compiled code runs in the companion: hal/native.py's private cache rules hold for the
    pulse too (a group- or world-writable cache could hold a planted library)."""
    cache = tmp_path / "shared-cache"
    cache.mkdir(mode=0o777)
    cache.chmod(0o777)
    monkeypatch.setenv("STEWARTD_CACHE_DIR", str(cache))
    pulse = CompanionPulse(shared, SIM)
    warning = pulse.start()
    assert warning is not None and "no compiled pulse" in warning
    assert not pulse.running and shared.pulse_ns() == 0
