"""A TEST DOUBLE of the daemon's command socket: the contract's replies, no loop, no rig.

It speaks the line-based JSON of the command-socket contract (status, motions, engage, park,
play, stop, estop, ack, record, subscribe) with a toy state machine and a sine for telemetry,
so the console can be tested without the real daemon. Commands are refused with
``wrong_state`` outside the states listed in ``ACCEPTS``, as the real daemon does. Runs its
own event loop in a thread; :meth:`stop` drops every connection (the daemon "goes away").
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import threading
import time
from pathlib import Path
from typing import Any

ALWAYS = ["status", "estop", "motions", "gains", "record", "subscribe"]
ACCEPTS = {  # as controller.companion.status.ACCEPTS
    "READY": ["engage", "park", "set_gains", *ALWAYS],
    "ENGAGING": ["park", *ALWAYS],
    "ENGAGED": ["park", "play", "stop", "home", "stream", *ALWAYS],
    "PARKING": ["park", *ALWAYS],
    "FAULT": ["ack", *ALWAYS],
}
MOTIONS = [
    {"name": "demo", "description": "fake demo", "duration_s": 3.0, "space": "pose",
     "feasible": True, "verdict": "feasible: fake"},
    {"name": "sine_50mm_0.25hz", "description": "fake sine", "duration_s": 8.0, "space": "legs",
     "feasible": True, "verdict": "feasible: fake"},
    {"name": "leg1_square_10mm", "description": "fake square", "duration_s": 4.0,
     "space": "legs", "feasible": False, "verdict": "not feasible: leg 1 too fast (fake)"},
]  # fmt: skip
FILES = [
    {"name": "lift.csv", "bytes": 4096, "feasible": True, "verdict": "feasible: 8000 samples",
     "duration_s": 8.0, "space": "pose"},
    {"name": "slam.csv", "bytes": 2048, "feasible": False,
     "verdict": "slam.csv: leg 2 speed 0.31 m/s over 0.25 at t = 0.5 s (fake)"},
]  # fmt: skip
GAINS = {"law": "fuzzy_mrac", "reference_model": {"wn_rad_s": 15.0, "zeta": 1.0},
         "fuzzy_mrac": {"kp_v_per_m": 4000.0, "kff_bounds_ratio": [0.4, 2.5]},
         "paper": {}, "pid": {}, "channel_overrides": {}}  # fmt: skip
TRACKING_M = 0.010
RAMP_S = 0.3
SOFT_M, HARD_M = 0.130, 0.140


class FakeDaemon:
    def __init__(self, socket_path: Path) -> None:
        self.socket_path = socket_path
        self._loop = asyncio.new_event_loop()
        self._server: asyncio.AbstractServer | None = None
        self._writers: set[asyncio.StreamWriter] = set()
        self._tasks: set[asyncio.Task] = set()
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True)
        self._t0 = time.monotonic()
        self.reset()

    def reset(self) -> None:
        """Back to READY with nothing recorded (the connections stay)."""
        self.state = "READY"
        self.fault: dict[str, Any] | None = None
        self.engaged_at: float | None = None
        self.motion: dict[str, Any] | None = None
        self.recording: str | None = None
        self.recordings: list[str] = []
        self.received: list[dict[str, Any]] = []
        self._until: tuple[float, str] | None = None
        self.telemetry_zero = False  # every telemetry value 0 (a flat chart)
        self.telemetry_hz: float | None = None  # rows a second; None: the subscriber's rate
        self.subscribe_rate_max_hz = 100.0  # operator.subscribe_rate_max_hz's default
        self.gains = json.loads(json.dumps(GAINS))
        self.files = [dict(f) for f in FILES]
        self._logs: list[dict[str, Any]] = []

    def start(self) -> FakeDaemon:
        self.socket_path.parent.mkdir(parents=True, exist_ok=True)
        if not self._thread.is_alive():
            self._thread.start()
        asyncio.run_coroutine_threadsafe(self._listen(), self._loop).result(5)
        self.started_s = time.time()  # a new daemon, as the real one's status says
        return self

    def stop(self) -> None:
        asyncio.run_coroutine_threadsafe(self._close(), self._loop).result(5)

    def close(self) -> None:
        self.stop()
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(5)

    async def _listen(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            self.socket_path.unlink()
        self._server = await asyncio.start_unix_server(self._serve, str(self.socket_path))

    async def _close(self) -> None:
        if self._server is not None:
            self._server.close()
            self._server = None
        for writer in list(self._writers):
            writer.close()
        self._writers.clear()
        # each connection's task and its streamer end here, not destroyed pending with the loop
        tasks = list(self._tasks)
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        with contextlib.suppress(FileNotFoundError):
            self.socket_path.unlink()

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._writers.add(writer)
        self._track(asyncio.current_task())
        streamer = None
        try:
            while line := await reader.readline():
                request = json.loads(line)
                self.received.append(request)
                reply = self.handle(request)
                writer.write(json.dumps(reply).encode() + b"\n")
                if request.get("cmd") == "subscribe" and reply["ok"] and streamer is None:
                    rate_hz = request.get("rate_hz", 30.0)
                    streamer = self._track(asyncio.create_task(self._stream(writer, rate_hz)))
        except (ConnectionError, ValueError):
            pass
        finally:
            if streamer:
                streamer.cancel()
            self._writers.discard(writer)
            writer.close()

    def _track(self, task: asyncio.Task) -> asyncio.Task:
        """Kept until done, so that ``_close`` can end it."""
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return task

    async def _stream(self, writer: asyncio.StreamWriter, rate_hz: float) -> None:
        """Rows at ``telemetry_hz`` or else ``rate_hz`` of the daemon's clock, as the real one
        sends them: every row due since the last wake in one line (a late wake sends two, never
        fewer rows a second)."""
        sent_logs, due = len(self._logs), time.monotonic()
        while not writer.is_closing():
            self._advance()
            period_s = 1.0 / (self.telemetry_hz or rate_hz)
            rows = []
            while due <= time.monotonic():
                rows.append(self._row(due))
                due += period_s
            if rows:
                event = {"v": 1, "event": "telemetry", "rows": rows}
                writer.write(json.dumps(event).encode() + b"\n")
            for record in self._logs[sent_logs:]:
                writer.write(json.dumps({"v": 1, "event": "log", "log": record}).encode() + b"\n")
            sent_logs = len(self._logs)
            await asyncio.sleep(max(0.0, due - time.monotonic()))

    def log(self, event: str, level: str = "info", **fields: Any) -> None:
        """A log record, forwarded to subscribers as the daemon forwards its own."""
        self._logs.append({"event": event, "level": level, "ts": time.time(), **fields})

    def handle(self, request: dict[str, Any]) -> dict[str, Any]:
        self._advance()
        cmd = request.get("cmd")
        base = {"v": 1, "id": request.get("id")}
        if cmd == "status":
            return {**base, "ok": True, "result": self._status()}
        if cmd == "motions":
            result = {"motions": MOTIONS, "files": self.files, "motion_dir": "/fake/motions"}
            return {**base, "ok": True, "result": result}
        if cmd == "gains":
            return {**base, "ok": True, "result": self.gains}
        if cmd == "subscribe":
            rate_hz = request.get("rate_hz", 30.0)
            if rate_hz > self.subscribe_rate_max_hz:
                error = {"code": "out_of_range", "message": f"rate_hz: got {rate_hz:g}; allowed "
                         f"0 (stop) to {self.subscribe_rate_max_hz:g} Hz"}  # fmt: skip
                return {**base, "ok": False, "error": error}
            return {**base, "ok": True, "result": {"rate_hz": rate_hz}}
        if cmd == "record" and request.get("action") == "list":
            done = [{"file": f, "rows": 1, "lost": 0} for f in self.recordings]
            current = None if self.recording is None else {"file": self.recording, "rows": 0}
            return {**base, "ok": True, "result": {"recording": current, "done": done}}
        if cmd not in (
            "engage",
            "park",
            "play",
            "stop",
            "home",
            "estop",
            "ack",
            "record",
            "set_gains",
        ):
            error = {"code": "unknown_command", "message": f"{cmd!r}"}
            return {**base, "ok": False, "error": error}
        if cmd not in ACCEPTS[self.state]:
            message = f"{cmd} refused: the daemon is in {self.state}"
            return {**base, "ok": False, "error": {"code": "wrong_state", "message": message}}
        return {**base, "ok": True, "result": self._apply(cmd, request)}

    def _apply(self, cmd: str, request: dict[str, Any]) -> dict[str, Any]:
        now = time.monotonic()
        if cmd == "engage":
            self.state, self._until = "ENGAGING", (now + RAMP_S, "ENGAGED")
            self.engaged_at = now
        elif cmd == "park":
            self.state, self._until, self.motion = "PARKING", (now + RAMP_S, "READY"), None
        elif cmd == "play":
            found = [m for m in MOTIONS + self.files if m["name"] == request.get("motion")]
            if not found:
                return {"refused": "unknown motion"}
            self.motion = {**found[0], "start": now}
        elif cmd in ("stop", "home"):
            self.motion = None
        elif cmd == "set_gains":
            self.gains[self.gains["law"]].update(request.get("gains", {}))
            return {"state": self.state, **self.gains}
        elif cmd == "estop":
            self.state, self._until, self.motion, self.engaged_at = "FAULT", None, None, None
            self.fault = {"code": 9, "name": "ESTOP", "message": "operator e-stop", "leg": 0}
        elif cmd == "ack":
            self.state, self.fault = "READY", None
        elif cmd == "record":
            return self._record(request)
        return {"state": self.state}

    def _record(self, request: dict[str, Any]) -> dict[str, Any]:
        if request.get("action") == "start":
            self.recording = request["file"]
            Path(self.recording).write_text("t_s\n")
            return {"file": self.recording, "rows": 0, "lost": 0}
        stopped, self.recording = self.recording, None
        self.recordings.append(stopped)
        return {"file": stopped, "rows": 1, "lost": 0}

    def _advance(self) -> None:
        now = time.monotonic()
        if self._until and now >= self._until[0]:
            self.state, self._until = self._until[1], None
            if self.state == "READY":
                self.engaged_at = None
        if self.motion and now - self.motion["start"] > self.motion["duration_s"]:
            self.motion = None

    def _legs(self, at: float | None = None) -> list[float]:
        if not self.motion:
            return [0.0] * 6
        t = (time.monotonic() if at is None else at) - self.motion["start"]
        return [0.05 * math.sin(2 * math.pi * 0.5 * t + n) for n in range(6)]

    def _row(self, at: float) -> dict[str, Any]:
        """The row of monotonic time ``at``."""
        if self.telemetry_zero:
            zero = [0.0] * 6
            return {"t_s": at - self._t0, "state": self.state, "r_m": zero,
                    "y_m": zero, "ym_m": zero, "u_v": zero, "pose": zero,
                    "adaptive": {f"kc_v{n}": 0.0 for n in range(1, 7)}}  # fmt: skip
        r = self._legs(at)
        y = [v * 0.98 for v in r]
        return {
            "t_s": at - self._t0,
            "state": self.state,
            "r_m": r,
            "y_m": y,
            "ym_m": [v * 0.99 for v in r],
            "u_v": [v * 40 for v in r],
            "pose": [r[0] * 0.1, r[1] * 0.1, 2.0 + r[2] * 0.1, r[3], r[4], r[5]],
            "adaptive": {f"kc_v{n + 1}": 4.0 + v for n, v in enumerate(r)},
        }

    def _status(self) -> dict[str, Any]:
        now = time.monotonic()
        motion = None
        if self.motion:
            t_s = now - self.motion["start"]
            motion = {"name": self.motion["name"], "t_s": t_s}
            motion["duration_s"] = self.motion["duration_s"]
        legs = [
            {"leg": n + 1, "y_m": y, "r_m": y, "ym_m": y, "u_v": 0.0, "y_minus_r_m": -0.001 * n,
             "y_minus_ym_m": 0.0005 * n, "soft_limit_m": SOFT_M, "hard_limit_m": HARD_M,
             "tracking_limit_m": TRACKING_M}
            for n, y in enumerate(self._legs())
        ]  # fmt: skip
        ticks = int((now - self._t0) * 1000)
        return {
            "state": self.state,
            "fault": self.fault,
            "since_engage_s": None if self.engaged_at is None else now - self.engaged_at,
            "legs": legs,
            "pose": [0.0, 0.0, 2.0, 0.0, 0.0, 0.0],
            "pose_commanded": [0.001, 0.0, 2.0, 0.0, 0.0, 0.0],
            "workspace": {"x": [-0.4, 0.5], "y": [-0.5, 0.5], "z": [1.87, 2.13],
                          "roll": [-0.2, 0.2], "pitch": [-0.25, 0.25], "yaw": [-0.9, 0.9]},
            "rig": "fake rig", "backend": "sim", "law": "fuzzy_mrac", "tracked": "ym",
            "started_s": self.started_s,
            "hydraulics": {"enable": "off (commanded)", "interlock": "no interlock input"},
            "loop": {"ticks": ticks, "overruns": 1, "misses": 2, "wake_p50_us": 3,
                     "wake_p99_us": 15, "compute_p50_us": 70, "compute_p99_us": 130,
                     "telemetry_dropped": 0},
            "stream": {"enabled": False, "halted": False, "available": True, "frames_ok": 7,
                       "malformed": 1, "stale": 2, "duplicate": 0, "out_of_order": 0,
                       "rejected": 3, "unauthorized": 0, "timeouts": 0, "last_reason": None,
                       "address": "127.0.0.1:7410"},
            "warnings": [],
            "adaptive": {"kff_extend_1": 93.3},
            "adaptive_bounds": {"kff_extend_1": [37.3, 233.3]},
            "motion": motion,
            "recording": None if self.recording is None else {"file": self.recording},
            "accepts": ACCEPTS[self.state],
        }  # fmt: skip
