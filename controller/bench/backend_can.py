"""The CAN section of ``stewartd bench backends`` (:mod:`controller.bench.backends`).

Floors: the CAN backend's read + write per tick against the bare python-can client doing the
same tick's frames in the same run (alternating rounds), median ≤ 1.3×, p99 ≤ 1.5× (issue 29:
absolute µs are the VM's speed, which drifts 2× within minutes); exit status 1 if not met.

can: :class:`~hal.can.CanBackend` with the ``cia401`` preset (3 RPDOs + SYNC sent, 2 TPDOs
received a tick) against ``stewartd emulate can`` in another process, through python-can's
stock ``socketcand`` client on 127.0.0.1, ticks paced at the loop rate so the nodes' answers
arrive between them (what the loop sees). Baselines in the same run, on the same client: one
bare ``bus.send`` of an 8-byte frame and one empty ``bus.recv(0)``, the interface's own
per-frame cost; and the bare client doing a tick's traffic with no backend around it (the
same RPDO and SYNC frames sent as one TCP segment, as the backend sends them, every frame
received until none is queued), paced the same way: the floor the interface itself sets, and
the backend's ratio to it, the two in alternating rounds so that both see the same drift of
the VM's speed (a bare client over the floor means no backend on it can meet the floor in
that run; the bench says so); in alternate ticks of the bare client's, the same client tuned
as python-can tunes it (``tcp_tune``: a segment per frame), what one segment a tick saves;
and how often a read or a write takes over 200 µs, beside a 20 µs busy wait in the same
ticks (a stall of the VM falls in the wait as often as its share of the time). Also, for
reference, the same backend on python-can's ``virtual`` bus in one process (the lockstep
tests' transport). On a real adapter (SocketCAN) a frame costs a ``send``/``recv`` syscall
instead of a formatted line over TCP.

``--realtime S`` (can): the real-time comparison of the issue (:mod:`.backend_realtime`, the
same for every backend) with ``stewartd emulate can --poll`` (spinning on the other CPU, as
hardware is always there: no wake-up per SYNC; ``STEWARTD_CAN_REALTIME_EMULATOR`` overrides)
running in another process throughout: the loop on the CAN backend and the machine alone, S s
each in alternating ``--chunk`` pieces (a burner on the emulator's CPU adds in the
machine-alone pieces what the loop added to the emulator's work); met when the loop misses
no more deadlines than the machine alone in total.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import os
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import can
import numpy as np

from controller.bench import backend_realtime
from controller.bench.measure import time_calls, timing_line
from controller.config.backend import rig_io
from controller.config.load import load
from controller.config.records import LoopConfig, RigConfig
from controller.emulate.can import VirtualPeer, plant_for
from controller.loop import rt
from controller.loop.clock import RealClock
from hal.base import Status
from hal.can import CanBackend, CanParams
from hal.can.pdo import input_cobs, output_cobs, pdo_length
from hal.can.setup import Cork, cork, host_heartbeat_ticks

CAN_CONFIG = "config/can-emulated.yaml"
FLOOR_CAN_MEDIAN_RATIO = 1.3
FLOOR_CAN_P99_RATIO = 1.5
TICKS = 10_000
ROUNDS, ROUND_WARM_TICKS = 5, 20
LONG_CALL_US, LONG_BUSY_US = 200.0, 20.0
EMULATOR_OPTIONS = tuple(os.environ.get("STEWARTD_CAN_EMULATOR", "--rt-priority 70").split())
REALTIME_EMULATOR_OPTIONS = tuple(
    os.environ.get("STEWARTD_CAN_REALTIME_EMULATOR", "--poll").split()
)
"""The real-time comparison's emulator spins (``--poll``, SCHED_OTHER: a spinning SCHED_FIFO
task is throttled 50 ms a second): a sleeping one is woken by every SYNC, an IPI from the
loop's CPU that only the loop pieces pay and no hardware costs. Override to compare."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rig_file_on_port(config_path: str, port: int) -> Path:
    """A copy of the emulated CAN rig file serving on ``port``."""
    text = Path(config_path).read_text()
    config = load(config_path)
    text = text.replace(f"port: {config.hal.params.port}", f"port: {port}", 1)
    fd, name = tempfile.mkstemp(prefix="stewartd-can-", suffix=".yaml")
    os.close(fd)
    path = Path(name)
    path.write_text(text)
    return path


