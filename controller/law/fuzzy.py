"""The T-S fuzzy inference system of PAPER §5 (eqs 9–12, Tables 2–4).

f(x_e, x_d) with x_e = Ke·e and x_d = Kė·ė, both clipped to the domain [−6, 6]: firing strength
w_ij = μ_i(x_d)·μ_j(x_e) (product AND), consequent f_ij = c_ij·x_e (c_ij ∈ {0, 0.3, 0.6, 1}),
output Σ w·f / Σ w, and 0 when no rule fires.

The tables are data (``controller/config/data/fuzzy_tables.yaml``; a rig file may name its own). At
start-up :class:`CompiledFis` splits each input's domain at every breakpoint; on each piece the
sets that are non-zero (at most three) are fixed polynomials of x, so one evaluation is a bisect
per input and straight-line float arithmetic: no loops, no numpy, no allocation. Plain floats
measured faster than numpy at six channels (docs/tuning.md). :func:`reference_eval` is the
dense, literal evaluation of the tables, kept as the definition the compiled form is tested
and benchmarked against.
"""

from __future__ import annotations

from bisect import bisect_right
from itertools import pairwise

from controller.config.fuzzy_records import FuzzyTables, Membership

__all__ = ["CompiledFis", "coverage_problems", "membership", "reference_eval"]

_MAX_OVERLAP = 3


def membership(mf: Membership, x: float) -> float:
    """μ(x) literally as PAPER eqs 10–12 (not real-time optimised)."""
    a, b, c = mf.a, mf.b, mf.c
    if mf.kind == "tri":
        if x <= a or x >= c:
            return 0.0
        return (x - a) / (b - a) if x <= b else (c - x) / (c - b)
    if x <= a:
        z = 1.0
    elif x <= (a + b) / 2.0:
        z = 1.0 - 2.0 * ((x - a) / (b - a)) ** 2
    elif x <= b:
        z = 2.0 * ((x - b) / (b - a)) ** 2
    else:
        z = 0.0
    return z if mf.kind == "z" else 1.0 - z


def reference_eval(tables: FuzzyTables, x_e: float, x_d: float) -> float:
    """f(x_e, x_d) by the dense weighted average over every rule (the definition)."""
    lo, hi = tables.domain
    x_e, x_d = min(max(x_e, lo), hi), min(max(x_d, lo), hi)
    num = den = 0.0
    for i, row_set in enumerate(tables.rate_sets):
        for j, col_set in enumerate(tables.error_sets):
            w = membership(row_set, x_d) * membership(col_set, x_e)
            num += w * tables.rules[i][j] * x_e
            den += w
    return num / den if den > 0.0 else 0.0


def coverage_problems(tables: FuzzyTables) -> list[str]:
    """At most three sets may overlap anywhere (the compiled form's straight-line slots)."""
    problems = []
    for key in ("error_sets", "rate_sets"):
        sets = getattr(tables, key)
        for lo, hi in _pieces(tables.domain, sets):
            mid = 0.5 * (lo + hi)
            active = [m.name for m in sets if membership(m, mid) > 0.0]
            if len(active) > _MAX_OVERLAP:
                problems.append(
                    f"{tables.source}: {key}: got {active!r}; "
                    f"at most {_MAX_OVERLAP} sets may overlap (at x = {mid:g})"
                )
                break
    return problems


# ---------------------------------------------------------------- compiled, real-time form


def _pieces(domain: tuple[float, float], sets: tuple[Membership, ...]) -> list[tuple[float, float]]:
    """The intervals between consecutive breakpoints (a, b, c and Z/S midpoints) in the domain."""
    lo, hi = domain
    points = {lo, hi}
    for m in sets:
        points.update((m.a, m.b) if m.kind != "tri" else (m.a, m.b, m.c))
        if m.kind != "tri":
            points.add((m.a + m.b) / 2.0)
    inner = sorted(p for p in points if lo <= p <= hi)
    return list(pairwise(inner))


