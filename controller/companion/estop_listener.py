"""The e-stop socket's listener: a process of its own, at SCHED_FIFO, that only takes e-stops.

``stewartctl estop`` connects to the e-stop socket (:func:`controller.companion.paths.
estop_socket_path`, beside the command socket, the same mode and group) and sends the same
line as on the command socket, ``{"v":1,"cmd":"estop"}``. This process accepts it, checks the
peer (root, the daemon's user, or a member of the socket's group, from the connection's own
credentials: SO_PEERCRED and SO_PEERGROUPS), and bumps its own word of the shared region
(``H_ESTOP_SOCKET``, this process its only writer), which the loop reads at the start of
every tick (:meth:`controller.ipc.region.Shared.take_estop`). The companion's poll, its CPU
share, its GIL and its busy work (a recording, a file being checked, a flood, a restart) are
not on this path: on a machine whose ordinary work is CPU-bound the companion waits for its
share like everything else, and an e-stop behind it waited hundreds of ms (``stewartd bench
estop``, recording beside CPU hogs: p99 474 ms).

It runs at SCHED_FIFO (``SCHED_RESET_ON_FORK``) just below the loop where allowed, else at
the highest nice it may take, with its memory locked (``mlockall``) where allowed, and says
which on its event pipe. Everything it does is
bounded: accepting for :data:`ACCEPT_BUDGET_S` at most, then a rest of :data:`ACCEPT_REST_S`
while more wait (a connection flood takes a quarter of a core, never the loop's share of the
kernel's real-time budget), :data:`MAX_OPEN` connections waiting for
their line (the oldest of the user with the most is dropped for a new one), a line of at most
:data:`LINE_BYTES` within :data:`LINE_S`. It replies once the loop has taken the request
(its word ``H_ESTOP_TAKEN`` caught up, and one more tick published the state), or at once
``pending`` when no loop ticks (a ``set_gains`` restart: the next loop latches it at its
first tick), and never waits more than :data:`TAKE_S` (in lockstep, where the loop ticks
when the companion's gate lets it, :data:`LOCKSTEP_TAKE_S`). What it did goes to the companion as
JSON lines on a pipe that never blocks it (the companion logs them; refusals at most once a
second per code and user, with their count, so a flood of bad lines is not a flood of logs);
it ignores SIGINT, SIGTERM and SIGHUP and exits when the companion's end of its life pipe
closes (the companion closing it, or gone). Standard library and
:mod:`.wire` only: it starts in about 60 ms of CPU. Not real-time itself, but never
behind the companion.
"""

from __future__ import annotations

import contextlib
import ctypes
import grp
import json
import mmap
import os
import pwd
import select
import signal
import socket
import struct
import sys
import time
from dataclasses import dataclass, field
from typing import Any

from controller.companion.wire import (
    PROTOCOL_VERSION,
    encode,
    error_reply,
    is_scalar,
    ok_reply,
    reason,
    show,
    strict_loads,
)

__all__ = ["NotEstopError", "estop_request_id", "main", "peer_may_estop"]

ACCEPT_BUDGET_S = 0.0005  # accepting for this long at most, then a rest while more wait:
ACCEPT_REST_S = 0.0015  # a connection flood takes at most a quarter of a core at SCHED_FIFO
MAX_OPEN = 64  # connections waiting for their line
LINE_BYTES = 4096
LINE_S = 2.0  # a connection's time to send its line
TAKE_S = 0.05  # the longest wait for the loop to take the request before replying
STALE_S = 0.005  # the heartbeat unchanged this long after the request: no loop is ticking
LOCKSTEP_TAKE_S = 5.0  # in lockstep the loop ticks when the companion's gate lets it: wait
TICK_WAIT_S = 0.0005  # the select timeout while a reply waits for the loop
REFUSALS_EVERY_S = 1.0  # refusals are told to the companion at once, then tallied for 1 s
SO_PEERGROUPS = getattr(socket, "SO_PEERGROUPS", 59)
MCL_CURRENT, MCL_FUTURE = 1, 2
_UCRED = struct.Struct("3i")


