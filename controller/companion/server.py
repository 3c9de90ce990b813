"""The command socket: a non-blocking Unix stream server driven from the companion's poll.

No thread and no blocking call: the companion ``select``s on :meth:`ControlServer.readers`
and :meth:`ControlServer.writers` together with its other descriptors and calls
:meth:`ControlServer.service` once a poll. Each client is read at most ``READ_BYTES`` and
answered at most ``REQUESTS_PER_POLL`` times per poll, so a flooding client cannot starve
the others or the companion; a client that stops reading its replies is dropped once its
output passes ``OUT_LIMIT``. Lines longer than ``max_line_bytes`` get one error and are
discarded up to their newline. Only complete lines are ever acted on: a client that vanishes
mid-line changes nothing.

The e-stop always gets in: a connection beyond ``max_clients``, or beyond
``max_clients_per_uid`` of its user, is not refused at once but held in a reserved slot
(:data:`RESERVED_SLOTS`, the oldest evicted first) for :data:`RESERVED_S`; if its first line
is ``estop`` it is served (:mod:`controller.companion.estop`), anything else gets ``busy``
and the connection is closed. A client that sends nothing for ``idle_timeout_s`` (and waits
for no reply) is closed, so idle connections cannot hold the table.

Peers are checked with SO_PEERCRED (:func:`peer_allowed`). Requests go to a handler
(``handler(request, peer) -> result dict | Deferred``); a :class:`Deferred` is polled every
service until it yields, and the client's later requests wait behind it (replies stay in
order). Nothing raised by a handler leaves :meth:`service`: it becomes an ``internal`` error.
Not real-time (the loop process never sees any of this).
"""

from __future__ import annotations

import contextlib
import grp
import os
import pwd
import socket
import stat
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from controller.companion.estop import is_estop_line
from controller.companion.paths import SocketDirError, prepare_socket_dir
from controller.companion.requests import (
    ProtocolError,
    Request,
    encode,
    error_reply,
    ok_reply,
    parse_request,
)

__all__ = ["ControlServer", "Deferred", "Peer", "ServerError", "open_listener", "peer_allowed"]

READ_BYTES = 65536
REQUESTS_PER_POLL = 32
RESERVED_SLOTS = 16  # connections over the limits that may still send one estop
RESERVED_S = 2.0  # how long such a connection has to send it
ACCEPTS_PER_POLL = 64
OUT_LIMIT = 4 << 20  # bytes of unsent output before a client is dropped
EVENT_OUT_LIMIT = 256 << 10  # unsolicited lines are skipped for a client this far behind
_UCRED = struct.Struct("3i")


class ServerError(Exception):
    """The socket could not be set up (path in use, not a socket, permissions)."""


@dataclass(frozen=True)
class Peer:
    """Who is on the other end (SO_PEERCRED at connect time)."""

    pid: int
    uid: int
    gid: int

    def fields(self) -> dict[str, Any]:
        return {"source": "socket", "peer_pid": self.pid, "peer_uid": self.uid}


class Deferred:
    """A reply that comes later: ``poll()`` returns the result dict (or raises
    :class:`ProtocolError`) once ready, else None; ``timeout_s`` ends it with ``busy``."""

    def __init__(self, poll: Callable[[], dict[str, Any] | None], timeout_s: float = 5.0) -> None:
        self.poll = poll
        self.deadline = time.monotonic() + timeout_s


def group_id(name: str) -> int | None:
    try:
        return grp.getgrnam(name).gr_gid
    except KeyError:
        return None


def peer_allowed(peer: Peer, gid: int | None, own_uid: int | None = None) -> bool:
    """Root, the daemon's own user, or a member (primary or supplementary) of group ``gid``.

    If the group does not exist (``gid`` None) only root and the daemon's user get in.
    """
    own = os.getuid() if own_uid is None else own_uid
    if peer.uid in (0, own):
        return True
    if gid is None:
        return False
    if peer.gid == gid:
        return True
    try:
        user = pwd.getpwuid(peer.uid).pw_name
        return user in grp.getgrgid(gid).gr_mem
    except KeyError:
        return False