def _piece_poly(m: Membership, x: float) -> tuple[float, float, float, float, float]:
    """(p, w, s0, s1, s2) with μ = s0 + t·(s1 + s2·t), t = (x − p)/w, on the piece holding x."""
    a, b, c = m.a, m.b, m.c
    if m.kind == "tri":
        return (a, b - a, 0.0, 1.0, 0.0) if x <= b else (c, b - c, 0.0, 1.0, 0.0)
    z_first = (a, b - a, 1.0, 0.0, -2.0)
    z_second = (b, b - a, 0.0, 0.0, 2.0)
    if x <= a:
        return (0.0, 1.0, 1.0 if m.kind == "z" else 0.0, 0.0, 0.0)
    if x >= b:
        return (0.0, 1.0, 0.0 if m.kind == "z" else 1.0, 0.0, 0.0)
    p, w, s0, s1, s2 = z_first if x <= (a + b) / 2.0 else z_second
    return (p, w, s0, s1, s2) if m.kind == "z" else (p, w, 1.0 - s0, -s1, -s2)


_EMPTY = (0.0, 1.0, 0.0, 0.0, 0.0)


def _compile_input(
    domain: tuple[float, float], sets: tuple[Membership, ...]
) -> tuple[list[float], list[tuple[float, ...]], list[tuple[int, ...]]]:
    """Breakpoints, per-piece slot polynomials (3 × 5 floats) and per-piece set indices."""
    pieces = _pieces(domain, sets)
    polys, indices = [], []
    for lo, hi in pieces:
        mid = 0.5 * (lo + hi)
        active = [j for j, m in enumerate(sets) if membership(m, mid) > 0.0]
        slots = [_piece_poly(sets[j], mid) for j in active]
        slots += [_EMPTY] * (_MAX_OVERLAP - len(slots))
        polys.append(tuple(v for s in slots for v in s))
        indices.append(tuple(active) + (-1,) * (_MAX_OVERLAP - len(active)))
    breaks = [hi for _, hi in pieces[:-1]]
    return breaks, polys, indices


class CompiledFis:
    """f(x_e, x_d) compiled from :class:`FuzzyTables` for the 1 ms path.

    ``evaluate`` is real-time safe: two bisects, fifteen memberships' worth of straight-line
    float arithmetic over three slots per input, no allocation that outlives the call.
    """

    def __init__(self, tables: FuzzyTables) -> None:
        self.tables = tables
        self.lo, self.hi = tables.domain
        self.breaks_e, self.polys_e, idx_e = _compile_input(tables.domain, tables.error_sets)
        self.breaks_d, self.polys_d, idx_d = _compile_input(tables.domain, tables.rate_sets)
        n_d = len(self.polys_d)
        self.n_d = n_d
        self.coef: list[tuple[float, ...]] = []
        for je in idx_e:
            for id_ in idx_d:
                self.coef.append(
                    tuple(tables.rules[i][j] if i >= 0 and j >= 0 else 0.0 for i in id_ for j in je)
                )

    def evaluate(self, x_e: float, x_d: float) -> float:
        """f(x_e, x_d); inputs are clipped to the domain first. Real-time safe."""
        lo, hi = self.lo, self.hi
        if x_e < lo:
            x_e = lo
        elif x_e > hi:
            x_e = hi
        if x_d < lo:
            x_d = lo
        elif x_d > hi:
            x_d = hi
        ke = bisect_right(self.breaks_e, x_e)
        kd = bisect_right(self.breaks_d, x_d)
        p0, w0, a0, b0, c0, p1, w1, a1, b1, c1, p2, w2, a2, b2, c2 = self.polys_e[ke]
        t = (x_e - p0) / w0
        e0 = a0 + t * (b0 + c0 * t)
        t = (x_e - p1) / w1
        e1 = a1 + t * (b1 + c1 * t)
        t = (x_e - p2) / w2
        e2 = a2 + t * (b2 + c2 * t)
        p0, w0, a0, b0, c0, p1, w1, a1, b1, c1, p2, w2, a2, b2, c2 = self.polys_d[kd]
        t = (x_d - p0) / w0
        d0 = a0 + t * (b0 + c0 * t)
        t = (x_d - p1) / w1
        d1 = a1 + t * (b1 + c1 * t)
        t = (x_d - p2) / w2
        d2 = a2 + t * (b2 + c2 * t)
        den = (d0 + d1 + d2) * (e0 + e1 + e2)
        if not den > 0.0:
            return 0.0
        k00, k01, k02, k10, k11, k12, k20, k21, k22 = self.coef[ke * self.n_d + kd]
        num = (
            d0 * (k00 * e0 + k01 * e1 + k02 * e2)
            + d1 * (k10 * e0 + k11 * e1 + k12 * e2)
            + d2 * (k20 * e0 + k21 * e1 + k22 * e2)
        )
        return x_e * num / den
