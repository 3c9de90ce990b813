"""A CANopen peer whose protocol the project did not write: two CiA 401 modules built on the
``canopen`` library (LocalNode: SdoServer, NmtSlave, EmcyProducer, object dictionaries from
``config/eds``), on the simulated rig, over python-can's ``udp_multicast`` bus.

Node 1, analog inputs (``cia401-ai8.eds``): on each SYNC while Operational it samples the rig
into 0x6401 (0–10 V = 0…32767) and sends every TPDO whose COB-ID is valid, from the mapping
the host wrote. Node 2, analog and digital outputs (``cia401-ao8-do8.eds``): its RPDOs are
decoded by their mapping into 0x6411 (±10 V = ±32767) and 0x6200; at each SYNC while
Operational they drive the rig's valves and the hydraulic enable (0x6200:1 bit 0). Where the
rig file maps chamber pressures (``hal.can.pressures``), node 3 is the transducers' module
(``cia401-ai16.eds``): on each SYNC while Operational it samples the plant's twelve chambers
into 0x6401:1–12 (0–150 bar = 0…32767, 0–10 V transducers) and sends its TPDOs as node 1.

It honours CiA 301's guard of the host: the heartbeat consumer (0x1016:1), the RPDO event
timer as a deadline (0x140x:05, from the first RPDO; not judged while frames wait unread in
its socket, as a device's controller has them at once and only this process was starved),
the error behaviour on either (0x1029:1: 0 pre-operational, 1 no change, 2 stopped) with an
EMCY (0x8130, 0x8250), and CiA 401's error modes and values (0x6443/0x6444 analog,
0x6206/0x6207 digital), which outputs take on a communication error or when the node leaves
Operational; outputs whose error mode is off hold their last value, as a real module does.

On stdout, one line each (``time.monotonic()`` seconds, the same clock as the test's):

- ``ready``: booted (boot-up messages sent);
- ``outputs T SAFE STATE ENABLE V1,...,V6``: whenever SAFE (every valve within ``--tol-v``
  of ``--null-v`` and the enable low), the NMT state of node 2 or the enable changes;
- ``guard T CODE``: node 2 took its error behaviour (EMCY CODE);
- ``stats SYNCS TPDO=COB:N,... RPDO=COB:N,...``: frames by COB-ID every ``--stats`` SYNCs.

Run as ``python -m controller.emulate.canopen_peer --config RIG --null-v ...`` in the network
namespace of the backend (``tests/process/test_canopen_peer.py``, ``stewartd bench can-kill``).
It is a test peer, not the project's emulator (:mod:`.can`): nothing of the backend's CANopen
code is used, only the plant and the rig file's bus settings.
"""

from __future__ import annotations

import argparse
import os
import select
import struct
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import can
import canopen
import numpy as np

from controller.config.backend import rig_io
from controller.config.load import load
from hal.sim import SimBackend, SimParams

EDS = Path(__file__).resolve().parents[2] / "config" / "eds"
AI_PER_V, AO_PER_V = 32767 / 10.0, 32767 / 10.0
AI_PER_PA = 32767 / 1.5e7  # a 0-10 V transducer of 0-150 bar on a 0-10 V input
PRESSURE_NODE = 3
OPERATIONAL, STOPPED, PRE_OPERATIONAL = 5, 4, 127
MAX_CATCH_UP = 50
_INT = {8: "<b", 16: "<h", 32: "<i"}


