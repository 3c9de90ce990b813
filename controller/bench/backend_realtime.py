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

The emulator stands in for hardware, which costs a rig PC no CPU, but here it works on the
other CPU for every tick of the loop, and (CAN) idles while the machine alone runs; a VM whose
two vCPUs are both busy may be descheduled by its host more. (The DAQ emulator steps its plant
on the clock either way: nothing to add, the burner stays off.) So the machine alone gets the same
load there: each loop piece measures the emulator's CPU time (/proc/PID/stat) beyond its own
(its share without the loop, sampled for 1 s before the first piece and then in every
machine-alone piece), and the next machine-alone piece runs a :class:`~.burner.Burner` with
the emulator's CPU set and priority that burns that share at 1 kHz (corrected by what the
burner actually used last time). Every piece prints the emulator's share (and the burner's)
and the rest of the machine's (every other process: this one, other work on the VM), so a
reader sees that both sides carried the same; and both sides' overruns (one per stall,
however many deadlines it skipped) beside their misses, with how often a split of the
overruns that uneven would come if both sides stalled alike (:func:`split_chance`): a single
60 s run's counts are small, and a reader should see how much they decide.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controller.bench import timing
from controller.bench.burner import PERIOD_S, Burner, cpu_s

FIRST_BUSY_US = 100.0
MIN_SHARE = 0.01  # of a CPU: below it the burner's own wake-ups would add more than they match
IDLE_SAMPLE_S = 1.0


def pieces(seconds: float, chunk_s: float) -> tuple[int, float]:
    """(number of pairs, seconds a piece): ``seconds`` split into pieces of about ``chunk_s``."""
    count = max(1, round(seconds / chunk_s))
    return count, seconds / count


def loop_first(pair: int) -> bool:
    """Whether pair ``pair`` (from 0) runs the loop before the machine alone (ABBA order)."""
    return pair % 2 == 0


def _longest(run: dict) -> str:
    """The longest tick and its slowest stage's longest call: where an overrun went."""
    stage, worst = max(run["stages"].items(), key=lambda item: item[1]["max_us"])
    return f"{run['compute_us']['max']:.0f} µs; {stage} up to {worst['max_us']:.0f} µs"


def _steal(run: dict) -> str:
    steal = run.get("steal_s")
    return "steal unknown" if steal is None else f"steal {1000 * steal:.0f} ms"


@dataclass
class Piece:
    """Where the CPU time went during one piece: CPU-seconds in ``wall_s`` of wall clock, of
    which the child ticked ``ticking_s`` (the rest: its start-up; None where /proc cannot be
    read)."""

    wall_s: float
    ticking_s: float
    child_s: float
    """The real-time child's (the loop's or the machine alone's), as it reports its own:
    it is a fork server's child (:func:`.timing._context`), not ours to reap."""
    emulator_s: float | None
    burner_s: float
    busy_s: float | None
    """All CPUs, every process: the machine's busy time from /proc/stat."""

    def rest_share(self) -> float | None:
        """Every other process's CPU time (ours and other work on the machine), in CPUs."""
        if self.busy_s is None or self.emulator_s is None:
            return None
        rest = self.busy_s - self.child_s - self.emulator_s - self.burner_s
        return max(0.0, rest) / self.wall_s

    def rest_text(self) -> str:
        """The child's share and the rest of the machine's, for the report."""
        child = f", the child {100 * self.child_s / self.wall_s:.0f}%"
        share = self.rest_share()
        return child + ("" if share is None else f", the rest of the machine {100 * share:.0f}%")


def _accounted(
    run: Callable[[], dict], seconds: float, emulator_pid: int, burner: Burner | None
) -> dict:
    """``run()``'s result with ``piece``: the CPU time each process used meanwhile."""
    emu, t0 = cpu_s(emulator_pid), time.monotonic()
    with burner or contextlib.nullcontext():
        out = run()
    child = out["cpu_s"]  # the child's own: a fork server's child, not ours (timing._context)
    emu_after, wall = cpu_s(emulator_pid), time.monotonic() - t0
    used = None if emu is None or emu_after is None else emu_after - emu
    burned = 0.0 if burner is None else burner.cpu_s
    out["piece"] = Piece(wall, seconds, child, used, burned, out.get("busy_s"))
    return out


@dataclass
class Matcher:
    """The burner's busy wait a period, so that the emulator's CPU carries as much while the
    machine alone ticks as it carried while the loop ticked (shares of a CPU).

    The emulator's own work (heartbeats, a plant stepped on the clock) goes on in both pieces;
    what the loop adds to it happens while the loop ticks. The burner runs through the whole
    machine-alone piece at one rate, start-up included.
    """

    idle_share: float
    """The emulator's own, without the loop (the latest machine-alone piece)."""
    added_share: float = 0.0
    """What the loop added to it while ticking (the latest loop piece)."""
    per_asked: float = 1.0
    """CPU time the burner used per CPU time asked of it (its wake-ups cost some, a stall
    costs it ticks); kept within 0.5-2."""

    def busy_us(self) -> float:
        """0 when the loop adds less than :data:`MIN_SHARE` of a CPU."""
        if self.added_share < MIN_SHARE:
            return 0.0
        return 1e6 * PERIOD_S * self.added_share / min(2.0, max(0.5, self.per_asked))

    def saw_loop(self, piece: Piece) -> str:
        """Take the loop piece's added share; its text for the report."""
        if piece.emulator_s is None:
            return "the emulator's CPU time unknown"
        added = piece.emulator_s - self.idle_share * piece.wall_s
        self.added_share = max(0.0, added / piece.ticking_s)
        return (f"the emulator's CPU while the loop ticked "
                f"{100 * (self.idle_share + self.added_share):.1f}%")  # fmt: skip

    def saw_alone(self, piece: Piece, busy_us: float) -> str:
        """Take the machine-alone piece's emulator share and the burner's yield; its text."""
        burned = piece.burner_s / piece.wall_s
        if busy_us > 0:
            self.per_asked = burned / (busy_us * 1e-6 / PERIOD_S)
        if piece.emulator_s is None:
            return "the emulator's CPU time unknown"
        self.idle_share = piece.emulator_s / piece.wall_s
        return (f"the emulator's CPU {100 * self.idle_share:.1f}% + burner "
                f"{100 * burned:.1f}% ({busy_us:.0f} µs a ms)")  # fmt: skip


