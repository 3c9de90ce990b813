"""The daemon's COMMISSIONING state: ``commission start`` to the rig back in READY.

:class:`Commissioning` is the companion's part for it. ``start`` (READY only, after the
operator confirmed) spawns the commissioning process (:mod:`controller.commission.live`,
by name, as the loop's entry is), which checks the legs and tests and answers with the
loop's configuration on the commissioning limits (the rig file's ``commission:`` section:
valve limit, stroke window, speed). Then, one phase a poll:

::

    PREPARING ─▶ RESTARTING ─▶ ENGAGING ─▶ RUNNING ─▶ RETURNING ─▶ PARKING ─▶ RESTORING
                     │             │           │           │           │         (READY)
                     └─────────────┴───────────┴───────────┴───────────┴─▶ FAULTED ─(ack)─▶

- RESTARTING: the loop is restarted (the ``set_gains`` restart, :mod:`.restart`) on the
  commissioning limits with the region's commissioning table enabled, so its channels are
  :class:`~controller.loop.commission.TableChannels`;
- ENGAGING: ENGAGE, as the operator's; RUNNING: the commissioning process drives the table
  (one leg moves, the others hold) until it is done, aborted, or sees a fault row;
- RETURNING: its test ended, every leg's hold position ramps home at the move speed;
  PARKING: the table let go, PARK; RESTORING: the loop restarted on the rig's own file.
- FAULTED: every fault latches as usual (the e-stop's own path is untouched: it latches in
  the loop's tick whatever this part does); once the operator acknowledged it (READY) the
  loop is restored. ``abort`` (or ``stop``) ends RUNNING through RETURNING, an earlier phase
  through PARKING or at once.

The table has one writer at a time: this part before the commissioning process starts and
after it ended, the process while it runs. In lockstep the loop's gate waits until the
process has acted on every row (:meth:`holds_gate`), so a run is repeatable. Not real-time.
"""

from __future__ import annotations

import contextlib
import enum
import importlib
import math
import multiprocessing
import sys
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from controller.companion.signals import children_ignore_stop_signals, ignore_stop_signals
from controller.ipc import commission_table as ct
from controller.ipc.protocol import COL_Y, Command, LoopState

if TYPE_CHECKING:
    from pathlib import Path

    from controller.companion.commands import LoopCommands
    from controller.companion.loop_view import LoopView
    from controller.companion.restart import GainsRestart
    from controller.config.records import RigConfig
    from controller.ipc.region import Shared

__all__ = ["CHILD_MAIN", "Commissioning", "Phase"]

CHILD_MAIN = "controller.commission.live:main"
HOME_TOLERANCE_M = 0.001
REST_MARGIN_M = 0.002  # a leg this close to the commissioning hard limit refuses the start
RETURN_MARGIN_S = 10.0
PHASE_TIMEOUT_S = 120.0  # restarting, engaging, parking: far beyond what they take
CHILD_GRACE_S = 3.0  # an aborted commissioning process gets this long to end its test


class Phase(enum.Enum):
    PREPARING = "preparing"
    RESTARTING = "restarting"
    ENGAGING = "engaging"
    RUNNING = "running"
    RETURNING = "returning"
    PARKING = "parking"
    RESTORING = "restoring"
    FAULTED = "faulted"


def _child_entry(main: str, config: Any, shared_name: str, conn: Any, request: dict) -> None:
    """Body of the commissioning process: the companion owns SIGINT/SIGTERM."""
    ignore_stop_signals()
    module_name, _, attr = main.partition(":")
    sys.exit(getattr(importlib.import_module(module_name), attr)(config, shared_name, conn,
                                                                  request))  # fmt: skip


class _Run:
    """One commissioning run's state (what ``status`` shows)."""

    def __init__(self, request: dict[str, Any], proc: Any, conn: Any) -> None:
        self.request, self.proc, self.conn = request, proc, conn
        self.phase = Phase.PREPARING
        self.since = time.monotonic()
        self.started_s = time.time()
        self.plan: dict[str, Any] | None = None
        self.progress: dict[str, Any] = {}
        self.waiting: dict[str, Any] | None = None
        self.outcome: tuple[str, str] | None = None  # ("done" | "aborted" | "failed", detail)
        self.done: dict[str, Any] | None = None
        self.refused: str | None = None
        self.abort_asked: str | None = None
        self.restart: GainsRestart | None = None
        self.deadline = math.inf


