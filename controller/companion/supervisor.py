"""The loop process's lifecycle: spawn, heartbeat watch, death, shutdown, set_gains restart.

:class:`LoopSupervisor` starts the 1 ms loop in a fresh interpreter (multiprocessing
"spawn": no other busy thread in it, so the GIL never delays a tick), pings the systemd
watchdog only while the loop's heartbeat advances, and turns a loop that died or whose
heartbeat stopped for ``stall_timeout_s`` into valves null (the companion opens the backend
itself, :func:`~.safe_outputs.null_valves`) and :class:`LoopGoneError`. ``set_gains``
respawns the loop through :class:`~.restart.GainsRestart`. It knows nothing of the socket,
the telemetry or the run plan; ``drain`` (the fan-out's) is called before it reads the
loop's last words. Not real-time; the loop process begins in
:func:`~controller.loop.entry.loop_entry`.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import signal
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NoReturn

from controller.companion.commands import LoopCommands
from controller.companion.events import enum_name
from controller.companion.gate import LockstepGate
from controller.companion.restart import GainsRestart, Phase
from controller.companion.safe_outputs import null_valves
from controller.companion.signals import STOP_SIGNALS, children_ignore_stop_signals
from controller.ipc.protocol import (
    Command,
    FaultCode,
    fault_message,
    parse_hal_note,
    parse_kernels,
)
from controller.loop.entry import loop_entry

if TYPE_CHECKING:
    from controller.companion.estop import EstopPath
    from controller.companion.sdnotify import Notifier
    from controller.config.records import RigConfig
    from controller.ipc.region import Shared

__all__ = ["LOOP_MAIN", "LoopGoneError", "LoopSupervisor", "StartFailedError"]

LOOP_MAIN = "controller.loop.process:loop_process_main"
EXITING_GRACE_S = 5.0  # a loop that stored its exit code gets this long to end before a kill
NO_TICK_S = 30.0  # no heartbeat for this long (wall): a run-plan step fails when the watch
# is off, and a loop told SHUTDOWN is given up


class LoopGoneError(Exception):
    """The loop process died or hung; it is gone and the valves were nulled."""

    def __init__(self, fault_text: str) -> None:
        super().__init__(fault_text)
        self.fault_text = fault_text


class StartFailedError(Exception):
    """The loop process ended before it was READY (its messages say why); valves nulled."""

    def __init__(self, fault_text: str) -> None:
        super().__init__(fault_text)
        self.fault_text = fault_text


class LoopSupervisor:
    """One loop process at a time, and the commands to it (:attr:`commands`)."""

    def __init__(
        self,
        shared: Shared,
        notifier: Notifier,
        estop: EstopPath,
        log: Any,
        drain: Callable[[], None],
        *,
        stall_timeout_s: float | None,
    ) -> None:
        self.shared, self.notifier, self.estop, self.log = shared, notifier, estop, log
        self._drain = drain
        self.stall_timeout_s = stall_timeout_s
        self.commands = LoopCommands(shared, log, self._queue_full)
        self.proc: Any = None
        self.gate: LockstepGate | None = None
        self.config: RigConfig | None = None
        self.loop_main, self.lockstep, self.start_timeout_s = LOOP_MAIN, False, 30.0
        self.start_deadline = math.inf
        self.shutdown_sent = False
        self.restart: GainsRestart | None = None
        self._hb, self._hb_at = 0, time.monotonic()
        self._ping_hb, self._ping_at = -1, -math.inf

    @property
    def restarting(self) -> bool:
        return self.restart is not None and not self.restart.settled

    # ---- start, watch, stop -------------------------------------------------------------

    def start(self, config: RigConfig, loop_main: str, lockstep: bool, timeout_s: float) -> None:
        """Spawn the loop process on ``config``; READY is for the poll to see."""
        self.config, self.loop_main = config, loop_main
        self.lockstep, self.start_timeout_s = lockstep, timeout_s
        gate = LockstepGate(self.shared.heartbeat, config.loop.rate_hz) if lockstep else None
        ctx = multiprocessing.get_context("spawn")
        ends = None if gate is None else gate.loop_ends
        args = (loop_main, config, self.shared.name, lockstep, ends, STOP_SIGNALS)
        self.proc = ctx.Process(target=loop_entry, args=args, name="stewartd-loop")
        self.estop.before_start()
        self.shared.set_companion_pid(os.getpid())  # the loop's parent, from its first line
        with children_ignore_stop_signals():
            self.proc.start()
        if gate is not None:
            gate.started()
        self.gate = gate
        self.commands.use_gate(gate)
        self.start_deadline = time.monotonic() + timeout_s
        self.log.info("loop_started", pid=self.proc.pid, config=config.source,
                      backend=config.hal.backend, rate_hz=config.loop.rate_hz,
                      lockstep=lockstep)  # fmt: skip

    def readers(self) -> list[Any]:
        """What the poll waits on: the process's sentinel, and a lockstep loop at its gate."""
        gate = [] if self.gate is None else [self.gate.reader()]
        return [self.proc.sentinel, *gate]

    def take(self, readable: list[Any]) -> None:
        if self.gate is not None and self.gate.reader() in readable:
            self.gate.take()

    def alive(self) -> bool:
        return self.proc.is_alive()

    def watch(self) -> None:
        """Each poll: the watchdog, a hung or dead loop (LoopGoneError), the restart's step."""
        self._watch_heartbeat()
        if not self.shutdown_sent and not self.proc.is_alive():
            self._on_loop_died()

    def ticks_stopped(self) -> bool:
        """No heartbeat for :data:`NO_TICK_S` of wall time (the guard when the watch is off)."""
        return time.monotonic() - self._hb_at > NO_TICK_S

    def send_shutdown(self, source: str) -> int:
        """SHUTDOWN to the loop; the heartbeat it was decided at."""
        sent = self.commands.send(Command.SHUTDOWN, source=source)
        self.shutdown_sent = True
        return sent

    def shutdown_stuck(self, sent_hb: int, beats: float) -> str | None:
        """Why a loop told SHUTDOWN at ``sent_hb`` is given up, or None while it gets there.

        It parks in loop time, then closes the backend and stores its exit code without a
        beat: it is stuck once it ticked ``beats`` past ``sent_hb``, or once its heartbeat
        stood still (the companion not holding it at the gate) for :data:`NO_TICK_S` of wall
        time, :data:`EXITING_GRACE_S` more when it stored its exit code.
        """
        self._watch_heartbeat()
        if self._hb - sent_hb > beats:
            return f"still ticking {self._hb - sent_hb} ticks after SHUTDOWN"
        if self.gate is not None and self.gate.waiting:
            self._hb_at = time.monotonic()  # the companion holds it there: not a hang
            return None
        limit = NO_TICK_S + (EXITING_GRACE_S if self.shared.exit_code() is not None else 0.0)
        stalled_s = time.monotonic() - self._hb_at
        return f"heartbeat stopped for {stalled_s:.3f} s" if stalled_s > limit else None

    def exit_code(self) -> int | None:
        return self.proc.exitcode

    def kill_and_null(self, reason: str) -> None:
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(5.0)
        null_valves(self.config, self.log, reason=reason)

    def reap(self) -> None:
        """Whatever happened, no loop process outlives the companion."""
        if self.proc is None:
            return
        self.proc.join(0.5 if self.proc.exitcode is None else 0)
        if self.proc.is_alive():
            self.log.error("loop_killed", pid=self.proc.pid)
            self.kill_and_null("companion leaving with the loop still running")
        if self.gate is not None:
            self.gate.close()

    def _watch_heartbeat(self) -> None:
        """WATCHDOG=1 every half period, but only if the heartbeat moved since the last one.

        Before the loop's first beat (start-up, a restart) pings go on until the start timeout.
        """
        now, hb = time.monotonic(), self.shared.heartbeat()
        if hb != self._hb:
            self._hb, self._hb_at = hb, now
        period = self.notifier.watchdog_period_s
        starting = (hb == 0 or self.restarting) and now < self.start_deadline
        if period and now - self._ping_at >= period / 2 and (hb != self._ping_hb or starting):
            self.notifier.watchdog()
            self._ping_hb, self._ping_at = hb, now
        stalled_s = now - self._hb_at
        limit = self.stall_timeout_s
        stopped = self.shutdown_sent or self.restarting
        waiting = self.gate is not None and self.gate.waiting  # the companion holds it there
        if limit is not None and hb > 0 and not (stopped or waiting) and stalled_s > limit:
            if self.shared.exit_code() is not None and stalled_s < limit + EXITING_GRACE_S:
                return  # it stored its exit code: let it end, then say how (_on_loop_died)
            self._loop_gone(f"heartbeat stopped for {stalled_s:.3f} s", "loop hung",
                            stalled_s=stalled_s)  # fmt: skip

    def _on_loop_died(self) -> NoReturn:
        """The loop process ended without SHUTDOWN: before its first tick it failed to start."""
        code = self.proc.exitcode
        cause = f"signal {enum_name(signal.Signals, -code)}" if code < 0 else f"exit code {code}"
        self._drain()
        messages = [m for m in self.shared.read_messages()
                    if parse_hal_note(m) is None and parse_kernels(m) is None]  # fmt: skip
        why = messages[-1].removeprefix("loop: ") if messages else "see the log"
        if self.shared.heartbeat() == 0:
            self.log.error("loop_start_failed", detail=f"loop process ended ({cause})")
            null_valves(self.config, self.log, reason="loop failed to start")
            raise StartFailedError(f"the loop failed to start ({cause}): {why}")
        detail = f"loop process ended unasked after tick {self.shared.tick()} ({cause}): {why}"
        self._report_loop_died(detail, exitcode=code)
        null_valves(self.config, self.log, reason="loop died")
        raise LoopGoneError(f"FAULT LOOP_DIED: {detail}")

    def _queue_full(self, detail: str) -> NoReturn:
        self._loop_gone(detail, "loop takes no commands")

    def _loop_gone(self, detail: str, reason: str, **fields: Any) -> NoReturn:
        self._report_loop_died(detail, **fields)
        self.kill_and_null(reason)
        raise LoopGoneError(f"FAULT LOOP_DIED: {detail}")

    def _report_loop_died(self, detail: str, **fields: Any) -> None:
        message = fault_message(FaultCode.LOOP_DIED)
        self.log.error("fault", code="LOOP_DIED", message=message, detail=detail, **fields)
        self.notifier.status(f"FAULT LOOP_DIED: {detail}")

    # ---- set_gains: the restart ---------------------------------------------------------

    def begin_restart(
        self, config: RigConfig, gains: dict[str, Any] | None, source: str = "set_gains"
    ) -> GainsRestart:
        """Stop the loop (READY: it ends at once) to start it again on ``config``
        (``gains`` None: commissioning's restarts, ``source`` says whose)."""
        self.restart = GainsRestart(config, gains)
        self.estop.loop_stopping()
        self.send_shutdown(source)
        return self.restart

    def step_restart(self, state: int, applied: Callable[[GainsRestart], None]) -> None:
        """Each poll: move the restart on. ``applied`` is told once the new config is in."""
        restart = self.restart
        if restart is None or restart.settled:
            return
        if restart.phase is Phase.STOPPING and not self.proc.is_alive():
            self.proc.join()
            self._drain()
            if self.gate is not None:
                self.gate.close()
            if not restart.old_loop_exited(self.proc.exitcode):
                self.shutdown_sent = False
                self._on_loop_died()
            applied(restart)
            self.shutdown_sent = False
            self._hb_at = time.monotonic()
            self.start(restart.config, self.loop_main, self.lockstep, self.start_timeout_s)
        elif restart.phase is Phase.STARTING and restart.new_loop_state(state):
            self.log.info("gains_applied", law=restart.config.controller.law)
