"""The real-time comparison of ``stewartd bench backends --realtime S``, one for every backend.

The caller starts the backend's emulator and keeps it running throughout; then the whole loop
in real time on the backend (``bench timing``'s loop run) and the machine alone (its bare
loop: same real-time set-up, CPU and clock, a busy wait a tick, none of our code) run in
alternating pieces of the same length, S s in total each. The pairs alternate which goes
first (loop then machine alone, then machine alone then loop, ...), so a drift of the load
on a shared machine reaches both alike. The machine alone busy-waits what the loop's tick
took (its compute median, backend I/O included, from the latest loop piece; 100 µs before
the first), so that both ask the same of the CPU and a difference in misses is what our code
does beyond its median (tails, blocking calls), not the size of the busy wait. Met when the
loop misses no more deadlines than the machine alone in total. Each piece also says how much
CPU time the hypervisor stole from the VM meanwhile (``steal`` in /proc/stat), the usual cause
of a missed deadline on a shared VM.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from controller.bench import timing

FIRST_BUSY_US = 100.0


def pieces(seconds: float, chunk_s: float) -> tuple[int, float]:
    """(number of pairs, seconds a piece): ``seconds`` split into pieces of about ``chunk_s``."""
    count = max(1, round(seconds / chunk_s))
    return count, seconds / count


def loop_first(pair: int) -> bool:
    """Whether pair ``pair`` (from 0) runs the loop before the machine alone (ABBA order)."""
    return pair % 2 == 0


def _steal(run: dict) -> str:
    steal = run.get("steal_s")
    return "steal unknown" if steal is None else f"steal {1000 * steal:.0f} ms"


def compare(name: str, rig_file: Path, seconds: float, chunk_s: float) -> bool:
    """Loop on ``rig_file``'s backend against the machine alone, interleaved (module doc);
    prints every pair, the loop's I/O stages and the floor; True when met."""
    count, piece = pieces(seconds, chunk_s)
    print(f"{name} real time: {count} × ({piece:g} s loop on {name}, {piece:g} s machine "
          "alone), alternating which goes first, the emulator running throughout")  # fmt: skip
    busy_us, runs, alone_misses = FIRST_BUSY_US, [], 0
    for k in range(count):
        if not loop_first(k):
            alone = timing.bare(str(rig_file), piece, busy_us)
        stats = timing.measure(str(rig_file), piece, realtime=True)
        if loop_first(k):
            busy_us = stats["compute_us"]["p50"]
            alone = timing.bare(str(rig_file), piece, busy_us)
        runs.append(stats)
        alone_misses += alone["misses"]
        print(f"  {k + 1}: loop {stats['misses']:4d} missed, {stats['overruns']} overruns, wake "
              f"p99 {stats['wake_us']['p99']:.0f} µs, tick p50 {stats['compute_us']['p50']:.0f} "
              f"/ p99 {stats['compute_us']['p99']:.0f} µs, {_steal(stats)}; machine alone "
              f"({busy_us:.0f} µs busy) {alone['misses']:4d} missed, worst wake "
              f"{alone['worst_us']:.0f} µs, {_steal(alone)}")  # fmt: skip
        busy_us = stats["compute_us"]["p50"]
    for note in dict.fromkeys(n for r in runs for n in timing.run_notes(r)):
        print(f"  {note}")
    print(f"  last piece's {runs[-1]['load']}")
    for stage in ("read", "write"):
        mean = np.mean([r["stages"][stage]["mean_us"] for r in runs])
        p99 = max(r["stages"][stage]["p99_us"] for r in runs)
        print(f"  loop stage {stage} ({name} I/O): mean {mean:.1f} µs, p99 up to {p99:.0f} µs")
    loop_misses = sum(r["misses"] for r in runs)
    ok = loop_misses <= alone_misses
    print(f"  floor {name} misses ≤ machine alone ({loop_misses} vs {alone_misses} in "
          f"{seconds:g} s each): {'met' if ok else 'NOT met'}")  # fmt: skip
    return ok
