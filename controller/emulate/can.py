"""Emulated CANopen nodes on the simulated rig: what the ``can`` backend talks to off the rig.

:class:`CanEmulator` is every node of a ``hal.can`` map (input modules or CiA 406 position
sensors, output modules or CiA 408 valves) behind one python-can style ``send``: it answers
NMT, expedited SDO downloads, produces heartbeats, and on each SYNC the operational input
nodes sample the simulated rig (:class:`hal.sim.SimBackend`: the strokes' volts, and its
chambers where the map has ``pressures``) into their TPDOs while the
output nodes apply the RPDO data received before that SYNC (a node that is not operational
holds its valve at the calibrated null, the devices' configured error value; a CiA 408 valve
at its hold setpoint 0x6314, 0 V unless the backend wrote it, as FAULT_HOLD does) and the plant
advances: one period per SYNC in lockstep, the elapsed periods in real time.

Fault injection (the tests; ``--inject`` in real time, :mod:`.can_faults`): :meth:`drop`
(lost TPDOs), :meth:`delay` (late TPDOs), :meth:`shorten` (TPDOs shorter than the map),
:meth:`silence` (a node that stops sending), :meth:`emcy`, :meth:`bus_off` /
:meth:`restart` (the error frames SocketCAN delivers; nothing reaches the backend while
bus-off), :meth:`stall` (the emulator stops reading, so the backend's sends fail when the
virtual bus's receive queue is full; lockstep only).

Two transports, the same nodes:

- :class:`VirtualPeer`: python-can's ``virtual`` bus in one process; ``pump()`` in lockstep,
  ``serving()`` answers from a thread (for the blocking ``open()``);
- :class:`SocketcandServer`: the socketcand protocol (rawmode) on 127.0.0.1, so a backend
  in another process uses python-can's stock ``socketcand`` interface in real time
  (``stewartd emulate can --config FILE``).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import selectors
import signal
import socket
import struct
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace

import can
import numpy as np

from controller.config.backend import rig_io
from controller.config.load import load
from controller.config.records import ConfigError, RigConfig
from controller.emulate import can_faults
from hal.base import RigIO
from hal.can import protocol as co
from hal.can.backend import CanBackend
from hal.can.params import (
    EMCY_BASE,
    HEARTBEAT_BASE,
    N_PRESSURES,
    SDO_RX_BASE,
    SDO_TX_BASE,
    CanParams,
)
from hal.can.pdo import input_cobs
from hal.can.setup import CIA408_HOLD_SETPOINT, CIA408_SETPOINT
from hal.sim import SimBackend, SimParams

MAX_CATCH_UP = 50  # plant periods one SYNC may advance in real time (a 50 ms stall)
_FORMATS = {
    (1, True): "<b",
    (1, False): "<B",
    (2, True): "<h",
    (2, False): "<H",
    (4, True): "<i",
    (4, False): "<I",
}


@dataclass
class Node:
    """One emulated node's NMT state, object dictionary, heartbeat schedule and its guard of
    the host (heartbeat consumer 0x1016, RPDO deadline 0x140x:05, error behaviour 0x1029)."""

    node_id: int
    role: str
    name: str
    state: int = co.PRE_OPERATIONAL
    heartbeat_s: float = 0.1
    next_heartbeat_s: float = 0.0
    silent: bool = False
    objects: dict[tuple[int, int], int] = field(default_factory=dict)
    consumer: tuple[int, float] | None = None
    """(producer node id, consumer time s) from 0x1016:1."""
    host_heard_s: float | None = None
    rpdo_deadline_s: float = 0.0
    rpdo_heard_s: float | None = None
    guard_trips: int = 0
    """Times the node took its error behaviour (heartbeat lost or RPDO late)."""


IDENTITY = {  # role → (device type 0x1000, product code 0x1018:2), CiA 401 / 408 / 406
    ("cia401", "input"): (0x0004_0191, 0x401_01),
    ("cia401", "output"): (0x000A_0191, 0x401_02),
    ("cia408_406", "output"): (0x0000_0198, 0x408_01),
    ("cia408_406", "input"): (0x0000_0196, 0x406_01),
}
VENDOR_ID = 0x0000_0000
"""CiA's "no vendor" id: these devices are emulated."""
REVISION = 0x0001_0000


