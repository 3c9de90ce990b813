"""The CAN backend's cyclic exchange: the PDO map's frames, built once, and a tick's traffic.

:class:`Cycle` holds every frame of the synchronous cycle (RPDOs, SYNC) as a
:class:`can.Message` built at construction, and the tables that decode the TPDOs: one
``struct`` per TPDO that unpacks all its channels in one call, and a route table indexed by
COB-ID. :meth:`Cycle.send` packs six volts into the RPDOs in place and sends them, then
SYNC; :meth:`Cycle.receive` takes the frames that arrived with non-blocking receives,
decodes TPDOs into volts (and chamber pressures) and hands heartbeats, EMCY and error
frames to the node supervision (:class:`hal.can.watch.Watch`). Both are real-time safe:
nothing is built, nothing logged (python-can allocates each received :class:`can.Message`;
it is dropped at once).

Scaling: inputs ``volts = raw · scale_v + offset_v``, pressures
``pa = raw · scale_pa + offset_pa``; outputs
``raw = round((volts − offset_v) / scale_v)`` clamped to the integer's range, NaN → null.
"""

from __future__ import annotations

import contextlib
import struct
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import can

from hal.can.events import K_SHORT, EventRing
from hal.can.params import (
    EMCY_BASE,
    HEARTBEAT_BASE,
    N_PRESSURES,
    CanParams,
    PdoChannel,
    PressureChannel,
    tpdo_channels,
)
from hal.can.protocol import OPERATIONAL

if TYPE_CHECKING:
    from hal.can.setup import Cork
    from hal.can.watch import Watch

N_LEGS = 6
R_TPDO, R_HEARTBEAT, R_EMCY = 1, 2, 3  # frame routes (high byte of route), low byte = slot
_CODES = {(1, True): "b", (1, False): "B", (2, True): "h", (2, False): "H", (4, True): "i",
          (4, False): "I"}  # fmt: skip


def input_cobs(p: CanParams) -> list[int]:
    """The TPDO COB-IDs the sensors and pressures come in, sorted (their index is the PDO's
    slot)."""
    return sorted({ch.cob_id for ch in tpdo_channels(p)})


def output_cobs(p: CanParams) -> list[int]:
    """The RPDO COB-IDs sent each tick (valves and the safety output), sorted."""
    cobs = {ch.cob_id for ch in p.outputs}
    if p.safety_output is not None:
        cobs.add(p.safety_output.cob_id)
    return sorted(cobs)


def pdo_length(p: CanParams, cob: int, *, inputs: bool) -> int:
    """Data bytes of PDO ``cob``: up to the end of its last mapped value."""
    ends = [ch.end for ch in (tpdo_channels(p) if inputs else p.outputs) if ch.cob_id == cob]
    s = p.safety_output
    if not inputs and s is not None and s.cob_id == cob:
        ends.append(s.offset + 1)
    return max(ends)


def mapping(p: CanParams, cob: int, *, inputs: bool) -> list[int] | None:
    """PDO mapping entries (index << 16 | sub << 8 | bits), gaps as dummy bytes; None when
    a value has no ``index`` (the device is mapped already)."""
    items = [
        (ch.offset, ch.size, ch.index, ch.subindex)
        for ch in (tpdo_channels(p) if inputs else p.outputs)
        if ch.cob_id == cob
    ]
    s = p.safety_output
    if not inputs and s is not None and s.cob_id == cob:
        items.append((s.offset, 1, s.index, s.subindex))
    if any(index is None for _, _, index, _ in items):
        return None
    entries, at = [], 0
    for offset, size, index, sub in sorted(items):
        entries += [0x0005_0008] * (offset - at)  # UNSIGNED8 dummy
        entries.append(index << 16 | sub << 8 | 8 * size)
        at = offset + size
    return entries


