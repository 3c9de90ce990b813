"""The companion process: ``stewartd run`` (``safe_outputs`` is re-exported for the CLI).

``run`` validates the config, creates the shared region (:mod:`controller.ipc.region`),
starts the 1 ms loop process and then does all the non-real-time work in one poll (every
20 ms at most, a ``select`` timeout: never spinning). :class:`Companion` wires the parts,
each in its own module and each given only what it uses:

- the e-stop path (:mod:`.estop`): the request bumps the region's e-stop word, which the
  loop reads first every tick; it shares nothing that can fill up, and is the shortest;
  the e-stop socket (:mod:`.estop_socket`) has a process of its own at SCHED_FIFO, so
  ``stewartctl estop`` does not wait for this process's poll or its share of the CPU;
- the supervisor (:mod:`.supervisor`): the loop process's lifecycle, the heartbeat watch
  and the systemd watchdog, death and hang (valves null, exit 3), the ``set_gains``
  restart (:mod:`.restart`), and the commands to the loop (:mod:`.commands`, held at the
  lockstep gate, :mod:`.gate`, so they take effect at defined ticks);
- the fan-out (:mod:`.fanout`): the loop's events, telemetry and messages to the view of
  the loop (:mod:`.loop_view`), the run summary, the recording, socket subscribers, systemd;
- the stream (:mod:`.streaming` over :mod:`.stream`'s receiver thread);
- the operator (:mod:`.operator`): the command socket's requests (:mod:`.server`);
- the run plan (:mod:`.plan`) of a run that is not a service.

SIGTERM/SIGINT become a SHUTDOWN (park within ``safety.park_timeout_s``, valves null, exit
0; :mod:`.signals`); a second signal sends ESTOP. Every command to the loop is logged with
its source: ``socket`` (with the peer's pid and uid), ``signal``, ``set_gains`` or ``run``.

Exit codes: 0 clean; 1 fault (latched during a demo, loop failed to start or to stop, valves
not nulled); 2 bad configuration or arguments (nothing started); 3 loop died or hung.
"""

from __future__ import annotations

import contextlib
import math
import os
import select
import signal
import sys
import time
from collections.abc import Callable
from typing import IO, Any

import yaml

from controller.companion import logs
from controller.companion.adaptation import save_adaptation, seeded
from controller.companion.commissioning import Commissioning
from controller.companion.estop import EstopPath
from controller.companion.estop_socket import EstopSocket
from controller.companion.events import enum_name
from controller.companion.fanout import Fanout, Recordings, Subscribers
from controller.companion.feeder import MotionFeeder, check_confined
from controller.companion.files import FileRoots
from controller.companion.gains import GainsEditor
from controller.companion.hal_log import HalLog
from controller.companion.lock import RigBusyError, RigLock, lock_key
from controller.companion.loop_view import LoopView
from controller.companion.motion_check import CheckedFile
from controller.companion.operator import Operator
from controller.companion.paths import daemon_socket_path, estop_socket_path
from controller.companion.plan import Plan, RunPlan, run_report
from controller.companion.pulse import pulsing
from controller.companion.recorder import RecordingError, rig_preamble
from controller.companion.report import TelemetrySummary
from controller.companion.restart import GainsRestart
from controller.companion.safe_outputs import load_or_explain, null_valves, safe_outputs
from controller.companion.sdnotify import Notifier
from controller.companion.server import ControlServer, ServerError
from controller.companion.signals import SignalPipe
from controller.companion.streaming import Streaming
from controller.companion.supervisor import (
    LOOP_MAIN,
    LoopGoneError,
    LoopSupervisor,
    StartFailedError,
)
from controller.companion.verdicts import MotionVerdicts
from controller.config.records import RigConfig
from controller.ipc.protocol import LoopState
from controller.ipc.region import RegionFullError, Shared, remove_stale
from controller.rig.motion_file import MotionFileError, is_motion_file
from controller.rig.motions import MOTION_NAMES
from hal.kinematics import Kinematics