class CanEmulator:
    """Every node of ``params`` on the simulated rig ``sim``; frames out through ``send``."""

    def __init__(
        self,
        params: CanParams,
        sim: SimBackend,
        send: Callable[[can.Message], None],
        flush: Callable[[], None] = lambda: None,
    ):
        self.params = params
        self.flush = flush
        """Called once the TPDOs of a SYNC are out, before the plant step (transport batching)."""
        self.sim = sim
        self.send = send
        self.period_s = sim.period_s
        self.nodes = {
            n.node_id: Node(n.node_id, n.role, n.name, heartbeat_s=params.heartbeat_period_s)
            for n in params.nodes
        }
        self._null_v = tuple(float(v) for v in sim.rig.valve_null_v)
        self._in_cobs = input_cobs(params)
        self._volts = np.zeros(6)
        self._pa = np.zeros(N_PRESSURES)
        """The plant's chambers (Pa), sampled at each SYNC by the pressure transducers."""
        self._tpdo_values: dict[int, list[tuple[np.ndarray, int, object]]] = {
            cob: [(self._volts, leg, ch) for leg, ch in enumerate(params.inputs)
                  if ch.cob_id == cob]
            + [(self._pa, n, ch) for n, ch in enumerate(params.pressures or ())
               if ch.cob_id == cob]
            for cob in self._in_cobs
        }  # fmt: skip
        self._short: dict[int, int] = {}
        self._rx: dict[int, bytes] = {ch.cob_id: b"" for ch in params.outputs}
        if params.safety_output is not None:
            self._rx.setdefault(params.safety_output.cob_id, b"")
        self.refuse: dict[tuple[int, int, int], int] = {}
        """(node, index, sub) → SDO abort code: writes the emulated device refuses."""
        self.syncs = 0
        self.valve_v = list(self._null_v)
        self._drops: dict[int, int] = {}
        self._delays: dict[int, int] = {}
        self._late: deque[tuple[int, can.Message]] = deque()
        self.off_bus = False
        self.stalled = False
        self.real_time = False
        """True: the plant follows the clock (the socketcand server), not the SYNC count."""
        self._plant_s: float | None = None
        self.sdo_log: list[tuple[int, int, int, int]] = []
        self.frames: dict[int, int] = {}
        """COB-ID → frames of it the nodes received."""
        self.nmt_counts: dict[int, int] = {}
        """NMT command specifier → how many times it came (fault reactions are NMT stops)."""

    # ---- the nodes -----------------------------------------------------------------------

    def boot(self, now_s: float) -> None:
        """Every node sends its boot-up message and enters pre-operational."""
        for node in self.nodes.values():
            node.state = co.PRE_OPERATIONAL
            node.next_heartbeat_s = now_s + node.heartbeat_s
            self._emit(node, HEARTBEAT_BASE + node.node_id, bytes((co.BOOTUP,)))

    def handle(self, msg: can.Message, now_s: float) -> None:
        """One frame from the bus."""
        if self.off_bus or msg.is_error_frame or msg.is_extended_id:
            return
        cob, data = msg.arbitration_id, bytes(msg.data)
        self.frames[cob] = self.frames.get(cob, 0) + 1
        if cob == 0 and len(data) >= 2:
            self._nmt(data[0], data[1], now_s)
        elif cob == self.params.sync_cob_id:
            self._sync(now_s)
        elif cob in self._rx:
            self._rx[cob] = data
            node = self.nodes.get(cob & 0x7F)
            if node is not None:
                node.rpdo_heard_s = now_s
        elif HEARTBEAT_BASE < cob <= HEARTBEAT_BASE + 0x7F:
            for node in self.nodes.values():
                if node.consumer is not None and node.consumer[0] == cob - HEARTBEAT_BASE:
                    node.host_heard_s = now_s
        elif SDO_RX_BASE < cob <= SDO_RX_BASE + 0x7F and cob - SDO_RX_BASE in self.nodes:
            self._sdo(self.nodes[cob - SDO_RX_BASE], data)
        self.heartbeats(now_s)

    def heartbeats(self, now_s: float) -> None:
        """Send the heartbeats that are due at ``now_s``."""
        for node in self.nodes.values():
            if node.role == "output":
                self._guard(node, now_s)
            if node.heartbeat_s > 0 and now_s >= node.next_heartbeat_s:
                node.next_heartbeat_s = now_s + node.heartbeat_s
                self._emit(node, HEARTBEAT_BASE + node.node_id, bytes((node.state,)))

    def _guard(self, node: Node, now_s: float) -> None:
        """An operational output node whose host heartbeat or RPDOs ran out: EMCY, then its
        error behaviour (0x1029:1; default stopped), valves to null at the next SYNC."""
        if node.state != co.OPERATIONAL:
            return
        code = 0
        host, rpdo = node.host_heard_s, node.rpdo_heard_s
        if node.rpdo_deadline_s > 0 and rpdo is not None and now_s - rpdo > node.rpdo_deadline_s:
            code = 0x8250
        if node.consumer is not None and host is not None and now_s - host > node.consumer[1]:
            code = 0x8130
        if not code:
            return
        behaviour = node.objects.get((0x1029, 1), 2)
        node.state = {0: co.PRE_OPERATIONAL, 1: node.state}.get(behaviour, co.STOPPED)
        node.guard_trips += 1
        node.host_heard_s = node.rpdo_heard_s = None
        self._emit(node, EMCY_BASE + node.node_id, struct.pack("<HB5x", code, 0x11))

    def _nmt(self, cs: int, target: int, now_s: float) -> None:
        self.nmt_counts[cs] = self.nmt_counts.get(cs, 0) + 1
        new = {
            co.NMT_START: co.OPERATIONAL,
            co.NMT_STOP: co.STOPPED,
            co.NMT_PRE_OPERATIONAL: co.PRE_OPERATIONAL,
        }.get(cs)
        for node in self.nodes.values():
            if target not in (0, node.node_id):
                continue
            if cs in (co.NMT_RESET_NODE, co.NMT_RESET_COMMUNICATION):
                node.state = co.PRE_OPERATIONAL
                self._emit(node, HEARTBEAT_BASE + node.node_id, bytes((co.BOOTUP,)))
            elif new is not None:
                if new == co.OPERATIONAL and node.state != co.OPERATIONAL:
                    node.host_heard_s = node.rpdo_heard_s = None  # monitoring starts anew
                node.state = new

    def _sdo(self, node: Node, data: bytes) -> None:
        if node.state == co.STOPPED:
            return
        if data[:1] == b"\x40" and len(data) >= 4:
            self._upload(node, *struct.unpack_from("<HB", data, 1))
            return
        req = co.sdo_request_fields(data)
        if req is None:
            index, sub = struct.unpack_from("<HB", data.ljust(4, b"\0"), 1)
            self._emit(node, SDO_TX_BASE + node.node_id, co.sdo_abort(index, sub, 0x05040001))
            return
        index, sub, _size, value = req
        code = self.refuse.get((node.node_id, index, sub))
        if code is not None:
            self._emit(node, SDO_TX_BASE + node.node_id, co.sdo_abort(index, sub, code))
            return
        node.objects[(index, sub)] = value
        self.sdo_log.append((node.node_id, index, sub, value))
        if (index, sub) == (0x1017, 0):
            node.heartbeat_s = value / 1000.0
        elif (index, sub) == (0x1016, 1):
            node.consumer = (value >> 16 & 0x7F, (value & 0xFFFF) / 1000.0) if value else None
        elif 0x1400 <= index <= 0x1403 and sub == 5:
            node.rpdo_deadline_s = value / 1000.0
        self._emit(node, SDO_TX_BASE + node.node_id, co.sdo_response(index, sub))

    def identity(self, node: Node) -> dict[tuple[int, int], int]:
        """The node's device type and identity object (what SDO uploads of them read)."""
        device, product = IDENTITY.get((self.params.preset, node.role), (0, 0))
        return {
            (0x1000, 0): device,
            (0x1018, 0): 4,
            (0x1018, 1): VENDOR_ID,
            (0x1018, 2): product,
            (0x1018, 3): REVISION,
            (0x1018, 4): 0x1000 + node.node_id,
        }

    def _upload(self, node: Node, index: int, sub: int) -> None:
        """An expedited SDO upload of the identity or of an object written before."""
        value = self.identity(node).get((index, sub), node.objects.get((index, sub)))
        if value is None:
            answer = co.sdo_abort(index, sub, 0x06020000)
        else:
            answer = struct.pack("<BHBI", 0x43, index, sub, value & 0xFFFF_FFFF)
        self._emit(node, SDO_TX_BASE + node.node_id, answer)

    def _sync(self, now_s: float) -> None:
        """Inputs sample and send their TPDOs; outputs actuate; the plant steps.

        Lockstep (``real_time`` false): one period per SYNC. Real time: the plant's time
        follows the clock (whole periods, at most ``MAX_CATCH_UP`` at once), so the rig keeps
        moving with the valves held while the loop stalls, as a real one does, and a backlog
        of SYNCs costs no extra plant steps. It is rounded to the nearest period, not floored:
        SYNCs a period apart then step once each for any jitter under half a period (floored,
        a SYNC a microsecond early stepped 0 periods and the next 2, and the loop saw its legs
        stop and jump at random).
        """
        self.syncs += 1
        while self._late and self._late[0][0] <= self.syncs:
            self.send(self._late.popleft()[1])
        self.sim.read(self._volts)
        if self.params.pressures is not None:
            self.sim.read_pressures(self._pa)
        p = self.params
        for cob in self._in_cobs:
            node = self.nodes.get(cob & 0x7F)
            if node is None or node.state != co.OPERATIONAL or node.silent:
                continue
            data = bytearray(max(ch.end for _, _, ch in self._tpdo_values[cob]))
            for values, n, ch in self._tpdo_values[cob]:
                lo, hi = ch.raw_range()
                scale, zero = ch.scaling
                raw = round((values[n] - zero) / scale)
                struct.pack_into(
                    _FORMATS[(ch.size, ch.signed)], data, ch.offset, min(hi, max(lo, raw))
                )
            short = self._short.get(cob, 0)
            if short > 0:
                self._short[cob] = short - 1
                data = data[: len(data) - 1]
            self._tpdo(cob, bytes(data))
        self.flush()
        for leg, ch in enumerate(p.outputs):
            node = self.nodes.get(ch.cob_id & 0x7F)
            data = self._rx.get(ch.cob_id, b"")
            stopped = node is not None and node.state != co.OPERATIONAL
            if stopped and ch.index == CIA408_SETPOINT:  # FAULT_HOLD: its hold setpoint
                raw, bits = node.objects.get((CIA408_HOLD_SETPOINT, ch.subindex), 0), 8 * ch.size
                if ch.signed and raw >> (bits - 1) & 1:
                    raw -= 1 << bits
                self.valve_v[leg] = raw * ch.scale_v + ch.offset_v
                continue
            if stopped or len(data) < ch.end:
                self.valve_v[leg] = self._null_v[leg]
                continue
            raw = struct.unpack_from(_FORMATS[(ch.size, ch.signed)], data, ch.offset)[0]
            self.valve_v[leg] = raw * ch.scale_v + ch.offset_v
        steps = 1
        if self.real_time:
            if self._plant_s is None:
                self._plant_s = now_s - self.period_s
            steps = round((now_s - self._plant_s) / self.period_s)
            if steps > MAX_CATCH_UP:
                steps, self._plant_s = MAX_CATCH_UP, now_s - MAX_CATCH_UP * self.period_s
            self._plant_s += steps * self.period_s
        valves = np.asarray(self.valve_v)
        for _ in range(steps):
            self.sim.write(valves)

    def _tpdo(self, cob: int, data: bytes) -> None:
        msg = can.Message(arbitration_id=cob, is_extended_id=False, data=data)
        if self._drops.get(cob, 0) > 0:
            self._drops[cob] -= 1
            return
        if self._delays.get(cob, 0) > 0:
            self._late.append((self.syncs + self._delays.pop(cob), msg))
            return
        self.send(msg)

    def _emit(self, node: Node, cob: int, data: bytes) -> None:
        if not node.silent and not self.off_bus:
            self.send(can.Message(arbitration_id=cob, is_extended_id=False, data=data))

    # ---- the view from outside -----------------------------------------------------------

    @property
    def safety_output(self) -> bool | None:
        """The hydraulic enable bit as the output module last received it (None: no such)."""
        s = self.params.safety_output
        if s is None:
            return None
        node = self.nodes.get(s.cob_id & 0x7F)
        guarded = node is not None and (0x6206, s.subindex) in node.objects
        if guarded and node.state != co.OPERATIONAL:
            return False  # its error value (0x6207: low) once it left Operational
        data = self._rx.get(s.cob_id, b"")
        return bool(len(data) > s.offset and data[s.offset] & (1 << s.bit))

    def state(self, node_id: int) -> int:
        return self.nodes[node_id].state

    # ---- fault injection -----------------------------------------------------------------

    def drop(self, cob_id: int, count: int = 1) -> None:
        """Lose the next ``count`` TPDOs of ``cob_id``."""
        self._drops[cob_id] = self._drops.get(cob_id, 0) + count

    def shorten(self, cob_id: int, count: int = 1) -> None:
        """Send the next ``count`` TPDOs of ``cob_id`` one byte short of the map (a device
        whose mapping differs, a corrupted configuration)."""
        self._short[cob_id] = self._short.get(cob_id, 0) + count

    def delay(self, cob_id: int, syncs: int) -> None:
        """Hold the next TPDO of ``cob_id`` for ``syncs`` SYNCs (sent before that SYNC's own)."""
        self._delays[cob_id] = syncs

    def silence(self, node_id: int, silent: bool = True) -> None:
        """The node stops (or resumes) sending anything: TPDOs, heartbeats, SDO answers."""
        self.nodes[node_id].silent = silent

    def emcy(self, node_id: int, code: int, register: int = 0x01) -> None:
        """The node sends EMCY ``code`` (0 = error reset) with its error register."""
        data = struct.pack("<HB5x", code, register)
        self._emit(self.nodes[node_id], EMCY_BASE + node_id, data)

    def bus_off(self) -> None:
        """The backend's controller goes bus-off: SocketCAN's error frame, then silence."""
        self.send(_error_frame(co.CAN_ERR_BUSOFF | co.CAN_ERR_CRTL))
        self.off_bus = True

    def restart(self) -> None:
        """The controller restarted (``restart-ms``): error frame, traffic resumes."""
        self.off_bus = False
        self.send(_error_frame(co.CAN_ERR_RESTARTED))

    def error_passive(self) -> None:
        """The controller reports error-passive (error counters over 127)."""
        self.send(_error_frame(co.CAN_ERR_CRTL, co.CAN_ERR_CRTL_TX_PASSIVE))

    def stall(self, stalled: bool = True) -> None:
        """Stop (or resume) reading frames, as a peer whose queue runs full."""
        self.stalled = stalled


