"""``stewartd bench soak``: the demo over and over for minutes on each robustness row (issue 28).

Adaptation that learns the wrong thing makes a motion worse the more often it is played. So on
each row of ``bench robustness`` (nominal, the robustness rows, the perturbation rows) the
daemon's own loop plays the demo back to back, lockstep, for ``--minutes`` (10 by default),
streamed through :func:`controller.bench.closed_loop.stream` (nothing kept but per-demo
figures), and checks:

- the last demo's max |y − r| is at most 1.1 × the first's;
- no adaptive parameter ends on a bound of its projection unless the truth is at or beyond it;
- where the truth is known (k± on every simulated rig), the learned gains end no farther from
  it than their seeds, or within 10 % of it (:data:`STAY_SHARE`): the report prints learned
  against truth per leg;
- nothing latched.

The truth of k± is the valve's speed per volt at the leg's mean load over the soak: Ap/(Ku·g)
on the linear rig (g the leg's ``valve_gain`` times a ``valve_gain`` fault); on the nonlinear
rig the orifice flows balanced at that load (:func:`nonlinear_speed_gain`), so a leg carrying
more of the payload extends slower per volt. k_c± (the friction's volts through the leak) are
Kc·Fc/(Ap·Ku) on the linear rig and 0 on the nonlinear one (its closed chambers hold the
friction force without a leak); the bias has no known truth (load, null offset and leak mix).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

import numpy as np

from controller.bench import closed_loop as cl
from controller.bench import robustness as rb
from controller.config.backend import rig_io
from controller.config.records import RigConfig
from controller.ipc.protocol import COL_ADAPT, COL_LOAD_FORCE, COL_R, COL_T, COL_Y
from controller.law.fuzzy_mrac.params import ADAPTIVE_NAMES, adaptive_bounds
from controller.rig.motions import make_motion
from hal.metering import metering_gains
from hal.schema import N_CHANNELS
from hal.sim import SimBackend

__all__ = ["SoakResult", "nonlinear_speed_gain", "rows", "soak", "soak_checks", "truth"]

REPEAT_LIMIT = 1.1
"""The last demo's max |y − r| may be at most this many times the first's (issue 28)."""
BOUND_TOLERANCE = 1e-3
"""A parameter within this share of its projection range of a bound is on it."""
STAY_SHARE = 0.1
"""k± within this share of their truth have stayed put: the demo drives the velocity and the
friction regressors nearly together (both follow the model's speed), so a few per cent trade
between k± and k_c± without the command changing; issue 28's drift was 20–45 % the wrong way."""
_N = len(ADAPTIVE_NAMES)
_FRICTION = (5, 6)


@dataclass(frozen=True)
class SoakResult:
    """One row's soak: per demo its max |y − r| (m, worst leg), the adaptive parameters at the
    end (6 × 7, :data:`ADAPTIVE_NAMES`), their seeds and bounds, the truth where known (nan
    elsewhere), the legs' mean load force (N) and the first latched fault ("" if none)."""

    row: str
    demo_max_m: np.ndarray
    theta_end: np.ndarray
    theta0: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    truth: np.ndarray
    load_n: np.ndarray
    fault: str = ""


def rows(config: RigConfig) -> dict[str, tuple[RigConfig, cl.Schedule | None]]:
    """Every row of ``bench robustness`` as (rig, faults scheduled or None): nominal, the
    robustness rows, the perturbation rows."""
    out: dict[str, tuple[RigConfig, cl.Schedule | None]] = {"nominal": (config, None)}
    for name, (vc, setup, _) in rb.variants(config).items():
        out[name] = (vc, setup)
    for name, vc in rb.perturbations(config).items():
        out[name] = (vc, None)
    return out


def _flow_g(dp: float, laminar_pa: float) -> float:
    return dp / math.sqrt(abs(dp) + laminar_pa)


def nonlinear_speed_gain(config: RigConfig, force_n: float) -> tuple[float, float]:
    """The nonlinear leg's steady speed per volt (m/(V·s), extending and retracting) at a held
    load ``force_n`` (N, > 0 opposes extension), valve gain 1: the spool's two metering edges
    pass the same piston speed (Q_A/A1 = Q_B/A2) with A1·P1 − A2·P2 = F, solved for P1."""
    p = config.hal.params
    cyl, hyd = p.cylinder, p.hydraulics
    a1, a2, ps, pt, ptr = (cyl.ap_extend_m2, cyl.ap_retract_m2, hyd.supply_pa, hyd.tank_pa,
                           hyd.laminar_pa)  # fmt: skip
    _, _, k_pa, k_bt, k_pb, k_at = metering_gains(a1, a2, cyl.ku_m3_per_v_s, ps, pt, ptr)

    def balanced(inflow: float, outflow: float, extend: bool) -> float:
        lo, hi = pt, ps
        for _ in range(80):
            p1 = 0.5 * (lo + hi)
            p2 = (a1 * p1 - force_n) / a2
            if extend:
                gap = inflow * _flow_g(ps - p1, ptr) / a1 - outflow * _flow_g(p2 - pt, ptr) / a2
            else:
                gap = inflow * _flow_g(ps - p2, ptr) / a2 - outflow * _flow_g(p1 - pt, ptr) / a1
            # either way a higher P1 (and so P2) slows the inflow and speeds the outflow
            if gap > 0.0:
                lo = p1
            else:
                hi = p1
        p1 = 0.5 * (lo + hi)
        if extend:
            return inflow * _flow_g(ps - p1, ptr) / a1
        return inflow * _flow_g(ps - (a1 * p1 - force_n) / a2, ptr) / a2

    return balanced(k_pa, k_bt, True), balanced(k_pb, k_at, False)


def _valve_gains(config: RigConfig, schedule: cl.Schedule | None) -> list[float]:
    """Each leg's true valve gain: ``hal.sim.valve_gain`` times the faults ``schedule`` sets."""
    sim = SimBackend(config.hal.params, rig_io(config))
    if schedule is not None:
        schedule(sim, 0.0)
    sim.faults.apply(1e-9)
    return [g * f for g, f in zip(config.hal.params.valve_gain, sim.faults.valve_gain,
                                  strict=True)]  # fmt: skip


def truth(config: RigConfig, schedule: cl.Schedule | None, load_n: np.ndarray) -> np.ndarray:
    """6 × 7 truth of the adaptive parameters where the sim knows it (nan elsewhere): k± =
    1/(speed per volt) at the leg's load ``load_n``, k_c± the friction's volts (module doc)."""
    p = config.hal.params
    cyl = p.cylinder
    out = np.full((N_CHANNELS, _N), math.nan)
    friction = p.friction_n or (cyl.coulomb_friction_n,) * N_CHANNELS
    for n, g in enumerate(_valve_gains(config, schedule)):
        if p.fidelity == "nonlinear":
            ext, ret = nonlinear_speed_gain(config, float(load_n[n]))
            out[n, 5:7] = 0.0
        else:
            ext, ret = cyl.ku_m3_per_v_s / cyl.ap_extend_m2, cyl.ku_m3_per_v_s / cyl.ap_retract_m2
            kc_v = cyl.kc_m5_per_n_s * friction[n] / cyl.ku_m3_per_v_s / g
            out[n, 5:7] = kc_v / cyl.ap_extend_m2, kc_v / cyl.ap_retract_m2
        out[n, 0:2] = 1.0 / (ext * g), 1.0 / (ret * g)
    return out


def soak(config: RigConfig, minutes: float, row: str = "nominal",
         schedule: cl.Schedule | None = None) -> SoakResult:  # fmt: skip
    """The demo back to back for ``minutes`` on ``config`` (``fuzzy_mrac``), streamed."""
    config = cl.with_gains(config, "fuzzy_mrac")
    demo = make_motion("demo", config)
    seconds = minutes * 60.0
    n_demos = max(1, math.ceil(seconds / demo.duration_s - 1e-9))
    per_demo = np.zeros(n_demos)
    load = np.zeros(N_CHANNELS)
    last = np.zeros(N_CHANNELS * _N)
    count = [0]

    def on_rows(r: np.ndarray) -> None:
        y, ref = r[:, COL_Y : COL_Y + N_CHANNELS], r[:, COL_R : COL_R + N_CHANNELS]
        err = np.abs(y - ref).max(axis=1)
        index = np.minimum((r[:, COL_T] / demo.duration_s).astype(int), n_demos - 1)
        np.maximum.at(per_demo, index, err)
        load[:] += r[:, COL_LOAD_FORCE : COL_LOAD_FORCE + N_CHANNELS].sum(axis=0)
        count[0] += len(r)
        last[:] = r[-1, COL_ADAPT : COL_ADAPT + N_CHANNELS * _N]

    fault, at = cl.stream(config, cl.motion_reference(demo), seconds, on_rows, schedule=schedule)
    mean_load = load / max(count[0], 1)
    gains = config.controller.channel_gains["fuzzy_mrac"]
    bounds = [adaptive_bounds(g) for g in gains]
    seeds = [[g.kff_extend_v_s_per_m, g.kff_retract_v_s_per_m, 0.0, 0.0, 0.0,
              g.friction_extend_v, g.friction_retract_v] for g in gains]  # fmt: skip
    return SoakResult(
        row,
        per_demo,
        last.reshape(N_CHANNELS, _N),
        np.array(seeds),
        np.array([b[0] for b in bounds]),
        np.array([b[1] for b in bounds]),
        truth(config, schedule, mean_load),
        mean_load,
        f"{fault} at {at:.1f} s" if fault else "",
    )


def on_bounds(result: SoakResult) -> list[str]:
    """The parameters that end on a bound their truth is not at or beyond, as "leg n name"."""
    out = []
    span = result.hi - result.lo
    for n in range(N_CHANNELS):
        for i, name in enumerate(ADAPTIVE_NAMES):
            tol = BOUND_TOLERANCE * span[n, i]
            value, true = result.theta_end[n, i], result.truth[n, i]
            low = value <= result.lo[n, i] + tol and not true <= result.lo[n, i] + tol
            high = value >= result.hi[n, i] - tol and not true >= result.hi[n, i] - tol
            if low or high:
                out.append(f"leg {n + 1} {name}")
    return out


def toward_truth(result: SoakResult) -> float:
    """The worst ratio |learned − truth| / max(|seed − truth|, :data:`STAY_SHARE` · truth) of
    k± over the legs (≤ 1: every gain ended at least as close to its truth as it started, or
    within :data:`STAY_SHARE` of it)."""
    worst = 0.0
    for n in range(N_CHANNELS):
        for i in (0, 1):
            true = result.truth[n, i]
            start = max(abs(result.theta0[n, i] - true), STAY_SHARE * abs(true))
            worst = max(worst, abs(result.theta_end[n, i] - true) / start)
    return worst


def soak_checks(result: SoakResult) -> list[rb.Check]:
    """The soak's floors (module doc) as ``bench robustness`` checks."""
    row = f"soak: {result.row}"
    first, final = float(result.demo_max_m[0]), float(result.demo_max_m[-1])
    if result.fault:  # the demos after it ran with the valves at null
        final = math.inf
    out = [rb.Check(row, f"latched {result.fault}", 1.0, 0.0, "")] if result.fault else []
    bounded = on_bounds(result)
    out += [
        rb.Check(row, "last demo / first: max |y − r|", final / first, REPEAT_LIMIT, ""),
        rb.Check(row, f"  (first {first * 1e3:.3f}, last {final * 1e3:.3f} mm)", 0, math.inf, ""),
        rb.Check(row, "parameters ending on a bound", float(len(bounded)), 1.0, ""),
        rb.Check(row, "k± |learned − truth| / |seed − truth|", toward_truth(result), 1.0, ""),
    ]
    return out


def truth_table(result: SoakResult) -> str:
    """Learned against truth per leg (k± V·s/m, k_c± V), and what ended on a bound."""
    lines = [f"  {result.row}: learned (truth) per leg; mean load force"]
    for n in range(N_CHANNELS):
        t, r = result.theta_end[n], result.truth[n]
        lines.append(
            f"    leg {n + 1}: k⁺ {t[0]:6.1f} ({r[0]:6.1f})  k⁻ {t[1]:6.1f} ({r[1]:6.1f})  "
            f"k_c± {t[5]:5.2f} {t[6]:5.2f} ({r[5]:4.2f} {r[6]:4.2f})  "
            f"b {t[2]:+5.2f} {t[3]:+5.2f} {t[4]:+5.2f}  F {result.load_n[n]:7.0f} N"
        )
    bounded = on_bounds(result)
    if bounded:
        lines.append("    on a bound: " + ", ".join(bounded))
    return "\n".join(lines)


def run(config_path: str, argv: list[str]) -> int:
    """Soak every row (or ``--rows``); 1 if a floor fails, 2 for a bad rig file."""
    parser = argparse.ArgumentParser(prog="stewartd bench soak")
    parser.add_argument("--minutes", type=float, default=10.0, help="per row (default 10)")
    parser.add_argument("--rows", nargs="*", default=None, metavar="ROW",
                        help="only these rows (names as bench robustness prints them)")  # fmt: skip
    args = parser.parse_args(argv)
    config = rb.load_sim_rig(config_path, "soak")
    if config is None:
        return 2
    table = rows(config)
    unknown = [r for r in args.rows or () if r not in table]
    if unknown:
        print(f"unknown rows {unknown}; the rows are: {', '.join(table)}")
        return 2
    print(f"demo soaks (issue 28), {args.minutes:g} min a row, lockstep, {config.source}:")
    code = 0
    for name, (vc, setup) in table.items():
        if args.rows is not None and name not in args.rows:
            continue
        result = soak(vc, args.minutes, name, setup)
        checks = soak_checks(result)
        print(rb.report("fuzzy_mrac", checks).split("\n", 1)[1])
        print(truth_table(result), flush=True)
        if not all(c.ok for c in checks):
            code = 1
    print("result: every soak floor met" if code == 0 else "result: soak floor FAILED")
    return code