__all__ = [
    "EXIT_CONFIG",
    "EXIT_FAULT",
    "EXIT_LOOP_DIED",
    "EXIT_OK",
    "run",
    "safe_outputs",
]

EXIT_OK, EXIT_FAULT, EXIT_CONFIG, EXIT_LOOP_DIED = 0, 1, 2, 3
POLL_S = 0.02
SERVE_MIN_S = 0.005  # the socket is serviced at most this often (flooding cannot spin us)
SHUTDOWN_MARGIN_S = 5.0  # loop time past park_timeout_s a loop told SHUTDOWN may still tick
SWITCH_INTERVAL_S = 0.001
COMPANION_NICE = -10


def run(
    config_path: str,
    *,
    motion: str | None = "demo",
    duration_s: float | None = None,
    lockstep: bool = False,
    service: bool = False,
    stall_timeout_s: float | None = 0.5,
    start_timeout_s: float = 30.0,
    loop_main: str = LOOP_MAIN,
    out: IO[str] | None = None,
    record: str | None = None,
    log_format: str = "auto",
    serve: bool = True,
    load_adaptation: str | None = None,
    save_adaptation_to: str | None = None,
) -> int:
    """Run the daemon; returns the exit code. Call from the main thread (signal handlers).

    ``service=True`` (systemd): stay in READY, never engage by itself, run until SIGTERM.
    Otherwise engage, play ``motion`` (a name in ``controller.rig.motions.MOTION_NAMES``, or
    a CSV motion file, checked before anything starts and fed through the ring) for
    ``duration_s`` (None or longer than the motion: all of it; counted in loop ticks, so
    lockstep runs are not paced), park, shut down and print the summary to ``out`` (stdout);
    ``motion=None`` engages and holds home until SIGTERM/SIGINT, then parks.
    ``stall_timeout_s`` (None: off) is how long the heartbeat may stop before the loop counts
    as hung. ``loop_main`` ("module:function") is the loop process's entry point.
    ``record``: record every tick to this CSV file (``.gz``: gzip) from the start.
    ``log_format``: ``auto``, ``json`` or ``console`` (:func:`controller.companion.logs.configure`).
    ``serve``: serve the command socket (:mod:`controller.companion.paths` says where).
    ``load_adaptation`` / ``save_adaptation_to``: adaptation files (controller/companion/
    adaptation.py) seeding the law's adaptive parameters, and written when the run ends.
    """
    tee = logs.LogTee()
    logs.configure(fmt=log_format, tee=tee)
    sys.setswitchinterval(SWITCH_INTERVAL_S)  # the recorder's thread yields the poll the GIL soon
    _raise_priority()
    config = load_or_explain(config_path)
    config = seeded(config, load_adaptation) if config is not None else None
    if config is None:
        return EXIT_CONFIG
    roots = FileRoots.from_config(config.operator.motion_dir, config.operator.record_dir, service)
    problem = _argument_problem(motion, duration_s)
    checked, problem = (None, problem) if problem else _motion_file(config, motion, roots)
    if problem:
        print(f"stewartd: {problem}; nothing started", file=sys.stderr)
        return EXIT_CONFIG
    lock = _claim_rig(config)
    if lock is None:
        return EXIT_CONFIG
    notifier = Notifier.from_environ()
    try:
        with (
            lock,
            SignalPipe() as signals,
            Shared.create(key=lock.key) as shared,
            pulsing(shared, config, logs.get_logger("stewartd"), enabled=not lockstep),
        ):
            companion = Companion(config, shared, notifier, signals, stall_timeout_s, roots)
            if checked is not None:  # played by its confined path, not checked again
                companion.feeder.adopt(checked)
                motion = checked.path
            try:
                companion.open_outputs(serve, record, tee)
            except (ServerError, RecordingError) as exc:
                companion.close_outputs()
                print(f"stewartd: {exc}; nothing started", file=sys.stderr)
                return EXIT_CONFIG
            try:
                companion.start(loop_main, lockstep, start_timeout_s)
                plan = None if service else Plan(motion, duration_s)
                code = companion.main(plan, out or sys.stdout)
                if save_adaptation_to is not None:
                    save_adaptation(save_adaptation_to, companion.summary, config)
                return code
            finally:
                companion.close_outputs()
    except RegionFullError as exc:
        print(f"stewartd: {exc}; nothing started", file=sys.stderr)
        return EXIT_FAULT
    finally:
        lock.release()
        notifier.close()