class NotEstopError(Exception):
    """A line that is not an e-stop request: ``code`` (docs/protocol.md), message, ``id``."""

    def __init__(self, code: str, message: str, req_id: Any = None) -> None:
        super().__init__(message)
        self.code, self.message, self.id = code, message, req_id


def estop_request_id(line: bytes) -> Any:
    """The ``id`` of a well-formed ``estop`` request line (the command socket's rules), else
    :class:`NotEstopError` with the code and message the command socket would give."""
    try:
        data = strict_loads(line)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise NotEstopError("bad_json", f"not a JSON object on one line: {reason(exc)}") from None
    if not isinstance(data, dict):
        raise NotEstopError("bad_json", f"expected a JSON object, got {type(data).__name__}")
    req_id = data.get("id")
    if not is_scalar(req_id):
        raise NotEstopError("bad_request", "id: expected a JSON scalar (string, number, null)")
    if "v" not in data:
        why = f"missing field 'v' (protocol version {PROTOCOL_VERSION})"
        raise NotEstopError("bad_request", why, req_id)
    version = data["v"]
    if isinstance(version, bool) or version != PROTOCOL_VERSION:
        why = f"v: got {show(version)}; this daemon speaks v{PROTOCOL_VERSION}"
        raise NotEstopError("bad_version", why, req_id)
    if data.get("cmd") != "estop":
        why = (f"cmd: got {show(data.get('cmd'))}; the e-stop socket takes only estop "
               "(everything else: the command socket)")  # fmt: skip
        raise NotEstopError("bad_request", why, req_id)
    extra = sorted(set(data) - {"v", "id", "cmd"})
    if extra:
        why = f"estop: unknown field(s) {', '.join(map(repr, extra))}; allowed: none"
        raise NotEstopError("bad_request", why, req_id)
    return req_id


def peer_may_estop(
    uid: int, gid: int, groups: tuple[int, ...], allowed_gid: int | None, own_uid: int
) -> bool:
    """The command socket's rule (:func:`controller.companion.server.peer_allowed`): root,
    the daemon's own user, or a member of the socket's group ``allowed_gid``: by the
    connection's primary or supplementary groups (SO_PEERCRED, SO_PEERGROUPS) or by the
    group database. No group (``allowed_gid`` None): root and the daemon's user only."""
    if uid in (0, own_uid):
        return True
    if allowed_gid is None:
        return False
    if gid == allowed_gid or allowed_gid in groups:
        return True
    try:
        return pwd.getpwuid(uid).pw_name in grp.getgrgid(allowed_gid).gr_mem
    except KeyError:
        return False


@dataclass
class _Conn:
    sock: socket.socket
    pid: int
    uid: int
    deadline: float
    buf: bytearray = field(default_factory=bytearray)


@dataclass
class _Wait:
    """A taken request waiting for the loop: reply once it latched, or ``pending``."""

    sock: socket.socket
    req_id: Any
    word: int
    heartbeat: int
    at: float
    beat_at: float
    taken_beat: int | None = None  # the heartbeat when the loop was seen to have taken it


class _Region:
    """The header words of the shared region this process reads and writes."""

    def __init__(self, path: str, words: dict[str, int]) -> None:
        fd = os.open(path, os.O_RDWR | os.O_CLOEXEC)
        try:
            self._map = mmap.mmap(fd, mmap.PAGESIZE)
        finally:
            os.close(fd)
        self.hdr = memoryview(self._map).cast("q")
        self.w = words

    def word(self, name: str) -> int:
        return self.hdr[self.w[name]]

    def request(self) -> int:
        """Bump the e-stop socket's word (this process is its only writer); its new value."""
        value = self.hdr[self.w["estop_socket"]] + 1
        self.hdr[self.w["estop_socket"]] = value
        return value


