"""``stewartd bench timing``: the loop in real time on the simulated rig, against the machine.

Runs the whole loop (sim backend, law, supervisor, telemetry into a shared region) in a
child process, engaged and playing the demo motion over and over:

1. baseline: no real-time set-up, plain relative ``time.sleep`` to each deadline, gc on;
2. real time: :func:`controller.loop.rt.enter_realtime` (SCHED_FIFO, mlockall, affinity, timer
   slack 1 ns, gc frozen) and the absolute-deadline sleep plus spin of ``RealClock``;
3. the machine alone, as long as the real-time run: the same real-time set-up and clock in a
   child with a busy wait as long as a tick and none of our code. Its misses and wake
   latency are what this machine gives any real-time process.

Prints missed deadlines, overruns, wake latency p50/p99/p99.9/max, tick compute p50/p99
(excluding the simulated plant, which runs inside the backend's ``write``), per-stage times,
and the fuzzy inference cost of the compiled FIS beside pyfuzzylite evaluating the same
system (the optional ``bench`` extra), as a ratio measured in the same run. Floors: the
loop's misses ≤ the machine alone's and its wake p99.9 ≤ the machine alone's (a VM that
stalls cannot give zero misses; an isolated core of a rig PC can, where both are 0); wake
p99 ≤ 20 µs; compute p99 ≤ 150 µs; and, as ratios to six compiled-FIS evaluations timed in
the same run (before and after the real-time run), tick compute p50 ≤ 5× and the law stage's
mean ≤ 2× (issue 26 §7). Its last line says MET or NOT MET; exit status 1 if one is not met.

Where the law's time goes, in the same run: fuzzy_mrac's Python passes one by one beside its
compiled tick on the demo's inputs (:mod:`controller.bench.law_passes`), and
``--reference-seconds`` (10 s; 0 skips) of the real-time loop again with every kernel's
Python form (law.py's passes, the pressure feedback, the supervisor's checks, the kinematics,
the shapers, the telemetry row and statistics), whose two ratios and stage means are the
before of the compiled kernels (printed, not judged).

``--sweep`` then runs the loop and the machine alone at 1, 2, 4 and 8 kHz (20 s each, spin
scaled to 0.3 of the period, as the 300 µs of the 1 kHz default) and gives the highest rate
whose misses stay within the machine-alone figure. ``--out DIR`` writes ``timing.json`` and
``timing.png`` (histograms of wake latency and tick compute; matplotlib, the ``plot`` extra).
SCHED_FIFO needs root, CAP_SYS_NICE or LimitRTPRIO; mlockall needs CAP_IPC_LOCK or
LimitMEMLOCK; without them the real-time runs degrade to the baseline and say so.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import multiprocessing.forkserver
import os
import resource
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from controller.bench.law_passes import law_passes, print_passes
from controller.bench.measure import time_calls
from controller.bench.paper import machine, save_small_png
from controller.config.backend import make_backend
from controller.config.fuzzy_tables import FuzzyTables
from controller.config.load import load
from controller.config.records import ConfigError, RigConfig
from controller.ipc.protocol import Command, FaultCode, LoopState
from controller.ipc.region import Shared
from controller.ipc.stats import _COMPUTE, _STAGE_HIST, _WAKE, WAKE_BINS, percentile_us
from controller.law.fuzzy import CompiledFis
from controller.law.fuzzy_mrac.law import FuzzyMracChannels
from controller.loop import rt
from controller.loop.clock import RealClock
from controller.loop.cycle import Loop
from controller.rig.motions import MOTION_NAMES
from hal.schema import N_CHANNELS

FLOOR_WAKE_P99_US = 20.0
FLOOR_COMPUTE_P99_US = 150.0
FLOOR_TICK_PER_FIS = 5.0
"""Tick compute p50 (plant excluded) at most this many compiled-FIS medians (issue 26 §7)."""
FLOOR_LAW_PER_FIS = 2.0
"""The law stage's mean at most this many compiled-FIS medians (issue 26 §7)."""
SWEEP_RATES_HZ = (1000.0, 2000.0, 4000.0, 8000.0)
SWEEP_SECONDS = 20.0
SPIN_FRACTION = 0.3
REST_S = 1.0
"""An ``at_rest`` run holds at home this long before it ends: a loop that exits mid-motion
leaves an emulated platform coasting on its valves' leak, and the next run would engage from
wherever it swayed to."""
_MODULE = "controller.bench.timing"
"""What the fork server imports before it forks a child (:func:`_context`)."""
_HZ = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100  # /proc/stat tick


