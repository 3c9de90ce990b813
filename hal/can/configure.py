"""The CAN backend's configuration session at open, through the ``canopen`` library.

Off the 1 ms path: :class:`Session` is a ``canopen.Network`` on the backend's bus with a
``RemoteNode`` per node of the map, whose SDO client (expedited and segmented transfers),
NMT master, EMCY consumer and PDO maps (``PdoMap.save``: the remap in CiA 301's order, and
its workaround for devices whose mapping count is read-only) are canopen's. Each node's
object dictionary holds what ``PdoMap`` needs (:func:`pdo_dictionary`), from the rig file's
map; its EDS, where there is one, is ``stewartd can-map``'s to check against. It runs
**without** canopen's ``can.Notifier`` thread (the loop process must keep no thread beside
the loop): each SDO request waits by receiving from the bus itself (:meth:`Session.pump`),
and every frame it takes goes to the backend's own dispatch too (heartbeats, EMCY, TPDOs of
the first cycle), then to canopen's subscribers. The cyclic path (RPDOs, SYNC, TPDOs, the
host heartbeat, the NMT stop of a fault) stays hand-written in :mod:`.pdo` and
:mod:`.backend`.

Raises :class:`~hal.base.HalInitializationError` naming the node, the object and the
reason.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable

import can
import canopen
from canopen import objectdictionary as od
from canopen.emcy import EmcyError
from canopen.pdo import PdoMap
from canopen.pdo.base import PDO_NOT_VALID
from canopen.sdo import SdoAbortedError, SdoClient, SdoCommunicationError

from hal.base import HalInitializationError
from hal.can import protocol as co
from hal.can.events import node_name
from hal.can.params import CanParams, pdo_kind, tpdo_channels
from hal.can.setup import TRANSMISSION_SYNC, PdoSetting, predefined_cob

IDENTITY = ((0x1000, 0, "device type"), (0x1018, 1, "vendor id"), (0x1018, 2, "product code"),
            (0x1018, 3, "revision"), (0x1018, 4, "serial number"))  # fmt: skip
_IDENTITY_KEYS = {(0x1000, 0): "device_type", (0x1018, 1): "vendor_id",
                  (0x1018, 2): "product_code", (0x1018, 3): "revision",
                  (0x1018, 4): "serial_number"}  # fmt: skip
MANDATORY = {(0x1000, 0), (0x1018, 1)}
"""CiA 301: every node has the device type and the vendor id; the rest of 0x1018 is optional."""
SEND_TIMEOUT_S = 0.1
NUL = b"\0"
ABSENT = (0x06020000, 0x06090011)
"""Abort codes that say the object or sub-index does not exist."""


class _PolledSdoClient(SdoClient):
    """canopen's SDO client, waiting for each answer by receiving from the bus itself; it
    keeps its last download request, so a refusal inside ``PdoMap.save`` names the object."""

    last: tuple[int, int, bytes] = (0, 0, b"")

    def download(self, index: int, subindex: int, data: bytes, force_segment: bool = False):
        self.last = (index, subindex, bytes(data))
        return super().download(index, subindex, data, force_segment)

    def read_response(self) -> bytes:
        network: Session = self.network  # type: ignore[assignment]
        network.pump(lambda: not self.responses.empty(), self.RESPONSE_TIMEOUT)
        if self.responses.empty():
            raise SdoCommunicationError("No SDO response received")
        response = self.responses.get_nowait()
        if response[0] == 0x80:
            raise SdoAbortedError(struct.unpack_from("<L", response, 4)[0])
        return response


class _Node(canopen.RemoteNode):
    def add_sdo(self, rx_cobid: int, tx_cobid: int) -> SdoClient:
        client = _PolledSdoClient(rx_cobid, tx_cobid, self.object_dictionary)
        self.sdo_channels.append(client)
        if self.has_network():
            self.network.subscribe(client.tx_cobid, client.on_response)
        return client


class Session(canopen.Network):
    """The nodes of ``params`` on ``bus`` (a ``canopen.Network`` that is never connected,
    so no Notifier); frames not for canopen's SDO clients go to ``other`` as well."""

    def __init__(self, bus: can.BusABC, params: CanParams, other: Callable[[can.Message], None]):
        super().__init__(bus)
        self.params = params
        self.other = other
        self.remote: dict[int, _Node] = {}
        for n in params.nodes:
            node = _Node(n.node_id, pdo_dictionary(params, n.node_id))
            node.sdo.RESPONSE_TIMEOUT = params.sdo_timeout_s
            node.sdo.MAX_RETRIES = 1
            self.add_node(node)
            self.remote[n.node_id] = node

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        """canopen's send, bounded: a frame the interface cannot take within
        :data:`SEND_TIMEOUT_S` raises (canopen's own waits for ever)."""
        msg = can.Message(arbitration_id=can_id, is_extended_id=can_id > 0x7FF, data=data,
                          is_remote_frame=remote)  # fmt: skip
        self.bus.send(msg, timeout=SEND_TIMEOUT_S)

    def pump(self, done: Callable[[], bool], timeout_s: float) -> None:
        """Receive and dispatch frames until ``done()`` or ``timeout_s`` passed."""
        deadline = time.monotonic() + timeout_s
        while not done() and (left := deadline - time.monotonic()) > 0:
            msg = self.bus.recv(left)
            if msg is None:
                return
            self.other(msg)
            if not (msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame):
                self.notify(msg.arbitration_id, msg.data, msg.timestamp)

    # ---- NMT (canopen's NMT master) ------------------------------------------------------

    def send_nmt(self, node_id: int, cs: int) -> None:
        """Send NMT command ``cs`` to one node."""
        self.remote[node_id].nmt.send_command(cs)

    # ---- SDO (canopen's client) ----------------------------------------------------------

    def download(self, write: tuple[int, int, int, int, int], absent_ok: bool = False) -> bool:
        """One SDO download of ``(node, index, sub, size, value)``; False if ``absent_ok`` and
        the node has no such object (nothing to write)."""
        node_id, index, sub, size, value = write
        data = (value & ((1 << (8 * size)) - 1)).to_bytes(size, "little")
        return self._writing(node_id, lambda: self.remote[node_id].sdo.download(index, sub, data),
                             absent_ok)  # fmt: skip

    def _writing(self, node_id: int, write: Callable[[], object], absent_ok: bool = False) -> bool:
        """Run ``write`` (SDO downloads to ``node_id``); a refusal, no answer or a failed send
        is a :class:`HalInitializationError` naming the node and the object (the client's
        last request); False if ``absent_ok`` and the object does not exist."""
        try:
            write()
        except (SdoAbortedError, SdoCommunicationError, can.CanError) as exc:
            index, sub, data = self.remote[node_id].sdo.last
            value = int.from_bytes(data, "little")
            obj = f"{index:#06x}:{sub:02x} = {value:#x}"
            if isinstance(exc, SdoCommunicationError):
                raise self._no_answer(node_id, f"SDO write {obj}") from exc
            if isinstance(exc, can.CanError):
                raise HalInitializationError(
                    f"can backend: SDO write {obj} to {node_name(self.params, node_id)}: {exc}"
                ) from exc
            if absent_ok and exc.code in ABSENT:
                return False
            reason = co.SDO_ABORTS.get(exc.code) or SdoAbortedError.CODES.get(exc.code, "abort")
            raise HalInitializationError(
                f"can backend: {node_name(self.params, node_id)} refused SDO write {obj}: "
                f"{exc.code:#010x} {reason}"
            ) from exc
        return True

    # ---- PDOs (canopen's PdoMap) ---------------------------------------------------------

    def pdo_map(self, node_id: int, comm: int) -> PdoMap:
        """canopen's map of the PDO with communication parameter ``comm`` on ``node_id``."""
        node = self.remote[node_id]
        maps = node.tpdo.map if comm >= 0x1800 else node.rpdo.map
        return maps[(comm & 0x1FF) + 1]

    def save_pdo(self, pdo: PdoSetting) -> None:
        """Write one PDO of the map by ``PdoMap.save``: COB-ID invalid, transmission type,
        event timer, mapping, COB-ID valid. A device mapped already (no ``entries``) gets its
        communication parameters alone, in the same order."""
        m = self.pdo_map(pdo.node, pdo.comm)
        m.cob_id, m.enabled, m.rtr_allowed = pdo.cob_id, True, True
        m.trans_type, m.event_timer = TRANSMISSION_SYNC, pdo.event_timer_ms
        if pdo.entries is None:
            self._writing(pdo.node, lambda: _save_communication(m))
            return
        m.clear()
        for entry in pdo.entries:
            if m.add_variable(entry >> 16, entry >> 8 & 0xFF, entry & 0xFF) is None:
                raise HalInitializationError(  # pdo_dictionary holds every mapped object
                    f"can backend: no object {entry >> 16:#06x}:{entry >> 8 & 0xFF:02x} to map "
                    f"in {m.com_record.od.name} of {node_name(self.params, pdo.node)}"
                )
        self._writing(pdo.node, m.save)

    def disable_pdo(self, node_id: int, comm: int) -> bool:
        """COB-ID invalid (bit 31) of a PDO the map does not use; False if the node lacks it."""
        record = self.pdo_map(node_id, comm).com_record
        cob = predefined_cob(comm, node_id) | PDO_NOT_VALID
        return self._writing(node_id, lambda: setattr(record[1], "raw", cob), absent_ok=True)

    def upload(self, node_id: int, index: int, sub: int) -> bytes | None:
        """An SDO upload (expedited or segmented); None when the object does not exist."""
        try:
            return self.remote[node_id].sdo.upload(index, sub)
        except SdoAbortedError as exc:
            if exc.code in ABSENT:
                return None
            raise HalInitializationError(
                f"can backend: {node_name(self.params, node_id)} refused SDO read "
                f"{index:#06x}:{sub:02x}: {exc.code:#010x} "
                f"{SdoAbortedError.CODES.get(exc.code, 'abort')}"
            ) from exc
        except SdoCommunicationError as exc:
            raise self._no_answer(node_id, f"SDO read {index:#06x}:{sub:02x}") from exc

    def _no_answer(self, node_id: int, what: str) -> HalInitializationError:
        p = self.params
        return HalInitializationError(
            f"can backend: {node_name(p, node_id)} did not answer the {what} within "
            f"{p.sdo_timeout_s:g} s (is it powered, on {p.bitrate} bit/s, "
            "with that node id? configure_pdos: false if the device is configured already)"
        )

    # ---- identity (0x1000, 0x1018) -------------------------------------------------------

    def identity(self, node_id: int) -> dict[tuple[int, int], int]:
        """What the node reports of :data:`IDENTITY` (optional sub-indices it lacks left out)."""
        found: dict[tuple[int, int], int] = {}
        for index, sub, what in IDENTITY:
            data = self.upload(node_id, index, sub)
            if data is None:
                if (index, sub) in MANDATORY:
                    raise HalInitializationError(
                        f"can backend: {node_name(self.params, node_id)} has no {what} "
                        f"({index:#06x}:{sub:02x}), which every CANopen device has"
                    )
                continue
            found[(index, sub)] = int.from_bytes(bytes(data[:4]).ljust(4, b"\0"), "little")
        return found

    def check_identities(self) -> list[str]:
        """Each node's identity in words (for the log); refuses one the rig file does not
        expect, naming the key."""
        lines = []
        for slot, n in enumerate(self.params.nodes):
            got = self.identity(n.node_id)
            for key, want in n.expected_identity().items():
                have = got.get(key)
                if have != want:
                    what = _IDENTITY_KEYS[key]
                    seen = "nothing" if have is None else f"{have:#010x}"
                    raise HalInitializationError(
                        f"can backend: {node_name(self.params, n.node_id)} reports {what} "
                        f"{seen} ({key[0]:#06x}:{key[1]:02x}); the rig file expects "
                        f"{want:#010x} (hal.can.nodes[{slot}].{what}): wrong device or node id?"
                    )
            name = self.upload(n.node_id, 0x1008, 0)  # segmented where longer than 4 bytes
            text = identity_text(self.params, n.node_id, got)
            if name:
                text += f", device name {bytes(name).rstrip(NUL).decode('ascii', 'replace')!r}"
            lines.append(text)
        return lines

    # ---- EMCY (canopen's consumer) -------------------------------------------------------

    def active_emcy(self) -> list[str]:
        """EMCYs the nodes sent during the session and did not reset, in words."""
        out = []
        for node_id, node in self.remote.items():
            for err in node.emcy.active:
                out.append(f"{node_name(self.params, node_id)}: {emcy_words(err)}")
        return out

    def close(self) -> None:
        """Forget the nodes (the bus stays the backend's)."""
        for node_id in list(self.remote):
            del self[node_id]
        self.remote.clear()


