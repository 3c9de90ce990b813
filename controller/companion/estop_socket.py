"""The companion's side of the e-stop socket: bind it, start its listener, log what it did.

:class:`EstopSocket` binds the e-stop socket (:func:`controller.companion.paths.
estop_socket_path`, the command socket's mode and group) and starts
:mod:`controller.companion.estop_listener` with the listening socket, the shared region's
path and two pipes: the listener's events (read here once a poll and logged, e.g. ``command
ESTOP source=estop_socket``) and a life pipe whose end this process holds, so the listener
exits when the companion is gone. A listener that dies is logged and started again (at most
:data:`RESPAWNS` times in :data:`RESPAWN_WINDOW_S`; then the socket is removed, so
``stewartctl estop`` goes to the command socket, which takes ``estop`` too). Not real-time.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from controller.companion.server import group_id, open_listener
from controller.ipc.protocol import LoopState
from controller.ipc.region import (
    FLAG_EXITED,
    FLAG_LOCKSTEP,
    H_ESTOP_SOCKET,
    H_ESTOP_TAKEN,
    H_FLAGS,
    H_HEARTBEAT,
    H_STATE,
)

if TYPE_CHECKING:
    import socket

    from controller.companion.estop import EstopPath
    from controller.ipc.region import Shared

__all__ = ["ESTOP_PRIORITY_BELOW", "EstopSocket"]

ESTOP_PRIORITY_BELOW = 5  # SCHED_FIFO priority of the listener: the loop's minus this
RESPAWNS, RESPAWN_WINDOW_S = 5, 60.0
EVENT_BYTES = 65536  # read a poll at most


class EstopSocket:
    """The e-stop socket and its listener process (see the module docstring)."""

    def __init__(
        self, path: Path, shared: Shared, estop: EstopPath, log: Any, *, mode: int, group: str,
        loop_priority: int,
    ) -> None:  # fmt: skip
        self.path, self.shared, self.estop, self.log = path, shared, estop, log
        self.mode, self.group, self.gid = mode, group, group_id(group)
        self.priority = max(1, loop_priority - ESTOP_PRIORITY_BELOW)
        self.listener: socket.socket | None = None
        self.proc: subprocess.Popen | None = None
        self._events = self._life = -1
        self._buf = b""
        self._starts: list[float] = []

    def open(self) -> None:
        """Bind the socket and start the listener; ServerError if the socket cannot be made."""
        self.listener = open_listener(self.path, self.mode, self.gid, self.group, self.log)
        self._spawn()

    def readers(self) -> list[int]:
        """The events pipe, for the companion's ``select``."""
        return [self._events] if self._events >= 0 else []

    def _spawn(self) -> None:
        self._starts = [t for t in self._starts if time.monotonic() - t < RESPAWN_WINDOW_S]
        self._starts.append(time.monotonic())
        events_r, events_w = os.pipe2(os.O_CLOEXEC)
        life_r, life_w = os.pipe2(os.O_CLOEXEC)
        args = {
            "listen_fd": self.listener.fileno(), "events_fd": events_w, "life_fd": life_r,
            "region": self.shared.name, "priority": self.priority, "gid": self.gid,
            "own_uid": os.getuid(),
            "words": {"estop_socket": H_ESTOP_SOCKET, "estop_taken": H_ESTOP_TAKEN,
                      "heartbeat": H_HEARTBEAT, "state": H_STATE, "flags": H_FLAGS},
            "flag_lockstep": FLAG_LOCKSTEP, "flag_exited": FLAG_EXITED,
            "states": {str(int(s)): s.name for s in LoopState},
        }  # fmt: skip
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "controller.companion.estop_listener", json.dumps(args)],
                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                pass_fds=(self.listener.fileno(), events_w, life_r),
            )  # fmt: skip
        finally:
            os.close(events_w)
            os.close(life_r)
        os.set_blocking(events_r, False)
        self._events, self._life = events_r, life_w

    def poll(self) -> None:
        """Log what the listener did; start it again if it died."""
        if self._events >= 0:
            self._read_events()
        proc = self.proc
        if proc is None or proc.poll() is None:
            return
        self._read_events()
        self._close_pipes()
        self.proc = None
        again = len(self._starts) < RESPAWNS
        self.log.error("estop_listener_exit", exitcode=proc.returncode, path=str(self.path),
                       action="started again" if again else
                       "socket removed; stewartctl estop uses the command socket")  # fmt: skip
        if again:
            self._spawn()
        else:
            self._unbind()

    def _read_events(self) -> None:
        with contextlib.suppress(BlockingIOError, OSError):
            self._buf += os.read(self._events, EVENT_BYTES)
        *lines, self._buf = self._buf.split(b"\n")
        for line in lines:
            with contextlib.suppress(ValueError, TypeError, AttributeError):
                self._log(json.loads(line))

    def _log(self, event: dict[str, Any]) -> None:
        kind = event.pop("event", None)
        if kind == "estop":
            self.estop.noted(source="estop_socket", **event)
        elif kind == "listening":
            self.log.info("estop_socket_listening", path=str(self.path), **event)
        elif kind == "refused":
            self.log.warning("estop_socket_refused", **event)
        else:
            self.log.warning("estop_socket_event", kind=kind, **event)

    def close(self) -> None:
        """Stop the listener (its life pipe closes: it ignores signals), remove the socket."""
        proc, self.proc = self.proc, None
        if self._life >= 0:
            os.close(self._life)
            self._life = -1
        if proc is not None:
            try:
                proc.wait(5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if self._events >= 0:
            self._read_events()
        self._close_pipes()
        self._unbind()

    def _close_pipes(self) -> None:
        for fd in (self._events, self._life):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._events = self._life = -1

    def _unbind(self) -> None:
        if self.listener is not None:
            self.listener.close()
            self.listener = None
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)
