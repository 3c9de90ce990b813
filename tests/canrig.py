"""Test helpers of the CAN backend: a backend on a fresh ``virtual`` channel with the
emulated nodes (:mod:`controller.emulate.can`) on the simulated rig, stepped in lockstep.
"""

from __future__ import annotations

import re
import uuid
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from controller.config.backend import rig_io
from controller.config.load import load
from controller.config.records import RigConfig
from controller.emulate.can import VirtualPeer, plant_for
from controller.loop.clock import SimClock
from hal.base import Status
from hal.can import CanBackend, CanParams
from hal.can.params import CanNode, PressureChannel
from hal.sim import SimBackend, SimParams

CAN_YAML = Path(__file__).resolve().parents[1] / "config" / "can.yaml"
CONFIG = load(CAN_YAML)
RIG = rig_io(CONFIG)
NULL_V = np.array(RIG.valve_null_v)
PRESSURE_CONFIG = replace(CONFIG, pressure=replace(CONFIG.pressure, transducers=True))
"""``config/can.yaml`` with chamber pressure transducers (``pressure.transducers``)."""
PRESSURE_RIG = rig_io(PRESSURE_CONFIG)
PRESSURE_NODE = 3
PRESSURE_TPDOS = (0x183, 0x283, 0x383)
"""The transducers on a CiA 401 analog input module of their own (node 3), 0x6401:1–12
four to a TPDO: cap sides of legs 1–6, then rod sides."""


FASTEST_RAMP_M_S = 0.1
"""``motion.ramp_speed_m_s``'s bound."""
SHORT_PARK_M = -0.03
"""``stroke.park_m`` 30 mm below home, not the CAN rig files' 120 mm."""


def short_park(path: Path, text: str) -> RigConfig:
    """Write ``text`` (a CAN rig file's) to ``path`` with the fastest ramps allowed and the
    park 30 mm below home, and load it: the park from home is ~0.5 s of the loop and the nodes,
    not 2.4-9.4 s (the files' 0.02-0.05 m/s to -120 mm). For the tests that judge what the bus
    carries, or what happens before the park, not the park's length."""
    for key, value in (("ramp_speed_m_s", FASTEST_RAMP_M_S), ("park_m", SHORT_PARK_M)):
        text, count = re.subn(rf"^(\s*{key}:)[^#\n]*", rf"\g<1> {value} ", text, count=1,
                              flags=re.M)  # fmt: skip
        assert count == 1, f"{key}: not in {path.name}'s text"
    path.write_text(text)
    config = load(path)
    assert (config.motion.ramp_speed_m_s, config.stroke.park_m) == (FASTEST_RAMP_M_S, SHORT_PARK_M)
    return config


def pressure_map(**fields: Any) -> tuple[PressureChannel, ...]:
    """Twelve pressures in TPDO1–3 of node 3 (0–10 V transducers, 0–150 bar)."""
    return tuple(
        PressureChannel(
            cob_id=PRESSURE_TPDOS[k // 4],
            offset=2 * (k % 4),
            index=0x6401,
            subindex=k + 1,
            **fields,
        )
        for k in range(12)
    )


def pressure_params(**changes: Any) -> CanParams:
    """:func:`can_params` with the pressure module (node 3) and its twelve channels."""
    module = CanNode(node_id=PRESSURE_NODE, role="input", name="pressure inputs (CiA 401)")
    nodes = (*can_params().nodes, module)
    return can_params(**{"nodes": nodes, "pressures": pressure_map(), **changes})


@dataclass
class CanRig:
    """An open CAN backend, the emulated nodes (``peer.emulator``) and the plant (``sim``)."""

    backend: CanBackend
    peer: VirtualPeer
    sim: SimBackend
    volts: np.ndarray

    @property
    def emulator(self) -> Any:
        return self.peer.emulator

    def tick(self, valve_v: np.ndarray | None = None) -> tuple[Status, Status]:
        """One loop tick: read, write ``valve_v`` (default null), the nodes answer the SYNC."""
        read = self.backend.read(self.volts)
        write = self.backend.write(NULL_V if valve_v is None else valve_v)
        self.peer.pump()
        return read, write

    def ticks(self, count: int, valve_v: np.ndarray | None = None) -> list[tuple[Status, Status]]:
        return [self.tick(valve_v) for _ in range(count)]

    def close(self) -> None:
        self.backend.close()
        self.peer.pump()
        self.peer.close()


def can_params(**changes: Any) -> CanParams:
    """``config/can.yaml``'s ``hal.can`` on a fresh virtual channel, with ``changes``. The SDO
    timeout is the longest allowed (5 s, not 0.2): the emulated nodes answer from a thread of
    this process, which a loaded machine can starve for longer than 0.2 s (seen in a whole
    suite at load 15: "node 2 ... did not answer the SDO read 0x1018:04 within 0.2 s")."""
    base = {
        k: v
        for k, v in CONFIG.hal.params.__dict__.items()
        if k in ("bitrate", "sync_cob_id", "heartbeat_period_s", "heartbeat_timeout_s",
                 "stale_ticks", "preset")
    }  # fmt: skip
    base.update(interface="virtual", channel=f"test-{uuid.uuid4().hex}", sdo_timeout_s=5.0)
    base.update(changes)
    return CanParams(**base)


def open_can_rig(
    params: CanParams | None = None,
    enable: bool = True,
    rig: Any = RIG,
    sim_params: SimParams | None = None,
    **changes: Any,
) -> CanRig:
    """Backend + emulated nodes + plant (``sim_params``: its own, default linear); opened
    (the nodes answer from a thread meanwhile)."""
    params = params or can_params(**changes)
    sim = plant_for(CONFIG, sim_params)
    peer = VirtualPeer(params, sim)
    backend = CanBackend(params, rig)
    with peer.serving():
        backend.open()
    if enable:
        backend.enable()
        peer.pump()
    return CanRig(backend, peer, sim, np.zeros(6))


class PumpClock(SimClock):
    """Lockstep time for a whole Loop on the CAN path: the nodes answer before each tick."""

    def __init__(self, peer: VirtualPeer) -> None:
        super().__init__()
        self.peer = peer

    def wait_until(self, deadline_ns: int) -> None:
        self.peer.pump()
        super().wait_until(deadline_ns)
