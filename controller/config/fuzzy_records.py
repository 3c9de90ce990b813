"""The fuzzy tables' records (:class:`FuzzyTables`, :class:`Membership`), apart from their reader.

A validated rig config holds its tables as these records, and the loop process unpickles
them: kept here, beside nothing, the loop imports neither YAML nor ``importlib.resources``
(~25 ms of CPU at each loop start). Reading and validating a table file is
:mod:`controller.config.fuzzy_tables`, which re-exports both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["FuzzyTables", "Membership"]


@dataclass(frozen=True)
class Membership:
    """One membership function: kind 'tri' (a, b, c) or 'z'/'s' (a, b; c unused)."""

    name: str
    kind: str
    a: float
    b: float
    c: float = math.nan


@dataclass(frozen=True)
class FuzzyTables:
    """The validated tables: sets of each input, rule coefficients c[row = rate][col = error]."""

    domain: tuple[float, float]
    error_sets: tuple[Membership, ...]
    rate_sets: tuple[Membership, ...]
    rules: tuple[tuple[float, ...], ...]
    source: str
