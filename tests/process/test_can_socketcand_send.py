"""The loop's sends on python-can's socketcand client: bounded, and one segment a tick.

python-can's socketcand client writes with a blocking ``sendall`` and ignores ``send``'s
timeout; against a gateway that hung, the TCP window closes and the next send would block the
loop thread for good. ``hal.can.setup.connect`` makes its socket non-blocking, with a
``send_buffer_bytes`` send buffer. With ``tcp_tune`` a tick's RPDOs and SYNC leave as one TCP
segment (``hal.can.setup.Cork``), counted here by the kernel's own segment counter.
"""

from __future__ import annotations

import contextlib
import errno
import os
import socket
import threading
import time
from dataclasses import replace

import can

from hal.can.events import K_SEND, EventRing, describe, exception_code
from hal.can.params import CanParams
from hal.can.pdo import Cycle
from hal.can.setup import _socketcand_socket, connect, cork

from canrig import NULL_V, can_params

WATCHDOG_S = 10.0


class DeafServer:
    """Greets, opens the bus in raw mode, then never reads again (a gateway that hung), with
    a small receive buffer so its window closes soon; or, ``listening``, reads on and
    discards what it reads."""

    def __init__(self, listening: bool = False) -> None:
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.port = self.listener.getsockname()[1]
        self.conn: socket.socket | None = None
        self.listening = listening
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        conn, _ = self.listener.accept()
        conn.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        self.conn = conn
        conn.sendall(b"< hi >")
        for reply in (b"< ok >", b"< ok >"):  # to "< open vcan0 >", then "< rawmode >"
            request = b""
            while not request.endswith(b">"):
                request += conn.recv(1)
            conn.sendall(reply)
        with contextlib.suppress(OSError):  # closed by close()
            while self.listening and conn.recv(4096):
                pass

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
        self.listener.close()


def _params_for(server: DeafServer, **changes: object) -> CanParams:
    """The test rig's CAN parameters on python-can's socketcand client, served by ``server``."""
    return replace(can_params(), interface="socketcand", channel="vcan0", host="127.0.0.1",
                   port=server.port, **changes)  # fmt: skip


def _send_until_refused(bus: can.BusABC, outcome: dict) -> None:
    msg = can.Message(arbitration_id=0x201, data=bytes(8), is_extended_id=False)
    outcome["longest_s"] = 0.0
    for count in range(1_000_000):
        start = time.perf_counter()
        try:
            bus.send(msg, timeout=0.0)
        except Exception as exc:  # what the backend's write catches
            outcome["error"], outcome["sent"] = exc, count
            return
        finally:
            outcome["longest_s"] = max(outcome["longest_s"], time.perf_counter() - start)


def test_a_server_that_stops_reading_fails_a_send_at_once_after_a_bounded_queue():
    server = DeafServer()
    params = _params_for(server)
    bus = connect(params)
    outcome: dict = {}
    sender = threading.Thread(target=_send_until_refused, args=(bus, outcome), daemon=True)
    try:
        sender.start()
        sender.join(WATCHDOG_S)
        assert not sender.is_alive(), "a send blocked: the loop would have stalled"
    finally:
        server.close()  # a blocked sendall (the failure) returns once the peer is gone
        sender.join(WATCHDOG_S)
        bus.shutdown()
    assert isinstance(outcome["error"], BlockingIOError)
    assert outcome["longest_s"] < 0.1  # none waits; a VM stall may add tens of ms
    frame_bytes = len("< send 201 8 0 0 0 0 0 0 0 0 >")
    assert outcome["sent"] * frame_bytes < 4 * params.send_buffer_bytes  # stale frames bounded


def test_a_send_the_socket_could_not_take_is_named_as_such():
    code, number = exception_code(BlockingIOError(errno.EAGAIN, "full"), errno_codes=False)
    text = describe(can_params(), K_SEND, 0x201, code, number).text
    assert text.endswith(f"failed: {os.strerror(errno.EAGAIN)} (BlockingIOError, errno 11)")


TCPI_SEGS_OUT = 136  # offset of tcpi_segs_out in Linux's struct tcp_info (since 4.2)


def _segments_out(bus: can.BusABC) -> int:
    info = _socketcand_socket(bus).getsockopt(socket.IPPROTO_TCP, socket.TCP_INFO, 256)
    return int.from_bytes(info[TCPI_SEGS_OUT : TCPI_SEGS_OUT + 4], "little")


def _segments_of_one_tick(bus: can.BusABC, cycle: Cycle) -> int:
    time.sleep(0.3)  # the greeting's delayed ACK is out of the way
    before = _segments_out(bus)
    cycle.send(bus, NULL_V, False)
    return _segments_out(bus) - before


def test_a_tick_s_rpdos_and_sync_leave_in_one_tcp_segment():
    server = DeafServer(listening=True)
    params = _params_for(server)
    bus = connect(params)
    try:
        cycle = Cycle(params, NULL_V, EventRing())
        cycle.cork = cork(bus, params)
        assert _segments_of_one_tick(bus, cycle) == 1
        cycle.cork = None
        bus._SocketCanDaemonBus__tcp_tune = True  # python-can's own tuning: no cork
        assert _segments_of_one_tick(bus, cycle) == len(cycle.out_msgs) + 1
    finally:
        bus.shutdown()
        server.close()


def test_without_tcp_tune_the_backend_leaves_python_can_s_defaults():
    server = DeafServer(listening=True)
    params = _params_for(server, tcp_tune=False)
    bus = connect(params)
    try:
        sock = _socketcand_socket(bus)
        assert cork(bus, params) is None
        assert sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) == 0
    finally:
        bus.shutdown()
        server.close()
