"""The loop's watch on its companion: the parent process, and the companion's pulse word.

With the companion gone nobody can e-stop, acknowledge or watch, so the loop must null the
valves by itself, within the output devices' own guard time (issue 29). Two signs, checked
every :data:`PARENT_CHECK_S`:

- **Silent**: the pulse word (:mod:`controller.companion.pulse`) has not moved for
  ``loop.companion_timeout_ms``. A SIGKILLed (or stopped) companion's thread stops at once,
  so this sees a kill within the timeout. The time is counted in the loop's own checks, not
  on the wall clock: a stall of the whole machine stops both sides alike and must not read
  as silence (after it the pulse, at SCHED_FIFO, beats again before the next check but one).
  A word that is still 0 (no pulse: no compiler, lockstep) is not judged.
- **Gone**: ``getppid()`` is no longer the companion's PID, the one it wrote into the region
  before starting the loop (so a companion that died while the loop process was still
  starting up is seen too: its ``getppid()`` was never the companion's).

Silent latches ``COMPANION_SILENT`` (cleared by ACK once the pulse moves again); gone ends the
loop (``PARENT_DIED``). Real-time safe: one header read, one ``getppid``, no allocation.
"""

from __future__ import annotations

import math
import os
from typing import TYPE_CHECKING

from controller.ipc.protocol import PARENT_CHECK_S

if TYPE_CHECKING:
    from controller.ipc.region import Shared

__all__ = ["PARENT_CHECK_S", "CompanionWatch"]


class CompanionWatch:
    """One loop's view of its companion; :meth:`check` every :attr:`every` ticks."""

    def __init__(
        self,
        shared: Shared,
        companion_pid: int,
        period_s: float,
        timeout_s: float,
        *,
        judge_pulse: bool = True,
    ) -> None:
        self.shared = shared
        self.companion_pid = companion_pid
        self.every = max(1, round(PARENT_CHECK_S / period_s))
        check_s = self.every * period_s
        self.quiet_limit = max(2, math.ceil(timeout_s / check_s - 1e-9))
        """Checks in a row without a beat that make the companion silent."""
        self.check_s = check_s
        self.judge_pulse = judge_pulse
        self.gone = False
        self.silent = False
        self._seen = shared.pulse_ns()
        self._quiet = 0

    @property
    def silent_s(self) -> float:
        """How long the pulse has not moved, in the loop's checks (s)."""
        return self._quiet * self.check_s

    def check(self) -> bool:
        """Look once; True when :attr:`gone` or :attr:`silent` changed. RT safe."""
        if not self.gone and os.getppid() != self.companion_pid:
            self.gone = True
            return True
        if not self.judge_pulse:
            return False
        beat = self.shared.pulse_ns()
        if beat != self._seen:
            self._seen, self._quiet = beat, 0
            if self.silent:
                self.silent = False
                return True
            return False
        if beat == 0 or self.silent:
            return False
        self._quiet += 1
        if self._quiet >= self.quiet_limit:
            self.silent = True
            return True
        return False
