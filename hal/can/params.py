"""``hal.can``: the bus, the nodes and the PDO map of a CANopen rig, validated at load.

A preset (:mod:`hal.can.presets`) fills ``nodes``, ``inputs``, ``outputs``, ``safety_output``
and ``sdo_writes``; any of them given in the rig file replaces the preset's. The resolved map
is checked here, so a bad map is refused by ``stewartd check-config`` with the key that is
wrong: overlapping bytes, a COB-ID out of range or reserved by CANopen, a size that is not
1, 2 or 4 bytes, an output that cannot carry negative valve volts, a PDO of a node that is
not listed.

Scaling, per channel: ``volts = raw · scale_v + offset_v`` (inputs) and
``raw = round((volts − offset_v) / scale_v)`` clamped to the integer's range (outputs). For
a digital sensor (CiA 406) the "volts" are the equivalent of the ``sensors`` calibration's
0–10 V, so ``sensors.gain_m_per_v`` keeps its meaning.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from hal.can import presets
from hal.schema import N_CHANNELS, CrossFieldError, num

VALVE_RANGE_V = 10.0  # every output must carry ±10 V (the valves' signal range)

# CANopen COB-IDs (CiA 301 predefined connection set)
NMT_ID = 0x000
TIME_ID = 0x100
EMCY_BASE = 0x080
SDO_TX_BASE = 0x580  # server → client (responses)
SDO_RX_BASE = 0x600  # client → server (requests)
HEARTBEAT_BASE = 0x700
TPDO_BASES = (0x180, 0x280, 0x380, 0x480)
RPDO_BASES = (0x200, 0x300, 0x400, 0x500)


@dataclass(frozen=True)
class PdoChannel:
    """One value in a PDO: where its bytes are and how counts become volts."""

    cob_id: int = num(ge=0x001, le=0x7FF, doc="11-bit COB-ID of the PDO")
    offset: int = num(0, ge=0, le=7, doc="first byte in the PDO's data")
    size: int = num(2, ge=1, le=4, doc="bytes: 1, 2 or 4, little-endian")
    signed: bool = True
    scale_v: float = num(10.0 / 32767, gt=0.0, unit="V/count")
    offset_v: float = num(0.0, ge=-20.0, le=20.0, unit="V", doc="volts at raw 0")
    index: int | None = field(default=None, metadata={"ge": 0x2000, "le": 0xFFFF})
    """Object mapped (e.g. 0x6401), for the PDO mapping written by SDO; None: not mapped."""
    subindex: int = num(0, ge=0, le=255)

    @property
    def end(self) -> int:
        return self.offset + self.size

    @property
    def scaling(self) -> tuple[float, float]:
        """(per count, at raw 0) of the value decoded: volts."""
        return self.scale_v, self.offset_v

    def raw_range(self) -> tuple[int, int]:
        bits = 8 * self.size
        return (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if self.signed else (0, (1 << bits) - 1)


@dataclass(frozen=True)
class PressureChannel:
    """One chamber pressure in a TPDO (``pressures``): where its bytes are and how counts
    become pascals, ``pa = raw · scale_pa + offset_pa`` (gauge). A CiA 401 analog input of a
    0–10 V transducer (0x6401, 0…32767 over its range) or a CiA 404 transducer's process
    value (0x7130 INTEGER16 / 0x9130 INTEGER32, in the unit of its 0x6131/0x6132)."""

    cob_id: int = num(ge=0x001, le=0x7FF, doc="11-bit COB-ID of the TPDO")
    offset: int = num(0, ge=0, le=7, doc="first byte in the PDO's data")
    size: int = num(2, ge=1, le=4, doc="bytes: 1, 2 or 4, little-endian")
    signed: bool = True
    scale_pa: float = num(
        1.5e7 / 32767, gt=0.0, le=1e6, unit="Pa/count",
        doc="default: 0–150 bar over 0…32767 (a 0–10 V transducer on a CiA 401 input)",
    )  # fmt: skip
    offset_pa: float = num(0.0, ge=-1e7, le=1e7, unit="Pa", doc="pressure at raw 0 (gauge)")
    index: int | None = field(default=None, metadata={"ge": 0x2000, "le": 0xFFFF})
    """Object mapped (e.g. 0x6401, 0x7130), for the PDO mapping written by SDO; None: not
    mapped."""
    subindex: int = num(0, ge=0, le=255)

    end = PdoChannel.end
    raw_range = PdoChannel.raw_range

    @property
    def scaling(self) -> tuple[float, float]:
        """(per count, at raw 0) of the value decoded: pascals."""
        return self.scale_pa, self.offset_pa


N_PRESSURES = 2 * N_CHANNELS
"""Chamber pressures: the cap sides of legs 1–6, then the rod sides."""


@dataclass(frozen=True)
class CanNode:
    """A CANopen node: started, stopped and heartbeat-watched by the backend.

    ``device_type`` (0x1000) and ``vendor_id``, ``product_code``, ``revision``,
    ``serial_number`` (0x1018:1–4): what the node must report at open, where given (read by
    SDO upload at open and logged either way); ``eds``: the node's EDS file, for
    ``stewartd can-map`` (relative to the rig file)."""

    node_id: int = num(ge=1, le=127)
    role: Literal["input", "output"] = "input"
    name: str = "node"
    device_type: int | None = field(default=None, metadata={"ge": 0, "le": 0xFFFF_FFFF})
    vendor_id: int | None = field(default=None, metadata={"ge": 0, "le": 0xFFFF_FFFF})
    product_code: int | None = field(default=None, metadata={"ge": 0, "le": 0xFFFF_FFFF})
    revision: int | None = field(default=None, metadata={"ge": 0, "le": 0xFFFF_FFFF})
    serial_number: int | None = field(default=None, metadata={"ge": 0, "le": 0xFFFF_FFFF})
    eds: str | None = None

    def expected_identity(self) -> dict[tuple[int, int], int]:
        """(index, subindex) → the value the rig file expects, for those it gives."""
        keys = ((0x1000, 0, self.device_type), (0x1018, 1, self.vendor_id),
                (0x1018, 2, self.product_code), (0x1018, 3, self.revision),
                (0x1018, 4, self.serial_number))  # fmt: skip
        return {(i, s): v for i, s, v in keys if v is not None}


@dataclass(frozen=True)
class SafetyOutput:
    """The hydraulic enable: one bit of a digital output byte carried in an RPDO."""

    cob_id: int = num(ge=0x001, le=0x7FF)
    offset: int = num(0, ge=0, le=7, doc="byte in the PDO")
    bit: int = num(0, ge=0, le=7)
    index: int | None = field(default=None, metadata={"ge": 0x2000, "le": 0xFFFF})
    subindex: int = num(1, ge=0, le=255)


@dataclass(frozen=True)
class SdoWrite:
    """One expedited SDO download at open: ``node``'s object ``index:subindex`` = ``value``."""

    node_id: int = num(ge=1, le=127)
    index: int = num(ge=0x1000, le=0xFFFF)
    value: int = num(ge=-(1 << 31), le=(1 << 32) - 1)
    subindex: int = num(0, ge=0, le=255)
    size: int = num(4, ge=1, le=4, doc="bytes: 1, 2 or 4")


