"""What the CAN backend does once, at open: the bus, NMT commands, SDO configuration.

Not real-time: these block and raise :class:`~hal.base.HalInitializationError` naming the
interface, the node and the object. The SDO client is the expedited download of CiA 301
(hand-written, :mod:`hal.can.protocol`; no ``canopen`` dependency).
"""

from __future__ import annotations

import logging
import socket
import time
from collections.abc import Callable
from typing import Any

import can

from hal.base import HalInitializationError
from hal.can import protocol as co
from hal.can.events import node_name
from hal.can.params import SDO_RX_BASE, SDO_TX_BASE, CanParams, pdo_kind
from hal.can.pdo import input_cobs, mapping, output_cobs

NMT_COMMANDS = (co.NMT_START, co.NMT_STOP, co.NMT_PRE_OPERATIONAL)
NMT_STATE = {co.NMT_START: co.OPERATIONAL, co.NMT_STOP: co.STOPPED}
"""The state a node reports after an NMT command (pre-operational for the others)."""


def connect(p: CanParams) -> can.BusABC:
    """The python-can ``Bus`` of the parameters; refused if it cannot open or is bus-off."""
    kwargs: dict[str, Any] = {"interface": p.interface, "channel": p.channel, "bitrate": p.bitrate}
    if p.host is not None:
        kwargs["host"] = p.host
    if p.port is not None:
        kwargs["port"] = p.port
    if p.interface == "socketcand":
        # its own tuning sets TCP_QUICKACK after every send and receive (5 system calls a
        # tick); _tune_socketcand sets TCP_NODELAY instead and Cork batches a tick's frames
        kwargs["tcp_tune"] = False
        # its client warns on every TCP read that ends mid-frame: no console I/O per tick
        logging.getLogger("can.interfaces.socketcand.socketcand").setLevel(logging.ERROR)
    where = f"interface {p.interface!r}, channel {p.channel!r}"
    try:
        bus = can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError, TypeError) as exc:
        raise HalInitializationError(f"can backend: cannot open {where}: {exc}") from exc
    if bus.state == can.BusState.ERROR:
        bus.shutdown()
        raise HalInitializationError(f"can backend: {where} is bus-off")
    if p.interface == "socketcand":
        _tune_socketcand(bus, p, where)
    return bus


def _socketcand_socket(bus: can.BusABC) -> socket.socket | None:
    """The TCP socket of python-can's socketcand client (a private attribute in 4.6)."""
    sock = getattr(bus, "_SocketCanDaemonBus__socket", None)
    return sock if isinstance(sock, socket.socket) else None


def _tune_socketcand(bus: can.BusABC, p: CanParams, where: str) -> None:
    """python-can's socketcand client sends with a blocking ``sendall`` and ignores ``send``'s
    timeout: against a server that stopped reading, the loop would block for good. Its socket
    is made non-blocking (a send that cannot be queued raises ``BlockingIOError``, a failed
    send; receives are unchanged, the client selects before it reads) with a
    ``send_buffer_bytes`` send buffer (what may queue, stale, before that). Non-blocking, not
    a timeout: CPython polls before every call on a socket with a timeout. ``tcp_tune``:
    TCP_NODELAY, so a frame sent outside a tick (NMT, SDO) leaves at once."""
    sock = _socketcand_socket(bus)
    if sock is None:
        bus.shutdown()
        raise HalInitializationError(
            f"can backend: {where}: python-can {can.__version__}'s socketcand client keeps no "
            "socket where this backend bounds its sends; refusing a send that could block"
        )
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, p.send_buffer_bytes)
    if p.tcp_tune:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    sock.setblocking(False)


class Cork:
    """A tick's RPDOs and SYNC as one TCP segment on socketcand (TCP_CORK set before the
    first, cleared after SYNC): one wake-up of the server a tick instead of one a frame.
    The frames still go in order, each as its own line of the protocol."""

    __slots__ = ("_setsockopt",)

    def __init__(self, sock: socket.socket) -> None:
        self._setsockopt = sock.setsockopt

    def hold(self) -> None:
        """Queue what is sent from now on."""
        self._setsockopt(socket.IPPROTO_TCP, socket.TCP_CORK, 1)

    def release(self) -> None:
        """Send everything queued since :meth:`hold`, now."""
        self._setsockopt(socket.IPPROTO_TCP, socket.TCP_CORK, 0)


