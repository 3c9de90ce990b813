"""Scheduled faults of ``stewartd emulate can --inject``: the lockstep tests' fault injection
(:class:`~controller.emulate.can.CanEmulator`'s ``drop``, ``delay``, ``shorten``,
``silence``, ``emcy``, ``bus_off`` …) across processes, in real time, to rehearse the
daemon's fault reactions.

A spec is ``SECONDS:ACTION[:ARG...]``, SECONDS after the first SYNC the emulator serves
(the daemon sends SYNC from its start, engaged or not):

- ``drop:COB:N``: lose the next N TPDOs of COB-ID COB (its channels hold their values; N
  at or above the rig file's ``stale_ticks`` is a TIMEOUT);
- ``delay:COB:S``: hold the next TPDO of COB for S SYNCs;
- ``short:COB:N``: send the next N TPDOs of COB one byte short of the map (each is
  dropped by the backend as too short, an event; N at or above ``stale_ticks`` a TIMEOUT);
- ``silence:NODE`` / ``resume:NODE``: the node stops (or resumes) sending anything;
- ``emcy:NODE:CODE``: an EMCY with error code CODE (0 is the error reset);
- ``bus-off``, ``restart``, ``error-passive``: the controller's error frames.

Numbers are decimal or 0x-hexadecimal. :func:`parse` checks a spec against the rig file's
map, so a COB-ID that is no TPDO or a node that is not on the bus is refused at start.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from hal.can.pdo import input_cobs

if TYPE_CHECKING:
    from controller.emulate.can import CanEmulator
    from hal.can import CanParams

ACTIONS = {
    "drop": ("COB", "N"),
    "delay": ("COB", "SYNCS"),
    "short": ("COB", "N"),
    "silence": ("NODE",),
    "resume": ("NODE",),
    "emcy": ("NODE", "CODE"),
    "bus-off": (),
    "restart": (),
    "error-passive": (),
}
USAGE = "SECONDS:ACTION[:ARG...], ACTION one of " + ", ".join(
    ":".join((name, *args)) for name, args in ACTIONS.items()
)


@dataclass(frozen=True)
class Injection:
    """One fault: ``action`` with its ``args`` at ``at_s`` after the first SYNC."""

    at_s: float
    action: str
    args: tuple[int, ...]

    def apply(self, emulator: CanEmulator) -> None:
        a = self.args
        if self.action == "drop":
            emulator.drop(a[0], a[1])
        elif self.action == "delay":
            emulator.delay(a[0], a[1])
        elif self.action == "short":
            emulator.shorten(a[0], a[1])
        elif self.action in ("silence", "resume"):
            emulator.silence(a[0], self.action == "silence")
        elif self.action == "emcy":
            emulator.emcy(a[0], a[1])
        elif self.action == "bus-off":
            emulator.bus_off()
        elif self.action == "restart":
            emulator.restart()
        else:
            emulator.error_passive()

    def text(self) -> str:
        args = "".join(f":{v:#x}" if name in ("COB", "CODE") else f":{v}" for name, v in
                       zip(ACTIONS[self.action], self.args, strict=True))  # fmt: skip
        return f"{self.at_s:g} s: {self.action}{args}"


def parse(spec: str, params: CanParams) -> Injection:
    """One ``--inject`` spec, checked against the map; ValueError says what is wrong."""
    head, *rest = spec.split(":")
    try:
        at_s = float(head)
    except ValueError:
        at_s = math.nan
    if not (at_s >= 0.0 and math.isfinite(at_s)):
        raise ValueError(f"--inject {spec!r}: {head!r} is not a time in seconds (≥ 0); {USAGE}")
    if not rest or rest[0] not in ACTIONS:
        what = repr(rest[0]) if rest else "no action"
        raise ValueError(f"--inject {spec!r}: {what} is not an action; {USAGE}")
    action, words = rest[0], rest[1:]
    names = ACTIONS[action]
    if len(words) != len(names):
        form = ":".join((action, *names))
        raise ValueError(f"--inject {spec!r}: {action} takes {form}")
    args = []
    for name, word in zip(names, words, strict=True):
        try:
            value = int(word, 0)
        except ValueError:
            raise ValueError(f"--inject {spec!r}: {name} {word!r} is not a number") from None
        args.append(value)
        _check(spec, name, value, params)
    return Injection(at_s, action, tuple(args))


def _check(spec: str, name: str, value: int, params: CanParams) -> None:
    if name == "COB" and value not in input_cobs(params):
        tpdos = ", ".join(f"{cob:#05x}" for cob in input_cobs(params))
        raise ValueError(f"--inject {spec!r}: {value:#05x} is not a TPDO of the map ({tpdos})")
    nodes = sorted(n.node_id for n in params.nodes)
    if name == "NODE" and value not in nodes:
        raise ValueError(f"--inject {spec!r}: node {value} is not on the bus (nodes {nodes})")
    if name in ("N", "SYNCS") and value < 1:
        raise ValueError(f"--inject {spec!r}: {name} must be at least 1, got {value}")
    if name == "CODE" and not 0 <= value <= 0xFFFF:
        raise ValueError(f"--inject {spec!r}: CODE {value:#x} is not a 16-bit error code")


class Schedule:
    """The injections in time order; :meth:`due` applies those whose time has come."""

    def __init__(self, injections: list[Injection]) -> None:
        self.pending = sorted(injections, key=lambda i: i.at_s)

    def due(self, emulator: CanEmulator, since_first_sync_s: float) -> list[Injection]:
        """Apply every pending injection at or before ``since_first_sync_s``; those."""
        done = []
        while self.pending and self.pending[0].at_s <= since_first_sync_s:
            injection = self.pending.pop(0)
            injection.apply(emulator)
            done.append(injection)
        return done


__all__ = ["ACTIONS", "Injection", "Schedule", "parse"]
