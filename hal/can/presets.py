"""PDO-map presets of ``hal.can`` (``preset:`` in the rig file; every key can be overridden).

``cia401``: two CiA 401 I/O modules. Node 1, analog inputs (0x6401, 16-bit, 0–10 V =
0…32767): channels 1–4 in TPDO2 (0x281), 5–6 in TPDO3 (0x381). Node 2, analog outputs
(0x6411, ±10 V = ±32767): channels 1–4 in RPDO2 (0x302), 5–6 in RPDO3 (0x402); its digital
output byte (0x6200.1) in RPDO1 (0x202), bit 0 the hydraulic enable. These are CiA 401's
default PDO assignments. At open (``guard_outputs``) the outputs' error mode and values are
set so that the module drives the valves' null and the enable low on a communication error
(the backend's heartbeat lost, an RPDO late: :func:`hal.can.setup.sdo_plan`).

``cia408_406``: on each leg n (1–6) a CiA 408 proportional valve, node 0x10 + n, spool
setpoint (0x6300.1, int16, 0x4000 = 100 % ≙ 10 V) in its RPDO1 (0x210 + n), and a CiA 406
linear position sensor, node 0x20 + n, position (0x6004, uint32, 1 µm per count over a
300 mm measuring length ≙ 0–10 V of ``sensors``: the 280 mm stroke and 10 mm past each stop,
so a leg on its stop reads in range) in its TPDO1 (0x1A0 + n). The valves' device control
word and state machine, and their fault reaction (what the spool does on a communication
error, beside 0x1016/0x1029 and the RPDO deadline, which are CiA 301's), are device-specific:
add their SDO writes under ``sdo_writes``. No safety output (add one under ``safety_output``
if the rig has a CANopen digital output).

Bus load of each at 1 kHz is in docs/can.md (``CanBackend.bus_load``).
"""

from __future__ import annotations

from typing import Any

AI_SCALE_V = 10.0 / 32767  # CiA 401 16-bit analog: full scale 0x7FFF
VALVE_SCALE_V = 10.0 / 0x4000  # CiA 408: 0x4000 = 100 % of the setpoint range
POSITION_SCALE_V = 10.0 / 300_000  # CiA 406 at 1 µm per count over 300 mm


def _cia401() -> dict[str, Any]:
    def analog(cob: int, first: int, count: int, index: int) -> list[dict[str, Any]]:
        return [
            {
                "cob_id": cob,
                "offset": 2 * k,
                "size": 2,
                "signed": True,
                "scale_v": AI_SCALE_V,
                "index": index,
                "subindex": first + k,
            }
            for k in range(count)
        ]

    return {
        "nodes": [
            {"node_id": 1, "role": "input", "name": "analog input module (CiA 401)"},
            {"node_id": 2, "role": "output", "name": "analog output module (CiA 401)"},
        ],
        "inputs": analog(0x281, 1, 4, 0x6401) + analog(0x381, 5, 2, 0x6401),
        "outputs": analog(0x302, 1, 4, 0x6411) + analog(0x402, 5, 2, 0x6411),
        "safety_output": {
            "cob_id": 0x202,
            "offset": 0,
            "bit": 0,
            "index": 0x6200,
            "subindex": 1,
        },
        "sdo_writes": [],
    }


def _cia408_406() -> dict[str, Any]:
    legs = range(1, 7)
    return {
        "nodes": [
            *(
                {"node_id": 0x10 + n, "role": "output", "name": f"valve leg {n} (CiA 408)"}
                for n in legs
            ),
            *(
                {"node_id": 0x20 + n, "role": "input", "name": f"position leg {n} (CiA 406)"}
                for n in legs
            ),
        ],
        "inputs": [
            {
                "cob_id": 0x1A0 + n,
                "offset": 0,
                "size": 4,
                "signed": False,
                "scale_v": POSITION_SCALE_V,
                "index": 0x6004,
                "subindex": 0,
            }
            for n in legs
        ],
        "outputs": [
            {
                "cob_id": 0x210 + n,
                "offset": 0,
                "size": 2,
                "signed": True,
                "scale_v": VALVE_SCALE_V,
                "index": 0x6300,
                "subindex": 1,
            }
            for n in legs
        ],
        "safety_output": None,
        "sdo_writes": [],
    }


PRESETS: dict[str, dict[str, Any]] = {"cia401": _cia401(), "cia408_406": _cia408_406()}