@dataclass(frozen=True)
class CanParams:
    """CANopen I/O through python-can: RPDOs then SYNC at the end of each tick, TPDOs read
    at the start of the next (one tick of I/O latency). See docs/can.md.
    """

    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = num(1_000_000, ge=10_000, le=1_000_000, unit="bit/s")
    host: str | None = None
    """socketcand only: the server's address (``interface: socketcand``)."""
    port: int | None = field(default=None, metadata={"ge": 1, "le": 65535})
    tcp_tune: bool = True
    """socketcand only: low-latency TCP: TCP_NODELAY (no Nagle delay), and a tick's RPDOs and
    SYNC sent as one segment (TCP_CORK), one wake-up of the server a tick. False: python-can's
    default socket (Nagle's algorithm on, nothing batched)."""
    send_buffer_bytes: int = num(
        262144, ge=65536, le=4_194_304, unit="B",
        doc="socketcand only: the client socket's send buffer (SO_SNDBUF; Linux doubles it and "
        "counts each small segment in flight at ~1-2 kB): how much may queue, stale, for a "
        "server that stopped reading before a send fails, at once (the socket does not block; "
        "a stalled but live server is caught by stale_ticks first)",
    )  # fmt: skip
    preset: Literal["cia401", "cia408_406", "none"] = "cia401"
    sync_cob_id: int = num(0x080, ge=0x001, le=0x7FF)
    nodes: tuple[CanNode, ...] | None = None
    inputs: tuple[PdoChannel, ...] | None = None
    """Six sensor channels (TPDOs from the input nodes), in leg order."""
    outputs: tuple[PdoChannel, ...] | None = None
    """Six valve channels (RPDOs to the output nodes), in leg order."""
    safety_output: SafetyOutput | None = None
    sdo_writes: tuple[SdoWrite, ...] | None = None
    """Device-specific SDO downloads at open, after the generated PDO configuration."""
    pressures: tuple[PressureChannel, ...] | None = None
    """Twelve chamber pressure transducers (``pressure.transducers: true``) in TPDOs of input
    nodes, the cap sides of legs 1–6, then the rod sides: extra objects in the sensors'
    TPDOs, or nodes of their own (a CiA 401 input module, CiA 404 transducers); null: none.
    No preset fills it."""
    configure_pdos: bool = True
    """At open, write by SDO each node's PDO mapping (where ``index`` is given), transmission
    type 1 (synchronous, every SYNC) and heartbeat producer time; false: the devices are
    configured already (the backend still checks their PDOs arrive)."""
    heartbeat_period_s: float = num(0.1, ge=0.01, le=10.0, unit="s")
    heartbeat_timeout_s: float = num(0.3, ge=0.02, le=30.0, unit="s")
    host_node_id: int = num(
        0x7F, ge=1, le=127,
        doc="the backend's own node id: its heartbeat is COB-ID 0x700 + this, which the "
        "output nodes consume (0x1016)",
    )  # fmt: skip
    host_heartbeat_period_s: float = num(
        0.01, ge=0.001, le=1.0, unit="s",
        doc="the backend's heartbeat, sent from the loop's tick (rounded to whole ticks)",
    )  # fmt: skip
    host_heartbeat_timeout_s: float | None = field(
        default=None, metadata={"gt": 0.0, "le": 65.535, "unit": "s"}
    )
    """The output nodes' heartbeat consumer time (0x1016): with no heartbeat of the backend
    for this long they take their error behaviour (0x1029: stopped, outputs to their error
    values). None: 3 × ``host_heartbeat_period_s``."""
    rpdo_deadline_s: float | None = field(
        default=None, metadata={"gt": 0.0, "le": 65.535, "unit": "s"}
    )
    """The output nodes' RPDO deadline (event timer, 0x140x:05): no RPDO for this long is a
    communication error at the node (outputs to their error values). None: 10 ms, and at
    least 3 periods of the loop."""
    guard_outputs: bool = True
    """At open, configure every output node to guard the host (heartbeat consumer, RPDO
    deadline, error behaviour 0x1029: stopped). False only for a device that has none of
    these objects (then nothing stops its valves if the host dies: say why in the rig
    file)."""
    stale_ticks: int = num(3, ge=1, le=1000, doc="a TPDO missing this many ticks is a fault")
    open_timeout_s: float = num(1.0, gt=0.0, le=30.0, unit="s")
    sdo_timeout_s: float = num(0.2, gt=0.0, le=5.0, unit="s")
    max_frames_per_read: int = num(64, ge=8, le=4096)

    def __post_init__(self) -> None:
        base = presets.PRESETS.get(self.preset, {})
        for name in ("nodes", "inputs", "outputs", "safety_output", "sdo_writes"):
            if getattr(self, name) is None and name in base:
                object.__setattr__(self, name, _records(name, base[name]))
        for name in ("nodes", "inputs", "outputs", "sdo_writes"):
            if getattr(self, name) is None:
                object.__setattr__(self, name, ())
        if self.pressures is not None:
            object.__setattr__(self, "pressures", tuple(self.pressures))
        problems = _check(self)
        if problems:
            raise CrossFieldError(*problems)