class Commissioning:
    """The COMMISSIONING state's part (module doc)."""

    def __init__(
        self,
        config: RigConfig,
        shared: Shared,
        view: LoopView,
        commands: LoopCommands,
        restart: Callable[[RigConfig, dict[str, Any] | None], GainsRestart],
        log: Any,
        child_main: str = CHILD_MAIN,
    ) -> None:
        self.config, self.shared, self.view, self.commands = config, shared, view, commands
        self.table = shared.commission
        self._restart, self.log, self.child_main = restart, log, child_main
        self.run: _Run | None = None
        self.last: dict[str, Any] | None = None

    @property
    def active(self) -> bool:
        """The daemon is COMMISSIONING (or in a FAULT latched while it was)."""
        return self.run is not None

    # ---- requests -------------------------------------------------------------------------

    def start(self, request: dict[str, Any], out: Path, **peer: Any) -> _Run:
        """Spawn the commissioning process for ``request`` (legs, tests, quick, from_truth);
        the report goes to ``out`` (created by the caller)."""
        request = {**request, "out": str(out)}
        ctx = multiprocessing.get_context("spawn")
        ours, theirs = ctx.Pipe()
        proc = ctx.Process(target=_child_entry, name="stewartd-commission",
                           args=(self.child_main, self.config, self.shared.name, theirs,
                                 request))  # fmt: skip
        with children_ignore_stop_signals():
            proc.start()
        theirs.close()
        self.run = run = _Run(request, proc, ours)
        run.deadline = time.monotonic() + PHASE_TIMEOUT_S
        self.log.info("commission_start", legs=request.get("legs"), tests=request.get("tests"),
                      out=str(out), pid=proc.pid, **peer)  # fmt: skip
        return run

    def abort(self, reason: str, **peer: Any) -> None:
        run = self.run
        if run is None or run.abort_asked:
            return
        run.abort_asked = reason
        self.log.info("commission_abort", phase=run.phase.value, reason=reason, **peer)
        if run.phase is Phase.RUNNING:
            self._tell({"abort": reason})
            run.deadline = time.monotonic() + CHILD_GRACE_S
        elif run.phase is Phase.PREPARING:
            self._end_child()
            self._finish("aborted", reason)

    def confirm(self, leg: int, stroke_m: float) -> bool:
        """The operator's measured stroke of ``leg`` (1-6); False if none was asked for."""
        run = self.run
        if run is None or run.waiting is None or run.waiting.get("leg") != leg:
            return False
        self._tell({"confirm": [leg - 1, stroke_m]})
        run.waiting = None
        return True

    def status(self) -> dict[str, Any] | None:
        run = self.run
        if run is None:
            return None if self.last is None else {"active": False, "last": self.last}
        plan = run.plan or {}
        return {
            "active": True,
            "phase": run.phase.value,
            "legs": [n + 1 for n in plan.get("legs", [])],
            "tests": plan.get("tests", []),
            "out": run.request["out"],
            "test": run.progress.get("test"),
            "leg": run.progress.get("leg"),
            "steps": run.progress.get("steps", 0),
            "loop_time_s": run.progress.get("loop_time_s", 0.0),
            "elapsed_s": round(time.monotonic() - run.since, 1),
            "waiting_for_confirm": run.waiting,
            "last": self.last,
        }

    # ---- each poll ------------------------------------------------------------------------

    def holds_gate(self) -> bool:
        """Lockstep: the loop waits until the commissioning process acted on its rows."""
        run = self.run
        return (run is not None and run.phase is Phase.RUNNING and run.proc.is_alive()
                and self.table.word(ct.ACTIVE) != 0.0
                and self.table.word(ct.SEEN) < self.shared.tick())  # fmt: skip

    def poll(self) -> None:
        run = self.run
        if run is None:
            return
        self._messages(run)
        if self.run is None:
            return
        state = self.view.state
        if state == LoopState.FAULT and run.phase not in (Phase.PREPARING, Phase.FAULTED,
                                                          Phase.RESTORING):  # fmt: skip
            self._faulted(run)
        getattr(self, f"_{run.phase.name.lower()}")(run, state)

    def _preparing(self, run: _Run, state: int) -> None:
        self._timeout(run)
        if self.run is not run:
            return
        if run.plan is None and not run.proc.is_alive():  # refused: nothing changed
            self._finish("failed", run.refused or "the commissioning process ended",
                         keep=run.refused is None)  # fmt: skip
        elif run.plan is not None:
            self.table.enable(True)
            run.restart = self._restart(run.plan["config"], None)
            self._enter(run, Phase.RESTARTING)

    def _restarting(self, run: _Run, state: int) -> None:
        restart = run.restart
        if not restart.settled:
            return
        if restart.error:
            self._end_child()
            self._finish("failed", f"the loop did not restart: {restart.error}")
        elif run.abort_asked:
            self._end_child()
            self._restore(run)
        elif state == LoopState.READY:
            self.commands.send(Command.ENGAGE, source="commission")
            self._enter(run, Phase.ENGAGING)

    def _engaging(self, run: _Run, state: int) -> None:
        if state == LoopState.ENGAGED:
            if run.abort_asked:
                self._end_child()
                self._park(run)
            else:
                self._tell({"engaged": True})
                self._enter(run, Phase.RUNNING)
        self._timeout(run)

    def _running(self, run: _Run, state: int) -> None:
        if run.proc.is_alive():
            if run.abort_asked and time.monotonic() > run.deadline:
                self._end_child()
            return
        if run.outcome is None:
            run.outcome = ("failed", f"the commissioning process ended ({run.proc.exitcode})")
        self._return_home(run)

    def _returning(self, run: _Run, state: int) -> None:
        row = self.view.last_row
        home = row is not None and all(abs(y) < HOME_TOLERANCE_M for y in row[COL_Y : COL_Y + 6])
        if home or time.monotonic() > run.deadline:
            self.table.put(ct.ACTIVE, 0.0)
            self._park(run)

    def _parking(self, run: _Run, state: int) -> None:
        if state == LoopState.READY:
            self._restore(run)
        self._timeout(run)

    def _restoring(self, run: _Run, state: int) -> None:
        restart = run.restart
        if restart is None or not restart.settled:
            return
        outcome = run.outcome or ("aborted", run.abort_asked or "ended")
        if restart.error:
            outcome = ("failed", f"the loop did not restart on the rig file: {restart.error}")
        self._finish(*outcome)

    def _faulted(self, run: _Run, state: int | None = None) -> None:
        if run.phase is not Phase.FAULTED:
            self.log.warning("commission_fault", phase=run.phase.value)
            if run.proc.is_alive():
                self._tell({"abort": "the loop latched a fault"})
            run.deadline = time.monotonic() + CHILD_GRACE_S
            if run.outcome is None:
                run.outcome = ("aborted", f"the loop latched a fault ({run.phase.value})")
            run.phase = Phase.FAULTED
            return
        if run.proc.is_alive():
            if time.monotonic() > run.deadline:
                self._end_child()
            return
        self.table.put(ct.ACTIVE, 0.0)
        if state == LoopState.READY:  # acknowledged
            self._restore(run)

    # ---- steps ----------------------------------------------------------------------------

    def _enter(self, run: _Run, phase: Phase, timeout_s: float = PHASE_TIMEOUT_S) -> None:
        run.phase = phase
        run.deadline = time.monotonic() + timeout_s
        self.log.info("commission_phase", phase=phase.value)

    def _timeout(self, run: _Run) -> None:
        """A phase that took far too long: PREPARING ends; a moving loop is e-stopped (the
        fault then ends the run as any fault does). The restarts have the supervisor's own
        start timeout."""
        if self.run is not run or time.monotonic() <= run.deadline:
            return
        self.log.error("commission_timeout", phase=run.phase.value)
        run.outcome = ("failed", f"{run.phase.value} took over {PHASE_TIMEOUT_S:g} s")
        self._end_child()
        if run.phase is Phase.PREPARING:
            self._finish(*run.outcome)
        elif run.phase in (Phase.ENGAGING, Phase.PARKING):
            self.commands.send(Command.ESTOP, source="commission")

    def _return_home(self, run: _Run) -> None:
        """The process is gone: end its test, and every leg ramps home under the table."""
        table = self.table
        gen = int(table.word(ct.GEN))
        if gen and table.ended(gen) is None:
            table.stop(gen)
        table.hold([0.0] * 6)
        c = run.plan["config"]
        ramp = c.commission.stroke_window_m / c.motion.ramp_speed_m_s
        self._enter(run, Phase.RETURNING, ramp + RETURN_MARGIN_S)

    def _park(self, run: _Run) -> None:
        self.commands.send(Command.PARK, source="commission")
        self._enter(run, Phase.PARKING)

    def _restore(self, run: _Run) -> None:
        self.table.enable(False)
        run.restart = self._restart(self.config, None)
        self._enter(run, Phase.RESTORING)

    def _finish(self, outcome: str, detail: str, keep: bool = True) -> None:
        """The run is over (``keep``: ``status`` shows how as ``last``)."""
        run = self.run
        if keep:
            self.last = {"outcome": outcome, "detail": detail, "out": run.request["out"],
                         "finished_s": time.time(), **(run.done or {})}  # fmt: skip
        self.log.info("commission_end", outcome=outcome, detail=detail)
        self._end_child()
        run.conn.close()
        self.run = None

    def _end_child(self) -> None:
        proc = self.run.proc
        if proc.is_alive():
            proc.kill()
            proc.join(5.0)

    def _tell(self, message: dict[str, Any]) -> None:
        with contextlib.suppress(OSError, ValueError):  # it is gone: the poll sees its exit
            self.run.conn.send(message)

    def _messages(self, run: _Run) -> None:
        try:
            while run.conn.poll():
                self._message(run, run.conn.recv())
        except (EOFError, OSError):
            return

    def _message(self, run: _Run, message: dict[str, Any]) -> None:
        if "config" in message:
            run.refused = self._outside(message["config"])
            if run.refused is None:
                run.plan = message
            else:
                self._end_child()
        elif "refused" in message:
            run.refused = message["refused"]
        elif "status" in message:
            run.progress = message["status"]
            run.waiting = None
        elif "confirm" in message:
            run.waiting = message["confirm"]
            self.log.info("commission_confirm_asked", **message["confirm"])
        elif "done" in message:
            run.done = message["done"]
            run.outcome = ("done", f"report in {message['done'].get('out')}")
        elif "aborted" in message:
            run.outcome = ("aborted", message["aborted"])
        elif "error" in message:
            run.outcome = ("failed", message["error"])

    def _outside(self, config: RigConfig) -> str | None:
        """Why the loop cannot run on the commissioning limits ``config`` from where the legs
        are now: a leg beyond its hard limit (the window and its guard) would latch
        HARD_LIMIT at once, and the fault could not be acknowledged (its cause stays)."""
        row = self.view.last_row
        if row is None:
            return None
        hard, window = config.stroke.hard_limit_m, config.commission.stroke_window_m
        for n in range(6):
            y = float(row[COL_Y + n])
            if abs(y) > hard - REST_MARGIN_M:
                return (f"commission start: leg {n + 1} is at {1e3 * y:+.1f} mm, beyond the "
                        f"commissioning limit ±{1e3 * hard:.0f} mm (commission.stroke_window_m "
                        f"{1e3 * window:.0f} mm and its guard): engage and park nearer "
                        "mid-stroke, or widen commission.stroke_window_m")  # fmt: skip
        return None

    def close(self) -> None:
        """The daemon is leaving: no commissioning process outlives it."""
        if self.run is not None:
            self._end_child()