DEFAULT_CONFIG = "config/can-emulated.yaml"


def _error_frame(can_id: int, ctrl: int = 0) -> can.Message:
    return can.Message(
        arbitration_id=can_id,
        is_error_frame=True,
        is_extended_id=True,
        data=bytes((0, ctrl, 0, 0, 0, 0, 0, 0)),
    )


# ---- transports ------------------------------------------------------------------------


class VirtualPeer:
    """The emulator on python-can's ``virtual`` bus ``channel`` (one process, lockstep).

    Lockstep time is SYNC-paced: heartbeats fall due by SYNC count × period.
    ``rx_queue_size`` bounds the emulator's receive queue so :meth:`CanEmulator.stall`
    makes the backend's sends fail the way python-can reports it.
    """

    def __init__(self, params: CanParams, sim: SimBackend, rx_queue_size: int = 256) -> None:
        self.bus = can.Bus(interface="virtual", channel=params.channel, rx_queue_size=rx_queue_size)
        self.emulator = CanEmulator(params, sim, self._send)
        self.emulator.boot(0.0)

    def _send(self, msg: can.Message) -> None:
        self.bus.send(msg, timeout=0.0)

    @property
    def now_s(self) -> float:
        return self.emulator.syncs * self.emulator.period_s

    def pump(self) -> int:
        """Handle every frame queued now; returns how many (lockstep step)."""
        count = 0
        while not self.emulator.stalled:
            msg = self.bus.recv(0.0)
            if msg is None:
                break
            self.emulator.handle(msg, self.now_s)
            count += 1
        return count

    @contextlib.contextmanager
    def serving(self) -> Iterator[None]:
        """Answer from a thread meanwhile (around the backend's blocking ``open()``)."""
        stop = threading.Event()

        def serve() -> None:
            while not stop.is_set():
                msg = self.bus.recv(0.002)
                if msg is not None:
                    self.emulator.handle(msg, self.now_s)

        thread = threading.Thread(target=serve, daemon=True)
        thread.start()
        try:
            yield
        finally:
            stop.set()
            thread.join()

    def close(self) -> None:
        self.bus.shutdown()