_RECORD_OF = {
    "nodes": CanNode,
    "inputs": PdoChannel,
    "outputs": PdoChannel,
    "sdo_writes": SdoWrite,
    "pressures": PressureChannel,
}


def _records(name: str, data: object) -> object:
    if name == "safety_output":
        return None if data is None else SafetyOutput(**data)
    return tuple(_RECORD_OF[name](**item) for item in data)


def _reserved(cob_id: int, sync_id: int) -> str:
    """Why ``cob_id`` cannot carry a PDO, or ''."""
    if cob_id == sync_id:
        return "it is the SYNC COB-ID"
    if cob_id == NMT_ID:
        return "0x000 is NMT"
    if EMCY_BASE < cob_id <= EMCY_BASE + 0x7F:
        return "0x081–0x0FF are EMCY"
    if cob_id == TIME_ID:
        return "0x100 is TIME"
    if SDO_TX_BASE < cob_id <= SDO_RX_BASE + 0x7F:
        return "0x581–0x67F are SDO"
    if HEARTBEAT_BASE < cob_id <= HEARTBEAT_BASE + 0x7F:
        return "0x701–0x77F are NMT error control (heartbeat)"
    if cob_id in (0x7E4, 0x7E5):
        return "0x7E4/0x7E5 are LSS"
    return ""