def _unpacker(
    channels: list[tuple[list[float], int, PdoChannel | PressureChannel]],
) -> tuple[Any, tuple]:
    """One ``unpack_from`` for every value of a TPDO, and (k, into, n, scale, offset) each:
    value k of the unpacked tuple goes to ``into[n]`` (the volts or the pressures)."""
    fmt, at, order = "<", 0, []
    for into, n, ch in sorted(channels, key=lambda item: item[2].offset):
        fmt += "x" * (ch.offset - at) + _CODES[(ch.size, ch.signed)]
        at = ch.end
        order.append((len(order), into, n, *ch.scaling))
    return struct.Struct(fmt).unpack_from, tuple(order)


class Cycle:
    """The frames of the synchronous cycle and one tick's traffic (see the module doc)."""

    def __init__(
        self,
        params: CanParams,
        null_v: Sequence[float],
        events: EventRing,
        heartbeat_ticks: int = 10,
    ) -> None:
        p = params
        self.events = events
        self.in_cobs, self.out_cobs = input_cobs(p), output_cobs(p)
        self.null_v = tuple(float(v) for v in null_v)
        self.volts = [0.0] * N_LEGS
        """The latest sensor volts per leg (a lost TPDO holds its last values)."""
        self.pressures = [0.0] * N_PRESSURES
        """The latest chamber pressures (Pa; cap sides, then rod sides), as ``volts``."""
        self.fresh = [False] * len(self.in_cobs)
        """Per TPDO slot: one arrived since the supervision last looked."""
        self.syncs = 0
        self.route = [0] * 2048
        self._dlc_in = [pdo_length(p, cob, inputs=True) for cob in self.in_cobs]
        self._decode = []
        for slot, cob in enumerate(self.in_cobs):
            self.route[cob] = R_TPDO << 8 | slot
            chans = [(self.volts, leg, ch) for leg, ch in enumerate(p.inputs) if ch.cob_id == cob]
            chans += [(self.pressures, n, ch) for n, ch in enumerate(p.pressures or ())
                      if ch.cob_id == cob]  # fmt: skip
            self._decode.append(_unpacker(chans))
        for slot, node in enumerate(p.nodes):
            self.route[HEARTBEAT_BASE + node.node_id] = R_HEARTBEAT << 8 | slot
            self.route[EMCY_BASE + node.node_id] = R_EMCY << 8 | slot
        self.out_msgs = tuple(
            can.Message(
                arbitration_id=cob,
                is_extended_id=False,
                data=bytearray(pdo_length(p, cob, inputs=False)),
            )
            for cob in self.out_cobs
        )
        encode = []
        for leg, ch in enumerate(p.outputs):
            msg = self.out_msgs[self.out_cobs.index(ch.cob_id)]
            lo, hi = ch.raw_range()
            pack = struct.Struct("<" + _CODES[(ch.size, ch.signed)]).pack_into
            encode.append((leg, pack, msg.data, ch.offset, 1.0 / ch.scale_v, ch.offset_v, lo, hi))
        self._encode = tuple(encode)
        s = p.safety_output
        self._safety: tuple[bytearray, int, int] | None = None
        if s is not None:
            msg = self.out_msgs[self.out_cobs.index(s.cob_id)]
            self._safety = (msg.data, s.offset, 1 << s.bit)
        self.sync = can.Message(arbitration_id=p.sync_cob_id, is_extended_id=False, data=b"")
        self.heartbeat = can.Message(
            arbitration_id=HEARTBEAT_BASE + p.host_node_id,
            is_extended_id=False,
            data=bytes((OPERATIONAL,)),
        )
        """The backend's own heartbeat (CiA 301 producer, state operational), after SYNC
        every ``heartbeat_ticks`` sends: the output nodes consume it (0x1016), so a loop
        that stops ticking stops it."""
        self._beat_every = heartbeat_ticks
        self._beat_in = 1
        self.failed_cob = 0
        """The COB-ID of the frame whose send raised last."""
        self.cork: Cork | None = None
        """Set by the backend where the interface can send a tick's frames at once."""

    # ---- real time -----------------------------------------------------------------------

    def beat_next(self) -> None:
        """Send the heartbeat with the next SYNC (a node just started counts from it)."""
        self._beat_in = 1

    def send(self, bus: can.BusABC, valve_v: Any, safety_on: bool) -> None:
        """Pack ``valve_v`` (six volts, NaN → null) and the safety bit, send RPDOs then SYNC,
        and the backend's heartbeat when due (through ``cork`` where set: one write to the
        interface).

        A send that raises leaves ``failed_cob`` naming the frame (SYNC when the corked
        frames could not leave) and raises on.
        """
        null = self.null_v
        for leg, pack, data, offset, per_v, offset_v, lo, hi in self._encode:
            volts = valve_v[leg]
            if volts != volts:
                volts = null[leg]
            raw = round((volts - offset_v) * per_v)
            pack(data, offset, hi if raw > hi else (lo if raw < lo else raw))
        safety = self._safety
        if safety is not None:
            data, offset, mask = safety
            data[offset] = (data[offset] | mask) if safety_on else (data[offset] & ~mask & 0xFF)
        send, cork = bus.send, self.cork
        msg = self.sync
        try:
            if cork is not None:
                cork.hold()
            for msg in self.out_msgs:
                send(msg, timeout=0.0)
            msg = self.sync
            send(msg, timeout=0.0)
            self._beat_in -= 1
            if self._beat_in <= 0:
                self._beat_in = self._beat_every
                msg = self.heartbeat
                send(msg, timeout=0.0)
                msg = self.sync  # a release that fails is the tick's SYNC that did not leave
            if cork is not None:
                cork.release()
        except BaseException:
            self.failed_cob = msg.arbitration_id
            if cork is not None:
                with contextlib.suppress(OSError):
                    cork.release()
            raise
        self.syncs += 1

    def receive(self, bus: can.BusABC, watch: Watch, limit: int) -> None:
        """Every frame queued (at most ``limit``), dispatched: TPDOs into ``volts`` and
        ``pressures``."""
        recv, route, fresh = bus.recv, self.route, self.fresh
        decode, dlc = self._decode, self._dlc_in
        for _ in range(limit):
            msg = recv(0.0)
            if msg is None:
                return
            if msg.is_error_frame:
                watch.error_frame(msg.arbitration_id, msg.data, self.syncs)
                continue
            if msg.is_extended_id or msg.is_remote_frame:
                continue
            code = route[msg.arbitration_id]
            if code == 0:
                continue
            slot, data = code & 0xFF, msg.data
            kind = code >> 8
            if kind == R_TPDO:
                if len(data) < dlc[slot]:
                    self.events.record(K_SHORT, self.in_cobs[slot], len(data), 0, self.syncs)
                    continue
                unpack, order = decode[slot]
                values = unpack(data)
                for k, into, n, scale, offset in order:
                    into[n] = values[k] * scale + offset
                fresh[slot] = True
            elif kind == R_HEARTBEAT:
                watch.heartbeat(slot, data)
            else:
                watch.emcy(slot, data, self.syncs)

    def dispatch_one(self, msg: can.Message, watch: Watch) -> None:
        """One frame received outside the tick (open's waits), as :meth:`receive` would."""
        bus = _OneFrame(msg)
        self.receive(bus, watch, 1)  # type: ignore[arg-type]


class _OneFrame:
    """A bus that yields one frame: lets open()'s waits dispatch through :meth:`receive`."""

    def __init__(self, msg: can.Message) -> None:
        self.msg: can.Message | None = msg

    def recv(self, timeout: float) -> can.Message | None:
        msg, self.msg = self.msg, None
        return msg


__all__ = ["Cycle", "input_cobs", "mapping", "output_cobs", "pdo_length"]