def start_emulator(
    rig_file: Path, cpu: int | None = 0, extra: tuple[str, ...] = ()
) -> subprocess.Popen:
    """``stewartd emulate can`` in a child process; returns once it listens."""
    cmd = [sys.executable, "-m", "controller.cli", "emulate", "can", "--config", str(rig_file),
           *extra] + ([] if cpu is None else ["--cpu", str(cpu)])  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    line = proc.stdout.readline()
    if "socketcand on" not in line:
        proc.kill()
        raise RuntimeError(f"the CAN emulator did not start: {line.strip()}")
    return proc


def _paced_ticks(ticks: int, loop: LoopConfig) -> Iterator[int]:
    """0 … ``ticks`` − 1, each yielded at its deadline on the loop's own clock, as the loop
    paces: absolute deadlines, ``RealClock``'s sleep then spin, missed deadlines skipped (a
    catch-up burst would leave the nodes no time to answer)."""
    period = round(loop.period_s * 1e9)
    real = RealClock(loop.spin_s)
    deadline = real.now_ns() + period
    for k in range(ticks):
        real.wait_until(deadline)
        yield k
        deadline += period
        now = real.now_ns()
        if now >= deadline:
            deadline += ((now - deadline) // period + 1) * period


def _paced(backend: CanBackend, ticks: int, loop: LoopConfig) -> tuple[np.ndarray, ...]:
    """(read s, write s, statuses) of ``ticks`` ticks paced as the loop (:func:`_paced_ticks`)."""
    volts, valves = np.zeros(6), np.array(backend.rig.valve_null_v)
    reads, writes, status = np.empty(ticks), np.empty(ticks), np.empty(ticks, dtype=np.int64)
    clock = time.perf_counter_ns
    for k in _paced_ticks(ticks, loop):
        t0 = clock()
        r = backend.read(volts)
        t1 = clock()
        w = backend.write(valves)
        t2 = clock()
        reads[k], writes[k], status[k] = t1 - t0, t2 - t1, int(r | w)
    return reads * 1e-9, writes * 1e-9, status


def _long_calls(backend: CanBackend, ticks: int, loop: LoopConfig) -> str:
    """How often a read or a write takes over :data:`LONG_CALL_US`, in ``ticks`` paced ticks
    that also busy-wait :data:`LONG_BUSY_US` before the read: the machine's own stalls land
    in that wait as often as its share of the tick's time says; a call that is long more
    often than that is long of itself (its system calls), not by a stall of the VM."""
    volts, valves = np.zeros(6), np.array(backend.rig.valve_null_v)
    cost = np.empty((ticks, 3))
    clock, busy = time.perf_counter_ns, LONG_BUSY_US * 1e3
    for k in _paced_ticks(ticks, loop):
        t0 = clock()
        while clock() - t0 < busy:
            pass
        t1 = clock()
        backend.read(volts)
        t2 = clock()
        backend.write(valves)
        cost[k] = (t1 - t0, t2 - t1, clock() - t2)
    long = np.count_nonzero(cost > LONG_CALL_US * 1e3, axis=0)
    medians = np.median(cost, axis=0)
    share = medians / medians.sum()
    return (f"  calls over {LONG_CALL_US:g} µs in {ticks} paced ticks: read {long[1]}, write "
            f"{long[2]}, a {LONG_BUSY_US:g} µs busy wait before them {long[0]} (medians' "
            f"shares of the time {share[1]:.0%}, {share[2]:.0%}, {share[0]:.0%})")  # fmt: skip


def _rounds(backend: CanBackend, ticks: int, config: RigConfig) -> list[tuple[np.ndarray, ...]]:
    """(reads, writes, statuses, bare, stock) of :data:`ROUNDS` rounds, each the backend's
    ticks (:func:`_paced`) then the bare client's (:func:`_bare_ticks`), ``ticks`` of each
    in all: the VM's speed drifts by half within minutes, and both sides see the same drift.
    A few unmeasured ticks of the backend start each round, after the bare client took the
    frames."""
    bus, params, loop = backend.bus, config.hal.params, config.loop
    corked = cork(bus, params)
    out = []
    for _ in range(ROUNDS):
        _paced(backend, ROUND_WARM_TICKS, loop)
        reads, writes, status = _paced(backend, ticks // ROUNDS, loop)
        bare, stock = _bare_ticks(bus, params, ticks // ROUNDS, loop, corked)
        out.append((reads, writes, status, bare, stock))
    return out


def _bare_ticks(
    bus: can.BusABC, params: CanParams, ticks: int, loop: LoopConfig, cork: Cork | None
) -> tuple[np.ndarray, np.ndarray]:
    """Seconds per tick of the client alone (receive until empty, send the RPDOs and SYNC),
    in alternate ticks: as the backend sends them (one segment through ``cork``, where
    given), and as python-can's own ``tcp_tune`` would (TCP_QUICKACK after every send and
    receive, a segment per frame; the client's private flag, switched on for those ticks
    only). The second is all NaN where the client has no such flag."""
    frames = [can.Message(arbitration_id=cob, is_extended_id=False, data=bytes(n))
              for cob, n in _rpdo_lengths(params)]  # fmt: skip
    frames.append(can.Message(arbitration_id=params.sync_cob_id, is_extended_id=False))
    beat = can.Message(arbitration_id=0x700 + params.host_node_id, is_extended_id=False,
                       data=b"\x05")  # fmt: skip
    beat_every = host_heartbeat_ticks(params, loop.period_s)
    flag = "_SocketCanDaemonBus__tcp_tune"
    stock = hasattr(bus, flag)
    costs, clock = np.empty(ticks), time.perf_counter_ns
    try:
        for k in _paced_ticks(ticks, loop):
            ours = k % 2 == 0 or not stock
            if stock:
                setattr(bus, flag, not ours)
            t0 = clock()
            while bus.recv(0.0) is not None:
                pass
            if ours and cork is not None:
                cork.hold()
            for frame in frames:
                bus.send(frame, timeout=0.0)
            if k % beat_every == 0:
                bus.send(beat, timeout=0.0)
            if ours and cork is not None:
                cork.release()
            costs[k] = clock() - t0
    finally:
        if stock:
            setattr(bus, flag, False)
    costs *= 1e-9
    return (costs[0::2], costs[1::2]) if stock else (costs, np.full(1, np.nan))


def _ratios(a: np.ndarray, b: np.ndarray) -> str:
    return (f"{np.median(a) / np.median(b):.2f} median, "
            f"{np.percentile(a, 99) / np.percentile(b, 99):.2f} p99")  # fmt: skip


def _rpdo_lengths(params: CanParams) -> list[tuple[int, int]]:
    return [(cob, pdo_length(params, cob, inputs=False)) for cob in output_cobs(params)]


def _baseline(bus: can.BusABC) -> list[str]:
    frame = can.Message(arbitration_id=0x6F0, is_extended_id=False, data=bytes(8))
    sends = time_calls(lambda k: bus.send(frame), 2000)
    recvs = time_calls(lambda k: bus.recv(0.0), 2000)
    return [
        timing_line("baseline: bus.send of one 8-byte frame", sends),
        timing_line("baseline: bus.recv(0) with nothing queued", recvs),
    ]


def _socketcand_case(config_path: str, ticks: int) -> tuple[list[str], np.ndarray, int]:
    port = _free_port()
    rig_file = _rig_file_on_port(config_path, port)
    config = load(rig_file)
    emulator = start_emulator(rig_file, extra=EMULATOR_OPTIONS)
    try:
        backend = CanBackend(config.hal.params, rig_io(config))
        backend.open()
        backend.enable()
        report = rt.enter_realtime(config.loop)
        try:
            _paced(backend, 500, config.loop)
            rounds = _rounds(backend, ticks, config)
            events = _event_counts(backend.errors())
            long_calls = _long_calls(backend, ticks, config.loop)
            lines = _baseline(backend.bus)
        finally:
            rt.thaw_gc()
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            backend.close()
    finally:
        emulator.terminate()
        emulator.wait(10)
        rig_file.unlink()
    reads, writes, status, bare, stock = (np.concatenate(r) for r in zip(*rounds, strict=True))
    faulty = int(np.count_nonzero(status & ~int(Status.NOT_ENABLED)))
    setup = "; ".join(report.warnings) or "SCHED_FIFO, mlockall, affinity, gc frozen"
    per_round = ", ".join(
        f"{np.median(r + w) * 1e6:.0f} / {np.median(b) * 1e6:.0f}" for r, w, _, b, _ in rounds
    )
    lines += [
        f"  the ticks run as the loop does ({setup})",
        timing_line("can read (socketcand, 2 TPDOs + heartbeats)", reads),
        timing_line("can write (socketcand, 3 RPDOs + SYNC)", writes),
        timing_line("can read + write per tick (socketcand)", reads + writes),
        timing_line("baseline: bare client, a tick's frames", bare),
        f"  backend / bare client per tick: {_ratios(reads + writes, bare)}",
        f"  medians per round, backend / bare client (µs): {per_round}",
        timing_line("reference: bare client, python-can's tcp_tune", stock),
        f"  bare client (alternate ticks), python-can's tcp_tune / ours: {_ratios(stock, bare)}",
        long_calls,
    ]
    lines += [f"  last events: {count} × {text}" for text, count in events]
    return lines, reads + writes, bare, faulty


def _event_counts(errors: list[str]) -> list[tuple[str, int]]:
    """The backend's recorded events without their tick, counted (the last 64 only)."""
    counts: dict[str, int] = {}
    for line in errors:
        text = line.split(": ", 1)[-1]
        counts[text] = counts.get(text, 0) + 1
    return sorted(counts.items(), key=lambda item: -item[1])


def _virtual_case(config: RigConfig, ticks: int) -> list[str]:
    fields = {k: v for k, v in config.hal.params.__dict__.items() if k not in ("host", "port")}
    params = CanParams(**{**fields, "interface": "virtual", "channel": "bench-can"})
    peer = VirtualPeer(params, plant_for(config))
    backend = CanBackend(params, rig_io(config))
    with peer.serving():
        backend.open()
    backend.enable()
    volts, valves = np.zeros(6), np.array(backend.rig.valve_null_v)
    reads, writes = np.empty(ticks), np.empty(ticks)
    clock = time.perf_counter_ns
    gc.collect()
    gc.disable()
    for k in range(ticks):
        peer.pump()
        t0 = clock()
        backend.read(volts)
        t1 = clock()
        backend.write(valves)
        reads[k], writes[k] = t1 - t0, clock() - t1
    gc.enable()
    own = _own_cost(backend, ticks)
    backend.close()
    peer.close()
    return [
        timing_line(
            "reference: read + write per tick (virtual bus, lockstep, not real-time)",
            (reads + writes) * 1e-9,
        ),
        timing_line("reference: the backend alone, a null bus", own),
    ]


class _NullBus:
    """Stands in for the bus: sends go nowhere, receives hand out what ``queue`` holds."""

    def __init__(self) -> None:
        self.queue: list[can.Message] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self.queue.pop() if self.queue else None


def _own_cost(backend: CanBackend, ticks: int) -> np.ndarray:
    """Seconds per tick of the backend's own Python work: the same read and write, on a
    bus that costs nothing, every TPDO there each tick and the heartbeats when due."""
    p: CanParams = backend.params
    tpdos = [can.Message(arbitration_id=cob, is_extended_id=False, data=bytes(n))
             for cob, n in ((c, pdo_length(p, c, inputs=True)) for c in input_cobs(p))]  # fmt: skip
    beats = [can.Message(arbitration_id=0x700 + n.node_id, is_extended_id=False, data=b"\x05")
             for n in p.nodes]  # fmt: skip
    every = max(1, round(p.heartbeat_period_s / backend.rig.period_s))
    bus, real = _NullBus(), backend.bus
    backend.bus = bus
    volts, valves = np.zeros(6), np.array(backend.rig.valve_null_v)
    costs, clock = np.empty(ticks), time.perf_counter_ns
    gc.collect()
    gc.disable()
    try:
        for k in range(ticks):
            bus.queue[:] = tpdos[::-1] + (beats if k % every == 0 else [])
            t0 = clock()
            backend.read(volts)
            backend.write(valves)
            costs[k] = clock() - t0
    finally:
        gc.enable()
        backend.bus = real
    return costs * 1e-9


def measure_can(args: argparse.Namespace) -> bool:
    """The CAN section: print the timings and floors; True when met."""
    config = load(args.can_config)
    print(f"can: CanBackend ({config.hal.params.preset}) against stewartd emulate can over "
          f"socketcand on 127.0.0.1, {TICKS} ticks at {config.loop.rate_hz:g} Hz")  # fmt: skip
    print(f"  {CanBackend(config.hal.params, rig_io(config)).bus_load().text()}")
    lines, per_tick, bare, faulty = _socketcand_case(args.can_config, TICKS)
    for line in lines + _virtual_case(config, 2000):
        print(line)
    print(f"  ticks with a fault bit (late or missing TPDO, ...): {faulty} of {TICKS}")
    median = float(np.median(per_tick) / np.median(bare))
    p99 = float(np.percentile(per_tick, 99) / np.percentile(bare, 99))
    ok = median <= FLOOR_CAN_MEDIAN_RATIO and p99 <= FLOOR_CAN_P99_RATIO
    floor = (f"≤ {FLOOR_CAN_MEDIAN_RATIO:g}× the bare client median, "
             f"≤ {FLOOR_CAN_P99_RATIO:g}× p99")  # fmt: skip
    print(f"  floor can read + write per tick {floor}: {'met' if ok else 'NOT met'} "
          f"({median:.2f}× / {p99:.2f}×)")  # fmt: skip
    if args.realtime > 0:
        ok &= realtime_can(args.can_config, args.realtime, args.chunk)
    return ok


def realtime_can(
    config_path: str,
    seconds: float,
    chunk_s: float,
    idle_s: float = backend_realtime.IDLE_SAMPLE_S,
) -> bool:
    """The loop on CAN against the machine alone (:mod:`.backend_realtime`), ``stewartd
    emulate can --poll`` (the other CPU) running throughout; True when met. ``idle_s``: the
    emulator's own share sampled that long first."""
    rig_file = _rig_file_on_port(config_path, _free_port())
    try:
        emulator = start_emulator(rig_file, extra=REALTIME_EMULATOR_OPTIONS)
        try:
            ok = backend_realtime.compare("can", rig_file, seconds, chunk_s, emulator.pid, idle_s)
        finally:
            emulator.terminate()
            out = emulator.communicate(timeout=60)[0]
    finally:
        rig_file.unlink()
    for line in out.strip().splitlines()[-5:] or ["no output"]:
        print(f"  emulator: {line}")
    return ok