def cork(bus: can.BusABC, p: CanParams) -> Cork | None:
    """The :class:`Cork` of a socketcand bus with ``tcp_tune`` on Linux (TCP_CORK); None for
    every other interface (a SocketCAN, PCAN or Kvaser frame is one call to the driver
    either way) and elsewhere (a segment a frame, as before)."""
    tuned = p.interface == "socketcand" and p.tcp_tune and hasattr(socket, "TCP_CORK")
    sock = _socketcand_socket(bus) if tuned else None
    return None if sock is None else Cork(sock)


def nmt_frames(p: CanParams) -> dict[tuple[int, int], can.Message]:
    """(command specifier, node slot) → its NMT frame, built once."""
    return {
        (cs, slot): can.Message(arbitration_id=0, is_extended_id=False, data=bytes((cs, n.node_id)))
        for slot, n in enumerate(p.nodes)
        for cs in NMT_COMMANDS
    }


def sdo_plan(p: CanParams) -> list[tuple[int, int, int, int, int]]:
    """(node, index, subindex, size, value) written at open, in order: per PDO its COB-ID
    (invalid while mapped), transmission type 1 (every SYNC), mapping; heartbeat producer
    times; then the device-specific ``sdo_writes``."""
    plan: list[tuple[int, int, int, int, int]] = []
    ids = {n.node_id for n in p.nodes}
    for cob in input_cobs(p) + output_cobs(p):
        kind, number, node = pdo_kind(cob)
        if not kind or node not in ids:
            continue
        comm = (0x1800 if kind == "tpdo" else 0x1400) + number - 1
        plan.append((node, comm, 1, 4, cob | 0x8000_0000))
        plan.append((node, comm, 2, 1, 1))
        entries = mapping(p, cob, inputs=kind == "tpdo")
        if entries is not None:
            table = (0x1A00 if kind == "tpdo" else 0x1600) + number - 1
            plan.append((node, table, 0, 1, 0))
            plan += [(node, table, k, 4, entry) for k, entry in enumerate(entries, start=1)]
            plan.append((node, table, 0, 1, len(entries)))
        plan.append((node, comm, 1, 4, cob))
    period_ms = round(p.heartbeat_period_s * 1000)
    plan += [(n.node_id, 0x1017, 0, 2, period_ms) for n in p.nodes]
    plan += [(w.node_id, w.index, w.subindex, w.size, w.value) for w in p.sdo_writes]
    return plan


def sdo_write(
    bus: can.BusABC,
    p: CanParams,
    write: tuple[int, int, int, int, int],
    other: Callable[[can.Message], None],
) -> None:
    """One expedited SDO download, waiting for its answer; frames that are not the
    answer go to ``other``. Raises HalInitializationError on an abort or no answer."""
    node_id, index, sub, size, value = write
    request = can.Message(
        arbitration_id=SDO_RX_BASE + node_id,
        is_extended_id=False,
        data=co.sdo_download(index, sub, size, value),
    )
    what = node_name(p, node_id)
    obj = f"{index:#06x}:{sub:02x} = {value:#x}"
    try:
        bus.send(request, timeout=0.1)
    except can.CanError as exc:
        raise HalInitializationError(f"can backend: SDO write {obj} to {what}: {exc}") from exc
    deadline = time.monotonic() + p.sdo_timeout_s
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(left)
        if msg is None:
            break
        if msg.arbitration_id != SDO_TX_BASE + node_id or msg.is_error_frame:
            other(msg)
            continue
        data = msg.data
        if len(data) < 4 or int.from_bytes(data[1:3], "little") != index or data[3] != sub:
            continue
        if data[0] == co.SDO_DOWNLOAD_RESPONSE:
            return
        if data[0] == co.SDO_ABORT:
            code = int.from_bytes(data[4:8], "little")
            reason = co.SDO_ABORTS.get(code, "abort")
            raise HalInitializationError(
                f"can backend: {what} refused SDO write {obj}: {code:#010x} {reason}"
            )
    raise HalInitializationError(
        f"can backend: {what} did not answer the SDO write {obj} within "
        f"{p.sdo_timeout_s:g} s (is it powered, on {p.bitrate} bit/s, "
        "with that node id? configure_pdos: false if the device is configured already)"
    )


__all__ = ["NMT_STATE", "Cork", "connect", "cork", "nmt_frames", "sdo_plan", "sdo_write"]