def pdo_kind(cob_id: int) -> tuple[str, int, int]:
    """(``'tpdo'``/``'rpdo'``/``''``, PDO number 1–4, node id) in the predefined set."""
    base, node = cob_id & 0x780, cob_id & 0x07F
    if node and base in TPDO_BASES:
        return "tpdo", TPDO_BASES.index(base) + 1, node
    if node and base in RPDO_BASES:
        return "rpdo", RPDO_BASES.index(base) + 1, node
    return "", 0, node


def _check(p: CanParams) -> list[tuple[str, object, str]]:
    problems: list[tuple[str, object, str]] = []
    why = _reserved(p.sync_cob_id, -1)
    if why:
        problems.append(("sync_cob_id", hex(p.sync_cob_id), f"reserved: {why}"))
    if p.interface == "socketcand" and (p.host is None or p.port is None):
        problems.append(("host", p.host, "interface socketcand needs host and port"))
    roles: dict[int, str] = {}
    for i, node in enumerate(p.nodes):
        if node.node_id in roles:
            problems.append((f"nodes[{i}].node_id", node.node_id, "node ids must be distinct"))
        roles[node.node_id] = node.role
    for name, want in (("inputs", "tpdo"), ("outputs", "rpdo")):
        channels = getattr(p, name)
        if len(channels) != N_CHANNELS:
            problems.append((name, len(channels), f"expected {N_CHANNELS} channels, one per leg"))
            continue
        role = "input" if want == "tpdo" else "output"
        for i, ch in enumerate(channels):
            problems += _check_channel(f"{name}[{i}]", ch, p, roles, role, want)
    if p.pressures is not None:
        if len(p.pressures) != N_PRESSURES:
            allowed = f"expected {N_PRESSURES} channels: cap sides of legs 1-6, then rod sides"
            problems.append(("pressures", len(p.pressures), allowed))
        else:
            for i, ch in enumerate(p.pressures):
                problems += _check_channel(f"pressures[{i}]", ch, p, roles, "input", "tpdo")
    problems += _check_overlaps(p)
    if p.safety_output is not None:
        s = p.safety_output
        why = _reserved(s.cob_id, p.sync_cob_id)
        if why:
            problems.append(("safety_output.cob_id", hex(s.cob_id), f"reserved: {why}"))
        if s.cob_id in {ch.cob_id for ch in p.inputs}:
            problems.append(("safety_output.cob_id", hex(s.cob_id), "is an input TPDO"))
    if p.host_node_id in roles:
        problems.append(("host_node_id", p.host_node_id, "is a node of the map; pick a free id"))
    hb_timeout = p.host_heartbeat_timeout_s
    if hb_timeout is not None and hb_timeout <= p.host_heartbeat_period_s:
        allowed = f"must exceed host_heartbeat_period_s ({p.host_heartbeat_period_s:g} s)"
        problems.append(("host_heartbeat_timeout_s", hb_timeout, allowed))
    if p.heartbeat_timeout_s <= p.heartbeat_period_s:
        allowed = f"must exceed heartbeat_period_s ({p.heartbeat_period_s:g} s)"
        problems.append(("heartbeat_timeout_s", p.heartbeat_timeout_s, allowed))
    for i, w in enumerate(p.sdo_writes):
        if w.node_id not in roles:
            problems.append((f"sdo_writes[{i}].node_id", w.node_id, "not in nodes"))
    return problems


