"""The e-stop socket: its own listener process, its own region word, the socket's peer rules.

Each test starts the real listener (:mod:`controller.companion.estop_listener`) through the
companion's side (:class:`controller.companion.estop_socket.EstopSocket`) on a small region;
a thread plays the loop where one is needed (takes the e-stop words, beats). On main there
was no such socket: ``stewartctl estop`` went through the companion's poll.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from controller import ctl
from controller.companion.estop_listener import peer_may_estop
from controller.companion.estop_socket import EstopSocket
from controller.companion.paths import estop_socket_path
from controller.ipc.protocol import FaultCode, LoopState
from controller.ipc.region import Shared

NOBODY = 65534


class _Log:
    def __init__(self) -> None:
        self.records: list[tuple[str, str, dict[str, Any]]] = []

    def _add(self, level: str, event: str, **fields: Any) -> None:
        self.records.append((level, event, fields))

    def info(self, event: str, **fields: Any) -> None:
        self._add("info", event, **fields)

    def warning(self, event: str, **fields: Any) -> None:
        self._add("warning", event, **fields)

    def error(self, event: str, **fields: Any) -> None:
        self._add("error", event, **fields)


class _Estop:
    """The companion's EstopPath as the e-stop socket sees it: told of each request."""

    def __init__(self) -> None:
        self.noted_with: list[dict[str, Any]] = []

    def noted(self, **who: Any) -> None:
        self.noted_with.append(who)


class _Loop(threading.Thread):
    """The loop's side of the region: takes the e-stop words, latches, beats every 1 ms.

    The listener replies ``pending`` when the heartbeat stalls 5 ms (no loop ticking), so this
    thread runs as the real loop does where it may (SCHED_FIFO), and takes the GIL back from
    the test's thread within 0.2 ms, not the interpreter's 5 ms: on a loaded machine an
    ordinary thread stalled that long and the reply was, rightly, ``pending``."""

    def __init__(self, name: str) -> None:
        super().__init__(daemon=True)
        self.shared = Shared.attach(name)
        self.shared.set_state(LoopState.ENGAGED, FaultCode.NONE)
        self.halt = threading.Event()
        self.latched = 0
        self._switch_s = sys.getswitchinterval()

    def start(self) -> None:
        sys.setswitchinterval(0.0002)
        super().start()

    def run(self) -> None:
        with contextlib.suppress(OSError):  # not permitted: an ordinary thread, as before
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(70))
        while not self.halt.wait(0.001):
            if self.shared.take_estop():
                self.latched += 1
                self.shared.set_state(LoopState.FAULT, FaultCode.ESTOP)
            self.shared.beat()

    def stop(self) -> None:
        self.halt.set()
        self.join(10)
        sys.setswitchinterval(self._switch_s)
        self.shared.close()


@pytest.fixture
def socket_dir() -> Iterator[Path]:
    """A directory any user may pass through (mode 0755), as /run/stewartd is."""
    path = Path(tempfile.mkdtemp(prefix="stewartd-estop-", dir="/tmp"))
    os.chmod(path, 0o755)
    yield path
    for child in path.iterdir():
        child.unlink()
    path.rmdir()


@pytest.fixture
def region() -> Iterator[Shared]:
    shared = Shared.create(telemetry_rows=8, event_slots=8)
    yield shared
    shared.close()
    shared.unlink()


@pytest.fixture
def served(socket_dir: Path, region: Shared) -> Iterator[EstopSocket]:
    es = EstopSocket(estop_socket_path(socket_dir / "control.sock"), region, _Estop(), _Log(),
                     mode=0o666, group="no-such-group-stewartd", loop_priority=80)  # fmt: skip
    es.open()
    _until_listening(es)
    yield es
    es.close()


def _until_listening(es: EstopSocket, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not any(event == "estop_socket_listening" for _, event, _ in es.log.records):
        assert time.monotonic() < deadline, es.log.records
        es.poll()
        time.sleep(0.01)


def _ask(path: Path, line: bytes, timeout_s: float = 10.0) -> dict[str, Any]:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout_s)
        s.connect(str(path))
        s.sendall(line)
        data = b""
        while not data.endswith(b"\n"):
            chunk = s.recv(4096)
            if not chunk:
                break
            data += chunk
    return json.loads(data)


ESTOP = b'{"v":1,"id":7,"cmd":"estop"}\n'


def test_an_estop_on_the_estop_socket_is_latched_by_the_loop_before_the_reply(served, region):
    loop = _Loop(region.name)
    loop.start()
    try:
        reply = _ask(served.path, ESTOP)
    finally:
        loop.stop()
    assert reply["ok"] and reply["id"] == 7, reply
    assert reply["result"]["state"] == "FAULT" and "pending" not in reply["result"]
    assert loop.latched == 1


