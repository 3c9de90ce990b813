"""The command socket server in-process: one reply per request, abuse contained, peers checked."""

from __future__ import annotations

import contextlib
import json
import os
import select
import socket
import stat
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.companion import server as server_module
from controller.companion.requests import COMMANDS, ProtocolError, Request
from controller.companion.server import (
    ControlServer,
    Deferred,
    Peer,
    ServerError,
    peer_allowed,
)


class Log:
    def __init__(self) -> None:
        self.records: list[tuple[str, dict]] = []

    def __getattr__(self, level: str) -> Any:
        return lambda event, **fields: self.records.append((event, fields))


class Handler:
    """Records every request that got through; ``status`` answers, ``slow`` defers."""

    def __init__(self) -> None:
        self.seen: list[Request] = []
        self.release = False

    def __call__(self, request: Request, peer: Peer) -> Any:
        self.seen.append(request)
        if request.cmd == "engage":
            return Deferred(lambda: {"done": True} if self.release else None)
        if request.cmd == "park":
            raise RuntimeError("boom")
        if request.cmd == "ack":
            raise ProtocolError("wrong_state", "ack: nothing to acknowledge")
        return {"n": len(self.seen)}


@contextlib.contextmanager
def serving(**options: Any) -> Iterator[tuple[ControlServer, Handler]]:
    with tempfile.TemporaryDirectory() as tmp:
        handler = Handler()
        server = ControlServer(Path(tmp) / "s" / "control.sock", handler, Log(), **options)
        server.open()
        try:
            yield server, handler
        finally:
            server.close()


def pump(server: ControlServer, seconds: float = 0.05) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        r, w, _ = select.select(server.readers(), server.writers(), [], 0.005)
        server.service(r, w)


def _taken(server: ControlServer) -> int:
    return sum(server.counters[k] for k in ("connections", "reserved", "refused"))


def connect(server: ControlServer) -> socket.socket:
    """A client, the server pumped until it has taken the connection (served, held in a
    reserved slot or refused), not for a fixed while."""
    taken = _taken(server)
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.connect(str(server.path))
    sock.setblocking(False)
    end = time.monotonic() + 10.0
    while _taken(server) == taken and time.monotonic() < end:
        pump(server, 0.001)
    return sock


def replies(server: ControlServer, sock: socket.socket, count: int, timeout_s: float = 2.0):
    buf, out = b"", []
    end = time.monotonic() + timeout_s
    while len(out) < count and time.monotonic() < end:
        with contextlib.suppress(BlockingIOError):
            buf += sock.recv(1 << 20)
        while b"\n" in buf:
            raw, _, buf = buf.partition(b"\n")
            out.append(json.loads(raw))
        if len(out) < count:  # what the server has already sent is read without a pump
            pump(server, 0.005)
    return out


def req(cmd: str, id: Any = None, **args: Any) -> bytes:
    return json.dumps({"v": 1, "id": id, "cmd": cmd, **args}).encode() + b"\n"


def test_each_request_gets_one_reply_in_order_with_its_id():
    with serving() as (server, _):
        sock = connect(server)
        sock.sendall(req("status", 1) + req("motions", "two") + req("gains", 3.5))
        got = replies(server, sock, 3)
        assert [r["id"] for r in got] == [1, "two", 3.5]
        assert all(r["ok"] and r["v"] == 1 for r in got)


def test_a_deferred_reply_holds_back_later_replies_of_that_client_only():
    with serving() as (server, handler):
        slow, other = connect(server), connect(server)
        slow.sendall(req("engage", 1) + req("status", 2))
        other.sendall(req("status", "x"))
        assert [r["id"] for r in replies(server, other, 1)] == ["x"]
        assert replies(server, slow, 1, timeout_s=0.2) == []
        handler.release = True
        assert [r["id"] for r in replies(server, slow, 2)] == [1, 2]


def test_handler_exceptions_become_internal_errors_and_the_client_stays():
    with serving() as (server, _):
        sock = connect(server)
        sock.sendall(req("park", 1) + req("ack", 2) + req("status", 3))
        got = replies(server, sock, 3)
        assert [r.get("error", {}).get("code") for r in got] == ["internal", "wrong_state", None]


def test_a_line_of_one_megabyte_gets_one_error_and_the_next_request_is_served():
    with serving() as (server, handler):
        sock = connect(server)
        sock.setblocking(True)
        sock.settimeout(0.001)
        payload = b'{"v": 1, "cmd": "play", "motion": "' + b"x" * (1 << 20) + b'"}\n'
        sent = 0
        while sent < len(payload):
            with contextlib.suppress(TimeoutError, BlockingIOError):
                sent += sock.send(payload[sent : sent + 65536])
            pump(server, 0.001)
        sock.setblocking(False)
        sock.sendall(req("status", "after"))
        got = replies(server, sock, 2)
        error = got[0]["error"]
        assert error["code"] == "bad_request" and "longer than" in error["message"]
        assert got[1]["id"] == "after" and got[1]["ok"]
        assert [r.cmd for r in handler.seen] == ["status"]


def test_a_client_vanishing_mid_line_changes_nothing():
    with serving() as (server, handler):
        sock = connect(server)
        sock.sendall(b'{"v": 1, "cmd": "engage"')
        pump(server)
        sock.close()
        pump(server)
        assert handler.seen == [] and server.clients == {}


