"""The commissioning table: how a test's excitation reaches the live loop (companion → loop).

One block of the shared region (:mod:`controller.ipc.region`), allocated with it: control
words and a ring of :data:`SLOTS` values, one a tick, that the companion fills ahead of the
loop while a test runs (the tested leg's valve command relative to its centre command, V, in
open loop; its reference, m, in closed loop, with a second ring of what each tick adds to
the law's command, V: the margin test's open loop broken at the valve). The loop's
commissioning channels (:mod:`controller.loop.commission`) take one value a tick; the
procedure's callbacks (its signals and stop conditions) never run in the loop: the
commissioning process evaluates them and writes their results here, judged from the
telemetry (:mod:`controller.commission.live`).

Words (float64; indices and counts are exact integers), each with one writer:

- companion: ``ENABLED`` (read once by the loop process at its start: wrap the law's
  channels), ``ACTIVE`` (the hold and test logic drive the legs; 0: the law follows the
  sequencer, as in any state), ``ADAPT`` (the law adapts), ``HOLD + n`` (leg n's hold
  position, m) and ``HOLD_SEQ`` (bumped after them: the loop reads them anew), and per test
  ``LEG``, ``MODE``, ``CENTRE`` (V), ``HEAD`` (values written), ``LAST`` (the test's length
  once known, else -1), ``STOP`` (= the test's number: end it now), then ``GEN`` (the
  test's number, bumped last: the start);
- loop: ``STARTED`` (the number of the test it runs or ran), ``START_TICK`` (the loop tick
  of its first value), ``TAKEN`` (values played), ``ENDED`` (the number of the test that
  ended), ``WHY`` (:class:`End`), ``END_TICK``, ``END_AT`` (where its leg then holds, m);
- the commissioning process: ``SEEN`` (the newest telemetry tick it has acted on: a
  lockstep loop's gate waits for it, so lockstep runs stay repeatable).

The companion hands the companion-side words to the commissioning process
(:mod:`controller.commission.live`) while that runs, and takes them back once it ended.

The companion writes a test's first values before its ``GEN``; the loop reads ``GEN`` first,
the values after (one writer each; x86 and arm64 keep the stores of one thread in order for
aligned words read by another as numpy and memoryview do here, and the values are re-read
each tick). Real-time safe on the loop side: plain float reads and writes, nothing allocated.
"""

from __future__ import annotations

from collections.abc import Sequence
from enum import IntEnum
from typing import Any

import numpy as np

from hal.schema import N_CHANNELS

__all__ = ["BYTES", "SLOTS", "CommissionTable", "End", "Mode"]

SLOTS = 16384
"""Values in the ring: 16 s at 1 kHz; the companion keeps only ~0.3 s of them ahead."""
(
    ENABLED, ACTIVE, ADAPT, GEN, LEG, MODE, CENTRE, HEAD, LAST, STOP,
    STARTED, START_TICK, TAKEN, ENDED, WHY, END_TICK, END_AT, SEEN, HOLD_SEQ, HOLD,
) = range(20)  # fmt: skip
WORDS = HOLD + N_CHANNELS + 2  # padded
BYTES = 8 * (WORDS + 2 * SLOTS)


class Mode(IntEnum):
    OPEN = 0  # the value is the valve command relative to CENTRE (V)
    CLOSED = 1  # the value is the leg's reference (m), the law drives


class End(IntEnum):
    """Why the loop ended a test (``WHY``)."""

    NONE = 0
    TABLE = 1  # played to LAST (its time, or the companion's turned signal back at its start)
    STOP = 2  # the companion's STOP (a stop condition judged from the telemetry)
    WINDOW = 3  # the leg left the commissioning window
    STARVED = 4  # no value for this tick and LAST not known: the companion fell behind
    LEFT = 5  # the loop left ENGAGED or ACTIVE was cleared (park, fault, abort)