def _raise_priority() -> None:
    """The companion carries the e-stop: nice ``COMPANION_NICE`` where allowed (root, or the
    unit's ``Nice=``), so CPU hogs at nice 0 cannot starve its poll; else as it is."""
    with contextlib.suppress(OSError):
        if os.getpriority(os.PRIO_PROCESS, 0) > COMPANION_NICE:
            os.setpriority(os.PRIO_PROCESS, 0, COMPANION_NICE)


def _claim_rig(config: RigConfig) -> RigLock | None:
    """The rig's lock, with what a killed daemon of this rig left in /dev/shm removed.

    None (after saying why on stderr) when another daemon, or the loop process of a killed
    one, still drives the rig.
    """
    lock = RigLock(lock_key(config))
    try:
        lock.acquire()
        removed, running = remove_stale(lock.key)
        if running:
            what = "loop process left by a killed daemon"
            raise RigBusyError(lock.key, running[0], lock.path, what=what)
    except RigBusyError as exc:
        lock.release()
        print(f"stewartd: {exc}; nothing started", file=sys.stderr)
        return None
    log = logs.get_logger("stewartd")
    for path in removed:
        log.warning("stale_region_removed", path=path)
    return lock


def _motion_file(
    config: RigConfig, motion: str | None, roots: FileRoots
) -> tuple[CheckedFile | None, str | None]:
    """A motion file (inside ``operator.motion_dir``, as for ``play``) is checked whole before
    anything starts: (the checked file, None) or (None, why not)."""
    if motion is None or not is_motion_file(motion):
        return None, None
    try:
        return check_confined(config, roots.motion_dir, motion, "--motion"), None
    except MotionFileError as exc:
        return None, "motion file refused:\n  " + str(exc).replace("\n", "\n  ")


def _argument_problem(motion: str | None, duration_s: float | None) -> str | None:
    if motion is not None and not is_motion_file(motion) and motion not in MOTION_NAMES:
        return f"unknown motion {motion!r}; known: {', '.join(MOTION_NAMES)}"
    if duration_s is not None and not (math.isfinite(duration_s) and duration_s > 0):
        return f"duration must be a positive number of seconds, got {duration_s!r}"
    return None