class SocketcandServer:
    """The socketcand protocol in rawmode on ``host:port``, serving one bus, the emulator on it.

    Every client frame goes to the emulator and to the other clients; the emulator's frames
    go to every client. Real time: heartbeats by the monotonic clock, the plant by SYNC.
    """

    HELLO, OK = b"< hi >", b"< ok >"

    def __init__(self, params: CanParams, sim: SimBackend, host: str, port: int) -> None:
        self.channel = params.channel
        self.listener = socket.create_server((host, port), reuse_port=False)
        self.listener.setblocking(False)
        self.port = self.listener.getsockname()[1]
        self.selector = selectors.DefaultSelector()
        self.selector.register(self.listener, selectors.EVENT_READ)
        self.clients: dict[socket.socket, dict] = {}
        self.t0 = time.monotonic()
        self.emulator = CanEmulator(params, sim, self._broadcast, self._flush_all)
        self.emulator.real_time = True
        self.frames_in = 0

    def _now(self) -> float:
        return time.monotonic() - self.t0

    def _broadcast(self, msg: can.Message, skip: socket.socket | None = None) -> None:
        if msg.is_error_frame:
            line = f"< error {msg.arbitration_id:08X} {time.time():.6f} 00 >"
        else:
            line = f"< frame {msg.arbitration_id:03X} {time.time():.6f} {msg.data.hex().upper()} >"
        wire = line.encode("ascii")
        for sock, client in self.clients.items():
            if sock is skip or not client["raw"]:
                continue
            client["pending" if client["pending"] is not None else "out"].append(wire)

    def _flush_all(self) -> None:
        """Send every client its queued frames in one write (fewer wake-ups on both sides)."""
        for sock, client in list(self.clients.items()):
            if client["out"]:
                wire, client["out"] = b"".join(client["out"]), []
                try:
                    sock.sendall(wire)
                except OSError as exc:
                    self._drop(sock, _why(exc))

    def _flush(self, sock: socket.socket, client: dict) -> None:
        """Frames held since rawmode, once the client has read its "< ok >" alone."""
        pending, client["pending"] = client["pending"], None
        if pending:
            try:
                sock.sendall(b"".join(pending))
            except OSError as exc:
                self._drop(sock, _why(exc))

    def _accept(self) -> None:
        sock, _ = self.listener.accept()
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.sendall(self.HELLO)
        sock.settimeout(0.2)  # reads follow select; a write may wait for a slow client
        self.clients[sock] = {
            "buf": b"",
            "raw": False,
            "pending": None,
            "out": [],
            "quiet_until": 0.0,
        }
        self.selector.register(sock, selectors.EVENT_READ)

    def _drop(self, sock: socket.socket, why: str = "") -> None:
        if why:
            print(f"emulate can: client dropped: {why}", file=sys.stderr, flush=True)
        if sock in self.clients:
            self.selector.unregister(sock)
            del self.clients[sock]
            sock.close()

    def _read(self, sock: socket.socket) -> None:
        if sock not in self.clients:
            return
        try:
            chunk = sock.recv(65536)
        except OSError:
            chunk = b""
        if not chunk:
            self._drop(sock)
            return
        client = self.clients[sock]
        buf, at = client["buf"] + chunk, 0
        while (end := buf.find(b">", at)) >= 0:
            start = buf.find(b"<", at, end)
            if start >= 0:
                self._command(sock, client, buf[start + 1 : end].split())
            at = end + 1
        client["buf"] = buf[at:]  # one copy a read: a backlog costs linear, not quadratic
        self._flush_all()

    def _command(self, sock: socket.socket, client: dict, words: list[bytes]) -> None:
        if not words:
            return
        verb = words[0]
        if verb in (b"open", b"rawmode"):
            sock.sendall(self.OK)
            if verb == b"rawmode":
                # python-can reads "< ok >" alone: frames wait until the client sends one
                client["raw"], client["pending"] = True, []
                client["quiet_until"] = time.monotonic() + 0.05
        elif verb == b"send" and len(words) >= 3:
            if client["pending"] is not None:
                self._flush(sock, client)
            cob, length = int(words[1], 16), int(words[2], 16)
            data = bytes(int(b, 16) for b in words[3 : 3 + length])
            msg = can.Message(arbitration_id=cob, is_extended_id=len(words[1]) > 3, data=data)
            self.frames_in += 1
            self._broadcast(msg, skip=sock)
            self.emulator.handle(msg, self._now())

    def serve(
        self,
        stop: threading.Event,
        seconds: float | None = None,
        poll: bool = False,
        faults: can_faults.Schedule | None = None,
    ) -> None:
        """Serve until ``stop`` is set (or ``seconds`` pass); ``poll``: never sleep (spin);
        ``faults``: injected when due, timed from the first SYNC, each said on stderr."""
        self.emulator.boot(self._now())
        end = None if seconds is None else time.monotonic() + seconds
        wait = 0.0 if poll else 0.005
        first_sync_s = None
        while not stop.is_set() and (end is None or time.monotonic() < end):
            for key, _ in self.selector.select(timeout=wait):
                if key.fileobj is self.listener:
                    self._accept()
                else:
                    self._read(key.fileobj)  # type: ignore[arg-type]
            if faults is not None and faults.pending and self.emulator.syncs:
                first_sync_s = self._now() if first_sync_s is None else first_sync_s
                for injection in faults.due(self.emulator, self._now() - first_sync_s):
                    print(f"emulate can: injected {injection.text()}", file=sys.stderr, flush=True)
            self.emulator.heartbeats(self._now())
            self._flush_all()
            now = time.monotonic()
            for sock, client in list(self.clients.items()):
                if client["pending"] is not None and now >= client["quiet_until"]:
                    self._flush(sock, client)

    def close(self) -> None:
        for sock in list(self.clients):
            self._drop(sock)
        self.selector.close()
        self.listener.close()