def test_a_client_vanishing_with_a_reply_pending_is_dropped_quietly():
    with serving() as (server, handler):
        sock = connect(server)
        sock.sendall(req("engage", 1))
        pump(server)
        sock.close()
        handler.release = True
        pump(server)
        assert server.clients == {}


def test_beyond_max_clients_connections_get_busy_and_the_others_are_served(monkeypatch):
    reserved_s = 0.4  # the reserved slot's wait for an estop: 2 s as shipped
    monkeypatch.setattr(server_module, "RESERVED_S", reserved_s)
    with serving(max_clients=32, max_clients_per_uid=100) as (server, _):
        socks = [connect(server) for _ in range(100)]
        end = time.monotonic() + reserved_s + 10.0  # a held connection that sends no estop: busy
        while server.counters["busy"] < 68 and time.monotonic() < end:
            pump(server, 0.01)
        busy = 0
        for s in socks[32:]:
            got = replies(server, s, 1, timeout_s=0.5)
            busy += bool(got) and got[0]["error"]["code"] == "busy"
        assert busy == 68
        socks[0].sendall(req("status", "first"))
        assert replies(server, socks[0], 1)[0]["id"] == "first"


@pytest.mark.parametrize("limits", [{"max_clients": 4}, {"max_clients_per_uid": 4}])
def test_an_estop_over_the_connection_limits_is_still_served_and_nothing_else(limits):
    with serving(**limits) as (server, handler):
        held = [connect(server) for _ in range(4)]
        late, other = connect(server), connect(server)
        late.sendall(req("estop", "stop!"))
        other.sendall(req("engage", "go"))
        assert replies(server, late, 1)[0]["id"] == "stop!"
        assert replies(server, other, 1)[0]["error"]["code"] == "busy"
        assert [r.cmd for r in handler.seen] == ["estop"]
        assert len(held) == 4


def test_a_client_silent_for_the_idle_timeout_is_closed():
    with serving(idle_timeout_s=0.2) as (server, _):
        sock = connect(server)
        got = replies(server, sock, 1, timeout_s=2.0)
        assert got and "no request for 0.2 s" in got[0]["error"]["message"]
        assert server.clients == {}


def test_a_flooding_client_does_not_starve_another():
    with serving() as (server, _):
        flood, calm = connect(server), connect(server)
        flood.setblocking(True)
        flood.settimeout(0.001)
        burst = req("status") * 5000
        with contextlib.suppress(TimeoutError, BlockingIOError):
            flood.send(burst)
        calm.sendall(req("status", "calm"))
        got = replies(server, calm, 1)
        assert got and got[0]["id"] == "calm"


def test_the_socket_file_gets_the_configured_mode():
    with serving(mode=0o660) as (server, _):
        assert stat.S_IMODE(os.stat(server.path).st_mode) == 0o660


def test_a_stale_socket_file_is_replaced_and_a_live_one_refused(tmp_path):
    path = tmp_path / "control.sock"
    stale = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    stale.bind(str(path))
    stale.close()
    first = ControlServer(path, Handler(), Log())
    first.open()
    try:
        with pytest.raises(ServerError, match="another stewartd"):
            ControlServer(path, Handler(), Log()).open()
    finally:
        first.close()
    assert not path.exists()


def test_a_path_that_is_not_a_socket_is_left_alone(tmp_path):
    path = tmp_path / "control.sock"
    path.write_text("precious")
    with pytest.raises(ServerError, match="not a socket"):
        ControlServer(path, Handler(), Log()).open()
    assert path.read_text() == "precious"


def test_root_and_the_daemons_own_user_are_always_allowed():
    assert peer_allowed(Peer(1, 0, 0), gid=None, own_uid=1000)
    assert peer_allowed(Peer(1, 1000, 1000), gid=None, own_uid=1000)


def test_without_the_group_other_users_are_refused():
    assert not peer_allowed(Peer(1, 1234, 1234), gid=None, own_uid=1000)


def test_a_member_of_the_allowed_group_by_primary_gid_is_allowed():
    assert peer_allowed(Peer(1, 1234, 555), gid=555, own_uid=1000)
    assert not peer_allowed(Peer(1, 1234, 556), gid=555, own_uid=1000)


lines = st.lists(
    st.one_of(
        st.binary(max_size=80).filter(lambda b: b"\n" not in b),
        st.builds(
            lambda cmd, extra: json.dumps({"v": 1, "cmd": cmd, **extra}).encode(),
            st.sampled_from([*COMMANDS, "bogus"]),
            st.dictionaries(
                st.sampled_from(["motion", "enable", "rate_hz", "action", "file", "gains", "x"]),
                st.none() | st.booleans() | st.integers() | st.text(max_size=5),
                max_size=3,
            ),
        ),
    ),
    min_size=1,
    max_size=12,
)


@settings(max_examples=60, deadline=None)
@given(lines)
def test_fuzzed_lines_each_get_one_reply_and_only_checked_requests_reach_the_handler(batch):
    batch = [b for b in batch if b.strip()]
    with serving() as (server, handler):
        handler.release = True
        sock = connect(server)
        sock.sendall(b"".join(b + b"\n" for b in batch))
        got = replies(server, sock, len(batch))
        assert len(got) == len(batch)
        for request in handler.seen:
            spec = COMMANDS[request.cmd]
            assert set(request.args) <= set(spec)