def idle_rate(emulator_pid: int, seconds: float = IDLE_SAMPLE_S) -> float:
    """The emulator's share of a CPU with nothing talking to it (0 if unknown)."""
    before = cpu_s(emulator_pid)
    time.sleep(seconds)
    after = cpu_s(emulator_pid)
    return 0.0 if before is None or after is None else (after - before) / seconds


def compare(
    name: str,
    rig_file: Path,
    seconds: float,
    chunk_s: float,
    emulator_pid: int,
    idle_s: float = IDLE_SAMPLE_S,
) -> bool:
    """Loop on ``rig_file``'s backend against the machine alone, interleaved (module doc);
    prints every pair, the loop's I/O stages and the floor; True when met. ``idle_s``: how
    long the emulator's own share is sampled before the first piece (:func:`idle_rate`)."""
    count, piece = pieces(seconds, chunk_s)
    timing.start_children()  # its import overlaps the idle sample, not the first piece
    matcher = Matcher(idle_rate(emulator_pid, idle_s))
    print(f"{name} real time: {count} × ({piece:g} s loop on {name}, {piece:g} s machine "
          "alone), alternating which goes first, the emulator running throughout (on its "
          f"own: {100 * matcher.idle_share:.1f}% of a CPU); in the machine-alone pieces a "
          "burner with the emulator's CPU and priority adds what the loop added to the "
          "emulator's work")  # fmt: skip
    busy_us, runs, alone_misses, alone_overruns = FIRST_BUSY_US, [], 0, 0

    def loop() -> dict:
        nonlocal busy_us

        def run() -> dict:
            return timing.measure(str(rig_file), piece, realtime=True, at_rest=True)

        stats = _accounted(run, piece, emulator_pid, None)
        busy_us = stats["compute_us"]["p50"]
        stats["cpu_text"] = matcher.saw_loop(stats["piece"]) + stats["piece"].rest_text()
        return stats

    def alone() -> dict:
        burner = Burner(matcher.busy_us(), emulator_pid)
        out = _accounted(lambda: timing.bare(str(rig_file), piece, busy_us), piece,
                         emulator_pid, burner)  # fmt: skip
        out["busy_us"] = busy_us
        out["cpu_text"] = matcher.saw_alone(out["piece"], burner.busy_us) + out["piece"].rest_text()
        return out

    for k in range(count):
        a, b = (loop(), alone()) if loop_first(k) else (alone(), loop())
        stats, bare = (a, b) if loop_first(k) else (b, a)
        runs.append(stats)
        alone_misses += bare["misses"]
        alone_overruns += bare["overruns"]
        print(f"  {k + 1}: loop {stats['misses']:4d} missed, {stats['overruns']} overruns, wake "
              f"p99 {stats['wake_us']['p99']:.0f} µs, tick p50 {stats['compute_us']['p50']:.0f} "
              f"/ p99 {stats['compute_us']['p99']:.0f} µs (longest {_longest(stats)}), "
              f"{_steal(stats)}; {stats['cpu_text']}")  # fmt: skip
        print(f"     machine alone ({bare['busy_us']:.0f} µs busy) {bare['misses']:4d} missed, "
              f"{bare['overruns']} overruns, worst wake {bare['worst_us']:.0f} µs, {_steal(bare)}; "
              f"{bare['cpu_text']}")  # fmt: skip
    for note in dict.fromkeys(n for r in runs for n in timing.run_notes(r)):
        print(f"  {note}")
    print(f"  last piece's {runs[-1]['load']}")
    for stage in ("read", "write"):
        mean = np.mean([r["stages"][stage]["mean_us"] for r in runs])
        p99 = max(r["stages"][stage]["p99_us"] for r in runs)
        print(f"  loop stage {stage} ({name} I/O): mean {mean:.1f} µs, p99 up to {p99:.0f} µs")
    loop_misses = sum(r["misses"] for r in runs)
    loop_overruns = sum(r["overruns"] for r in runs)
    ok = loop_misses <= alone_misses
    print(f"  floor {name} misses ≤ machine alone ({loop_misses} vs {alone_misses} in "
          f"{seconds:g} s each; overruns, one a stall however long: {loop_overruns} vs "
          f"{alone_overruns}): {'met' if ok else 'NOT met'}")  # fmt: skip
    chance = split_chance(loop_overruns, alone_overruns)
    print(f"  if both sides stalled alike, the loop would overrun {loop_overruns} or more of "
          f"{loop_overruns + alone_overruns} in {100 * chance:.0f} % of runs")  # fmt: skip
    return ok


def split_chance(loop: int, alone: int) -> float:
    """P(X ≥ ``loop``) for X ~ Binomial(``loop`` + ``alone``, ½): how often the loop would take
    this many of the stalls or more if both sides met them at the same rate (equal time).
    Small: the loop meets more stalls than the machine alone; near or over ½: noise."""
    n = loop + alone
    return sum(math.comb(n, k) for k in range(loop, n + 1)) / 2**n