def _why(exc: OSError) -> str:
    """What to say when a send to a client failed: nothing for a client that left (the
    daemon's clean exit closes its socket between two of our writes)."""
    return "" if isinstance(exc, BrokenPipeError | ConnectionResetError) else str(exc)


# ---- building it from a rig file and the CLI ----------------------------------------------


def plant_for(config: RigConfig, sim_params: SimParams | None = None) -> SimBackend:
    """The simulated rig behind the emulated nodes, opened and passing commands; its
    chambers readable (``read_pressures``) whether or not the rig file's loop reads them."""
    rig: RigIO = replace(rig_io(config), pressure_transducers=True)
    sim = SimBackend(sim_params or SimParams(), rig)
    sim.open()
    sim.enable()
    return sim


def run(config_path: str, argv: list[str]) -> int:
    """``stewartd emulate can [--config FILE] [--seconds S]``: the nodes on socketcand."""
    parser = argparse.ArgumentParser(
        prog="stewartd emulate can", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--seconds", type=float, default=None, help="stop after S s")
    parser.add_argument("--port", type=int, default=None, help="override hal.can.port")
    parser.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        metavar="P",
        help="SCHED_FIFO priority P for the emulator (0: none)",
    )
    parser.add_argument("--cpu", type=int, default=None, help="pin the emulator to this CPU")
    parser.add_argument(
        "--poll",
        action="store_true",
        help="spin instead of sleeping between frames (no wake-up per SYNC)",
    )
    parser.add_argument(
        "--inject",
        action="append",
        default=[],
        metavar="SPEC",
        help=f"a fault, repeatable: {can_faults.USAGE}; SECONDS after the first SYNC",
    )
    args = parser.parse_args(argv)
    args.config = config_path
    try:
        config = load(args.config)
    except ConfigError as exc:
        print("\n".join(exc.lines), file=sys.stderr)
        return 2
    params = config.hal.params
    if config.hal.backend != "can" or params.interface != "socketcand":
        print(
            f"{args.config}: hal.backend must be can with interface: socketcand "
            f"(got {config.hal.backend!r})",
            file=sys.stderr,
        )
        return 2
    host = params.host or "127.0.0.1"
    if host not in ("127.0.0.1", "localhost", "::1"):
        print(
            f"{args.config}: hal.can.host: the emulator serves loopback only, got {host!r}",
            file=sys.stderr,
        )
        return 2
    try:
        faults = can_faults.Schedule([can_faults.parse(spec, params) for spec in args.inject])
    except ValueError as exc:
        print(f"emulate can: {args.config}: {exc}", file=sys.stderr)
        return 2
    port = params.port if args.port is None else args.port
    for warning in _realtime(args.rt_priority, args.cpu):
        print(f"emulate can: {warning}", file=sys.stderr)
    try:
        server = SocketcandServer(params, plant_for(config), host, port)
    except OSError as exc:
        print(f"emulate can: cannot listen on {host}:{port}: {exc}", file=sys.stderr)
        return 1
    load_text = _load_text(config)
    print(
        f"emulate can: socketcand on {host}:{server.port}, channel {params.channel}, "
        f"{len(params.nodes)} nodes ({params.preset}); {load_text}",
        flush=True,
    )
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        server.serve(stop, args.seconds, poll=args.poll, faults=faults)
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
    nmt = server.emulator.nmt_counts
    print(
        f"emulate can: {server.emulator.syncs} SYNCs served; NMT start {nmt.get(co.NMT_START, 0)}, "
        f"stop {nmt.get(co.NMT_STOP, 0)} (node commands, fault reactions included)",
        flush=True,
    )
    return 0


def _realtime(priority: int, cpu: int | None) -> list[str]:
    """Pin and raise the emulator (so its answers do not wait behind other work)."""
    warnings = []
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
        except OSError as exc:
            warnings.append(f"cannot pin to CPU {cpu}: {exc}")
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except OSError as exc:
            warnings.append(f"cannot set SCHED_FIFO {priority}: {exc}")
    return warnings


def _load_text(config: RigConfig) -> str:
    return CanBackend(config.hal.params, rig_io(config)).bus_load().text()


__all__ = ["CanEmulator", "SocketcandServer", "VirtualPeer", "plant_for", "run"]