class Module:
    """One canopen LocalNode with its PDOs as the host configured them."""

    def __init__(self, network: canopen.Network, node_id: int, eds: str) -> None:
        self.node = canopen.LocalNode(node_id, canopen.import_od(str(EDS / eds), node_id))
        network.add_node(self.node)
        self.id = node_id

    def get(self, index: int, sub: int) -> int:
        od = self.node.object_dictionary[index]
        var = od if isinstance(od, canopen.objectdictionary.ODVariable) else od[sub]
        return var.decode_raw(self.node.get_data(index, sub))

    def put(self, index: int, sub: int, value: int) -> None:
        od = self.node.object_dictionary[index][sub]
        self.node.data_store.setdefault(index, {})[sub] = od.encode_raw(value)

    @property
    def state(self) -> int:
        return self.node.nmt._state

    def set_state(self, state: int) -> None:
        self.node.nmt._state = state
        self.node.nmt.update_heartbeat()

    def pdos(self, comm_base: int, map_base: int) -> list[tuple[int, int, list[int], int]]:
        """(COB-ID, transmission type, mapping entries, event timer ms) of each valid PDO."""
        out = []
        for k in range(4):
            if comm_base + k not in self.node.object_dictionary:
                continue
            cob = self.get(comm_base + k, 1)
            if cob & 0x8000_0000:
                continue
            count = self.get(map_base + k, 0)
            entries = [self.get(map_base + k, s) for s in range(1, count + 1)]
            timer = self.get(comm_base + k, 5)
            out.append((cob & 0x7FF, self.get(comm_base + k, 2), entries, timer))
        return out


