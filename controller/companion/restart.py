"""The ``set_gains`` restart as a state machine: stop the loop, start it with the new config.

::

    STOPPING ──old loop exited 0──▶ STARTING ──READY or FAULT──▶ DONE
        │                              │
        └──exited non-zero─────────────┴──────────────────────▶ FAILED

STOPPING: SHUTDOWN was sent; the old loop (in READY, so it ends at once) exits. No loop
takes the e-stop word then (:mod:`.estop` keeps a request for the next one). STARTING:
the new loop process runs the new configuration; an e-stop asked meanwhile latches at its
first tick, so it may come up in FAULT, which ends the restart too. The supervisor
(:mod:`.supervisor`) makes the transitions; the socket's reply waits for DONE or FAILED.
Not real-time.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any

from controller.config.records import RigConfig
from controller.ipc.protocol import LoopState

__all__ = ["GainsRestart", "Phase"]


class Phase(enum.Enum):
    STOPPING = "stopping"
    STARTING = "starting"
    DONE = "done"
    FAILED = "failed"


@dataclass
class GainsRestart:
    """One restart: the configuration it applies, the gains as asked, where it stands."""

    config: RigConfig
    gains: dict[str, Any] | None  # None: a commissioning restart (the rig file unchanged)
    phase: Phase = Phase.STOPPING
    error: str | None = field(default=None)

    @property
    def settled(self) -> bool:
        return self.phase in (Phase.DONE, Phase.FAILED)

    def old_loop_exited(self, exitcode: int | None) -> bool:
        """STOPPING → STARTING (exit 0: start the new loop, True) or FAILED (False)."""
        self._expect(Phase.STOPPING)
        if exitcode != 0:
            self.phase, self.error = Phase.FAILED, f"the loop exited with code {exitcode}"
            return False
        self.phase = Phase.STARTING
        return True

    def new_loop_state(self, state: int) -> bool:
        """STARTING → DONE once the new loop is READY (or latched a FAULT); whether it is."""
        self._expect(Phase.STARTING)
        if state in (LoopState.READY, LoopState.FAULT):
            self.phase = Phase.DONE
        return self.phase is Phase.DONE

    def _expect(self, phase: Phase) -> None:
        if self.phase is not phase:
            raise RuntimeError(f"set_gains restart: {self.phase.value}, not {phase.value}")