class Listener:
    """The accept/read/reply loop (see the module docstring)."""

    def __init__(self, args: dict[str, Any]) -> None:
        self.sock = socket.socket(fileno=args["listen_fd"])
        self.sock.setblocking(False)
        self.events, self.life = args["events_fd"], args["life_fd"]
        os.set_blocking(self.events, False)
        self.region = _Region(args["region"], args["words"])
        self.states: dict[str, str] = args["states"]
        self.flag_lockstep, self.flag_exited = args["flag_lockstep"], args["flag_exited"]
        self.gid: int | None = args["gid"]
        self.own_uid: int = args["own_uid"]
        self.open: dict[int, _Conn] = {}
        self.waits: list[_Wait] = []
        self.dropped = 0  # event lines the companion's full pipe did not take
        self.refusals: dict[tuple[str, int], list[int]] = {}  # (code, uid) -> [count, last pid]
        self.refusals_said_at = -REFUSALS_EVERY_S

    def say(self, **event: Any) -> None:
        """One event line for the companion; never blocks (a full pipe: counted, dropped)."""
        if self.dropped:
            event["events_dropped"] = self.dropped
        try:
            os.write(self.events, json.dumps(event).encode() + b"\n")
            self.dropped = 0
        except BlockingIOError:
            self.dropped += 1

    def run(self) -> None:
        while True:
            readers = [self.sock, self.life, *(c.sock for c in self.open.values())]
            timeout = TICK_WAIT_S if self.waits else (0.1 if self.open or self.refusals else None)
            readable, _, _ = select.select(readers, [], [], timeout)
            if self.life in readable and not os.read(self.life, 64):
                return  # the companion is gone
            now = time.monotonic()
            if self.refusals and now - self.refusals_said_at >= REFUSALS_EVERY_S:
                self._say_refusals(now)
            for conn in list(self.open.values()):
                if conn.sock in readable:
                    self._read(conn, now)
                elif now > conn.deadline:
                    self._refuse(conn, "busy", f"no request line within {LINE_S:g} s")
            self._answer_waits(now)
            if self.sock in readable and not self._accept(now):
                time.sleep(ACCEPT_REST_S)

    def _accept(self, now: float) -> bool:
        """Accept what waits, for :data:`ACCEPT_BUDGET_S` at most; False if more may wait."""
        while time.monotonic() - now < ACCEPT_BUDGET_S:
            try:
                sock, _ = self.sock.accept()
            except (BlockingIOError, InterruptedError):
                return True
            except OSError as exc:  # EMFILE and friends: the next wake
                self.say(event="accept_failed", error=exc.strerror or str(exc))
                return True
            sock.setblocking(False)
            pid, uid, gid = _UCRED.unpack(
                sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, _UCRED.size)
            )
            conn = _Conn(sock, pid, uid, now + LINE_S)
            if not self._allowed(sock, uid, gid):
                self._refuse(conn, "not_permitted", f"uid {uid} may not e-stop this rig "
                             "(root, the daemon's user or the socket's group only)")  # fmt: skip
                continue
            if len(self.open) >= MAX_OPEN:
                self._evict()
            self.open[sock.fileno()] = conn
            self._read(conn, now)  # the line usually came with the connection
        return False

    def _allowed(self, sock: socket.socket, uid: int, gid: int) -> bool:
        groups: tuple[int, ...] = ()
        with contextlib.suppress(OSError):
            raw = sock.getsockopt(socket.SOL_SOCKET, SO_PEERGROUPS, 4 * 1024)
            groups = struct.unpack(f"{len(raw) // 4}I", raw)
        return peer_may_estop(uid, gid, groups, self.gid, self.own_uid)

    def _evict(self) -> None:
        """Room for a new connection: the oldest of the user holding the most."""
        counts: dict[int, int] = {}
        for c in self.open.values():
            counts[c.uid] = counts.get(c.uid, 0) + 1
        most = max(counts, key=counts.__getitem__)
        oldest = min((c for c in self.open.values() if c.uid == most), key=lambda c: c.deadline)
        self._refuse(oldest, "busy", f"{MAX_OPEN} connections wait for their line; dropped")

    def _read(self, conn: _Conn, now: float) -> None:
        try:
            data = conn.sock.recv(LINE_BYTES + 1 - len(conn.buf))
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:  # gone before a whole line: nothing is acted on
            self._close(conn)
            return
        conn.buf += data
        end = conn.buf.find(b"\n")
        if end < 0:
            if len(conn.buf) > LINE_BYTES:
                self._refuse(conn, "bad_request", f"request line longer than {LINE_BYTES} bytes")
            return
        try:
            req_id = estop_request_id(bytes(conn.buf[:end]))
        except NotEstopError as exc:
            self._refuse(conn, exc.code, exc.message, exc.id)
            return
        word = self.region.request()
        self.open.pop(conn.sock.fileno(), None)
        beat = self.region.word("heartbeat")
        self.waits.append(_Wait(conn.sock, req_id, word, beat, now, now))
        self.say(event="estop", peer_pid=conn.pid, peer_uid=conn.uid)

    def _answer_waits(self, now: float) -> None:
        region = self.region
        for wait in list(self.waits):
            beat = region.word("heartbeat")
            if beat != wait.heartbeat:
                wait.heartbeat, wait.beat_at = beat, now
            if wait.taken_beat is None and region.word("estop_taken") >= wait.word:
                wait.taken_beat = beat
            latched = wait.taken_beat is not None and beat != wait.taken_beat  # state published
            flags = region.word("flags")
            gated = flags & self.flag_lockstep and not flags & self.flag_exited
            stale_s, take_s = (LOCKSTEP_TAKE_S, LOCKSTEP_TAKE_S) if gated else (STALE_S, TAKE_S)
            if not (latched or now - wait.beat_at > stale_s or now - wait.at > take_s):
                continue
            state = self.states.get(str(region.word("state")), str(region.word("state")))
            result: dict[str, Any] = {"state": state, "command": "estop", "socket": "estop"}
            if wait.taken_beat is None:
                result["pending"] = True  # no loop ticking: the next one latches it
            self.waits.remove(wait)
            with contextlib.suppress(OSError):
                wait.sock.send(encode(ok_reply(wait.req_id, result)))
            wait.sock.close()

    def _refuse(self, conn: _Conn, code: str, message: str, req_id: Any = None) -> None:
        with contextlib.suppress(OSError):
            conn.sock.send(encode(error_reply(req_id, code, message)))
        tally = self.refusals.setdefault((code, conn.uid), [0, conn.pid])
        tally[0], tally[1] = tally[0] + 1, conn.pid
        self._close(conn)
        now = time.monotonic()
        if now - self.refusals_said_at >= REFUSALS_EVERY_S:
            self._say_refusals(now)

    def _say_refusals(self, now: float) -> None:
        """The refusals since the last time, one event per code and user with its count."""
        for (code, uid), (count, pid) in self.refusals.items():
            self.say(event="refused", code=code, peer_uid=uid, peer_pid=pid, count=count)
        self.refusals.clear()
        self.refusals_said_at = now

    def _close(self, conn: _Conn) -> None:
        self.open.pop(conn.sock.fileno(), None)
        conn.sock.close()


