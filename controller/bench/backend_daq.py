"""The DAQ section of ``stewartd bench backends`` (:mod:`controller.bench.backends`).

Floors on this machine: DAQ read and write
≤ 25 µs median and ≤ 60 µs p99; exit status 1 if one is not met.

daq: :class:`~hal.daq.DaqBackend` on the emulated PCI-1710 + PCI-1723 (``transfer: split``,
one ``comedi_do_insnlist`` in ``read`` and one in ``write``), and on one emulated card with
``transfer: combined`` (the tick's only list, in ``write``). Baseline in the same run: one
bare ctypes call into the same library (``comedi_get_n_subdevices``), what any comedilib
call costs from Python. Paced (one call a period after the loop's sleep and spin, under its
real-time set-up, what the loop sees): DAQ read, DAQ write and the simulated rig's read (the
baseline: no ctypes, no card) take turns tick by tick, so that all three meet the same VM
stalls and cold caches; the floor holds the DAQ calls, the baseline says how much of their
p99 any call pays on this machine. The emulated library does no I/O: its read of six channels
takes about 1.6 µs, where the PCI-1710's driver spends about 15–20 µs a channel on port
accesses and the conversion, so these figures say nothing about the rig. ``ai_samples: 2``
(two conversions a channel, the mux settled) is timed beside ``1``, and the rig file's
open-wire probe (four more conversions a read) beside none.

``--device`` (on the rig PC): the rig file's own cards through the system comedilib
(``--daq-config /etc/stewartd/rig.yaml``), ``ai_samples`` 1 and 2, the valves held at their
null and the enable line low throughout (run it with the pump off all the same). Floor: read
plus write p99 within :data:`DEVICE_BUDGET` of the loop period.

``--realtime S`` (daq): the real-time comparison of the issue (:mod:`.backend_realtime`, the
same for every backend) with ``stewartd emulate daq`` running in another process throughout:
the loop on the DAQ backend and the machine alone, S s each in alternating ``--chunk`` pieces
(the emulator steps its plant on the clock in both, so the burner that stands in for what the
loop adds to an emulator's work stays off); met when the loop misses no more deadlines than
the machine alone in total.
"""

from __future__ import annotations

import argparse
import ctypes
import multiprocessing
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from controller.bench import backend_realtime, timing
from controller.bench.measure import time_calls, timing_line
from controller.config.backend import rig_io
from controller.config.load import load
from controller.emulate.daq import EmulatedRig
from controller.loop import rt
from controller.loop.clock import RealClock
from hal.base import HalError
from hal.daq import DaqBackend, DaqParams, DioLine
from hal.daq.emulator import DEFAULT_LIBRARY, build_library
from hal.sim import SimBackend, SimParams

DAQ_CONFIG = "config/daq-emulated.yaml"
FLOOR_DAQ_MEDIAN_US = 25.0
FLOOR_DAQ_P99_US = 60.0
CALLS = 20_000
PACED_CALLS = 5_000
DEVICE_CALLS = 5_000
DEVICE_BUDGET = 0.3
"""Of the loop period, what the card's read and write may take together (p99) on the rig."""


def _scratch() -> Path:
    shm = Path("/dev/shm")
    return Path(tempfile.mkdtemp(prefix="stewartd-bench-", dir=shm if shm.is_dir() else None))


def _daq_case(config, where: Path, label: str, **params) -> tuple[list[str], list[np.ndarray]]:
    """Open the backend on emulated cards in ``where``; time read and write."""
    daq = replace(config.hal.params, **params)
    config = replace(config, hal=replace(config.hal, params=daq))
    rig = EmulatedRig(config)
    backend = DaqBackend(daq, rig_io(config))
    backend.open()
    backend.enable()
    volts, valves = np.zeros(6), np.zeros(6)
    try:
        for _ in range(1000):
            backend.read(volts)
            backend.write(valves)
        reads = time_calls(lambda k: backend.read(volts), CALLS)
        writes = time_calls(lambda k: backend.write(valves), CALLS)
    finally:
        backend.close()
        rig.close()
    lines = [
        timing_line(f"daq read ({label})", reads),
        timing_line(f"daq write ({label})", writes),
    ]
    return lines, [reads, writes]