def open_listener(path: Path, mode: int, gid: int | None, group: str, log: Any) -> socket.socket:
    """A non-blocking Unix stream socket listening at ``path`` with ``mode`` and group ``gid``
    (the directory checked or made first, a dead daemon's socket file removed); raises
    :class:`ServerError` with the reason. Bound under a temporary name, given its mode and
    group, listening, then renamed into place: no client ever sees it with the wrong mode or
    not yet listening."""
    try:
        prepare_socket_dir(path.parent)
    except SocketDirError as exc:
        raise ServerError(str(exc)) from None
    _clear_stale(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}")
    with contextlib.suppress(FileNotFoundError):
        os.unlink(tmp)
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        sock.bind(str(tmp))
        os.chmod(tmp, mode)
        if gid is not None:
            try:
                os.chown(tmp, -1, gid)
            except PermissionError:
                log.warning("socket_group_not_set", group=group, path=str(path))
        sock.listen(socket.SOMAXCONN)  # a burst of clients waits in the backlog, not EAGAIN
        sock.setblocking(False)
        os.rename(tmp, path)
    except OSError as exc:
        sock.close()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise ServerError(f"cannot serve {path}: {exc.strerror or exc}") from exc
    return sock


def _clear_stale(path: Path) -> None:
    """A socket file left by a dead daemon is removed; a live one is an error."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    if not stat.S_ISSOCK(st.st_mode):
        raise ServerError(f"{path} exists and is not a socket; not touching it")
    probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        probe.connect(str(path))
    except OSError:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)
        return
    finally:
        probe.close()
    raise ServerError(f"another stewartd is serving {path}")


class _Client:
    def __init__(self, sock: socket.socket, peer: Peer) -> None:
        self.sock, self.peer = sock, peer
        self.inbuf = bytearray()
        self.outbuf = bytearray()
        self.discarding = False
        self.pending: tuple[Request, Deferred] | None = None
        self.rate_hz = 0.0
        self.bucket = -1
        self.closed = False
        self.active_at = time.monotonic()  # the last byte received
        self.answered: float | None = None  # a reserved connection: when its line was taken


class ControlServer:
    """Listening socket plus clients; see the module docstring for the rules."""

    def __init__(
        self,
        path: Path,
        handler: Callable[[Request, Peer], Any],
        log: Any,
        *,
        mode: int = 0o660,
        group: str = "stewartd",
        max_clients: int = 32,
        max_line_bytes: int = 65536,
        max_clients_per_uid: int = 8,
        idle_timeout_s: float = 300.0,
    ) -> None:
        self.path, self.handler, self.log = Path(path), handler, log
        self.mode, self.group = mode, group
        self.max_clients, self.max_line = max_clients, max_line_bytes
        self.max_per_uid, self.idle_timeout_s = max_clients_per_uid, idle_timeout_s
        self.gid = group_id(group)
        self.clients: dict[int, _Client] = {}
        self.reserved: dict[int, _Client] = {}  # over the limits: an estop or nothing
        self.listener: socket.socket | None = None
        self.counters = {"connections": 0, "refused": 0, "busy": 0, "requests": 0, "errors": 0,
                         "idle_closed": 0, "reserved": 0}  # fmt: skip

    # ---- life cycle ---------------------------------------------------------------------

    def open(self) -> None:
        """Bind, set mode and group, listen. Raises :class:`ServerError` with the reason."""
        self.listener = open_listener(self.path, self.mode, self.gid, self.group, self.log)

    def describe(self) -> dict[str, Any]:
        """Where and how it listens (for the log line)."""
        group = self.group if self.gid is not None else None
        return {"path": str(self.path), "mode": oct(self.mode), "group": group}

    def close(self) -> None:
        for client in [*self.clients.values(), *self.reserved.values()]:
            self._drop(client)
        if self.listener is not None:
            self.listener.close()
            self.listener = None
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)

    # ---- the poll -----------------------------------------------------------------------

    def readers(self) -> list[socket.socket]:
        """Sockets to watch for input (a client with a full line waiting is not read)."""
        if self.listener is None:
            return []
        ready = [c.sock for c in self.clients.values() if len(c.inbuf) <= self.max_line]
        return [self.listener, *ready, *(c.sock for c in self.reserved.values())]

    def writers(self) -> list[socket.socket]:
        every = [*self.clients.values(), *self.reserved.values()]
        return [c.sock for c in every if c.outbuf]

    def service(self, readable: Any = (), writable: Any = ()) -> None:
        """Accept, read, answer, flush; never raises (a broken client is dropped)."""
        readable = set(readable)
        if self.listener is not None and self.listener in readable:
            self._accept()
        now = time.monotonic()
        for client in list(self.reserved.values()):
            try:
                self._serve_reserved(client, client.sock in readable, now)
            except Exception as exc:
                self.log.warning("client_error", error=repr(exc), **client.peer.fields())
                self._drop(client)
        for client in list(self.clients.values()):
            try:
                if client.sock in readable:
                    self._read(client)
                self._answer(client)
                self._flush(client)
                self._close_if_idle(client, now)
            except Exception as exc:
                self.log.warning("client_error", error=repr(exc), **client.peer.fields())
                self._drop(client)

    def _serve_reserved(self, client: _Client, readable: bool, now: float) -> None:
        """A connection over the limits: its first line if it is ``estop``, else ``busy``."""
        answered = client.answered
        if answered is None:
            if readable:
                self._read(client)
            end = client.inbuf.find(b"\n")
            waited = now > client.active_at + RESERVED_S
            if end < 0 and len(client.inbuf) <= self.max_line and not waited and not client.closed:
                return
            line = bytes(client.inbuf[:end]) if end >= 0 else b""
            client.inbuf.clear()
            client.answered = answered = now
            if is_estop_line(line):  # acted on even if its sender is already gone
                self._handle(client, line)
            else:
                self.counters["busy"] += 1
                self._reply_error(client, None, "busy", self._busy_message())
        if client.pending is not None:
            self._resolve(client)
        self._flush(client)
        done = client.pending is None and not client.outbuf
        if done or client.closed or now > answered + RESERVED_S + 10.0:
            self._drop(client)

    def _busy_message(self) -> str:
        return (f"{self.max_clients} clients connected, or {self.max_per_uid} of this user; "
                "only estop is served now; try later")  # fmt: skip

    def _close_if_idle(self, client: _Client, now: float) -> None:
        if client.closed or client.pending is not None or client.outbuf:
            return
        if now - client.active_at > self.idle_timeout_s:
            self.counters["idle_closed"] += 1
            self.log.info("client_dropped", reason="idle", idle_s=round(now - client.active_at, 1),
                          **client.peer.fields())  # fmt: skip
            with contextlib.suppress(OSError):
                message = f"no request for {self.idle_timeout_s:g} s; closed"
                client.sock.send(encode(error_reply(None, "busy", message)))
            self._drop(client)

    def subscribers(self) -> list[_Client]:
        return [c for c in self.clients.values() if c.rate_hz > 0]

    def send_to(self, client: _Client, line: bytes) -> None:
        """Queue an unsolicited line (skipped for a client far behind in reading)."""
        if not client.closed and len(client.outbuf) < EVENT_OUT_LIMIT:
            client.outbuf += line

    def send_event(self, message: dict[str, Any]) -> None:
        """One unsolicited line to every subscriber (log lines)."""
        line = encode(message)
        for client in self.subscribers():
            if len(client.outbuf) < EVENT_OUT_LIMIT:
                client.outbuf += line

    # ---- steps --------------------------------------------------------------------------

    def _accept(self) -> None:
        for _ in range(ACCEPTS_PER_POLL):
            try:
                sock, _ = self.listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # EMFILE and friends: try again next poll
                self.log.warning("socket_accept_failed", error=exc.strerror or str(exc))
                return
            sock.setblocking(False)
            pid, uid, gid = _UCRED.unpack(
                sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, _UCRED.size)
            )
            peer = Peer(pid, uid, gid)
            if not peer_allowed(peer, self.gid):
                self.counters["refused"] += 1
                self.log.warning("socket_refused", group=self.group, **peer.fields())
                self._reject(sock, "not_permitted", f"uid {uid} is not in group {self.group!r}")
                continue
            same_user = sum(1 for c in self.clients.values() if c.peer.uid == uid)
            client = _Client(sock, peer)
            if len(self.clients) >= self.max_clients or same_user >= self.max_per_uid:
                self._reserve(client)
                continue
            self.counters["connections"] += 1
            self.clients[sock.fileno()] = client
            self._read(client)  # a client's first line usually came with it: no poll lost

    def _reserve(self, client: _Client) -> None:
        """Hold an over-the-limit connection for one estop; the oldest held one makes room."""
        self.counters["reserved"] += 1
        waiting = [c for c in self.reserved.values() if c.answered is None]
        if len(waiting) >= RESERVED_SLOTS:
            oldest = min(waiting, key=lambda c: c.active_at)
            self.counters["busy"] += 1
            with contextlib.suppress(OSError):
                oldest.sock.send(encode(error_reply(None, "busy", self._busy_message())))
            self._drop(oldest)
        self.reserved[client.sock.fileno()] = client
        self._read(client)

    @staticmethod
    def _reject(sock: socket.socket, code: str, message: str) -> None:
        with contextlib.suppress(OSError):
            sock.send(encode(error_reply(None, code, message)))
        sock.close()

    def _read(self, client: _Client) -> None:
        try:
            data = client.sock.recv(READ_BYTES)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self._drop(client)
            return
        client.inbuf += data
        client.active_at = time.monotonic()

    def _answer(self, client: _Client) -> None:
        if client.closed:
            return
        if client.pending is not None and not self._resolve(client):
            return
        for _ in range(REQUESTS_PER_POLL):
            end = client.inbuf.find(b"\n")
            if end < 0:
                if len(client.inbuf) > self.max_line:
                    self._too_long(client)
                return
            line = bytes(client.inbuf[:end])
            del client.inbuf[: end + 1]
            if client.discarding:
                client.discarding = False
                continue
            if len(line) > self.max_line:
                self._reply_error(client, None, "bad_request", self._long_message())
                continue
            if line.strip() and not self._handle(client, line):
                return

    def _too_long(self, client: _Client) -> None:
        if not client.discarding:
            self._reply_error(client, None, "bad_request", self._long_message())
        client.discarding = True
        client.inbuf.clear()

    def _long_message(self) -> str:
        return f"request line longer than {self.max_line} bytes; dropped"

    def _handle(self, client: _Client, line: bytes) -> bool:
        """Answer one line; False if its reply is deferred (later lines wait)."""
        self.counters["requests"] += 1
        try:
            request = parse_request(line)
        except ProtocolError as exc:
            self._reply_error(client, exc.id, exc.code, exc.message)
            return True
        try:
            result = self.handler(request, client.peer)
        except ProtocolError as exc:
            self._reply_error(client, request.id, exc.code, exc.message)
            return True
        except Exception as exc:
            self.log.exception("request_failed", command=request.cmd, **client.peer.fields())
            self._reply_error(client, request.id, "internal", f"{type(exc).__name__}: {exc}")
            return True
        if isinstance(result, Deferred):
            client.pending = (request, result)
            return self._resolve(client)
        if request.cmd == "subscribe":
            client.rate_hz = result.get("rate_hz", 0.0)
        self._reply_ok(client, request, result)
        return True

    def _resolve(self, client: _Client) -> bool:
        request, deferred = client.pending
        try:
            result = deferred.poll()
            if result is None and time.monotonic() > deferred.deadline:
                raise ProtocolError("busy", f"{request.cmd}: no answer from the loop in time")
        except ProtocolError as exc:
            client.pending = None
            self._reply_error(client, request.id, exc.code, exc.message)
            return True
        except Exception as exc:
            client.pending = None
            self.log.exception("request_failed", command=request.cmd, **client.peer.fields())
            self._reply_error(client, request.id, "internal", f"{type(exc).__name__}: {exc}")
            return True
        if result is None:
            return False
        client.pending = None
        self._reply_ok(client, request, result)
        return True

    def _reply_ok(self, client: _Client, request: Request, result: dict[str, Any]) -> None:
        try:
            line = encode(ok_reply(request.id, result))
        except (TypeError, ValueError, RecursionError) as exc:
            self.log.error("reply_unencodable", command=request.cmd, error=repr(exc))
            self._reply_error(client, request.id, "internal", f"reply not encodable: {exc}")
            return
        client.outbuf += line

    def _reply_error(self, client: _Client, req_id: Any, code: str, message: str) -> None:
        self.counters["errors"] += 1
        client.outbuf += encode(error_reply(req_id, code, message))

    def _flush(self, client: _Client) -> None:
        if client.closed or not client.outbuf:
            return
        try:
            sent = client.sock.send(client.outbuf)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError:
            self._drop(client)
            return
        del client.outbuf[:sent]
        if len(client.outbuf) > OUT_LIMIT:
            self.log.warning("client_dropped", reason="not reading", **client.peer.fields())
            self._drop(client)

    def _drop(self, client: _Client) -> None:
        if client.closed:
            return
        client.closed = True
        fd = client.sock.fileno()
        if self.clients.get(fd) is client:
            del self.clients[fd]
        if self.reserved.get(fd) is client:
            del self.reserved[fd]
        client.sock.close()
