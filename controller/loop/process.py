"""The loop process: what runs in the fresh interpreter the companion spawns.

The companion parses and validates the rig file once and hands the resulting
:class:`~controller.config.records.RigConfig` over (pickled by multiprocessing "spawn"), so
both processes see the same configuration and the loop never reads a file. Here: attach the
shared region, build the backend and the loop (its channels under the commissioning table
when the companion enabled it: :mod:`.commission`), enter real time (skipped in lockstep), run
until SHUTDOWN. Problems before the first tick are posted as text
(``Shared.read_messages``); the exit code (:class:`~controller.ipc.protocol.LoopExit`) is
also stored in the region. The valves are never left anywhere but null.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
import sys
import traceback
from datetime import UTC, datetime

from controller.config.backend import make_backend
from controller.config.records import RigConfig
from controller.ipc.protocol import EventCode, LoopExit, kernels_line
from controller.ipc.region import Shared
from controller.law.channels import make_channels
from controller.loop import rt
from controller.loop.clock import RealClock, SimClock
from controller.loop.commission import TableChannels
from controller.loop.cycle import Loop
from controller.loop.gate import GatedClock
from hal.base import HalError

__all__ = ["loop_process_main"]


def loop_process_main(
    config: RigConfig, shared_name: str, lockstep: bool = False, gate: tuple | None = None
) -> int:
    """Entry of the loop process: run until SHUTDOWN; returns the exit code.

    ``gate`` (lockstep: the loop ends of the companion's :class:`~.gate.GatedClock` pipes,
    ``(reached, limits)``) makes the simulated clock wait for the companion at each limit.
    """
    try:
        shared = Shared.attach(shared_name)
    except FileNotFoundError:
        # The companion died while this process started, and the next daemon on the rig
        # removed its region as stale (region.remove_stale) before we attached it: nothing to
        # run for, and only the journal to tell.
        spawner = multiprocessing.parent_process()
        parent = spawner.pid if spawner is not None else None
        if parent is None or os.getppid() == parent:
            raise
        _tell_journal(LoopExit.PARENT_DIED, parent, 0)
        return int(LoopExit.PARENT_DIED)
    parent = shared.companion_pid() or os.getppid()
    try:
        code = _run(config, shared, lockstep, gate, parent)
    except BaseException:
        where = f"after tick {shared.tick()}" if shared.heartbeat() else "before the first tick"
        shared.post_message(f"loop: unexpected error {where}\n" + traceback.format_exc())
        code = LoopExit.ERROR
    shared.push_event(shared.tick(), EventCode.LOOP_EXIT, code, 0, 0.0)
    shared.mark_exited(code)
    if code == LoopExit.PARENT_DIED or os.getppid() != parent:
        _tell_journal(code, parent, shared.tick())
    shared.close()
    return int(code)


def _tell_journal(code: int, parent: int, tick: int) -> None:
    """With the companion gone, nobody reads the region: say on stderr (journald) how we left.

    One JSON line like the companion's records (the loop process has no logger).
    """
    record = {
        "event": "loop_exit",
        "level": "error",
        "ts": datetime.now(UTC).isoformat(),
        "exitcode": int(code),
        "exit": LoopExit(code).name if code in iter(LoopExit) else str(code),
        "reason": f"the companion (PID {parent}) died"
        + ("; e-stopped at once, valves null" if code == LoopExit.PARENT_DIED else "; valves null"),
        "tick": int(tick),
    }
    with contextlib.suppress(OSError, ValueError):
        print(json.dumps(record), file=sys.stderr, flush=True)


def _run(config: RigConfig, shared: Shared, lockstep: bool, gate: tuple | None, parent: int) -> int:
    """Build, enter real time, tick until SHUTDOWN. ``parent``: the companion's PID.

    A companion that died while this process was starting (its ``getppid()`` is already
    another's) leaves nothing to run for: the loop ends before opening the backend, and
    otherwise sees it at its first tick (issue 29: such a loop used to run on, holding the
    rig, because it took whoever was its parent by then for the companion)."""
    if os.getppid() != parent:
        shared.post_message(f"loop: the companion (PID {parent}) died before the loop started")
        return LoopExit.PARENT_DIED
    if lockstep:
        clock = SimClock() if gate is None else GatedClock(*gate)
    else:
        clock = RealClock(config.loop.spin_s)
    channels = None
    if shared.commission.enabled:  # COMMISSIONING: the companion drives the table
        channels = TableChannels(make_channels(config), config, shared.commission)
    try:
        loop = Loop(config, make_backend(config), clock, shared=shared, channels=channels)
    except HalError as exc:
        shared.post_message(f"loop: cannot start the {config.hal.backend!r} backend: {exc}")
        return LoopExit.BACKEND
    shared.post_message(kernels_line(loop.kernel_forms()))
    try:
        realtime = _enter_realtime(config, shared, lockstep)
        if realtime is None:
            return LoopExit.REALTIME
        shared.mark_started(realtime, lockstep)
        shared.push_event(0, EventCode.LOOP_STARTED, int(realtime), 0, config.loop.period_s)
        loop.run(parent_pid=parent)
        return loop.exit_code
    finally:
        try:
            loop.close()  # valves null first, still in real time, the collector still off
        finally:
            rt.leave_realtime()
            rt.thaw_gc()


def _enter_realtime(config: RigConfig, shared: Shared, lockstep: bool) -> bool | None:
    """Real-time set-up; warnings go to the message area. None = required and refused."""
    if lockstep:
        rt.freeze_gc()
        return False
    try:
        report = rt.enter_realtime(config.loop)
    except rt.RealtimeError as exc:
        shared.post_message(f"loop: {exc}")
        return None
    for warning in report.warnings:
        shared.post_message(f"loop: real-time warning: {warning}")
    return report.complete
