"""The companion's pulse: proof of life for the loop that does not wait for the kernel.

A SIGKILLed companion is seen by its loop through ``getppid()`` only once the kernel has torn
the process down, 0.2-0.7 s on a loaded VM (issue 29: the valves moved on meanwhile). So the
companion runs native threads (``pulse.c``, built by :func:`hal.native.build`) that stamp
``CLOCK_MONOTONIC`` into the region's pulse word every :data:`PERIOD_S`, at ``SCHED_FIFO`` one
below the loop's priority where allowed. They stop the instant the process is killed or
stopped; the loop latches ``COMPANION_SILENT`` when the word has not moved for
``loop.companion_timeout_ms`` of its own ticks (:mod:`controller.loop.parent`).

Two threads, each pinned to a CPU of its own (of the first two this process may use): a VM
stalls one virtual CPU at a time for tens of milliseconds, and the kernel throttles real-time
work per CPU (``sched_rt_runtime_us``), while the loop on the other CPU ticks on; one beating
thread is enough. Seen on this 2-core VM with a single unpinned thread: COMPANION_SILENT with
the companion alive, once in six starts of ``bench can-kill`` at load 20.

Without a compiler (or a cache private to this user, :func:`hal.native.cache_dir`) there is
no pulse (the word stays 0 and the loop judges only its parent), and time-shared
(SCHED_FIFO refused) the beats can be late beside CPU hogs: both are warnings, given by
:meth:`CompanionPulse.start`. Not real-time; no Python runs per beat.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hal import native

if TYPE_CHECKING:
    from controller.config.records import RigConfig
    from controller.ipc.region import Shared

__all__ = ["PERIOD_S", "SOURCE", "CompanionPulse", "pulsing"]

SOURCE = Path(__file__).with_name("pulse.c")
PERIOD_S = 0.002
"""Between two beats: five of them fit in the shortest ``loop.companion_timeout_ms`` (10)."""


def _library() -> ctypes.CDLL | None:
    lib = native.build(SOURCE, flags=(*native.FLAGS, "-pthread"))
    if lib is None:
        return None
    lib.pulse_start.restype = ctypes.c_void_p
    lib.pulse_start.argtypes = (
        ctypes.c_void_p, ctypes.c_int64, ctypes.c_int, ctypes.c_int, ctypes.POINTER(ctypes.c_int)
    )  # fmt: skip
    lib.pulse_stop.restype = None
    lib.pulse_stop.argtypes = (ctypes.c_void_p,)
    return lib


class CompanionPulse:
    """The pulse threads of one region, from :meth:`start` until :meth:`stop` (idempotent).

    Stop them before the region is unmapped: the threads write into the mapping.
    """

    def __init__(self, shared: Shared, config: RigConfig) -> None:
        self.shared = shared
        self.priority = max(1, config.loop.rt_priority - 1)
        self.fifo = False
        self._lib: ctypes.CDLL | None = None
        self.cpus: tuple[int, ...] = ()
        self._handles: list[int] = []

    @property
    def running(self) -> bool:
        return bool(self._handles)

    def start(self) -> str | None:
        """Start beating; a warning (the pulse missing or time-shared), or None."""
        if self._handles:
            return None
        self._lib = _library()
        if self._lib is None:
            return (
                "no compiled pulse for the companion (no gcc, or no cache private to this user: "
                "hal/native.py): a SIGKILLed companion is seen by the loop only once the kernel "
                "has ended it (0.2-0.7 s on a loaded machine)"
            )
        cpus = sorted(os.sched_getaffinity(0))[:2]
        self.cpus = tuple(cpus) if len(cpus) > 1 else (-1,)
        fifo_err = ctypes.c_int(0)
        period_ns = round(PERIOD_S * 1e9)
        address = self.shared.pulse_address()
        refused = 0
        for cpu in self.cpus:
            handle = self._lib.pulse_start(
                address, period_ns, self.priority, cpu, ctypes.byref(fifo_err)
            )
            if not handle:
                self.stop()
                why = os.strerror(fifo_err.value)
                return f"the companion's pulse thread could not start ({why})"
            self._handles.append(handle)
            refused = refused or fifo_err.value
        self.fifo = refused == 0
        if self.fifo:
            return None
        fifo_err.value = refused
        return (
            f"companion pulse at SCHED_FIFO {self.priority}: {os.strerror(fifo_err.value)}; "
            "it runs time-shared, and beside CPU hogs a late beat can latch COMPANION_SILENT "
            "(needs root, CAP_SYS_NICE or LimitRTPRIO)"
        )

    def stop(self) -> None:
        """End the threads and wait for them; the word is not written again."""
        if self._lib is not None:
            for handle in self._handles:
                self._lib.pulse_stop(handle)
        self._handles = []


@contextlib.contextmanager
def pulsing(shared: Shared, config: RigConfig, log: Any, enabled: bool) -> Iterator[None]:
    """The pulse while the block runs (``enabled``: a real-time run; lockstep needs none),
    stopped before the caller unmaps ``shared``. Logs ``companion_pulse`` (its scheduling)
    or a warning."""
    pulse = CompanionPulse(shared, config)
    if enabled:
        warning = pulse.start()
        if warning:
            log.warning("companion_pulse", detail=warning)
        else:
            log.info("companion_pulse", sched="SCHED_FIFO", priority=pulse.priority,
                     cpus=list(pulse.cpus), period_s=PERIOD_S,
                     timeout_ms=config.loop.companion_timeout_ms)  # fmt: skip
    try:
        yield
    finally:
        pulse.stop()