class SleepClock:
    """The baseline: relative ``time.sleep`` to the deadline, no spin."""

    lockstep = False

    def __init__(self) -> None:
        self.now_ns = time.monotonic_ns

    def wait_until(self, deadline_ns: int) -> None:
        delay = deadline_ns - time.monotonic_ns()
        if delay > 0:
            time.sleep(delay * 1e-9)


def at_rate(config: RigConfig, rate_hz: float | None, spin_s: float | None) -> RigConfig:
    """``config`` at another loop rate and/or spin (the spin check of the loop section holds)."""
    loop = config.loop
    return replace(
        config,
        loop=replace(
            loop,
            rate_hz=loop.rate_hz if rate_hz is None else rate_hz,
            spin_s=loop.spin_s if spin_s is None else spin_s,
        ),
    )


def _child(
    config_path: str,
    shared_name: str,
    seconds: float,
    realtime: bool,
    rate_hz: float | None,
    spin_s: float | None,
    at_rest: bool,
    reference_law: bool,
    conn: Any,
) -> None:
    """Loop process of one run: engage, repeat the demo, stop after ``seconds`` (with
    ``at_rest``, only demos that end :data:`REST_S` before then: the rig is home and still;
    with ``reference_law``, every kernel of the tick runs its Python form: fuzzy_mrac
    law.py's passes, not its compiled tick, and the checks, kinematics, shapers and telemetry
    theirs)."""

    shared = Shared.attach(shared_name)
    config = at_rate(load(config_path), rate_hz, spin_s)
    clock: Any = RealClock(config.loop.spin_s) if realtime else SleepClock()
    channels = None
    if reference_law and config.controller.law == "fuzzy_mrac":
        channels = FuzzyMracChannels.from_config(config)
        channels.reset([0.0] * N_CHANNELS)
    loop = Loop(config, make_backend(config), clock, shared=shared, channels=channels,
                compiled=not reference_law)  # fmt: skip
    demo = MOTION_NAMES.index("demo")
    info: dict[str, Any] = {"fifo": False, "mlockall": False, "warnings": []}
    try:
        if realtime:
            report = rt.enter_realtime(config.loop)
            info.update(fifo=report.fifo, mlockall=report.locked, warnings=list(report.warnings))
            shared.mark_started(report.complete, False)
        else:
            shared.mark_started(False, False)
        loop.request(Command.ENGAGE)
        chunk = round(config.loop.rate_hz / 10)
        last_start_s = seconds - (loop.seq.motions[demo].duration_s + REST_S if at_rest else 0.0)
        for k in range(round(seconds * 10)):
            idle = loop.seq.motion < 0 and loop.fault == FaultCode.NONE
            if idle and k / 10 <= last_start_s:
                loop.request(Command.PLAY, demo)
            loop.run(max_ticks=chunk)
    finally:
        rt.thaw_gc()
        fault = int(loop.fault)
        info["fault"] = None if fault == FaultCode.NONE else (
            f"{loop.supervisor.describe()}; the loop in {LoopState(loop.seq.state).name} at "
            f"{loop.t_s:.3f} s"
        )  # fmt: skip
        loop.close()
        shared.close()
        info["cpu_s"] = _cpu_self_s()
        conn.send(info)


