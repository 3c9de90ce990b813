"""What each socket command does: checks in the companion, then one command to the loop.

:class:`Operator` is the command socket's handler (:class:`~.server.ControlServer`). It
takes the parts it answers from or acts through, each by name: the loop's view, the loop
commands, the e-stop path, the recordings, the stream, the motion feeder and verdicts, and
the supervisor's restart for ``set_gains``. ``estop`` goes first, to the e-stop path alone
(:mod:`.estop`), before any log line or state check. A
request was already checked for shape (:mod:`.requests`); here it is checked against the
state (:data:`~.status.ACCEPTS`), the built-in motions and the rig file's rules, and only
then does anything reach the loop. Commands that move the rig reply once the loop has
taken them (a :class:`~.server.Deferred` that waits two loop ticks for a rejection event),
so ``wrong_state`` is the loop's own verdict. Every command is logged with its source.
Not real-time.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from controller.companion.events import enum_name
from controller.companion.files import FileAccessError, close_quietly, make_dir_in, open_in
from controller.companion.gains import gains_of
from controller.companion.motion_check import TIMEOUT_S as MOTION_CHECK_TIMEOUT_S
from controller.companion.motion_check import MotionCheck, cache_file
from controller.companion.motion_files import MotionFiles
from controller.companion.recorder import RecordingError
from controller.companion.requests import ProtocolError, Request
from controller.companion.server import Deferred, Peer
from controller.companion.signals import start_thread
from controller.companion.status import (
    ACCEPTS,
    PoseTracker,
    accepts,
    adaptive_bounds_info,
    adaptive_values,
    axis_limits,
    drift_info,
    fault_info,
    hydraulics_info,
    legs_info,
    pose_error,
)
from controller.config.records import ConfigError
from controller.ipc.protocol import COL_R, COL_TRUE_STROKE, COL_Y, Command, LoopState, Reject
from controller.law.registry import law_spec
from controller.rig.motion_file import MotionFileError, is_motion_file
from controller.rig.motions import MOTION_NAMES, all_motions, motion_index

if TYPE_CHECKING:
    from controller.companion.commands import LoopCommands
    from controller.companion.commissioning import Commissioning
    from controller.companion.estop import EstopPath
    from controller.companion.fanout import Recordings
    from controller.companion.feeder import MotionFeeder
    from controller.companion.files import FileRoots
    from controller.companion.gains import GainsEditor
    from controller.companion.hal_log import HalLog
    from controller.companion.loop_view import LoopView
    from controller.companion.restart import GainsRestart
    from controller.companion.streaming import Streaming
    from controller.companion.verdicts import MotionVerdicts
    from controller.config.records import RigConfig
    from controller.ipc.region import Shared

__all__ = ["Operator"]

_LOOP_COMMANDS = {
    "engage": Command.ENGAGE,
    "park": Command.PARK,
    "stop": Command.STOP_MOTION,
    "home": Command.HOME,
    "estop": Command.ESTOP,
    "ack": Command.ACK,
    "play": Command.PLAY,
}
_READ_ONLY = {"status", "motions", "gains", "subscribe"}
COMMISSION_OUT = "commissioning-%Y%m%d-%H%M%S"  # the report's directory in record_dir
VERDICT_TICKS = 3  # heartbeats after a send by which the loop has taken it (≤ 4 a tick)


class Operator:
    """The socket's request handler for one companion."""

    def __init__(
        self,
        config: RigConfig,
        *,
        shared: Shared,
        view: LoopView,
        commands: LoopCommands,
        estop: EstopPath,
        recordings: Recordings,
        streaming: Streaming,
        feeder: MotionFeeder,
        verdicts: MotionVerdicts,
        gains_editor: GainsEditor,
        hal: HalLog,
        roots: FileRoots,
        restart: Callable[[RigConfig, dict[str, Any]], GainsRestart],
        restarting: Callable[[], bool],
        restart_timeout_s: float,
        lockstep: bool,
        log: Any,
        commissioning: Commissioning | None = None,
    ) -> None:
        self.config, self.shared, self.view, self.commands = config, shared, view, commands
        self.estop, self.recordings, self.streaming = estop, recordings, streaming
        self.feeder, self.verdicts, self.gains_editor = feeder, verdicts, gains_editor
        self.hal, self.roots, self.log, self.lockstep = hal, roots, log, lockstep
        self._restart, self._restarting = restart, restarting
        self.restart_timeout_s = restart_timeout_s
        self.commissioning = commissioning
        self.motion_check: MotionCheck | None = None  # a motion file being checked
        self._pose = PoseTracker(config)  # forward kinematics of y
        self._commanded = PoseTracker(config)  # forward kinematics of r
        self._workspace: dict[str, list[float]] | None = None
        self.motion_files = MotionFiles(config, roots)
        self.started_s = time.time()  # which daemon: a console clears what an earlier one said

    def use_config(self, config: RigConfig) -> None:
        """set_gains applied ``config`` (same rig, new gains)."""
        self.config = config

    def close(self) -> None:
        self.motion_files.close()
        if self.motion_check is not None:
            self.motion_check.cancel()
            self.motion_check = None

    def __call__(self, request: Request, peer: Peer) -> dict[str, Any] | Deferred:
        if request.cmd == "estop":  # the e-stop word before anything else, even the log
            return self._do_estop(request, peer)
        level = "debug" if request.cmd in _READ_ONLY else "info"
        getattr(self.log, level)("request", command=request.cmd, **request.args, **peer.fields())
        return getattr(self, f"_do_{request.cmd}")(request, peer)

    # ---- reading ------------------------------------------------------------------------

    def _do_status(self, request: Request, peer: Peer) -> dict[str, Any]:
        return self.status()

    def status(self) -> dict[str, Any]:
        v, config = self.view, self.config
        row = v.last_row
        stats = self.shared.stats()
        motion = None
        if v.motion is not None and row is not None:
            name, _, duration = v.motion
            motion = {"name": name, "t_s": v.motion_progress_s(row), "duration_s": duration}
        recording = self.recordings.current
        pose = self._pose.update(row[COL_Y : COL_Y + 6]) if row is not None else None
        commanded = self._commanded.update(row[COL_R : COL_R + 6]) if row is not None else None
        state = self.state()
        return {
            "state": enum_name(LoopState, state),
            "fault": fault_info(v.fault, v.fault_leg, v.fault_value, v.fault_detail),
            "fault_text": v.fault_text,
            "since_engage_s": v.since_engage_s(),
            "legs": legs_info(row, config),
            "pose": pose,
            "pose_commanded": commanded,
            "pose_error": pose_error(pose, commanded),
            "workspace": self.workspace(),
            "true_stroke_m": None if row is None else row[COL_TRUE_STROKE : COL_TRUE_STROKE + 6],
            "loop": {
                "ticks": stats["ticks"],
                "overruns": stats["overruns"],
                "misses": stats["misses"],
                "wake_p50_us": stats["wake_us"]["p50"],
                "wake_p99_us": stats["wake_us"]["p99"],
                "compute_p50_us": stats["compute_us"]["p50"],
                "compute_p99_us": stats["compute_us"]["p99"],
                "telemetry_dropped": stats["telemetry_dropped"],
                "events_dropped": stats["events_dropped"],
                "realtime": self.shared.realtime(),
                "lockstep": self.lockstep,
                "rate_hz": config.loop.rate_hz,
            },
            "stream": self.streaming.status(),
            "warnings": list(v.warnings),
            "drift": drift_info(v.drifting),
            "hal_events": self.hal.recent(),
            "adaptive": adaptive_values(row),
            "adaptive_bounds": adaptive_bounds_info(config),
            "motion": motion,
            "last_motion": v.last_motion,
            "recording": None if recording is None else recording.info(),
            "law": config.controller.law,
            "tracked": "r" if law_spec(config.controller.law).tracks == "reference" else "ym",
            "rig": config.name,
            "backend": config.hal.backend,
            "started_s": self.started_s,
            "hydraulics": hydraulics_info(config, v.state, v.fault),
            "accepts": accepts(state),
            "commission": None if self.commissioning is None else self.commissioning.status(),
        }

    def state(self) -> int:
        """The daemon's state: the loop's, or COMMISSIONING while that runs (unless the
        loop latched a fault meanwhile: FAULT, as in any state)."""
        v, c = self.view, self.commissioning
        if c is not None and c.active and v.state != LoopState.FAULT:
            return LoopState.COMMISSIONING
        return v.state

    def workspace(self) -> dict[str, list[float]]:
        """The single-axis workspace limits of the rig (computed at the first status)."""
        if self._workspace is None:
            self._workspace = axis_limits(self.config)
        return self._workspace

    def _do_motions(self, request: Request, peer: Peer) -> dict[str, Any]:
        """The built-in motions and the files in motion_dir, each with its feasibility on the
        loaded rig (None: checking)."""
        motions = []
        for m in all_motions(self.config):
            feasible, verdict = self.verdicts.get(m.name)
            motions.append({"name": m.name, "description": m.description,
                            "duration_s": m.duration_s, "space": m.space,
                            "feasible": feasible, "verdict": verdict})  # fmt: skip
        files = self.motion_files.listing()
        return {"motions": motions, "files": files, "motion_dir": str(self.roots.motion_dir)}

    def _do_gains(self, request: Request, peer: Peer) -> dict[str, Any]:
        return gains_of(self.config)

    def _do_subscribe(self, request: Request, peer: Peer) -> dict[str, Any]:
        rate = request.args.get("rate_hz", 30.0)
        limit = self.config.operator.subscribe_rate_max_hz
        if rate > limit:
            raise ProtocolError(
                "out_of_range", f"rate_hz: got {rate:g}; allowed 0 (stop) to {limit:g} Hz"
            )
        return {"rate_hz": rate}

    # ---- the loop's commands ------------------------------------------------------------

    def _do_engage(self, request: Request, peer: Peer) -> Deferred:
        return self._loop_command(request, peer)

    _do_park = _do_ack = _do_engage

    def _do_stop(self, request: Request, peer: Peer) -> Deferred:
        """End what plays (a motion, a file or the stream) and blend home; the stream is
        switched off first, so a host cannot move the rig again until it is enabled anew."""
        self._check_state(request.cmd)
        self.feeder.ended()
        streaming = self._stream_off(peer)
        if streaming and self.view.motion is None:
            return self._loop_command(request, peer, cmd=Command.HOME)
        return self._loop_command(request, peer)

    def _do_home(self, request: Request, peer: Peer) -> Deferred:
        """Blend home from wherever the reference is (the stream off first, as ``stop``)."""
        self._check_state(request.cmd)
        self.feeder.ended()
        self._stream_off(peer)
        return self._loop_command(request, peer)

    def _stream_off(self, peer: Peer) -> bool:
        """Switch streaming off if it is on; whether it was."""
        if not self.streaming.enabled():
            return False
        self.streaming.switch(False, peer)
        return True

    def _do_estop(self, request: Request, peer: Peer) -> dict[str, Any] | Deferred:
        """Any state, never refused: the e-stop word (controller.companion.estop), then the
        reply once the loop has had its ticks to take it (the valves are null from then).
        During a set_gains restart the reply is at once: no loop drives the valves, and
        the next one latches the e-stop at its first tick."""
        self.estop.request(**peer.fields())
        if not self.estop.loop_running or self._restarting():
            return {"state": enum_name(LoopState, self.view.state), "command": "estop"}
        sent_hb = self.shared.heartbeat()
        return Deferred(lambda: self._verdict("estop", Command.ESTOP, sent_hb, None))

    def _do_play(self, request: Request, peer: Peer) -> Deferred:
        """A built-in name (the loop computes it) or a motion file (checked, fed via the ring)."""
        motion = request.args["motion"]
        if motion in MOTION_NAMES:
            feasible, verdict = self.verdicts.get(motion)
            if feasible is False:
                raise ProtocolError(
                    "bad_request", f"play: {motion!r} is beyond this rig: {verdict}"
                )
            return self._loop_command(request, peer, float(motion_index(motion)), motion)
        if not is_motion_file(motion):
            known = ", ".join(MOTION_NAMES)
            raise ProtocolError(
                "bad_request", f"play: unknown motion {motion!r}; built-in: {known}, or a CSV path"
            )
        self._check_state(request.cmd)
        return self._play_file(request, peer, motion)

    def _play_file(self, request: Request, peer: Peer, name: str) -> Deferred:
        """Open ``name`` in motion_dir, check it in a child process, then play it: one reply."""
        if self.motion_check is not None:
            busy = f"play: {self.motion_check.path} is being checked; try later"
            raise ProtocolError("busy", busy)
        record_dir = self.roots.record_dir
        try:
            fd, path = open_in(self.roots.motion_dir, name, "play")
        except FileAccessError as exc:
            raise ProtocolError("bad_request", str(exc)) from None
        try:
            cache = cache_file(record_dir)
        except OSError as exc:
            close_quietly(fd)
            why = f"play: no room for the checked samples in {record_dir}: {exc.strerror}"
            raise ProtocolError("bad_request", why) from None
        check = self.motion_check = MotionCheck(self.config, fd, str(path), cache)
        then: list[Deferred] = []

        def poll() -> dict[str, Any] | None:
            if then:
                return then[0].poll()
            try:
                checked = check.poll()
            except MotionFileError as exc:
                self.motion_check = None
                close_quietly(cache)
                raise ProtocolError("bad_request", f"play: {exc}") from None
            if checked is None:
                return None
            self.motion_check = None
            try:
                self._check_state("play")
            except ProtocolError:
                checked.close()
                raise
            self.feeder.adopt(checked)
            cmd, arg = self.feeder.prepare()
            then.append(self._loop_command(request, peer, arg, checked.name, cmd))
            return None

        return Deferred(poll, timeout_s=MOTION_CHECK_TIMEOUT_S + 10.0)

    def _loop_command(
        self,
        request: Request,
        peer: Peer,
        arg: float = 0.0,
        motion: str | None = None,
        cmd: int | None = None,
    ) -> Deferred:
        self._check_state(request.cmd)
        cmd = _LOOP_COMMANDS[request.cmd] if cmd is None else cmd
        sent_hb = self.commands.send(cmd, arg, **peer.fields())
        return Deferred(lambda: self._verdict(request.cmd, cmd, sent_hb, motion))

    def _verdict(self, name: str, cmd: int, sent_hb: int, motion: str | None) -> dict | None:
        v = self.view
        if v.drained_hb < sent_hb + VERDICT_TICKS:
            return None
        for hb, rejected, reason in v.rejections:
            if rejected == cmd and hb >= sent_hb:
                why = {
                    Reject.WRONG_STATE: "not allowed now",
                    Reject.CAUSE_PRESENT: "the fault's cause is still present",
                    Reject.BAD_ARG: "bad argument",
                }.get(reason, enum_name(Reject, reason))
                state = enum_name(LoopState, v.state)
                hint = " (a motion starts at home with no motion playing)" if name == "play" else ""
                raise ProtocolError(
                    "wrong_state", f"{name}: the loop refused in {state}: {why}{hint}"
                )
        result = {"state": enum_name(LoopState, v.state), "command": name}
        if motion:
            result["motion"] = motion
        return result

    def _check_state(self, name: str) -> None:
        state, restarting = self.state(), self._restarting()
        if restarting or name not in accepts(state):
            which = [s.name for s, cmds in _accepting(name)]
            now = enum_name(LoopState, state)
            if restarting and state != LoopState.COMMISSIONING:
                now = "restarting the loop"
            raise ProtocolError(
                "wrong_state", f"{name}: not in {now}; allowed in {', '.join(which) or 'no state'}"
            )

    # ---- commissioning ------------------------------------------------------------------

    def _do_commission(self, request: Request, peer: Peer) -> dict[str, Any] | Deferred:
        """start (READY only), status (any state), confirm, abort or stop (while it runs)."""
        c, args = self.commissioning, request.args
        action = args["action"]
        if c is None:
            raise ProtocolError("wrong_state", "commission: not available in this daemon")
        if action == "status":
            return {"state": enum_name(LoopState, self.state()), "commission": c.status()}
        if action == "start":
            return self._commission_start(c, args, peer)
        if not c.active:
            raise ProtocolError("wrong_state", f"commission {action}: no commissioning runs")
        if action == "confirm":
            return self._commission_confirm(c, args)
        c.abort(f"commission {action} by the operator", **peer.fields())
        return {"state": enum_name(LoopState, self.state()), "commission": c.status()}

    def _commission_start(self, c: Commissioning, args: dict[str, Any], peer: Peer) -> Deferred:
        if c.active:
            raise ProtocolError("busy", "commission start: a commissioning already runs")
        self._check_state("commission")
        if args.get("from_truth") and self.config.hal.backend != "sim":
            backend = self.config.hal.backend
            raise ProtocolError("out_of_range", "commission start: from_truth: only on a "
                                f"simulated rig (hal.backend sim), not {backend!r}")  # fmt: skip
        name = args.get("out") or time.strftime(COMMISSION_OUT, time.gmtime())
        try:
            out = make_dir_in(self.roots.record_dir, name, "commission start: out")
        except FileAccessError as exc:
            raise ProtocolError("bad_request", str(exc)) from None
        legs = ",".join(str(n) for n in args.get("legs", range(1, 7)))
        tests = args.get("tests", "all")
        request = {"legs": legs, "tests": tests, "quick": args.get("quick", tests == "quick"),
                   "from_truth": bool(args.get("from_truth"))}  # fmt: skip
        run = c.start(request, out, **peer.fields())

        def poll() -> dict[str, Any] | None:
            if run.plan is not None:
                return {"state": enum_name(LoopState, self.state()), "commission": c.status()}
            if c.run is run:
                return None
            with contextlib.suppress(OSError):
                out.rmdir()  # refused: nothing was written
            raise ProtocolError("out_of_range", run.refused or "commission start: refused")

        return Deferred(poll, timeout_s=60.0)

    def _commission_confirm(self, c: Commissioning, args: dict[str, Any]) -> dict[str, Any]:
        leg, stroke_mm = args["leg"], args["stroke_mm"]
        limit_mm = 1e3 * (self.config.commission.stroke_window_m + 0.05)
        if abs(stroke_mm) > limit_mm:
            allowed = f"allowed ±{limit_mm:g} mm from mid-stroke"
            raise ProtocolError(
                "out_of_range", f"commission confirm: stroke_mm: got {stroke_mm:g}; {allowed}"
            )
        if not c.confirm(leg, stroke_mm * 1e-3):
            asked = c.run.waiting
            now = f"leg {asked['leg']}'s" if asked else "no"
            raise ProtocolError("wrong_state", f"commission confirm: leg {leg}: {now} stroke "
                                "is waiting to be confirmed")  # fmt: skip
        return {"state": enum_name(LoopState, self.state()), "commission": c.status()}

    # ---- gains, stream, record ----------------------------------------------------------

    def _do_set_gains(self, request: Request, peer: Peer) -> Deferred:
        """Validate in a thread (the whole rig file: ~1 s, which the poll and so the e-stop
        must not wait for), then respawn the loop; one reply when it is READY again."""
        self._check_state("set_gains")
        law, gains = request.args.get("law"), request.args["gains"]
        box: dict[str, Any] = {}
        then: list[GainsRestart] = []

        def validate() -> None:
            try:
                box["config"] = self.gains_editor.merged(law, gains)
            except ConfigError as exc:
                box["error"] = exc
            except Exception as exc:  # a bug: the reply says internal
                box["crash"] = exc

        worker = threading.Thread(target=validate, name="stewartd-set-gains", daemon=True)
        start_thread(worker)

        def poll() -> dict[str, Any] | None:
            if then:
                return self._restarted(then[0])
            if worker.is_alive():
                return None
            if "error" in box:
                lines = box["error"].lines
                raise ProtocolError("out_of_range", "set_gains: " + "; ".join(lines))
            if "crash" in box:
                raise box["crash"]
            self._check_state("set_gains")  # an e-stop may have come meanwhile
            config = box["config"]
            self.log.info("set_gains", law=config.controller.law, gains=gains, **peer.fields())
            then.append(self._restart(config, gains))
            return None

        return Deferred(poll, timeout_s=self.restart_timeout_s + 40.0)

    def _restarted(self, restart: GainsRestart) -> dict[str, Any] | None:
        """The set_gains reply once the restart settled (its state machine: .restart)."""
        if not restart.settled:
            return None
        if restart.error:
            raise ProtocolError("internal", f"set_gains: {restart.error}")
        return {"state": enum_name(LoopState, self.view.state), **gains_of(restart.config)}

    def _do_stream(self, request: Request, peer: Peer) -> dict[str, Any]:
        enable = request.args["enable"]
        if enable:
            self._check_state("stream")
        return self.streaming.switch(enable, peer, request.args.get("source"),
                                     bool(request.args.get("new_clock", False)))  # fmt: skip

    def _do_record(self, request: Request, peer: Peer) -> dict[str, Any] | Deferred:
        action, recordings = request.args["action"], self.recordings
        current = recordings.current
        if action == "list":
            return {"recording": None if current is None else current.info(),
                    "done": list(recordings.done)}  # fmt: skip
        if action == "stop":
            if current is None:
                raise ProtocolError("wrong_state", "record stop: nothing is being recorded")
            path = current.path
            recordings.stop(wait=False, **peer.fields())
            return Deferred(lambda: recordings.finished(path), timeout_s=60.0)
        if current is not None:
            raise ProtocolError("busy", f"record start: already recording to {current.path}")
        try:
            return recordings.start(request.args["file"], confined=True, **peer.fields())
        except RecordingError as exc:
            raise ProtocolError("bad_request", f"record start: {exc}") from None


def _accepting(name: str) -> list[tuple[LoopState, tuple[str, ...]]]:
    return [(LoopState(s), cmds) for s, cmds in ACCEPTS.items() if name in cmds]
