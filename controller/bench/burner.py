"""A stand-in for an emulator's CPU use: a process that burns a set share of a CPU at 1 kHz.

The real-time comparison (:mod:`.backend_realtime`) runs it during the machine-alone pieces
so that the other CPU carries what the backend's emulator carried during the loop pieces
(the emulator stands in for hardware, which costs a rig PC no CPU, but on a 2-vCPU VM a busy
second vCPU changes how often the host deschedules the VM). :class:`Burner` copies the
emulator's CPU affinity and scheduling policy and, every period, sleeps to an absolute
deadline and then busy-waits ``busy_us``, as the emulator wakes and works once a SYNC or a
plant step. :func:`cpu_s` reads a process's CPU time (user + system) from /proc, the same
way for the emulator and the burner, so a report can set the two side by side.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import time
from typing import Any

PERIOD_S = 1e-3
_HZ = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def cpu_s(pid: int) -> float | None:
    """CPU seconds (user + system, every thread) process ``pid`` has used, or None."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / _HZ  # utime, stime: fields 14, 15 of stat(5)


def _burn(busy_us: float, period_s: float) -> None:
    """Sleep to each deadline, then busy-wait ``busy_us``; skip periods missed. Never returns."""
    now, period, busy = time.monotonic_ns, round(period_s * 1e9), round(busy_us * 1e3)
    deadline = now() + period
    while True:
        wait = deadline - now()
        if wait > 0:
            time.sleep(wait * 1e-9)
        start = now()
        while now() - start < busy:
            pass
        deadline += period
        late = now() - deadline
        if late >= 0:
            deadline += (late // period + 1) * period


def _child(busy_us: float, period_s: float, like: dict[str, Any]) -> None:
    """The burner process: take ``like``'s affinity and scheduling (what it is allowed), then
    burn."""
    with contextlib.suppress(OSError):
        if like.get("cpus"):
            os.sched_setaffinity(0, like["cpus"])
        if like.get("policy") not in (None, os.SCHED_OTHER):
            os.sched_setscheduler(0, like["policy"], os.sched_param(like["priority"]))
    _burn(busy_us, period_s)


def scheduling_of(pid: int) -> dict[str, Any]:
    """``pid``'s CPU set, scheduling policy and priority (empty where they cannot be read)."""
    try:
        return {
            "cpus": os.sched_getaffinity(pid),
            "policy": os.sched_getscheduler(pid),
            "priority": os.sched_getparam(pid).sched_priority,
        }
    except (OSError, AttributeError):
        return {}


class Burner:
    """``with Burner(busy_us, like_pid) as b:`` burns while the block runs; ``b.cpu_s`` after.

    ``busy_us`` ≤ 0 starts nothing (``cpu_s`` 0): no load, no wake-ups.
    """

    def __init__(self, busy_us: float, like_pid: int, period_s: float = PERIOD_S) -> None:
        self.busy_us = min(busy_us, 0.95 * period_s * 1e6)
        self.like = scheduling_of(like_pid)
        self.period_s = period_s
        self.cpu_s = 0.0
        self._proc: Any = None

    def __enter__(self) -> Burner:
        if self.busy_us > 0:
            ctx = multiprocessing.get_context("fork")  # no imports: it burns from the start
            self._proc = ctx.Process(
                target=_child, args=(self.busy_us, self.period_s, self.like), daemon=True
            )
            self._proc.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._proc is None:
            return
        self.cpu_s = cpu_s(self._proc.pid) or 0.0
        self._proc.terminate()
        self._proc.join(10.0)
        self._proc = None
