"""Real-time set-up: every refused step is a warning (or an error when required), never silent.

The privileged system calls are replaced here, so the test process itself never becomes
SCHED_FIFO or locks its memory, whoever runs the suite.
"""

from __future__ import annotations

import gc
import os
import time
from dataclasses import replace
from types import SimpleNamespace

import pytest

from controller.config.records import LoopConfig
from controller.loop import rt


class FakeLibc:
    """Stands in for libc: mlockall and prctl return ``result``."""

    def __init__(self, result: int) -> None:
        self.result = result
        self.calls: list[tuple] = []

    def mlockall(self, flags: int) -> int:
        self.calls.append(("mlockall", flags))
        return self.result

    def prctl(self, *args: object) -> int:
        self.calls.append(("prctl", args[0]))
        return self.result


def _refuse(*args: object) -> None:
    raise PermissionError(1, "Operation not permitted")


@pytest.fixture
def unprivileged(monkeypatch):
    """A system that refuses SCHED_FIFO and mlockall; gc is restored afterwards."""
    monkeypatch.setattr(os, "sched_setscheduler", _refuse)
    monkeypatch.setattr(rt, "_libc", lambda: FakeLibc(-1))
    yield
    rt.thaw_gc()


def test_a_refused_sched_fifo_is_a_warning_that_names_the_fix(monkeypatch):
    monkeypatch.setattr(os, "sched_setscheduler", _refuse)
    warning = rt.set_fifo(80)
    assert "SCHED_FIFO priority 80" in warning and "LimitRTPRIO=80" in warning


def test_a_refused_mlockall_is_a_warning_that_names_the_fix():
    libc = FakeLibc(-1)
    warning = rt.lock_memory(libc)
    assert warning.startswith("mlockall") and "LimitMEMLOCK=infinity" in warning
    assert libc.calls == [("mlockall", rt.MCL_CURRENT | rt.MCL_FUTURE)]


def test_an_accepted_mlockall_gives_no_warning():
    assert rt.lock_memory(FakeLibc(0)) is None


def test_timer_slack_asks_prctl_for_it():
    libc = FakeLibc(0)
    assert rt.set_timer_slack(libc) is None
    assert libc.calls == [("prctl", rt.PR_SET_TIMERSLACK)]


def test_a_cpu_the_process_may_not_use_is_a_warning_listing_the_allowed_ones():
    warning = rt.set_affinity(max(os.sched_getaffinity(0)) + 64)
    assert "not available" in warning and "allowed CPUs" in warning


def test_no_cpu_configured_changes_nothing():
    assert rt.set_affinity(None) is None


def test_without_privileges_set_up_returns_warnings_and_still_freezes_gc(unprivileged):
    report = rt.enter_realtime(LoopConfig())
    assert not report.complete and not report.fifo and not report.locked
    assert any("SCHED_FIFO" in w for w in report.warnings)
    assert any("mlockall" in w for w in report.warnings)
    assert not gc.isenabled()


def test_the_full_collection_runs_before_sched_fifo_not_in_it(monkeypatch):
    """gc.collect (~20 ms of CPU in the loop process) ran after SCHED_FIFO, so every loop
    start (a set_gains restart too) kept the companion off that CPU for as long."""
    order: list[str] = []
    monkeypatch.setattr(rt, "_libc", lambda: FakeLibc(0))
    monkeypatch.setattr(os, "sched_setscheduler", lambda *args: order.append("SCHED_FIFO"))
    monkeypatch.setattr(gc, "collect", lambda *args: order.append("collect") or 0)
    try:
        rt.enter_realtime(LoopConfig())
    finally:
        rt.thaw_gc()
    assert order == ["collect", "SCHED_FIFO"]


def test_when_real_time_is_required_a_refusal_is_an_error(unprivileged):
    with pytest.raises(rt.RealtimeError, match=r"require_realtime.*SCHED_FIFO"):
        rt.enter_realtime(replace(LoopConfig(), require_realtime=True))
    assert gc.isenabled()


def test_freeze_then_thaw_restores_the_collector():
    rt.freeze_gc()
    assert not gc.isenabled() and gc.get_freeze_count() > 0
    rt.thaw_gc()
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_sleep_until_does_not_return_before_the_deadline():
    sleep_until = rt.make_sleep_until()
    deadline = time.monotonic_ns() + 2_000_000
    sleep_until(deadline)
    assert time.monotonic_ns() >= deadline


def test_leaving_real_time_asks_sched_other_for_this_thread_and_never_raises(monkeypatch):
    calls = []
    monkeypatch.setattr(os, "sched_setscheduler", lambda *args: calls.append(args[:2]))
    rt.leave_realtime()
    monkeypatch.setattr(os, "sched_setscheduler", _refuse)
    rt.leave_realtime()
    assert calls == [(0, os.SCHED_OTHER)]


class _Shared:
    commission = SimpleNamespace(enabled=False)  # the companion drives no commissioning table

    def mark_started(self, *args: object) -> None: ...

    def push_event(self, *args: object) -> None: ...

    def post_message(self, text: str) -> None: ...


def test_an_ending_loop_process_nulls_in_real_time_then_leaves_it_before_its_teardown(
    monkeypatch,
):
    """Its teardown (collector, finalizers) at SCHED_FIFO starved the companion for ~0.1 s."""
    from controller.config.load import load
    from controller.loop import process

    calls: list[str] = []

    class FakeLoop:
        exit_code = 0

        def __init__(self, *args: object, **kwargs: object) -> None: ...

        def run(self, parent_pid: int) -> None:
            calls.append("run")

        def kernel_forms(self) -> dict[str, str]:
            return {}

        def close(self) -> None:
            calls.append("close (valves null)")

    monkeypatch.setattr(process, "Loop", FakeLoop)
    monkeypatch.setattr(process, "make_backend", lambda config: None)
    monkeypatch.setattr(process, "_enter_realtime", lambda *args: True)
    monkeypatch.setattr(rt, "leave_realtime", lambda: calls.append("leave real time"))
    monkeypatch.setattr(rt, "thaw_gc", lambda: calls.append("thaw gc"))
    config = load(os.path.join(os.path.dirname(__file__), "..", "..", "config", "sim.yaml"))
    assert process._run(config, _Shared(), False, None, os.getppid()) == 0
    assert calls == ["run", "close (valves null)", "leave real time", "thaw gc"]
