"""The rig file's PDO map against the nodes' EDS files (CiA 306), read through ``canopen``.

:func:`check` says, for every channel of ``inputs``, ``outputs``, ``pressures`` and
``safety_output`` that names its object (``index``), whether that object exists in the
node's EDS, is PDO-mappable, has the channel's length and signedness and the access its
direction needs, whether the node has that PDO and mapping entries enough, and, with
``guard_outputs``, whether each output node has the objects that guard the host (0x1016,
0x1029). The rig file's expected identity is compared with the EDS's (0x1000's default,
DeviceInfo's vendor and product numbers).

:func:`map_section` writes the ``hal.can`` map of a rig file for CiA 401 I/O modules (0x6401
analog inputs, 0x6411 analog outputs, 0x6200 digital outputs), CiA 406 position sensors
(0x6004) and CiA 408 valves (0x6300), from their EDS files. Not real-time.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import canopen
from canopen.objectdictionary import ObjectDictionary, ODVariable, datatypes

from hal.can.params import CanParams, pdo_kind
from hal.can.presets import AI_SCALE_V, POSITION_SCALE_V, VALVE_SCALE_V

_SIGNED = {datatypes.INTEGER8, datatypes.INTEGER16, datatypes.INTEGER32}
_UNSIGNED = {datatypes.UNSIGNED8, datatypes.UNSIGNED16, datatypes.UNSIGNED32}


def load_eds(path: str | Path, node_id: int) -> ObjectDictionary:
    """The object dictionary of an EDS (or DCF) file for ``node_id``; ValueError if unreadable."""
    try:
        return canopen.import_od(str(path), node_id)
    except Exception as exc:  # canopen raises what configparser or the file system raise
        raise ValueError(f"{path}: not a readable EDS file: {exc}") from exc


def _variable(od: ObjectDictionary, index: int, sub: int) -> ODVariable | None:
    if index not in od:
        return None
    obj = od[index]
    if isinstance(obj, ODVariable):
        return obj if sub == 0 else None
    return obj.get(sub)


def check(p: CanParams, ods: Mapping[int, ObjectDictionary]) -> list[str]:
    """Problems of the map against the nodes' dictionaries ``ods`` (node id → OD), as
    ``hal.can.KEY: what is wrong`` lines; [] when it fits."""
    problems: list[str] = []
    items: list[tuple[str, int, int | None, int, int, bool | None, str]] = []
    for name in ("inputs", "outputs", "pressures"):
        for k, ch in enumerate(getattr(p, name) or ()):
            items.append((f"{name}[{k}]", ch.cob_id, ch.index, ch.subindex, ch.size, ch.signed,
                          "rpdo" if name == "outputs" else "tpdo"))  # fmt: skip
    if p.safety_output is not None:
        s = p.safety_output
        items.append(("safety_output", s.cob_id, s.index, s.subindex, 1, None, "rpdo"))
    per_pdo: dict[int, int] = {}
    for path, cob, index, sub, size, signed, want in items:
        kind, number, node = pdo_kind(cob)
        od = ods.get(node)
        if od is None or index is None:
            continue
        per_pdo[cob] = per_pdo.get(cob, 0) + 1
        where = f"hal.can.{path}: {index:#06x}:{sub:02x} of node {node}"
        var = _variable(od, index, sub)
        if var is None:
            problems.append(f"{where}: no such object in its EDS")
            continue
        if not var.pdo_mappable:
            problems.append(f"{where} ({var.name}): not PDO-mappable in its EDS")
        if len(var) != 8 * size:
            problems.append(f"{where} ({var.name}): {len(var)} bits in its EDS, the map says "
                            f"size {size} ({8 * size} bits)")  # fmt: skip
        if signed is not None and var.data_type in _SIGNED | _UNSIGNED:
            eds_signed = var.data_type in _SIGNED
            if eds_signed != signed:
                what = "signed" if eds_signed else "unsigned"
                problems.append(f"{where} ({var.name}): {what} in its EDS, the map says "
                                f"signed: {str(signed).lower()}")  # fmt: skip
        if want == "tpdo" and not var.readable:
            problems.append(f"{where} ({var.name}): not readable, cannot be sent in a TPDO")
        if want == "rpdo" and not var.writable:
            problems.append(f"{where} ({var.name}): not writable, cannot be received in an RPDO")
    for cob, entries in sorted(per_pdo.items()):
        kind, number, node = pdo_kind(cob)
        if not kind:
            continue
        od = ods[node]
        comm = (0x1800 if kind == "tpdo" else 0x1400) + number - 1
        table = (0x1A00 if kind == "tpdo" else 0x1600) + number - 1
        name = f"{kind.upper()}{number} {cob:#05x}"
        if comm not in od or table not in od:
            problems.append(f"hal.can: {name}: node {node}'s EDS has no {comm:#06x}/{table:#06x}")
            continue
        slots = len([s for s in od[table].subindices if s > 0])
        if entries > slots:
            problems.append(f"hal.can: {name}: {entries} mapped objects, node {node}'s EDS "
                            f"has {slots} mapping entries")  # fmt: skip
    problems += _guard(p, ods)
    problems += _identity(p, ods)
    return problems


def _guard(p: CanParams, ods: Mapping[int, ObjectDictionary]) -> list[str]:
    out: list[str] = []
    if not (p.configure_pdos and p.guard_outputs):
        return out
    for k, n in enumerate(p.nodes):
        od = ods.get(n.node_id)
        if od is None or n.role != "output":
            continue
        for index, what in ((0x1016, "heartbeat consumer"), (0x1029, "error behaviour")):
            if _variable(od, index, 1) is None:
                out.append(f"hal.can.nodes[{k}]: node {n.node_id}'s EDS has no {what} "
                           f"({index:#06x}:01): it cannot guard the host")  # fmt: skip
        for ch in p.outputs:
            mine = ch.index == 0x6300 and ch.cob_id & 0x7F == n.node_id
            if mine and _variable(od, 0x6314, ch.subindex) is None:
                out.append(f"hal.can.nodes[{k}]: node {n.node_id}'s EDS has no hold setpoint "
                           f"(0x6314:{ch.subindex:02x}), the CiA 408 valve's setpoint in "
                           "FAULT_HOLD: the guard cannot null it")  # fmt: skip
    return out


def _identity(p: CanParams, ods: Mapping[int, ObjectDictionary]) -> list[str]:
    out: list[str] = []
    for k, n in enumerate(p.nodes):
        od = ods.get(n.node_id)
        if od is None:
            continue
        info = od.device_information
        device = _variable(od, 0x1000, 0)
        eds = {
            "device_type": None if device is None else device.default,
            "vendor_id": info.vendor_number,
            "product_code": info.product_number,
            "revision": info.revision_number,
        }
        for key, value in eds.items():
            want = getattr(n, key)
            if want is not None and value is not None and int(value) != want:
                out.append(f"hal.can.nodes[{k}].{key}: {want:#010x}; node {n.node_id}'s EDS "
                           f"says {int(value):#010x}")  # fmt: skip
    return out


# ---- writing a map --------------------------------------------------------------------------


def map_section(ods: Mapping[int, ObjectDictionary]) -> dict[str, Any]:
    """``nodes``, ``inputs``, ``outputs`` and ``safety_output`` for the CiA 401 / 406 / 408
    devices of ``ods`` (node id → OD), legs in node order. ValueError if they do not make six
    inputs and six outputs, naming what was found."""
    nodes, inputs, outputs = [], [], []
    safety: dict[str, Any] | None = None
    for node_id, od in sorted(ods.items()):
        device = _variable(od, 0x1000, 0)
        profile = int(device.default or 0) & 0xFFFF if device is not None else 0
        name = od.device_information.product_name or f"node {node_id}"
        role = None
        if profile == 401 and 0x6401 in od:
            role = "input"
            inputs += _packed(od, node_id, 0x6401, 6 - len(inputs), True, AI_SCALE_V)
        elif profile == 401 and 0x6411 in od:
            role = "output"
            outputs += _packed(od, node_id, 0x6411, 6 - len(outputs), False, AI_SCALE_V)
            if 0x6200 in od and safety is None:
                safety = {"cob_id": 0x200 + node_id, "offset": 0, "bit": 0,
                          "index": 0x6200, "subindex": 1}  # fmt: skip
        elif profile == 406 and 0x6004 in od:
            role = "input"
            inputs.append(_channel(0x180 + node_id, 0, od, 0x6004, 0, POSITION_SCALE_V))
        elif profile == 408 and 0x6300 in od:
            role = "output"
            outputs.append(_channel(0x200 + node_id, 0, od, 0x6300, 1, VALVE_SCALE_V))
        if role is None:
            raise ValueError(f"node {node_id}: device type {profile or 'unknown'} is none of "
                             "CiA 401 (0x6401 / 0x6411), 406 (0x6004), 408 (0x6300)")  # fmt: skip
        entry: dict[str, Any] = {"node_id": node_id, "role": role, "name": name}
        if device is not None and device.default is not None:
            entry["device_type"] = int(device.default)
        if od.device_information.product_number is not None:
            entry["product_code"] = od.device_information.product_number
        nodes.append(entry)
    if len(inputs) < 6 or len(outputs) < 6:
        raise ValueError(f"these devices give {len(inputs)} sensor channels and {len(outputs)} "
                         "valve channels; a rig needs 6 of each")  # fmt: skip
    return {"nodes": nodes, "inputs": inputs[:6], "outputs": outputs[:6], "safety_output": safety}


def _packed(od: ObjectDictionary, node_id: int, index: int, count: int, tpdo: bool,
            scale_v: float) -> list[dict[str, Any]]:  # fmt: skip
    """Up to ``count`` 16-bit channels of ``index``, four to a PDO from PDO 2 (CiA 401)."""
    subs = sorted(s for s in od[index].subindices if s > 0)[:count]
    bases = (0x280, 0x380, 0x480) if tpdo else (0x300, 0x400, 0x500)
    return [_channel(bases[k // 4] + node_id, 2 * (k % 4), od, index, sub, scale_v)
            for k, sub in enumerate(subs)]  # fmt: skip


def _channel(cob: int, offset: int, od: ObjectDictionary, index: int, sub: int,
             scale_v: float) -> dict[str, Any]:  # fmt: skip
    var = _variable(od, index, sub)
    size = len(var) // 8
    return {"cob_id": cob, "offset": offset, "size": size,
            "signed": var.data_type in _SIGNED, "scale_v": scale_v, "index": index,
            "subindex": sub}  # fmt: skip


def map_yaml(section: Mapping[str, Any]) -> str:
    """The map section as rig-file YAML (under ``hal.can:``), hexadecimal ids and indices."""
    lines = ["    nodes:"]
    for n in section["nodes"]:
        lines.append("      - " + _flow(n))
    for key in ("inputs", "outputs"):
        lines.append(f"    {key}:")
        lines += ["      - " + _flow(ch) for ch in section[key]]
    s = section["safety_output"]
    lines.append("    safety_output: " + ("null" if s is None else _flow(s)))
    return "\n".join(lines) + "\n"


_HEX = {"cob_id", "index", "device_type", "product_code", "node_id"}


def _flow(record: Mapping[str, Any]) -> str:
    parts = []
    for key, value in record.items():
        if isinstance(value, bool):
            text = str(value).lower()
        elif isinstance(value, int) and key in _HEX:
            text = f"{value:#x}" if key != "node_id" else str(value)
        elif isinstance(value, float):
            text = repr(value)
        elif isinstance(value, str):
            text = '"' + value.replace('"', "'") + '"'
        else:
            text = str(value)
        parts.append(f"{key}: {text}")
    return "{" + ", ".join(parts) + "}"


__all__ = ["check", "load_eds", "map_section", "map_yaml"]
