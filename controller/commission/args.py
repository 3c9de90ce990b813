"""``stewartd commission``'s arguments: kept apart from its run so that every other
``stewartd`` command (each daemon start) does not import the lockstep engine, nor the
procedure (the names of its tests are here, and :mod:`.procedure` takes them from here)."""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["QUICK_TESTS", "TESTS", "add_parser", "parse_legs", "parse_tests"]

TESTS = ("null", "load", "gain", "delay", "sensor", "bandwidth", "margin")
"""The procedure's tests, in the order it runs them (:func:`.procedure.commission`)."""

QUICK_TESTS = ("null", "sensor")


def parse_legs(text: str) -> tuple[int, ...]:
    """``1,3`` → (0, 2); raises ValueError with what is allowed."""
    try:
        legs = sorted({int(x) for x in text.split(",") if x.strip()})
    except ValueError:
        raise ValueError(f"--legs {text!r}: expected leg numbers 1-6, e.g. 1,3") from None
    if not legs or not all(1 <= n <= 6 for n in legs):
        raise ValueError(f"--legs {text!r}: expected leg numbers 1-6, e.g. 1,3")
    return tuple(n - 1 for n in legs)


def parse_tests(text: str) -> tuple[str, ...]:
    if text == "all":
        return TESTS
    if text == "quick":
        return QUICK_TESTS
    names = tuple(x.strip() for x in text.split(",") if x.strip())
    unknown = [x for x in names if x not in TESTS]
    if unknown or not names:
        raise ValueError(f"--tests {text!r}: expected all, quick or a list of {', '.join(TESTS)}")
    return tuple(t for t in TESTS if t in names)


def add_parser(sub, handler: Callable[..., int]) -> None:
    """The ``commission`` sub-command of ``stewartd``."""
    p = sub.add_parser("commission", help="identify every leg and propose a rig-file patch")
    p.add_argument("action", nargs="?", choices=("run", "apply"), default="run",
                   help="run the tests (default), or apply PATCH")  # fmt: skip
    p.add_argument("patch", nargs="?", default=None, help="apply: the patch file")
    p.add_argument("--config", default="config/sim.yaml", metavar="RIG")
    p.add_argument("--lockstep", action="store_true",
                   help="on the simulated rig, simulated clock (the real-time form: "
                   "stewartctl commission start on a running daemon)")  # fmt: skip
    p.add_argument("--out", default="commissioning", metavar="DIR")
    p.add_argument("--legs", default="1,2,3,4,5,6")
    p.add_argument("--tests", default="all", help=f"all, quick, or some of {', '.join(TESTS)}")
    p.add_argument("--quick", action="store_true", help="the short form of each test")
    p.add_argument("--perturb", type=int, default=None, metavar="SEED",
                   help="lockstep: on a rig with issue 31's per-leg differences from SEED, "
                   "judged against its truth")  # fmt: skip
    p.set_defaults(handler=handler)
