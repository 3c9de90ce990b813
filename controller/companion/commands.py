"""The one way the companion commands the loop (the e-stop has its own: :mod:`.estop`).

:meth:`LoopCommands.send` logs each command with its source (``run``, ``socket`` with the
peer's pid and uid, ``signal``, ``set_gains``) and puts it in the region's command ring. In
lockstep the command is held until the loop stands at its gate (:mod:`.gate`), so it takes
effect at a defined tick; the heartbeat :meth:`send` returns is the one after which it does,
in both modes. A full ring means the loop takes no commands: ``on_full`` (the supervisor's)
kills it, nulls the valves and raises. Not real-time.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NoReturn

from controller.companion.events import log_command
from controller.ipc.protocol import Command, LoopState

if TYPE_CHECKING:
    from controller.companion.gate import LockstepGate
    from controller.ipc.region import Shared

__all__ = ["LoopCommands"]

_HOLDING = (LoopState.ENGAGED, LoopState.FAULT)  # paced like READY when nothing else happens


class LoopCommands:
    """Commands to the loop: logged, held at a lockstep gate, never lost silently."""

    def __init__(self, shared: Shared, log: Any, on_full: Callable[[str], NoReturn]) -> None:
        self.shared, self.log, self._on_full = shared, log, on_full
        self.gate: LockstepGate | None = None
        self._held: list[tuple[int, float]] = []

    def use_gate(self, gate: LockstepGate | None) -> None:
        """A new loop process: ``gate`` for a lockstep one, else None. Held commands stay."""
        self.gate = gate

    def send(self, cmd: int, arg: float = 0.0, source: str = "run", **peer: Any) -> int:
        """Queue ``cmd`` for the loop, logged with its source; the heartbeat it follows."""
        log_command(self.log, cmd, arg, source=source, **peer)
        gate = self.gate
        if gate is not None and gate.active:
            self._held.append((int(cmd), float(arg)))
            return gate.decided_hb()
        self._put(int(cmd), arg)
        return self.shared.heartbeat()

    def now_hb(self) -> int:
        """The heartbeat after which something decided now takes effect."""
        gate = self.gate
        return self.shared.heartbeat() if gate is None else gate.decided_hb()

    def heartbeat(self) -> int:
        return self.shared.heartbeat()

    def act_at(self, hb: int) -> None:
        """Something is due after heartbeat ``hb``: a lockstep loop stops there for it."""
        if self.gate is not None:
            self.gate.stop_at(hb)

    def open_gate(self, at_rest: bool = False, estop_asked: bool = False) -> None:
        """Lockstep: if the loop waits at its gate, hand it what is held and let it run on,
        paced while it has nothing to do: nothing held, no e-stop asked (``estop_asked``: on
        the command socket or by a signal since the last look; or on the e-stop socket), and
        READY, or ENGAGED or FAULT ``at_rest`` (the companion's parts: no motion plays or is
        fed, no stream, no commissioning run; the loop only holds where it is)."""
        if self.gate is not None:
            shared = self.shared
            state = shared.state()[0]
            still = state == LoopState.READY or (at_rest and state in _HOLDING)
            idle = still and not self._held and not estop_asked
            self.gate.open(self._flush, idle and not shared.estop_socket_pending())

    def _flush(self) -> None:
        held, self._held = self._held, []
        for cmd, arg in held:
            self._put(cmd, arg)

    def _put(self, cmd: int, arg: float) -> None:
        try:
            self.shared.send_command(cmd, arg)
        except BufferError:
            self._on_full(f"command queue full: the loop takes no commands ({Command(cmd).name})")