def _paced(
    fns: tuple[Callable[[], object], ...], count: int, clock, period_ns: int
) -> list[np.ndarray]:
    """Durations (s) of each of ``fns``, ``count`` calls each, one call a period at a deadline
    ``clock`` waited for (as a tick), taking turns: tick k calls ``fns[k % len(fns)]``, so
    every one sees the same stretch of the machine's time (its stalls, its cache state)."""
    out = np.empty((len(fns), count))
    now = time.perf_counter_ns
    deadline = time.monotonic_ns() + period_ns
    for k in range(count * len(fns)):
        clock.wait_until(deadline)
        deadline += period_ns
        fn = fns[k % len(fns)]
        t0 = now()
        fn()
        out[k % len(fns), k // len(fns)] = now() - t0
    return list(out * 1e-9)


def _paced_child(config_path: str, where: str, count: int, conn) -> None:
    """In a fresh process with the loop's real-time set-up: DAQ read, DAQ write and the sim's
    read (the baseline), taking turns one call a period after the loop's sleep-then-spin."""

    config = load(config_path)
    daq = replace(config.hal.params, device=f"{where}/pci1710", ao_device=f"{where}/pci1723")
    config = replace(config, hal=replace(config.hal, params=daq))
    rig = EmulatedRig(config)
    backend = DaqBackend(daq, rig_io(config))
    sim = SimBackend(SimParams(), rig_io(config))
    backend.open()
    backend.enable()
    sim.open()
    report = rt.enter_realtime(config.loop)
    clock, period = RealClock(config.loop.spin_s), round(config.loop.period_s * 1e9)
    volts, valves = np.zeros(6), np.zeros(6)
    calls = (lambda: backend.read(volts), lambda: backend.write(valves), lambda: sim.read(volts))
    try:
        result = _paced(calls, count, clock, period)
    finally:
        rt.thaw_gc()
        backend.close()
        rig.close()
    conn.send((result, list(report.warnings)))


def _paced_daq(config_path: str, where: Path, count: int) -> tuple[list[np.ndarray], list[str]]:
    ctx = multiprocessing.get_context("spawn")
    here, there = ctx.Pipe()
    proc = ctx.Process(target=_paced_child, args=(config_path, str(where), count, there))
    proc.start()
    result = here.recv()
    proc.join()
    return result


def measure_device(config_path: str) -> bool:
    """``--device``: read and write on the rig file's real cards, valves at null; True if met."""
    config = load(config_path)
    p = config.hal.params
    if not isinstance(p, DaqParams) or "/" in p.library:
        where = p.library if isinstance(p, DaqParams) else config.hal.backend
        print(f"daq --device: {config_path} must name real cards through the system comedilib "
              f"(hal.backend daq, hal.daq.library a name), not {where!r}")  # fmt: skip
        return False
    print(f"daq --device: {p.device} and {p.output_device} ({config_path}); valves at null and "
          "the enable line low throughout, but run it with the pump off")  # fmt: skip
    try:
        return all([_device_case(config, samples) for samples in (1, 2)])
    except HalError as exc:
        print(f"daq --device: {exc}")
        return False


def _device_case(config, samples: int) -> bool:
    """Time ``ai_samples`` = ``samples`` reads and null writes on the cards; print; True if met."""
    daq = replace(config.hal.params, ai_samples=samples)
    backend = DaqBackend(daq, rig_io(config))
    null, volts, period_us = (
        np.array(backend.rig.valve_null_v),
        np.zeros(6),
        config.loop.period_s * 1e6,
    )
    backend.open()
    backend.enable()  # write() then sends the null vector; set_safety_output is never called
    try:
        reads = time_calls(lambda k: backend.read(volts), DEVICE_CALLS)
        writes = time_calls(lambda k: backend.write(null), DEVICE_CALLS)
    finally:
        backend.close()
    print(f"  {backend.board}, ai_samples {samples}:")
    print(timing_line(f"  daq read ({samples} a channel)", reads, width=44))
    print(timing_line("  daq write (null)", writes, width=44))
    conversions = 6 * samples + (4 if daq.probe_channel is not None else 0)
    per_channel = float(np.median(reads)) * 1e6 / conversions
    tick_p99 = float(np.percentile(reads, 99) + np.percentile(writes, 99)) * 1e6
    met = tick_p99 <= DEVICE_BUDGET * period_us
    print(f"  {per_channel:.1f} µs a conversion (median, {conversions} a read); read + write "
          f"p99 {tick_p99:.0f} µs, "
          f"budget {DEVICE_BUDGET * period_us:.0f} µs of the {period_us:.0f} µs period: "
          f"{'met' if met else 'NOT met'}")  # fmt: skip
    return met


def measure_daq(args: argparse.Namespace) -> bool:
    """The DAQ section: print the timings and floors; True when met."""
    if getattr(args, "device", False):
        return measure_device(args.daq_config)
    config = load(args.daq_config)
    library = str(build_library(DEFAULT_LIBRARY).resolve())
    where = _scratch()
    print(f"daq: DaqBackend on the emulated cards ({library}), {CALLS} calls each")
    lib = ctypes.CDLL(library)
    noop = lib.comedi_get_n_subdevices
    noop.argtypes, noop.restype = [ctypes.c_void_p], ctypes.c_int
    handle = ctypes.c_void_p(None)
    base = time_calls(lambda k: noop(handle), CALLS)
    print(timing_line("baseline: one bare ctypes call", base))
    two_cards = {"library": library, "device": str(where / "pci1710")}
    two_cards["ao_device"] = str(where / "pci1723")
    split_lines, split = _daq_case(config, where, "split, 2 cards", **two_cards)
    settled_lines, _ = _daq_case(
        config, where, "split, 2 samples a channel", ai_samples=2, **two_cards
    )
    bare_lines, _ = _daq_case(
        config, where, "split, no open-wire probe", probe_channel=None, **two_cards
    )
    combined_lines, combined = _daq_case(
        config,
        where,
        "combined, 1 card",
        library=library,
        device=str(where / "card"),
        ao_device=None,
        ao_subdevice=1,
        transfer="combined",
        safety_output=DioLine(subdevice=2, channel=0),
        heartbeat_output=DioLine(subdevice=2, channel=1),
    )
    for line in split_lines + bare_lines + settled_lines + combined_lines:
        print(line)
    print("  note: the emulated card does no I/O; on the PCI-1710 the driver takes about 15-20 µs "
          "a channel (port accesses and the conversion), so measure the rig's own cards with "
          "--device on the rig PC")  # fmt: skip
    rig_file = _emulated_rig_file(args.daq_config, where)
    paced, warnings = _paced_daq(str(rig_file), where, PACED_CALLS)
    rig_file.unlink()
    print(f"  paced as in the loop (one call a period after its sleep and spin, real-time "
          f"set-up{': ' + '; '.join(warnings) if warnings else ''}; the three take turns, "
          "tick by tick):")  # fmt: skip
    for label, samples in zip(("daq read", "daq write", "baseline: sim read"), paced, strict=True):
        print(timing_line(f"  {label} (paced)", samples, width=44))
    print("  " + _beside_baseline(paced))
    b50 = float(np.median(base))
    tick_split = float(np.median(split[0]) + np.median(split[1]))
    tick_combined = float(np.median(combined[0]) + np.median(combined[1]))
    print(
        f"  read + write medians per tick: split {tick_split * 1e6:.2f} µs "
        f"({tick_split / b50:.0f}x the bare call), combined {tick_combined * 1e6:.2f} µs "
        f"({tick_combined / b50:.0f}x)"
    )
    floor = f"≤ {FLOOR_DAQ_MEDIAN_US:g} µs median, ≤ {FLOOR_DAQ_P99_US:g} µs p99"
    ok = _floor(f"floor daq read and write, back to back, {floor}", split + combined)
    ok &= _floor(f"floor daq read and write, paced, {floor}", paced[:2])
    os.rmdir(where)
    if args.realtime > 0:
        ok &= realtime_daq(args.daq_config, args.realtime, args.chunk)
    return ok


def _beside_baseline(paced: list[np.ndarray]) -> str:
    """The paced DAQ calls against the baseline measured in the same ticks: what the VM's
    cold caches and stalls cost any call (the baseline) and what the DAQ path adds."""
    base50, base99 = np.percentile(paced[2], [50, 99]) * 1e6
    cells = []
    for label, samples in zip(("read", "write"), paced[:2], strict=True):
        p50, p99 = np.percentile(samples, [50, 99]) * 1e6
        cells.append(f"{label} {p50 - base50:+.1f} / {p99 - base99:+.1f} µs")
    return f"paced, beyond the baseline (median / p99): {', '.join(cells)}"


def _floor(text: str, samples: list[np.ndarray]) -> bool:
    ok = True
    for s in samples:
        p50, p99 = np.percentile(s, [50, 99]) * 1e6
        ok &= p50 <= FLOOR_DAQ_MEDIAN_US and p99 <= FLOOR_DAQ_P99_US
    print(f"  {text}: {'met' if ok else 'NOT met'}")
    return ok


def _emulated_rig_file(config_path: str, where: Path) -> Path:
    """A copy of the DAQ rig file with its cards in ``where`` and the library's full path."""
    text = Path(config_path).read_text()
    text = text.replace(str(DEFAULT_LIBRARY), str(build_library(DEFAULT_LIBRARY).resolve()))
    text = text.replace("/dev/shm/stewartd-daq-", f"{where}/card-")
    path = where / "daq-emulated.yaml"
    path.write_text(text)
    return path


def _start_emulator(rig_file: Path, params) -> subprocess.Popen | None:
    """``stewartd emulate daq`` on ``rig_file`` in another process, once its cards exist."""
    cmd = [sys.executable, "-m", "controller.cli", "emulate", "daq", "--config", str(rig_file)]
    emulator = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    end = time.monotonic() + 30.0
    while not (os.path.exists(params.device) and os.path.exists(params.output_device)):
        if time.monotonic() > end or emulator.poll() is not None:
            emulator.kill()
            return None
        time.sleep(0.05)
    return emulator


def realtime_daq(
    config_path: str,
    seconds: float,
    chunk_s: float,
    idle_s: float = backend_realtime.IDLE_SAMPLE_S,
) -> bool:
    """The loop on the emulated DAQ against the machine alone (:mod:`.backend_realtime`),
    ``stewartd emulate daq`` running throughout; True when met. ``idle_s``: the emulator's
    own share sampled that long first."""
    where = _scratch()
    rig_file = _emulated_rig_file(config_path, where)
    timing.start_children()  # the fork server imports while the emulator starts
    emulator = _start_emulator(rig_file, load(rig_file).hal.params)
    try:
        if emulator is None:
            print("daq real time: the DAQ emulator did not start")
            return False
        try:
            return backend_realtime.compare("daq", rig_file, seconds, chunk_s, emulator.pid, idle_s)
        finally:
            emulator.terminate()
            emulator.wait(10)
    finally:
        rig_file.unlink()
        os.rmdir(where)