class Companion:
    """The companion's parts, wired; every wait goes through :meth:`_poll`."""

    def __init__(
        self,
        config: RigConfig,
        shared: Shared,
        notifier: Notifier,
        signals: SignalPipe,
        stall_timeout_s: float | None,
        roots: FileRoots,
    ) -> None:
        self.config, self.shared, self.notifier, self.signals = config, shared, notifier, signals
        self.roots = roots
        log = self.log = logs.get_logger("stewartd")
        self.stop_signal: int | None = None
        self.estop = EstopPath(shared, log)
        self.supervisor = LoopSupervisor(
            shared, notifier, self.estop, log, self._drain, stall_timeout_s=stall_timeout_s
        )
        self.commands = self.supervisor.commands
        self.feeder = MotionFeeder(config, shared, self.commands.send)
        self.hal = HalLog(config, log)
        self.view = LoopView(self.feeder, self.hal, log, config.loop.period_s)
        geometry = config.geometry
        self.summary = TelemetrySummary(Kinematics(geometry), geometry.home.as_tuple())
        self.gains_editor = GainsEditor(config)
        self.recordings = Recordings(log, roots.record_dir, self._recording_preamble)
        self.subscribers = Subscribers(config)
        self.fanout = Fanout(shared, self.view, self.hal, self.summary, self.recordings,
                             self.subscribers, notifier, log, config.hal.backend)  # fmt: skip
        self.streaming = Streaming(config, shared, log)
        self.commissioning = Commissioning(
            config, shared, self.view, self.commands,
            lambda c, gains: self.supervisor.begin_restart(c, gains, source="commission"), log,
        )  # fmt: skip
        self.server: ControlServer | None = None
        self.estop_socket: EstopSocket | None = None
        self._served_at = -math.inf
        self._gate_estops = 0  # e-stop requests seen at the last look at the lockstep gate
        self.operator = Operator(
            config,
            shared=shared,
            view=self.view,
            commands=self.commands,
            estop=self.estop,
            recordings=self.recordings,
            streaming=self.streaming,
            feeder=self.feeder,
            verdicts=MotionVerdicts(config),
            gains_editor=self.gains_editor,
            hal=self.hal,
            roots=roots,
            restart=self.supervisor.begin_restart,
            restarting=lambda: self.supervisor.restarting,
            restart_timeout_s=30.0,
            lockstep=False,
            log=log,
            commissioning=self.commissioning,
        )

    # ---- start and the two modes --------------------------------------------------------

    def start(self, loop_main: str, lockstep: bool, timeout_s: float) -> None:
        self.operator.lockstep, self.operator.restart_timeout_s = lockstep, timeout_s
        self.supervisor.start(self.config, loop_main, lockstep, timeout_s)
        if self.server is not None:
            self.log.info("socket_listening", **self.server.describe())
        self.streaming.announce()

    def main(self, plan: Plan | None, out: IO[str]) -> int:
        """Wait for READY, serve (``plan`` None) or run the plan, shut down; the exit code."""
        try:
            code = self._serve(plan)
        except LoopGoneError as exc:
            self.view.loop_gone(exc.fault_text)
            code = EXIT_LOOP_DIED
        except StartFailedError as exc:
            self.view.fault_text = exc.fault_text
            code = EXIT_FAULT
        finally:
            self.commissioning.close()
            self.supervisor.reap()
        self._drain()
        self.view.flush_overruns()
        if code == EXIT_OK and self.view.latched:  # e.g. a second signal's ESTOP while parking
            code = EXIT_FAULT
        self.log.info("exit", code=code, **self._stats_fields())
        if plan is not None:
            report = run_report(plan, self.config, self.view, self.summary, self.shared.stats(),
                                lockstep=self.supervisor.lockstep,
                                signal_name=self._signal_name(), code=code)  # fmt: skip
            print(report, file=out, flush=True)
        return code

    def _serve(self, plan: Plan | None) -> int:
        view = self.view
        started = self._wait(lambda: view.state != LoopState.OFF, None, until_fault=False)
        if not started and self.stop_signal is None:
            self.log.error("loop_start_timeout")
            self.supervisor.kill_and_null("loop did not become ready")
            return EXIT_FAULT
        result = EXIT_OK
        if started and plan is None:
            self._wait(lambda: False, None, until_fault=False)
        elif started:
            result = EXIT_OK if self._run_plan(plan) else EXIT_FAULT
        return self._shutdown() or result

    def _run_plan(self, plan: Plan) -> bool:
        runner = RunPlan(
            self.config,
            self.view,
            self.commands,
            self.feeder,
            wait=lambda done: self._wait(done, None),
            stopped=lambda: self.stop_signal is not None,
            ticks_stopped=self.supervisor.ticks_stopped,
            log=self.log,
        )
        return runner.run(plan)

    def _shutdown(self) -> int:
        """SHUTDOWN (the loop parks, nulls, exits); wait for the process while it gets there.

        Judged as the run is, on loop time: a loop that still ticks ``park_timeout_s +
        SHUTDOWN_MARGIN_S`` of loop time after SHUTDOWN (its own park timeout ends it before)
        is given up, and one whose heartbeat stopped without its process ending
        (:meth:`~.supervisor.LoopSupervisor.shutdown_stuck`). A wall-clock limit killed a
        lockstep loop parking normally on a loaded machine (20-40 times slower than real time).
        """
        sup, state = self.supervisor, enum_name(LoopState, self.view.state)
        self.notifier.stopping(f"{state}: parking and shutting down")
        self.log.info("shutdown", state=state, signal=self._signal_name())
        sent = sup.send_shutdown("run" if self.stop_signal is None else "signal")
        loop_s = self.config.safety.park_timeout_s + SHUTDOWN_MARGIN_S
        stuck: str | None = None

        def ended() -> bool:
            nonlocal stuck
            stuck = sup.shutdown_stuck(sent, loop_s * self.config.loop.rate_hz)
            return not sup.alive() or stuck is not None

        self._wait(ended, None, until_stop=False, until_fault=False)
        if sup.alive():
            self.log.error("loop_exit_timeout", detail=stuck or "gave up", loop_s=loop_s)
            sup.kill_and_null("loop did not exit after SHUTDOWN")
            return EXIT_FAULT
        self._drain()
        code = sup.exit_code()
        if code != 0:
            self.log.error("loop_exit", exitcode=code)
            null_valves(self.config, self.log, reason=f"loop exit code {code}")
            return EXIT_FAULT
        self.log.info("loop_exit", exitcode=0)
        return EXIT_OK

    def _signal_name(self) -> str | None:
        return None if self.stop_signal is None else signal.Signals(self.stop_signal).name

    def _stats_fields(self) -> dict[str, Any]:
        stats = self.shared.stats()
        fields = {k: stats[k] for k in ("ticks", "overruns", "misses", "telemetry_dropped")}
        timing = self.summary.timing_us()
        if self.supervisor.lockstep:  # simulated clock: there is no wake-up to measure
            timing = {k: v for k, v in timing.items() if not k.startswith("wake")}
        return {**fields, **timing}

    # ---- polling ------------------------------------------------------------------------

    def _wait(
        self,
        done: Callable[[], bool],
        timeout_s: float | None,
        *,
        until_stop: bool = True,
        until_fault: bool = True,
    ) -> bool:
        """Poll until ``done()``; False on timeout, a stop signal or a latched fault.

        A fault or stop signal seen in the same poll as ``done()`` wins.
        """
        deadline = math.inf if timeout_s is None else time.monotonic() + timeout_s
        view, sup = self.view, self.supervisor
        while True:
            self._poll()
            if until_fault and view.state == LoopState.FAULT:
                return False
            if until_stop and self.stop_signal is not None:
                return False
            if done():
                return True
            now = time.monotonic()
            if now > deadline or (view.state == LoopState.OFF and now > sup.start_deadline):
                return False

    def _poll(self) -> None:
        """One companion step: sleep ≤ 20 ms, then signals, the fan-out, the supervisor, the
        socket. First, a lockstep loop waiting at its gate gets what was decided and runs on
        (unless a commissioning process has not yet acted on all it published)."""
        if not self.commissioning.holds_gate():
            estops, self._gate_estops = self._gate_estops, self.estop.requests
            self.commands.open_gate(self._at_rest(), estop_asked=estops != self._gate_estops)
        server, sup = self.server, self.supervisor
        readers: list[Any] = [self.signals, *sup.readers()]
        if self.estop_socket is not None:
            readers += self.estop_socket.readers()
        writers: list[Any] = []
        serve = server is not None and time.monotonic() - self._served_at >= SERVE_MIN_S
        if serve:
            readers += server.readers()
            writers = server.writers()
        timeout = POLL_S if serve or server is None else SERVE_MIN_S
        readable, writable, _ = select.select(readers, writers, [], timeout)
        sup.take(readable)
        for signum in self.signals.read():
            self._on_signal(signum)
        if self.estop_socket is not None:
            self.estop_socket.poll()
        self._drain()
        self.feeder.poll()
        self.streaming.poll()
        sup.watch()
        sup.step_restart(self.view.state, self._applied)
        self.commissioning.poll()
        if serve:
            self._served_at = time.monotonic()
            server.service(readable, writable)

    def _at_rest(self) -> bool:
        """Lockstep's pacing (:mod:`.gate`): an ENGAGED or FAULT loop that only holds where it
        is (no motion plays or is fed, no stream is on, no commissioning run) has nothing to
        do, as a READY one: it runs at most ``IDLE_SPEED`` times the wall clock, not flat out
        while a client (a test, the console) looks at it."""
        receiver = self.streaming.receiver
        return (self.view.motion is None and not self.feeder.feeding
                and not (receiver is not None and receiver.enabled)
                and not self.commissioning.active)  # fmt: skip

    def _drain(self) -> None:
        self.fanout.drain()

    def _applied(self, restart: GainsRestart) -> None:
        """set_gains: the old loop is gone; its successor runs ``restart.config``. The
        commissioning's restarts (no gains) leave the companion's rig file as it is."""
        if restart.gains is None:
            self.view.loop_restarting()
            return
        config = self.config = restart.config
        self.feeder.config = config
        self.gains_editor.commit(config, restart.gains)
        self.operator.use_config(config)
        self.view.loop_restarting()

    def _on_signal(self, signum: int) -> None:
        name = signal.Signals(signum).name
        if self.stop_signal is None:
            self.stop_signal = signum
            self.log.info("signal", signal=name, action="park and shut down")
        else:
            self.log.warning("signal", signal=name, action="e-stop")
            self.estop.request(source="signal", signal=name)

    # ---- the operator's side: socket, recording, stream ---------------------------------

    def open_outputs(self, serve: bool, record: str | None, tee: logs.LogTee) -> None:
        """Bind the command socket and open ``record``; ServerError / RecordingError if not."""
        if serve:
            op = self.config.operator
            self.server = ControlServer(
                daemon_socket_path(op.socket_path),
                self.operator,
                self.log,
                mode=op.socket_mode,
                group=op.socket_group,
                max_clients=op.max_clients,
                max_line_bytes=op.max_line_bytes,
                max_clients_per_uid=op.max_clients_per_uid,
                idle_timeout_s=op.idle_timeout_s,
            )
            self.server.open()
            self.estop_socket = EstopSocket(
                estop_socket_path(self.server.path), self.shared, self.estop, self.log,
                mode=op.socket_mode, group=op.socket_group,
                loop_priority=self.config.loop.rt_priority,
            )  # fmt: skip
            self.estop_socket.open()
            self.subscribers.server = self.server
            tee.sink = self.subscribers.log_record
            for problem in self.roots.create():
                self.log.warning("file_dir_unavailable", detail=problem)
            self.log.info("file_dirs", motion_dir=str(self.roots.motion_dir),
                          record_dir=str(self.roots.record_dir))  # fmt: skip
        if record:  # inside operator.record_dir, as for record start
            if not serve:
                self.roots.create()
            self.recordings.start(record, confined=True, what="--record", source="cli")
        self.streaming.open()

    def close_outputs(self) -> None:
        self.streaming.close()
        self.operator.close()
        self.recordings.close()
        if self.estop_socket is not None:
            self.estop_socket.close()
            self.estop_socket = None
        if self.server is not None:
            self.server.close()
            self.server = None

    def _recording_preamble(self) -> tuple[str, ...]:
        """The rig's name and file, and its text as running (set_gains merged in)."""
        data = self.gains_editor.data
        text = None if data is None else yaml.safe_dump(data, sort_keys=False, allow_unicode=True)
        return rig_preamble(self.config.name, self.config.source, text)