class CommissionTable:
    """Typed access to the block; ``words`` its float64 view, ``header`` the region's header
    (int64; the loop's state and tick, read by the loop's channels)."""

    def __init__(self, words: Any, header: Any, state_word: int, tick_word: int) -> None:
        self._w = words
        self._hdr = header
        self._state_word, self._tick_word = state_word, tick_word
        self._ring = np.frombuffer(words, dtype=np.float64)[WORDS : WORDS + SLOTS]
        self._inject = np.frombuffer(words, dtype=np.float64)[WORDS + SLOTS :]

    def release(self) -> None:
        self._ring = self._inject = None

    # ---- both ---------------------------------------------------------------------------

    def word(self, index: int) -> float:
        return self._w[index]

    @property
    def enabled(self) -> bool:
        return self._w[ENABLED] != 0.0

    # ---- loop side (real-time safe) -----------------------------------------------------

    def loop_state(self) -> int:
        """The loop's state as its last tick published it (LoopState)."""
        return self._hdr[self._state_word]

    def loop_tick(self) -> int:
        """The tick now running (the last published one + 1)."""
        return self._hdr[self._tick_word] + 1

    def value(self, index: int) -> float:
        return self._w[WORDS + index % SLOTS]

    def inject(self, index: int) -> float:
        """Closed loop: what tick ``index`` adds to the law's command (V; 0 unless given)."""
        return self._w[WORDS + SLOTS + index % SLOTS]

    def set(self, index: int, value: float) -> None:
        """A loop-written word."""
        self._w[index] = value

    # ---- companion side ------------------------------------------------------------------

    def enable(self, on: bool) -> None:
        """Before the loop process starts: it wraps its channels (on) or not."""
        w = self._w
        for k in range(WORDS):
            w[k] = 0.0
        w[ENABLED], w[ADAPT], w[LAST] = float(on), 1.0, -1.0

    def put(self, index: int, value: float) -> None:
        """A companion-written control word."""
        self._w[index] = value

    def hold(self, positions_m: Sequence[float]) -> None:
        """Every leg's hold position (m), taken by the loop at its next tick as one."""
        w = self._w
        for n in range(N_CHANNELS):
            w[HOLD + n] = float(positions_m[n])
        w[HOLD_SEQ] += 1.0

    def begin(
        self, leg: int, mode: int, centre_v: float, values: np.ndarray,
        injects: np.ndarray | None = None,
    ) -> int:  # fmt: skip
        """Start a new test on ``leg`` with its first ``values`` (and, closed loop, what
        each tick adds to the law's command); its number."""
        w = self._w
        gen = int(w[GEN]) + 1
        w[LEG], w[MODE], w[CENTRE], w[LAST], w[STOP] = leg, mode, centre_v, -1.0, 0.0
        w[HEAD] = 0.0
        self.append(gen, values, 0, injects)
        w[GEN] = gen
        return gen

    def append(
        self, gen: int, values: np.ndarray, at: int, injects: np.ndarray | None = None
    ) -> int:
        """Write test ``gen``'s ``values`` (and ``injects``, else zeros) from its index ``at``,
        as far as the room allows (``SLOTS`` ahead of what the loop took); the new head."""
        taken = int(self._w[TAKEN]) if int(self._w[STARTED]) == gen else 0
        n = max(0, min(len(values), taken + SLOTS - at))
        if n:
            idx = np.arange(at, at + n) % SLOTS
            self._ring[idx] = values[:n]
            self._inject[idx] = 0.0 if injects is None else injects[:n]
        self._w[HEAD] = at + n
        return at + n

    def finish(self, length: int) -> None:
        """The test has ``length`` values in all (the loop ends it there)."""
        self._w[LAST] = float(length)

    def stop(self, gen: int) -> None:
        self._w[STOP] = float(gen)

    def ended(self, gen: int) -> tuple[int, int, int] | None:
        """(why, start tick, end tick) once the loop ended test ``gen``; else None."""
        w = self._w
        if int(w[ENDED]) != gen:
            return None
        return int(w[WHY]), int(w[START_TICK]), int(w[END_TICK])

    def progress(self, gen: int) -> tuple[int, int]:
        """(values taken, start tick) of test ``gen`` (0, -1 before it started)."""
        w = self._w
        if int(w[STARTED]) != gen:
            return 0, -1
        return int(w[TAKEN]), int(w[START_TICK])