def _priority(priority: int) -> str:
    """SCHED_FIFO at ``priority`` (children reset), else the highest nice allowed."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority))
        return f"SCHED_FIFO priority {priority}"
    except (OSError, AttributeError) as exc:
        refused = getattr(exc, "strerror", None) or type(exc).__name__
    for nice in (-20, -10):
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, 0, nice)
            return f"nice {nice} (SCHED_FIFO refused: {refused})"
    return f"nice {os.getpriority(os.PRIO_PROCESS, 0)} (SCHED_FIFO refused: {refused})"


def _lock_memory() -> str:
    """mlockall(MCL_CURRENT | MCL_FUTURE), as the loop does: no page fault on the e-stop's way."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            return "memory locked"
        return f"memory not locked ({os.strerror(ctypes.get_errno())})"
    except (OSError, AttributeError) as exc:
        return f"memory not locked ({exc})"


def main(argv: list[str]) -> int:
    """``python -m controller.companion.estop_listener ARGS_JSON`` (the companion starts it)."""
    # Its life is the companion's (the life pipe), not a signal's: a terminal's ^C or hangup
    # and a SIGTERM to the group are the companion's to handle, which may park for seconds,
    # and the e-stop socket must serve all along.
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, signal.SIG_IGN)
    args = json.loads(argv[0])
    listener = Listener(args)  # its buffers made before the memory is locked
    setup = f"{_priority(args['priority'])}, {_lock_memory()}"
    listener.say(event="listening", setup=setup, pid=os.getpid())
    listener.run()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
