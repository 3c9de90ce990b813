"""Law registry: built-in names extended from the ``stewartd.laws`` entry points.

Exactly as :mod:`hal.registry` does for backends: an entry point names a module attribute
that is a :class:`~controller.law.base.Law` (``my_pkg.law:LAW``), imported when first asked
for, so a broken third-party law breaks only itself. Not real-time.
"""

from __future__ import annotations

from functools import cache

from controller.law.base import Law
from hal.registry import load_target, registered

__all__ = ["ENTRY_POINT_GROUP", "UnknownLawError", "available_laws", "law_names", "law_spec"]

ENTRY_POINT_GROUP = "stewartd.laws"

BUILTIN_LAWS: dict[str, str] = {
    "paper": "controller.law.paper:LAW",
    "fuzzy_mrac": "controller.law.fuzzy_mrac:LAW",
    "pid": "controller.law.pid:LAW",
}


class UnknownLawError(LookupError):
    """A name no law registered, or a registration that cannot be used (which, why)."""


def available_laws() -> dict[str, str]:
    """Law name → ``module:attr``, built-ins first, then installed entry points."""
    return registered(ENTRY_POINT_GROUP, BUILTIN_LAWS)


def law_names() -> tuple[str, ...]:
    """Every registered law's name, built-ins first."""
    return tuple(available_laws())


@cache
def _import(name: str, target: str) -> Law:
    try:
        law = load_target(target if ":" in target else f"{target}:LAW")
    except (ImportError, AttributeError) as exc:
        raise UnknownLawError(f"law {name!r} ({target}) cannot be imported: {exc}") from exc
    if not isinstance(law, Law) or law.name != name:
        raise UnknownLawError(f"law {name!r} ({target}) is not a Law named {name!r}")
    return law


def law_spec(name: str) -> Law:
    """The law registered as ``name``; imported now, not before. A built-in name needs no scan
    of the entry points (an installed one of its name does not replace it): the loop process
    asks only for its own law."""
    if name in BUILTIN_LAWS:
        return _import(name, BUILTIN_LAWS[name])
    laws = available_laws()
    if name not in laws:
        allowed = ", ".join(repr(n) for n in laws)
        raise UnknownLawError(f"unknown law {name!r}; allowed: {allowed}")
    return _import(name, laws[name])