def _bare_child(
    config_path: str,
    seconds: float,
    busy_us: float,
    rate_hz: float | None,
    spin_s: float | None,
    conn: Any,
) -> None:
    """The machine alone: the same real-time set-up and clock, a busy wait for the tick.

    No backend, law or shared memory: misses here are the machine's, not the loop's. Wake
    latency goes into 1 µs bins, as the loop's.
    """

    config = at_rate(load(config_path), rate_hz, spin_s)
    rt.enter_realtime(config.loop)
    clock = RealClock(config.loop.spin_s)
    period, busy = round(config.loop.period_s * 1e9), round(busy_us * 1e3)
    hist = [0] * WAKE_BINS
    top = WAKE_BINS - 1
    now, misses, overruns, worst, ticks = time.monotonic_ns, 0, 0, 0, 0
    deadline = now() + period
    for _ in range(round(seconds * 1e9 / period)):
        clock.wait_until(deadline)
        start = now()
        late = start - deadline
        worst = max(worst, late)
        hist[min(late // 1000, top)] += 1
        ticks += 1
        while now() - start < busy:
            pass
        deadline += period
        end = now()
        if end >= deadline:
            skipped = (end - deadline) // period + 1
            misses += skipped
            overruns += 1
            deadline += skipped * period
    rt.thaw_gc()
    conn.send({"ticks": ticks, "misses": misses, "overruns": overruns, "worst_us": worst / 1e3,
               "hist": hist, "cpu_s": _cpu_self_s()})  # fmt: skip


def _context() -> Any:
    """The children's start method: a fork server that imported this module once, so each
    child forks ready (a spawned child imported the loop, the law and this module again:
    ~0.5 CPU-s and as much wall a child). The server is a fresh single-threaded interpreter,
    so a child inherits no thread or state of the caller (a pytest worker, a bench); the
    child's CPU time therefore reaches the server's, not the caller's, RUSAGE_CHILDREN:
    every child sends its own (``cpu_s``)."""
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload([_MODULE])
    return ctx


def start_children() -> None:
    """Start the fork server of :func:`_context` now (idempotent): its one import of this
    module then overlaps the caller's own set-up (an emulator starting, an idle sample)
    instead of delaying the first child."""
    _context()
    multiprocessing.forkserver.ensure_running()


def _cpu_self_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _spawn(target: Any, args: tuple, timeout_s: float) -> Any:
    """Run ``target(*args, conn)`` in a child forked by the server of :func:`_context`; what
    it sent back."""
    ctx = _context()
    here, there = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=target, args=(*args, there))
    proc.start()
    there.close()
    result = here.recv() if here.poll(timeout_s) else None
    proc.join(10.0)
    if proc.is_alive():
        proc.kill()
        raise RuntimeError("benchmark child did not finish")
    if result is None or proc.exitcode != 0:
        raise RuntimeError(f"benchmark child failed with exit code {proc.exitcode}")
    return result


def bare(
    config_path: str,
    seconds: float,
    busy_us: float,
    rate_hz: float | None = None,
    spin_s: float | None = None,
) -> dict:
    """The machine alone (:func:`_bare_child`): ticks, misses, overruns (ticks that ended
    past the next deadline, as the loop counts them), wake percentiles, histogram and machine
    load (as :func:`measure`)."""
    args = (config_path, seconds, busy_us, rate_hz, spin_s)
    before = _cpu_jiffies()
    out = _spawn(_bare_child, args, seconds + 60.0)
    out.update(_load(before, _cpu_jiffies()))
    hist = np.array(out["hist"])
    out["wake_us"] = {
        "p50": percentile_us(hist, 50),
        "p99": percentile_us(hist, 99),
        "p99.9": percentile_us(hist, 99.9),
        "max": out["worst_us"],
    }
    return out


def _cpu_jiffies() -> tuple[int, int, int] | None:
    """(busy, idle, steal) jiffies of all CPUs from /proc/stat, or None off Linux."""
    try:
        with open("/proc/stat", encoding="ascii") as f:
            fields = [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    user, nice, system, idle, iowait, irq, softirq, steal = (fields + [0] * 8)[:8]
    return user + nice + system + irq + softirq, idle + iowait, steal


def machine_load(before: tuple | None, after: tuple | None) -> str:
    """How busy the machine was between two :func:`_cpu_jiffies` samples (for the report)."""
    if before is None or after is None:
        return "machine load: unknown"
    busy, idle, steal = (a - b for a, b in zip(after, before, strict=True))
    total = max(busy + idle + steal, 1)
    return (
        f"machine during the run: {100 * busy / total:.0f}% of all CPUs busy (this loop "
        f"included), {100 * steal / total:.1f}% ({steal / _HZ:.2f} CPU-s) stolen by the hypervisor"
    )


def _load(before: tuple | None, after: tuple | None) -> dict:
    """The run's ``load`` line, ``steal_s`` (the CPU-seconds the hypervisor took) and
    ``busy_s`` (CPU-seconds all CPUs were busy, every process included), each None off Linux."""
    if before is None or after is None:
        return {"load": machine_load(before, after), "steal_s": None, "busy_s": None}
    steal, busy = (after[2] - before[2]) / _HZ, (after[0] - before[0]) / _HZ
    return {"load": machine_load(before, after), "steal_s": steal, "busy_s": busy}


def measure(
    config_path: str,
    seconds: float,
    realtime: bool,
    rate_hz: float | None = None,
    spin_s: float | None = None,
    at_rest: bool = False,
    reference_law: bool = False,
) -> dict:
    """One loop run in a child: the stats summary, its raw histograms, set-up and load.
    ``at_rest``: leave the rig home and still at the end (:func:`_child`), for runs that
    follow one another on the same emulated rig; ``reference_law``: fuzzy_mrac's Python
    passes instead of its compiled tick."""
    with Shared.create(telemetry_rows=4096, event_slots=4096) as shared:
        before = _cpu_jiffies()
        args = (config_path, shared.name, seconds, realtime, rate_hz, spin_s, at_rest,
                reference_law)  # fmt: skip
        info = _spawn(_child, args, seconds + 60.0)
        words = np.array(shared.stats_block.words(), dtype=np.int64)
        out = shared.stats()
    out.update(info)
    out.update(_load(before, _cpu_jiffies()))
    out["wake_hist"] = words[_WAKE:_COMPUTE].tolist()
    out["compute_hist"] = words[_COMPUTE:_STAGE_HIST].tolist()
    return out


def run_notes(stats: dict) -> list[str]:
    """What a :func:`measure` run reported beside its numbers: set-up warnings, a loop fault."""
    return stats["warnings"] + ([f"loop fault: {stats['fault']}"] if stats["fault"] else [])


# ---- the machine's yardstick: the compiled FIS ---------------------------------------------


def compiled_fis_samples(config: RigConfig, count: int = 5000) -> np.ndarray:
    """Per-call seconds of six compiled-FIS evaluations (the law's inner step, on inputs
    spread over the domain): the yardstick the tick and the law stage are divided by, so
    their ratios hold on a machine whose speed drifts 2–3× between runs."""
    tables = config.fuzzy_tables
    fis = CompiledFis(tables)
    lo, hi = tables.domain
    rng = np.random.default_rng(7)
    xs = [[(float(a), float(b)) for a, b in rng.uniform(lo, hi, size=(6, 2))] for _ in range(997)]
    ev, out6 = fis.evaluate, [0.0] * 6

    def six(k: int) -> None:
        for n, (xe, xd) in enumerate(xs[k % 997]):
            out6[n] = ev(xe, xd)

    return time_calls(six, count)


def ratio_floors(real: dict, fis_us: float) -> list[tuple[str, bool]]:
    """Tick compute p50 and the law stage's mean over the compiled-FIS median, same run."""
    tick, law = real["compute_us"]["p50"], real["stages"]["law"]["mean_us"]
    return [
        (
            f"tick compute p50 / compiled FIS ≤ {FLOOR_TICK_PER_FIS:g}x "
            f"({tick:.1f} / {fis_us:.1f} µs = {tick / fis_us:.2f}x)",
            tick <= FLOOR_TICK_PER_FIS * fis_us,
        ),
        (
            f"law stage mean / compiled FIS ≤ {FLOOR_LAW_PER_FIS:g}x "
            f"({law:.1f} / {fis_us:.1f} µs = {law / fis_us:.2f}x)",
            law <= FLOOR_LAW_PER_FIS * fis_us,
        ),
    ]


def print_reference(reference: dict, real: dict, fis_us: float, seconds: float) -> None:
    """The ratios of the run with every kernel's Python form (the before of the compiled
    tick) and its stage means beside the real-time run's."""
    tick, law = reference["compute_us"]["p50"], reference["stages"]["law"]["mean_us"]
    print(
        f"  the same loop {seconds:g} s with the Python forms (law.py's passes, the feedback, "
        f"the checks, the kinematics, the shapers, the telemetry; before the compiled "
        f"kernels): tick compute p50 "
        f"{tick:.1f} µs = {tick / fis_us:.2f}x, law stage mean {law:.1f} µs = "
        f"{law / fis_us:.2f}x the compiled FIS"
    )
    stages = ", ".join(
        f"{name} {real['stages'][name]['mean_us']:.1f}/{s['mean_us']:.1f}"
        for name, s in reference["stages"].items()
        if name not in ("read", "write")
    )
    print(f"    stage means, compiled/Python forms (µs): {stages}")
    for note in run_notes(reference):
        print(f"    {note}")


# ---- fuzzy inference against pyfuzzylite -------------------------------------------------


def pyfuzzylite_engine(tables: FuzzyTables) -> Any:
    """The same T-S system in pyfuzzylite, or None without it (the optional ``bench`` extra).

    Memberships Triangle/ZShape/SShape (the same splines as PAPER eqs 10–12), product AND,
    linear consequents c_ij·x_e, weighted average: it equals :class:`CompiledFis` to ~1e-15.
    """
    try:
        import fuzzylite as fl
    except ImportError:
        return None

    def term(m: Any) -> Any:
        if m.kind == "tri":
            return fl.Triangle(m.name, m.a, m.b, m.c)
        return (fl.ZShape if m.kind == "z" else fl.SShape)(m.name, m.a, m.b)

    lo, hi = tables.domain
    e = fl.InputVariable("e", lo, hi, terms=[term(m) for m in tables.error_sets])
    d = fl.InputVariable("d", lo, hi, terms=[term(m) for m in tables.rate_sets])
    coefs = sorted({c for row in tables.rules for c in row})
    f = fl.OutputVariable(
        "f",
        -1e9,
        1e9,
        lock_range=False,
        default_value=0.0,
        defuzzifier=fl.WeightedAverage(),
        terms=[fl.Linear(f"c{k}", [c, 0.0, 0.0]) for k, c in enumerate(coefs)],
    )
    rules = [
        fl.Rule.create(
            f"if d is {rs.name} and e is {es.name} then f is c{coefs.index(tables.rules[i][j])}"
        )
        for i, rs in enumerate(tables.rate_sets)
        for j, es in enumerate(tables.error_sets)
    ]
    block = fl.RuleBlock(
        "rules",
        conjunction=fl.AlgebraicProduct(),
        implication=fl.AlgebraicProduct(),
        activation=fl.General(),
        rules=rules,
    )
    engine = fl.Engine(
        "stewartd", input_variables=[e, d], output_variables=[f], rule_blocks=[block]
    )
    for t in f.terms:
        t.update_reference(engine)
    return engine


def fuzzy_cost(config: RigConfig, count: int = 2000) -> dict | None:
    """Six FIS evaluations: compiled (the loop's) vs pyfuzzylite on the same inputs, same run.

    pyfuzzylite is timed both ways it can be called: six scalar ``process()`` calls and one
    vectorised over the six channels. None without pyfuzzylite.
    """
    tables = config.fuzzy_tables
    engine = pyfuzzylite_engine(tables)
    if engine is None:
        return None
    fis = CompiledFis(tables)
    rng = np.random.default_rng(7)
    lo, hi = tables.domain
    xs = rng.uniform(lo, hi, size=(997, 2, 6))
    inputs = [([float(v) for v in x[0]], [float(v) for v in x[1]]) for x in xs]
    e, d = engine.input_variables
    f = engine.output_variables[0]
    worst = 0.0
    for xe, xd in inputs[:50]:
        e.value, d.value = np.array(xe), np.array(xd)
        engine.process()
        ref = [fis.evaluate(a, b) for a, b in zip(xe, xd, strict=True)]
        worst = max(worst, float(np.max(np.abs(np.asarray(f.value) - ref))))
    out6 = [0.0] * 6

    def compiled(k: int) -> None:
        xe, xd = inputs[k % 997]
        for n in range(6):
            out6[n] = fis.evaluate(xe[n], xd[n])

    def scalar(k: int) -> None:
        xe, xd = inputs[k % 997]
        for n in range(6):
            e.value, d.value = xe[n], xd[n]
            engine.process()

    arrays = [(np.array(xe), np.array(xd)) for xe, xd in inputs]

    def vector(k: int) -> None:
        e.value, d.value = arrays[k % 997]
        engine.process()

    ours = time_calls(compiled, count)
    vec = time_calls(vector, max(count // 20, 50))
    sca = time_calls(scalar, max(count // 200, 10))
    med = {k: float(np.median(v)) * 1e6 for k, v in (("ours", ours), ("vec", vec), ("sca", sca))}
    return {
        "compiled_six_us": {"p50": med["ours"], "p99": float(np.percentile(ours, 99)) * 1e6},
        "pyfuzzylite_vectorised_six_us": {"p50": med["vec"]},
        "pyfuzzylite_scalar_six_us": {"p50": med["sca"]},
        "ratio_vectorised": med["vec"] / med["ours"],
        "ratio_scalar": med["sca"] / med["ours"],
        "max_abs_difference": worst,
    }


# ---- report ------------------------------------------------------------------------------


def _row(label: str, *cells: Any, unit: str = "") -> str:
    return f"  {label:<28}" + "".join(f" {c!s:>14}" for c in cells) + f" {unit}"


def _fmt(x: float) -> str:
    return f"{x:.1f}"


def floors(real: dict, alone: dict | None) -> list[tuple[str, bool]]:
    """The floors of the module docstring; without a machine-alone run, those two fail."""
    out = []
    if alone is None:
        out.append(("misses ≤ machine alone (not measured: --bare-seconds 0)", False))
    else:
        a, r = alone["wake_us"]["p99.9"], real["wake_us"]["p99.9"]
        out.append(
            (
                f"misses ≤ machine alone ({real['misses']} ≤ {alone['misses']})",
                real["misses"] <= alone["misses"],
            )
        )
        out.append((f"wake p99.9 ≤ machine alone ({r:g} ≤ {a:g} µs)", r <= a))
    wake, compute = real["wake_us"]["p99"], real["compute_us"]["p99"]
    out.append((f"wake latency p99 ≤ {FLOOR_WAKE_P99_US:g} µs", wake <= FLOOR_WAKE_P99_US))
    out.append((f"tick compute p99 ≤ {FLOOR_COMPUTE_P99_US:g} µs", compute <= FLOOR_COMPUTE_P99_US))
    return out


def report(
    base: dict, real: dict, alone: dict | None, seconds: float, rate_hz: float, spin_us: float
) -> list[tuple[str, bool]]:
    """Print the comparison; the floors and whether each is met."""
    print(f"timing bench: {seconds:g} s at {rate_hz:g} Hz on the simulated rig (demo motion)")
    print(f"  real time: sleep to {spin_us:g} µs before each deadline, then spin")
    cols = ("baseline", "real time", "machine alone") if alone else ("baseline", "real time")
    runs = (base, real, alone) if alone else (base, real)
    print(_row("", *cols))
    print(_row("ticks", *(r["ticks"] for r in runs)))
    print(_row("missed deadlines", *(r["misses"] for r in runs)))
    print(_row("overruns", base["overruns"], real["overruns"]))
    for q in ("p50", "p99", "p99.9", "max"):
        print(_row(f"wake latency {q}", *(_fmt(r["wake_us"][q]) for r in runs), unit="µs"))
    for q in ("p50", "p99", "max"):
        b, r = base["compute_us"][q], real["compute_us"][q]
        print(_row(f"tick compute {q}", _fmt(b), _fmt(r), unit="µs (excl. plant)"))
    ratio = base["wake_us"]["p99.9"] / max(real["wake_us"]["p99.9"], 1.0)
    print(f"  wake latency p99.9 ratio baseline / real time: {ratio:.1f}x")
    if alone:
        print(
            f"  machine alone: same set-up and clock, {alone['busy_us']:.0f} µs busy wait a "
            f"tick, no stewartd code; loop / machine-alone misses: {real['misses']} / "
            f"{alone['misses']}"
        )
    print("  per-stage (real time)        mean    p99     max  µs")
    for name, s in real["stages"].items():
        print(f"    {name:<24} {s['mean_us']:7.1f} {s['p99_us']:6.0f} {s['max_us']:7.1f}")
    for note in real["warnings"]:
        print(f"  real-time set-up warning: {note}")
    if not real["warnings"]:
        print("  real-time set-up: SCHED_FIFO, mlockall, affinity, timer slack 1 ns, gc frozen")
    if real.get("fault"):
        print(f"  the loop latched a fault during the run: {real['fault']}")
    print(f"  {real['load']}")
    checks = floors(real, alone)
    for text, ok in checks:
        print(f"  floor {text}: {'met' if ok else 'NOT met'}")
    return checks


def print_fuzzy(cost: dict | None) -> None:
    if cost is None:
        print("fuzzy inference vs pyfuzzylite: not measured (pip install -e '.[bench]')")
        return
    c = cost
    print("fuzzy inference, six channels, same inputs, same run:")
    print(f"  compiled FIS (the loop's)          median {c['compiled_six_us']['p50']:9.1f} µs")
    print(
        f"  pyfuzzylite, one vectorised call   median "
        f"{c['pyfuzzylite_vectorised_six_us']['p50']:9.1f} µs  ratio {c['ratio_vectorised']:.0f}x"
    )
    print(
        f"  pyfuzzylite, six scalar calls      median "
        f"{c['pyfuzzylite_scalar_six_us']['p50']:9.1f} µs  ratio {c['ratio_scalar']:.0f}x"
    )
    print(f"  largest difference of the outputs: {c['max_abs_difference']:.1e}")


def highest_rate(rows: list[dict]) -> float | None:
    """The top of the unbroken run of rates ``within`` the machine alone, from the lowest up.

    A pass above a failure is luck, not margin. None if the lowest rate already fails.
    """
    best = None
    for r in sorted(rows, key=lambda r: r["rate_hz"]):
        if not r["within"]:
            break
        best = r["rate_hz"]
    return best


def sweep(config_path: str, seconds: float) -> dict:
    """Loop and machine alone at each of :data:`SWEEP_RATES_HZ`; the highest rate that holds."""
    rows = []
    for k, rate in enumerate(SWEEP_RATES_HZ):
        spin = SPIN_FRACTION / rate
        print(
            f"bench timing: sweep {k + 1} of {len(SWEEP_RATES_HZ)}: {rate:g} Hz, "
            f"~{2 * seconds * (len(SWEEP_RATES_HZ) - k):.0f} s left",
            file=sys.stderr,
            flush=True,
        )
        real = measure(config_path, seconds, True, rate, spin)
        busy = real["compute_us"]["p50"] + real["stages"]["write"]["mean_us"]
        alone = bare(config_path, seconds, busy, rate, spin)
        rows.append(
            {
                "rate_hz": rate,
                "spin_us": spin * 1e6,
                "seconds": seconds,
                "loop_misses": real["misses"],
                "loop_overruns": real["overruns"],
                "loop_ticks": real["ticks"],
                "loop_wake_p99_9_us": real["wake_us"]["p99.9"],
                "loop_compute_p99_us": real["compute_us"]["p99"],
                "loop_fault": real.get("fault"),
                "alone_misses": alone["misses"],
                "alone_wake_p99_9_us": alone["wake_us"]["p99.9"],
                "within": real["misses"] <= alone["misses"] and not real.get("fault"),
            }
        )
    best = highest_rate(rows)
    print(f"rate sweep, {seconds:g} s each, spin {SPIN_FRACTION:g} of the period:")
    print("  rate Hz   spin µs   loop misses   alone misses   loop wake p99.9   compute p99   ok")
    for r in rows:
        print(
            f"  {r['rate_hz']:7.0f} {r['spin_us']:9.1f} {r['loop_misses']:13d} "
            f"{r['alone_misses']:14d} {r['loop_wake_p99_9_us']:14.0f} µs "
            f"{r['loop_compute_p99_us']:10.0f} µs   {'yes' if r['within'] else 'no'}"
            + (f"  ({r['loop_fault']})" if r["loop_fault"] else "")
        )
    limit = f"{best:g} Hz" if best else "none"
    print(f"  highest rate whose misses stay within the machine alone: {limit}")
    return {"rows": rows, "highest_rate_hz": best}


def plot(real: dict, base: dict, alone: dict | None, path: Path, dpi: int = 90) -> bool:
    """timing.png: wake latency (baseline, real time, machine alone) and tick compute."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.8))
    series = [
        ("real time", real["wake_hist"], "tab:blue"),
        ("baseline (time.sleep)", base["wake_hist"], "tab:gray"),
    ]
    if alone:
        series.append(("machine alone", alone["hist"], "tab:red"))
    for label, hist, colour in series:
        h = np.asarray(hist, dtype=float)
        top = int(np.nonzero(h)[0].max()) + 1 if h.any() else 1
        left.step(
            np.arange(top),
            np.maximum(h[:top], 0.5),
            where="post",
            color=colour,
            lw=0.9,
            label=label,
        )
    left.set_yscale("log")
    left.set_xscale("symlog", linthresh=10)
    left.set_xlim(left=0)
    left.set_xlabel("wake latency after the deadline (µs, 1 µs bins; last bin ≥ 2 ms)")
    left.set_ylabel("ticks")
    left.legend(fontsize=8)
    h = np.asarray(real["compute_hist"], dtype=float)
    top = int(np.nonzero(h)[0].max()) + 1 if h.any() else 1
    right.step(np.arange(top), np.maximum(h[:top], 0.5), where="post", color="tab:blue", lw=0.9)
    right.set_yscale("log")
    right.set_xlim(0, max(200.0, 2.0 * real["compute_us"]["p99.9"]))
    right.set_xlabel("tick compute, excluding the simulated plant (µs)")
    right.set_ylabel("ticks")
    for ax in (left, right):
        ax.grid(True, lw=0.3)
    fig.suptitle("stewartd bench timing: real-time run against the machine alone", fontsize=10)
    fig.tight_layout()
    save_small_png(fig, path, dpi)
    plt.close(fig)
    return True


def write(out_dir: Path, doc: dict, base: dict, real: dict, alone: dict | None) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    doc["plot"] = plot(real, base, alone, out_dir / "timing.png")
    (out_dir / "timing.json").write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")


def _strip(run: dict) -> dict:
    return {k: v for k, v in run.items() if k not in ("wake_hist", "compute_hist", "hist")}


def run(config_path: str, argv: list[str]) -> int:
    """CLI entry: ``stewartd bench timing [--seconds N] [--sweep] [--out DIR] ...``."""

    parser = argparse.ArgumentParser(
        prog="stewartd bench timing",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--seconds", type=float, default=60.0, help="real-time run (s)")
    parser.add_argument("--baseline-seconds", type=float, default=10.0, help="baseline (s)")
    parser.add_argument("--spin-us", type=float, help="override loop.spin_s (µs)")
    parser.add_argument(
        "--bare-seconds",
        type=float,
        default=None,
        help="machine alone (s; default: as long as the real-time run, 0: skip)",
    )
    parser.add_argument(
        "--reference-seconds",
        type=float,
        default=10.0,
        help="the real-time run again with every kernel's Python form (fuzzy_mrac's passes, "
        "the checks, kinematics, shapers, telemetry), the before of the compiled kernels "
        "(s; 0: skip)",
    )
    parser.add_argument("--sweep", action="store_true", help="also sweep 1, 2, 4 and 8 kHz")
    parser.add_argument("--sweep-seconds", type=float, default=SWEEP_SECONDS)
    parser.add_argument("--out", type=Path, help="write timing.json and timing.png here")
    args = parser.parse_args(argv)
    spin_s = None if args.spin_us is None else args.spin_us * 1e-6
    try:
        config = at_rate(load(config_path), None, spin_s)
    except ConfigError as exc:
        print("\n".join(exc.lines), file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"{config_path}: loop.spin_s: {exc}", file=sys.stderr)
        return 2
    bare_s = args.seconds if args.bare_seconds is None else args.bare_seconds
    started = time.perf_counter()
    cost = fuzzy_cost(config)
    print_fuzzy(cost)
    passes = law_passes(config)
    print_passes(passes)
    print(
        f"bench timing: baseline {args.baseline_seconds:g} s, real time {args.seconds:g} s, "
        f"machine alone {bare_s:g} s",
        file=sys.stderr,
        flush=True,
    )
    base = measure(config_path, args.baseline_seconds, False)
    fis_before = compiled_fis_samples(config)
    real = measure(config_path, args.seconds, True, spin_s=spin_s)
    reference = None
    if args.reference_seconds > 0 and passes is not None:
        reference = measure(config_path, args.reference_seconds, True, spin_s=spin_s,
                            reference_law=True)  # fmt: skip
    fis_after = compiled_fis_samples(config)
    fis_us = float(np.median(np.concatenate((fis_before, fis_after)))) * 1e6
    alone = None
    if bare_s > 0:
        busy_us = real["compute_us"]["p50"] + real["stages"]["write"]["mean_us"]
        alone = bare(config_path, bare_s, busy_us, spin_s=spin_s)
        alone["busy_us"] = busy_us
        if bare_s != args.seconds:  # compare like with like: misses per real-time run length
            alone["misses_measured"] = alone["misses"]
            alone["misses"] = round(alone["misses"] * args.seconds / bare_s)
    spin_us = config.loop.spin_s * 1e6
    checks = report(base, real, alone, args.seconds, config.loop.rate_hz, spin_us)
    print(
        f"  compiled FIS ×6 (the yardstick) median {fis_us:.1f} µs: "
        f"{np.median(fis_before) * 1e6:.1f} before and {np.median(fis_after) * 1e6:.1f} µs "
        "after the real-time run"
    )
    ratios = ratio_floors(real, fis_us)
    for text, ok in ratios:
        print(f"  floor {text}: {'met' if ok else 'NOT met'}")
    checks += ratios
    if reference is not None:
        print_reference(reference, real, fis_us, args.reference_seconds)
    met = all(ok for _, ok in checks)
    print(f"bench timing: {'MET' if met else 'NOT MET'} ({sum(ok for _, ok in checks)} of "
          f"{len(checks)} floors)")  # fmt: skip
    swept = sweep(config_path, args.sweep_seconds) if args.sweep else None
    if args.out:
        doc = {
            "generated": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "machine": machine(),
            "config": config_path,
            "rate_hz": config.loop.rate_hz,
            "spin_us": spin_us,
            "seconds": {
                "baseline": args.baseline_seconds,
                "real_time": args.seconds,
                "machine_alone": bare_s,
            },
            "sched_fifo": real["fifo"],
            "mlockall": real["mlockall"],
            "baseline": _strip(base),
            "real_time": _strip(real),
            "machine_alone": _strip(alone) if alone else None,
            "floors": [{"floor": text, "met": ok} for text, ok in checks],
            "fuzzy_inference": cost,
            "law_passes": passes,
            "reference_law": _strip(reference) if reference else None,
            "compiled_fis_six_us": fis_us,
            "sweep": swept,
            "wall_s": time.perf_counter() - started,
        }
        write(args.out, doc, base, real, alone)
        print(f"bench timing: report in {args.out}")
    return 0 if met else 1