class Peer(can.Listener):
    """Both modules and the rig; frames in through ``on_message_received`` (the Notifier)."""

    def __init__(self, args: argparse.Namespace) -> None:
        config = load(args.config)
        p = config.hal.params
        self.sync_cob = p.sync_cob_id
        self.null_v = [float(v) for v in args.null_v.split(",")]
        self.tol_v = args.tol_v
        self.period_s = config.loop.period_s
        rig = replace(rig_io(config), pressure_transducers=True)
        self.sim = SimBackend(SimParams(fidelity=args.fidelity), rig)
        self.sim.open()
        self.sim.enable()
        self.network = canopen.Network()
        self.network.listeners.append(self)
        self.network.connect(interface=p.interface, channel=p.channel, bitrate=p.bitrate)
        self.fd = self.network.bus.fileno()
        self.ai = Module(self.network, 1, "cia401-ai8.eds")
        if args.fixed_map_count:  # a device whose TPDO mappings have a fixed number of entries
            for k in range(4):
                self.ai.node.object_dictionary[0x1A00 + k][0].access_type = "ro"
        self.ao = Module(self.network, 2, "cia401-ao8-do8.eds")
        self.pm = None
        if p.pressures is not None:
            self.pm = Module(self.network, PRESSURE_NODE, "cia401-ai16.eds")
        self.pa = np.zeros(12)
        self.lock = threading.Lock()
        self.volts = np.zeros(6)
        self.valve_v = list(self.null_v)
        self.enable = False
        self.host_heard: float | None = None
        self.rpdo_heard: dict[int, float] = {}
        self.rpdo_map: dict[int, tuple[list[int], int]] = {}
        self.tpdo_count: dict[int, int] = {}
        self.rpdo_count: dict[int, int] = {}
        self.syncs = 0
        self.stats_every = args.stats
        self.plant_s: float | None = None
        self.last_line: tuple | None = None
        self.ao_state_seen = self.ao.state
        self.stopping = threading.Event()
        self.wall_minus_mono = time.time() - time.monotonic()

    # ---- frames (the Notifier's thread) --------------------------------------------------

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_extended_id:
            return
        now = time.monotonic()
        if msg.timestamp:  # the kernel's receive time (wall clock): a backlog keeps its age
            now = min(now, msg.timestamp - self.wall_minus_mono)
        cob = msg.arbitration_id
        with self.lock:
            if cob == self.sync_cob:
                self._sync(now)
            elif 0x700 < cob <= 0x77F:
                producer = self.ao.get(0x1016, 1) >> 16 & 0x7F
                if cob - 0x700 == producer:
                    self.host_heard = now
            elif cob in self.rpdo_map:
                self._rpdo(cob, bytes(msg.data), now)
            if cob == 0:
                self._state_changed(now)

    def _rpdo(self, cob: int, data: bytes, now: float) -> None:
        if self.ao.state != OPERATIONAL or cob not in self.rpdo_map:
            return
        self.rpdo_count[cob] = self.rpdo_count.get(cob, 0) + 1
        self.rpdo_heard[cob] = now
        at = 0
        for entry in self.rpdo_map[cob][0]:
            index, sub, bits = entry >> 16, entry >> 8 & 0xFF, entry & 0xFF
            size = bits // 8
            if index >= 0x1000 and at + size <= len(data):
                value = struct.unpack_from(_INT[bits], data, at)[0]
                if index == 0x6200:
                    value &= 0xFF
                self.ao.put(index, sub, value)
            at += size

    def _sync(self, now: float) -> None:
        self.syncs += 1
        if self.ai.state == OPERATIONAL:
            self.sim.read(self.volts)
            for ch in range(6):
                raw = round(self.volts[ch] * AI_PER_V)
                self.ai.put(0x6401, ch + 1, max(-32768, min(32767, raw)))
            for cob, trans, entries, _ in self.ai.pdos(0x1800, 0x1A00):
                if 1 <= trans <= 240:
                    self._send_tpdo(self.ai, cob, entries)
        if self.pm is not None and self.pm.state == OPERATIONAL:
            self.sim.read_pressures(self.pa)
            for ch in range(12):
                raw = round(self.pa[ch] * AI_PER_PA)
                self.pm.put(0x6401, ch + 1, max(-32768, min(32767, raw)))
            for cob, trans, entries, _ in self.pm.pdos(0x1800, 0x1A00):
                if 1 <= trans <= 240:
                    self._send_tpdo(self.pm, cob, entries)
        if self.ao.state == OPERATIONAL:
            for ch in range(6):
                self.valve_v[ch] = self.ao.get(0x6411, ch + 1) / AO_PER_V
            self.enable = bool(self.ao.get(0x6200, 1) & 1)
        self._report(now)
        self._step_plant(now)
        if self.stats_every and self.syncs % self.stats_every == 0:
            print(f"stats {self.syncs} TPDO={_counts(self.tpdo_count)} "
                  f"RPDO={_counts(self.rpdo_count)}", flush=True)  # fmt: skip

    def _send_tpdo(self, module: Module, cob: int, entries: list[int]) -> None:
        data = b""
        for entry in entries:
            index, sub, bits = entry >> 16, entry >> 8 & 0xFF, entry & 0xFF
            if index < 0x1000:
                data += bytes(bits // 8)
            else:
                data += module.node.get_data(index, sub)[: bits // 8]
        self.tpdo_count[cob] = self.tpdo_count.get(cob, 0) + 1
        self.network.send_message(cob, data)

    def _step_plant(self, now: float) -> None:
        if self.plant_s is None:
            self.plant_s = now - self.period_s
        steps = min(MAX_CATCH_UP, round((now - self.plant_s) / self.period_s))
        self.plant_s = max(self.plant_s + steps * self.period_s, now - MAX_CATCH_UP * self.period_s)
        valves = np.asarray(self.valve_v)
        for _ in range(steps):
            self.sim.write(valves)

    # ---- the guard (its own thread, every millisecond) -----------------------------------

    def guard(self) -> None:
        while not self.stopping.is_set():
            time.sleep(0.001)
            now = time.monotonic()
            with self.lock:
                self._check_guard(now)
                self._state_changed(now)

    def _check_guard(self, now: float) -> None:
        if self.ao.state != OPERATIONAL or self._backlog():
            return
        code = 0
        consumer_ms = self.ao.get(0x1016, 1) & 0xFFFF
        if (
            consumer_ms
            and self.host_heard is not None
            and now - self.host_heard > consumer_ms / 1e3
        ):
            code = 0x8130
        for cob, (_, timer) in self.rpdo_map.items():
            heard = self.rpdo_heard.get(cob)
            if timer and heard is not None and now - heard > timer / 1e3:
                code = code or 0x8250
        if not code:
            return
        self.host_heard = None
        self.rpdo_heard.clear()
        self.ao.node.emcy.send(code, 0x11)
        behaviour = self.ao.get(0x1029, 1)
        self._error_values()
        if behaviour != 1:
            self.ao.set_state(PRE_OPERATIONAL if behaviour == 0 else STOPPED)
        print(f"guard {now:.6f} {code:#06x}", flush=True)
        self._report(now)

    def _backlog(self) -> bool:
        """Frames wait in the socket that the Notifier has not taken yet (this process was
        starved): a device's controller would have had them, so nothing is late yet."""
        try:
            return bool(select.select([self.fd], [], [], 0.0)[0])
        except (OSError, ValueError):
            return False

    def _state_changed(self, now: float) -> None:
        state = self.ao.state
        if state != self.ao_state_seen:
            if self.ao_state_seen == OPERATIONAL:
                self._error_values()
            if state == OPERATIONAL:
                self.host_heard = None
                self.rpdo_heard.clear()
                self.rpdo_map = {c: (entries, timer) for c, _, entries, timer in
                                 self.ao.pdos(0x1400, 0x1600)}  # fmt: skip
            self.ao_state_seen = state
            self._report(now)

    def _error_values(self) -> None:
        """CiA 401: outputs whose error mode is on take their error value; others hold."""
        for ch in range(6):
            if self.ao.get(0x6443, ch + 1) == 1:
                self.valve_v[ch] = self.ao.get(0x6444, ch + 1) / AO_PER_V
        mask, value = self.ao.get(0x6206, 1), self.ao.get(0x6207, 1)
        if mask & 1:
            self.enable = bool(value & 1)

    def _report(self, now: float) -> None:
        safe = not self.enable and all(
            abs(v - n) <= self.tol_v for v, n in zip(self.valve_v, self.null_v, strict=True)
        )
        line = (safe, self.ao.state, self.enable)
        if line != self.last_line:
            self.last_line = line
            volts = ",".join(f"{v:.4f}" for v in self.valve_v)
            print(f"outputs {now:.6f} {int(safe)} {self.ao.state} {int(self.enable)} {volts}",
                  flush=True)  # fmt: skip

    # ---- life ----------------------------------------------------------------------------

    def boot(self) -> None:
        for module in (self.ai, self.ao, self.pm):
            if module is None:
                continue
            module.set_state(PRE_OPERATIONAL)
            self.network.send_message(0x700 + module.id, bytes((0,)))
        self.ao_state_seen = self.ao.state
        print("ready", flush=True)


def _counts(counts: dict[int, int]) -> str:
    return ",".join(f"{cob:#05x}:{n}" for cob, n in sorted(counts.items()))


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--config", required=True)
    parser.add_argument(
        "--null-v",
        required=True,
        help="the six valves' null volts, comma-separated (--null-v=-0.27,... when the first "
        "is negative)",
    )
    parser.add_argument("--tol-v", type=float, default=0.002)
    parser.add_argument("--stats", type=int, default=0, help="print frame counts every N SYNCs")
    parser.add_argument("--rt-priority", type=int, default=0)
    parser.add_argument(
        "--fidelity",
        choices=("linear", "nonlinear"),
        default="linear",
        help="the plant's cylinder model (nonlinear: two chambers that carry the platform)",
    )
    parser.add_argument(
        "--fixed-map-count",
        action="store_true",
        help="node 1's TPDO mapping counts (0x1A00-0x1A03:00) read-only, as some devices have",
    )
    args = parser.parse_args(argv)
    if args.rt_priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.rt_priority))
        except OSError as exc:
            print(f"peer: no SCHED_FIFO: {exc}", file=sys.stderr)
    sys.setswitchinterval(0.0005)  # the guard thread waits at most this long for the GIL
    peer = Peer(args)
    guard = threading.Thread(target=peer.guard, daemon=True)
    guard.start()
    peer.boot()
    try:
        sys.stdin.read()  # until the test closes our stdin
    finally:
        peer.stopping.set()
        peer.network.disconnect()
    return 0


DEFAULT_CONFIG = "config/can-udp.yaml"


def run(config_path: str, argv: list[str]) -> int:
    """``stewartd emulate canopen [--config FILE] --null-v ...``."""
    return main(["--config", config_path, *argv])


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