def test_an_estop_gets_through_500_connections_opened_just_before_it(served, region):
    """Each waits for its line (at most 64 do; the oldest are dropped for new ones), and the
    listener accepts a quarter of a core's worth at a time: the e-stop still comes through."""
    hoard = []
    loop = _Loop(region.name)
    loop.start()
    try:
        for _ in range(500):
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            s.connect(str(served.path))
            hoard.append(s)
        started = time.monotonic()
        reply = _ask(served.path, ESTOP)
        took = time.monotonic() - started
    finally:
        loop.stop()
        for s in hoard:
            s.close()
    assert reply["ok"] and reply["result"]["state"] == "FAULT", reply
    assert took < 1.0, f"{took:.3f} s"


def test_the_companion_logs_each_estop_socket_request_with_its_peer(served):
    _ask(served.path, ESTOP)
    deadline = time.monotonic() + 10
    while not served.estop.noted_with:
        assert time.monotonic() < deadline
        served.poll()
        time.sleep(0.01)
    who = served.estop.noted_with[0]
    assert who["source"] == "estop_socket" and who["peer_uid"] == os.getuid()


def test_a_request_while_no_loop_ticks_is_answered_pending_and_the_next_loop_takes_it(
    served, region
):
    started = time.monotonic()
    reply = _ask(served.path, ESTOP)
    assert time.monotonic() - started < 5.0
    assert reply["ok"] and reply["result"]["pending"] is True, reply
    new_loop = Shared.attach(region.name)
    try:
        assert new_loop.take_estop()
    finally:
        new_loop.close()


def test_in_lockstep_the_reply_waits_for_the_gated_loop_to_take_it_not_pending(served, region):
    """A lockstep loop ticks when the companion's gate lets it: a pause is not a restart."""
    region.mark_started(realtime=False, lockstep=True)
    loop = _Loop(region.name)
    timer = threading.Timer(0.3, loop.start)  # the gate opens 0.3 s later
    timer.start()
    try:
        reply = _ask(served.path, ESTOP)
    finally:
        timer.join()
        loop.stop()
    assert reply["ok"] and "pending" not in reply["result"], reply
    assert reply["result"]["state"] == "FAULT" and loop.latched == 1


@pytest.mark.parametrize(
    "line",
    [
        b'{"v":1,"cmd":"status"}\n',
        b'{"v":1,"cmd":"status","cmd":"estop"}\n',
        b"estop\n",
        b'{"v":1,"cmd":"estop","motion":"x"}\n',
    ],
)
def test_the_estop_socket_takes_nothing_but_an_estop_and_bumps_nothing_else(served, region, line):
    reply = _ask(served.path, line)
    assert not reply["ok"] and reply["error"]["code"] in ("bad_request", "bad_json"), reply
    _nothing_to_take(region)


def test_a_run_of_refused_lines_is_logged_as_a_count_not_line_by_line(served):
    for _ in range(50):
        _ask(served.path, b'{"v":1,"cmd":"status"}\n')
    deadline = time.monotonic() + 10
    counted = 0
    while counted < 50:
        assert time.monotonic() < deadline, served.log.records
        served.poll()
        refused = [f for _, event, f in served.log.records if event == "estop_socket_refused"]
        counted = sum(f["count"] for f in refused)
        time.sleep(0.02)
    assert counted == 50 and len(refused) <= 3, refused
    assert {f["code"] for f in refused} == {"bad_request"}


def _nothing_to_take(region: Shared) -> None:
    loop = Shared.attach(region.name)
    try:
        assert not loop.take_estop()
    finally:
        loop.close()


def test_peer_rules_are_the_command_sockets_root_the_daemons_user_or_its_group():
    assert peer_may_estop(0, 0, (), None, 1000)
    assert peer_may_estop(1000, 1000, (), None, 1000)
    assert not peer_may_estop(NOBODY, NOBODY, (), None, 1000)
    assert peer_may_estop(NOBODY, 4242, (), 4242, 1000)
    assert peer_may_estop(NOBODY, NOBODY, (17, 4242), 4242, 1000)
    assert not peer_may_estop(NOBODY, NOBODY, (17,), 4242, 1000)