def _check_channel(
    path: str,
    ch: PdoChannel | PressureChannel,
    p: CanParams,
    roles: dict[int, str],
    role: str,
    want: str,
) -> list[tuple[str, object, str]]:
    out: list[tuple[str, object, str]] = []
    if ch.size not in (1, 2, 4):
        out.append((f"{path}.size", ch.size, "expected 1, 2 or 4 bytes"))
    if ch.end > 8:
        out.append((f"{path}.size", ch.size, f"offset {ch.offset} + size {ch.size} > 8 bytes"))
    why = _reserved(ch.cob_id, p.sync_cob_id)
    if why:
        out.append((f"{path}.cob_id", hex(ch.cob_id), f"reserved: {why}"))
    kind, number, node = pdo_kind(ch.cob_id)
    if kind and kind != want:
        out.append(
            (
                f"{path}.cob_id",
                hex(ch.cob_id),
                f"is {kind.upper()}{number} of node {node}; {role}s are {want.upper()}s",
            )
        )
    if kind and p.nodes and roles.get(node) != role:
        out.append(
            (
                f"{path}.cob_id",
                hex(ch.cob_id),
                f"{kind.upper()}{number} of node {node}, which is not an {role} node",
            )
        )
    if p.configure_pdos and ch.index is not None and not kind:
        out.append(
            (
                f"{path}.index",
                hex(ch.index),
                "a mapping is written only for COB-IDs of the predefined connection set",
            )
        )
    if role == "output" and ch.size in (1, 2, 4):
        lo, hi = ch.raw_range()
        v_lo, v_hi = lo * ch.scale_v + ch.offset_v, hi * ch.scale_v + ch.offset_v
        if v_lo > -VALVE_RANGE_V + 1e-6 or v_hi < VALVE_RANGE_V - 1e-6:
            allowed = (
                f"{'signed' if ch.signed else 'unsigned'} {ch.size}-byte counts carry "
                f"{v_lo:.3g}…{v_hi:.3g} V; valves need ±{VALVE_RANGE_V:g} V "
                "(check signed, size, scale_v, offset_v)"
            )
            out.append((f"{path}.signed", ch.signed, allowed))
    return out


def _check_overlaps(p: CanParams) -> list[tuple[str, object, str]]:
    """No byte of a PDO belongs to two channels; a COB-ID is either an input or an output."""
    out: list[tuple[str, object, str]] = []
    owners: dict[tuple[int, int], str] = {}
    items = [(f"inputs[{i}]", ch.cob_id, ch.offset, ch.end) for i, ch in enumerate(p.inputs)]
    items += [(f"pressures[{i}]", ch.cob_id, ch.offset, ch.end)
              for i, ch in enumerate(p.pressures or ())]  # fmt: skip
    items += [(f"outputs[{i}]", ch.cob_id, ch.offset, ch.end) for i, ch in enumerate(p.outputs)]
    if p.safety_output is not None:
        s = p.safety_output
        items.append(("safety_output", s.cob_id, s.offset, s.offset + 1))
    for path, cob, start, end in items:
        for b in range(start, min(end, 8)):
            other = owners.get((cob, b))
            if other is not None:
                out.append(
                    (f"{path}.offset", start, f"byte {b} of COB-ID {cob:#05x} is also {other}'s")
                )
                break
            owners[(cob, b)] = path
    ins, outs = {ch.cob_id for ch in p.inputs}, {ch.cob_id for ch in p.outputs}
    for cob in sorted(ins & outs):
        out.append(("outputs", hex(cob), f"COB-ID {cob:#05x} is both an input and an output"))
    if p.safety_output is not None:
        outs.add(p.safety_output.cob_id)
    for i, ch in enumerate(p.pressures or ()):
        if ch.cob_id in outs:
            why = f"COB-ID {ch.cob_id:#05x} is an output's (RPDO); pressures come in TPDOs"
            out.append((f"pressures[{i}].cob_id", hex(ch.cob_id), why))
            break
    return out


def tpdo_channels(p: CanParams) -> tuple[PdoChannel | PressureChannel, ...]:
    """Every value the TPDOs carry: the six sensors, then the twelve pressures (if any)."""
    return p.inputs + (p.pressures or ())


def describe(p: CanParams) -> str:
    """One line: preset, nodes, PDO COB-IDs (for logs and the emulator)."""
    ins = sorted({ch.cob_id for ch in tpdo_channels(p)})
    outs = sorted(
        {ch.cob_id for ch in p.outputs} | ({p.safety_output.cob_id} if p.safety_output else set())
    )
    return (
        f"{p.interface}:{p.channel} @ {p.bitrate} bit/s, preset {p.preset}, "
        f"{len(p.nodes)} nodes, TPDOs {', '.join(f'{c:#05x}' for c in ins)}, "
        f"RPDOs {', '.join(f'{c:#05x}' for c in outs)}, SYNC {p.sync_cob_id:#05x}"
        + ("" if p.pressures is None else ", 12 chamber pressures")
    )


__all__ = [
    "N_PRESSURES",
    "CanNode",
    "CanParams",
    "PdoChannel",
    "PressureChannel",
    "SafetyOutput",
    "SdoWrite",
    "describe",
    "pdo_kind",
    "tpdo_channels",
]
