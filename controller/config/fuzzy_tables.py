"""The fuzzy tables of PAPER §5 (Tables 2–4) as validated data.

The packaged tables are ``controller/config/data/fuzzy_tables.yaml``; a rig file may name its
own (``controller.fuzzy_tables``). :func:`controller.config.load.load` resolves them, so the
law (:mod:`controller.law.fuzzy`) compiles records and never reads a file.
"""

from __future__ import annotations

import math
from importlib import resources
from itertools import pairwise
from pathlib import Path
from typing import Any

import yaml

from controller.config.fuzzy_records import FuzzyTables, Membership
from controller.config.safe_yaml import UnsafeFileError, parse_yaml, read_text
from hal.schema import show

__all__ = [
    "DEFAULT_TABLES",
    "FuzzyTableError",
    "FuzzyTables",
    "Membership",
    "load_tables",
    "parse_tables",
]

DEFAULT_TABLES = "fuzzy_tables.yaml"
KINDS = {"tri": 3, "z": 2, "s": 2}


class FuzzyTableError(ValueError):
    """A fuzzy table file is unusable; ``lines`` holds one message per problem."""

    def __init__(self, lines: list[str]) -> None:
        super().__init__("\n".join(lines))
        self.lines = lines


def load_tables(path: str | Path | None = None) -> FuzzyTables:
    """Read and validate a table file (``None``: the packaged PAPER tables)."""
    if path is None:
        ref = resources.files("controller.config") / "data" / DEFAULT_TABLES
        text, source = ref.read_text(encoding="utf-8"), f"<package>/{DEFAULT_TABLES}"
    else:
        source = str(path)
        try:
            text = read_text(path)
        except UnsafeFileError as exc:
            raise FuzzyTableError([f"{source}: {exc}"]) from None
    try:
        data = parse_yaml(text)
    except yaml.YAMLError as exc:
        raise FuzzyTableError([f"{source}: YAML syntax error: {exc}"]) from None
    return parse_tables(data, source)


def parse_tables(data: Any, source: str = "<data>") -> FuzzyTables:
    """Validate plain data as fuzzy tables; every problem is reported with its key."""
    problems: list[str] = []

    def bad(key: str, value: Any, allowed: str) -> None:
        problems.append(f"{source}: {key}: got {show(value)}; {allowed}")

    if not isinstance(data, dict):
        raise FuzzyTableError([f"{source}: <top>: got {type(data).__name__}; expected a mapping"])
    allowed_keys = ("domain", "error_sets", "rate_sets", "consequents", "rules")
    for key in data:
        if key not in allowed_keys:
            bad(key, key, "unknown key; allowed: " + ", ".join(allowed_keys))
    for key in allowed_keys:
        if key not in data:
            bad(key, None, "missing required key")
    if problems:
        raise FuzzyTableError(problems)
    domain = _parse_domain(data["domain"], bad)
    error_sets = _parse_sets(data["error_sets"], "error_sets", bad)
    rate_sets = _parse_sets(data["rate_sets"], "rate_sets", bad)
    coeffs = _parse_consequents(data["consequents"], bad)
    rules = _parse_rules(data["rules"], rate_sets, error_sets, coeffs, bad)
    if problems:
        raise FuzzyTableError(problems)
    return FuzzyTables(domain, error_sets, rate_sets, rules, source)


def _is_num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _parse_domain(value: Any, bad: Any) -> tuple[float, float]:
    if (
        isinstance(value, list)
        and len(value) == 2
        and all(map(_is_num, value))
        and value[0] < value[1]
    ):
        return float(value[0]), float(value[1])
    bad("domain", value, "expected [low, high] with low < high")
    return (-6.0, 6.0)


def _parse_sets(value: Any, key: str, bad: Any) -> tuple[Membership, ...]:
    if not isinstance(value, dict) or not value:
        bad(key, value, "expected a mapping of set name to [tri, a, b, c] | [z, a, b] | [s, a, b]")
        return ()
    out = []
    for name, spec in value.items():
        where = f"{key}.{name}"
        if not isinstance(name, str):
            bad(where, name, "set names must be strings (quote names YAML reads as bool: NO, ON)")
            continue
        kind = spec[0] if isinstance(spec, list) and spec else None
        if kind not in KINDS:
            bad(where, spec, "expected [tri, a, b, c], [z, a, b] or [s, a, b]")
            continue
        params = spec[1:]
        if len(params) != KINDS[kind] or not all(map(_is_num, params)):
            bad(where, spec, f"{kind} takes {KINDS[kind]} finite numbers")
            continue
        if any(p >= q for p, q in pairwise(params)):
            order = "a < b < c" if kind == "tri" else "a < b"
            bad(where, spec, f"expected {order}")
            continue
        out.append(Membership(str(name), kind, *map(float, params)))
    return tuple(out)


def _parse_consequents(value: Any, bad: Any) -> dict[str, float]:
    if not isinstance(value, dict) or not value:
        bad("consequents", value, "expected a mapping of name to coefficient of Ke·e")
        return {}
    out = {}
    for name, c in value.items():
        if _is_num(c):
            out[str(name)] = float(c)
        else:
            bad(f"consequents.{name}", c, "expected a finite number")
    return out


def _parse_rules(
    value: Any,
    rate_sets: tuple[Membership, ...],
    error_sets: tuple[Membership, ...],
    coeffs: dict[str, float],
    bad: Any,
) -> tuple[tuple[float, ...], ...]:
    rows = [m.name for m in rate_sets]
    if not isinstance(value, dict) or [str(k) for k in value] != rows:
        bad("rules", list(value) if isinstance(value, dict) else value,
            f"expected one row per rate set, in order: {', '.join(rows)}")  # fmt: skip
        return ()
    out = []
    for name, row in value.items():
        if not isinstance(row, list) or len(row) != len(error_sets):
            bad(f"rules.{name}", row, f"expected a list of {len(error_sets)} consequent names")
            continue
        for j, cname in enumerate(row):
            if str(cname) not in coeffs:
                bad(f"rules.{name}[{j}]", cname, "expected one of " + ", ".join(coeffs))
        out.append(tuple(coeffs.get(str(c), 0.0) for c in row))
    return tuple(out)