def _save_communication(m: PdoMap) -> None:
    """``PdoMap.save``'s writes of the communication parameters, the mapping left alone."""
    m.com_record[1].raw = m.cob_id | PDO_NOT_VALID
    m.com_record[2].raw = m.trans_type
    if m.event_timer is not None:
        m.com_record[5].raw = m.event_timer
    m.com_record[1].raw = m.cob_id


_TYPES = {(1, False): od.UNSIGNED8, (1, True): od.INTEGER8, (2, False): od.UNSIGNED16,
          (2, True): od.INTEGER16, (4, False): od.UNSIGNED32, (4, True): od.INTEGER32}  # fmt: skip
DUMMY_UNSIGNED8 = 0x0005
MAPPING_ENTRIES = 8
_COMMUNICATION = ((0, "highest sub-index", od.UNSIGNED8), (1, "COB-ID", od.UNSIGNED32),
                  (2, "transmission type", od.UNSIGNED8), (3, "inhibit time", od.UNSIGNED16),
                  (5, "event timer", od.UNSIGNED16))  # fmt: skip


def _variable(name: str, index: int, sub: int, data_type: int) -> od.ODVariable:
    var = od.ODVariable(name, index, sub)
    var.data_type, var.access_type = data_type, "rw"
    return var


def pdo_dictionary(p: CanParams, node_id: int) -> canopen.ObjectDictionary:
    """What canopen's ``PdoMap`` needs of a node to write its PDOs: the communication and
    mapping records of PDOs 1–4 each way (CiA 301's types), the dummy UNSIGNED8 (0x0005)
    and every object the rig file's map puts in a PDO of this node (its size and sign)."""
    d = canopen.ObjectDictionary()
    for base in (0x1400, 0x1800):
        for k in range(4):
            comm = od.ODRecord(f"PDO {base + k:#06x}", base + k)
            for sub, what, data_type in _COMMUNICATION:
                comm.add_member(_variable(what, base + k, sub, data_type))
            d.add_object(comm)
            table = od.ODRecord(f"PDO mapping {base + 0x200 + k:#06x}", base + 0x200 + k)
            table.add_member(_variable("number of entries", base + 0x200 + k, 0, od.UNSIGNED8))
            for sub in range(1, MAPPING_ENTRIES + 1):
                table.add_member(_variable(f"entry {sub}", base + 0x200 + k, sub, od.UNSIGNED32))
            d.add_object(table)
    d.add_object(_variable("UNSIGNED8 (dummy)", DUMMY_UNSIGNED8, 0, od.UNSIGNED8))
    mapped = [(ch.cob_id, ch.index, ch.subindex, ch.size, ch.signed)
              for ch in tpdo_channels(p) + p.outputs]  # fmt: skip
    s = p.safety_output
    if s is not None:
        mapped.append((s.cob_id, s.index, s.subindex, 1, False))
    for cob, index, sub, size, signed in mapped:
        if index is None or pdo_kind(cob)[2] != node_id:
            continue
        var = _variable(f"mapped {index:#06x}:{sub:02x}", index, sub, _TYPES[(size, signed)])
        if sub == 0:
            if index not in d:
                d.add_object(var)
            continue
        if index not in d:
            d.add_object(od.ODRecord(f"mapped {index:#06x}", index))
        record = d[index]
        if isinstance(record, od.ODRecord) and sub not in record:
            record.add_member(var)
    return d


def identity_text(p: CanParams, node_id: int, found: dict[tuple[int, int], int]) -> str:
    """``node 1 (...): device type 0x00040191 (CiA 401), vendor id 0x...``."""
    parts = []
    for index, sub, what in IDENTITY:
        value = found.get((index, sub))
        if value is None:
            continue
        text = f"{what} {value:#010x}"
        if (index, sub) == (0x1000, 0):
            text += f" (CiA {value & 0xFFFF})"
        parts.append(text)
    return f"{node_name(p, node_id)}: " + ", ".join(parts)


def emcy_words(err: EmcyError) -> str:
    return co.emcy_text(err.code, err.register)


__all__ = ["IDENTITY", "Session", "emcy_words", "identity_text", "pdo_dictionary"]
