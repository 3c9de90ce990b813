"""Test helpers of the CAN backend: a backend on a fresh ``virtual`` channel with the
emulated nodes (:mod:`controller.emulate.can`) on the simulated rig, stepped in lockstep.
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from controller.config.backend import rig_io
from controller.config.load import load
from controller.emulate.can import VirtualPeer, plant_for
from controller.loop.clock import SimClock
from hal.base import Status
from hal.can import CanBackend, CanParams
from hal.sim import SimBackend

CAN_YAML = Path(__file__).resolve().parents[1] / "config" / "can.yaml"
CONFIG = load(CAN_YAML)
RIG = rig_io(CONFIG)
NULL_V = np.array(RIG.valve_null_v)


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


def open_can_rig(params: CanParams | None = None, enable: bool = True, **changes: Any) -> CanRig:
    """Backend + emulated nodes + plant; opened (the nodes answer from a thread meanwhile)."""
    params = params or can_params(**changes)
    sim = plant_for(CONFIG)
    peer = VirtualPeer(params, sim)
    backend = CanBackend(params, RIG)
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