def _as_nobody_ask(path: Path) -> dict[str, Any]:
    """An estop from a child process running as uid 65534 (SO_PEERCRED is the connector's)."""
    code = (
        "import json, os, socket, sys\n"
        f"os.setgid({NOBODY}); os.setgroups([]); os.setuid({NOBODY})\n"
        "s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM); s.settimeout(10)\n"
        f"s.connect({str(path)!r})\n"
        f"try: s.sendall({ESTOP!r})\n"
        "except BrokenPipeError: pass  # refused at the door: the reply is already here\n"
        "sys.stdout.write(s.recv(4096).decode())\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to act as another user")
def test_another_user_the_socket_rules_refuse_gets_not_permitted_and_the_loop_nothing(
    served, region
):
    reply = _as_nobody_ask(served.path)
    assert not reply["ok"] and reply["error"]["code"] == "not_permitted", reply
    assert "65534" in reply["error"]["message"]
    _nothing_to_take(region)


def test_a_listener_that_dies_is_started_again_and_takes_the_next_estop(served, region):
    first = served.proc.pid
    os.kill(first, signal.SIGKILL)
    deadline = time.monotonic() + 30
    while served.proc is None or served.proc.pid == first:
        assert time.monotonic() < deadline, served.log.records
        served.poll()
        time.sleep(0.01)
    assert any(event == "estop_listener_exit" for _, event, _ in served.log.records)
    reply = _ask(served.path, ESTOP)
    assert reply["ok"], reply


def test_the_listener_serves_through_a_sigterm_and_ends_when_the_companion_closes_it(served):
    """A SIGTERM to the whole group (a shell's kill) parks the companion for seconds: the
    e-stop socket must serve meanwhile. It ends with the companion's life pipe."""
    proc = served.proc
    os.kill(proc.pid, signal.SIGTERM)
    assert _ask(served.path, ESTOP)["ok"]
    served.poll()
    assert served.proc is proc and proc.poll() is None
    served.close()
    assert proc.poll() is not None and not served.path.exists()


COMPANION = """
import sys, time
from pathlib import Path
from controller.companion.estop_socket import EstopSocket
from controller.ipc.region import Shared
class Log:
    def __getattr__(self, name):
        return lambda *a, **k: None
class Estop:
    def noted(self, **who): pass
shared = Shared.create(telemetry_rows=8, event_slots=8)
es = EstopSocket(Path(sys.argv[1]), shared, Estop(), Log(), mode=0o600, group="x",
                 loop_priority=80)
es.open()
print(es.proc.pid, flush=True)
time.sleep(600)
"""


def test_the_listener_does_not_outlive_a_killed_companion(socket_dir: Path):
    companion = subprocess.Popen([sys.executable, "-c", COMPANION, str(socket_dir / "e.sock")],
                                 stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        listener = int(companion.stdout.readline())
        companion.kill()
        companion.wait(30)
        deadline = time.monotonic() + 30
        while _alive(listener):
            assert time.monotonic() < deadline, "the listener outlived its companion"
            time.sleep(0.02)
    finally:
        with contextlib.suppress(ProcessLookupError):
            companion.kill()
        companion.wait(30)


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[-1][0] != "Z"
    except FileNotFoundError:
        return False


class _LineServer(threading.Thread):
    """A socket that records each line it gets and answers estop as the daemon does."""

    def __init__(self, path: Path) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.bind(str(path))
        self.sock.listen(4)
        self.lines: list[bytes] = []

    def run(self) -> None:
        with contextlib.suppress(OSError):
            while True:
                conn, _ = self.sock.accept()
                with conn:
                    line = conn.recv(4096)
                    self.lines.append(line)
                    req = json.loads(line)
                    reply = {"v": 1, "id": req.get("id"), "ok": True,
                             "result": {"state": "FAULT", "command": "estop"}}  # fmt: skip
                    conn.sendall(json.dumps(reply).encode() + b"\n")


def test_stewartctl_estop_takes_the_estop_socket_not_the_command_socket(socket_dir, capsys):
    control = socket_dir / "control.sock"
    servers = [_LineServer(control), _LineServer(estop_socket_path(control))]
    for server in servers:
        server.start()
    assert ctl.main(["--socket", str(control), "estop"]) == 0
    assert [len(s.lines) for s in servers] == [0, 1]
    assert "accepted; state FAULT" in capsys.readouterr().out


def test_stewartctl_estop_without_an_estop_socket_says_so_and_uses_the_command_socket(
    socket_dir, capsys
):
    control = socket_dir / "control.sock"
    server = _LineServer(control)
    server.start()
    assert ctl.main(["--socket", str(control), "estop"]) == 0
    assert len(server.lines) == 1
    err = capsys.readouterr().err
    assert "e-stop socket" in err and "sending estop on the command socket" in err
