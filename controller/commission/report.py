"""Commissioning's output directory (``DIR/report.md``, ``DIR/result.json``,
``DIR/rig.patch.yaml``, PNGs with the ``plot`` extra) and, in lockstep, every identified figure
against the simulated rig's truth with issue 31's floors (:func:`judge`)."""

from __future__ import annotations

import json
import math
import statistics
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from controller.commission.patch import patch_text, proposed_null
from controller.commission.plots import write_plots
from controller.commission.procedure import LegResult, Result
from controller.commission.truth import LegTruth

__all__ = ["FLOORS", "Row", "figure_lines", "judge", "write"]

FLOORS = {
    "null_v": 0.02,
    "deadband_v": 0.02,
    "valve_null_v": 0.02,
    "gain_extend": 0.03,
    "gain_retract": 0.03,
    "sensor_gain": 0.003,
    "sensor_offset_m": 0.0001,
    "delay_ticks": 1.0,
    "bandwidth": 0.10,
}
"""Issue 31's floors: absolute (V, m, ticks) or relative (gains, bandwidth). The deadband's
is ours (the issue gives none): the null's 0.02 V, since the band's edges move the null
the loop needs by as much."""


@dataclass(frozen=True)
class Row:
    """One identified figure against its truth: ``error`` in the floor's terms."""

    leg: int
    name: str
    identified: float
    sigma: float
    truth: float
    error: float
    floor: float

    @property
    def met(self) -> bool:
        return math.isfinite(self.error) and abs(self.error) <= self.floor


def _rel(a: float, b: float) -> float:
    return a / b - 1.0 if b else math.nan


def judge(result: Result, truths: list[LegTruth]) -> list[Row]:
    """Every floor of every tested leg; a test that did not run or identified nothing is a
    row with a NaN error (NOT MET)."""
    rows = []
    nan = math.nan
    for r in result.legs:
        t = truths[r.leg]

        def add(name: str, est, truth: float, relative: bool, r=r) -> None:
            value, sigma = (nan, nan) if est is None else (est.value, est.sigma)
            err = _rel(value, truth) if relative else value - truth
            rows.append(Row(r.leg, name, value, sigma, truth, err, FLOORS[name]))

        if "null" in result.tests:
            add("null_v", proposed_null(r), t.null_v, False)
        if "gain" in result.tests:
            add("deadband_v", r.deadband_v, t.deadband_v, False)
            if t.deadband_v > 0.0:  # without a band it is only the slopes' kink: reported
                add("valve_null_v", r.valve_null_v, t.valve_null_v, False)
            add("gain_extend", r.extend.gain if r.extend else None, t.gain_extend_m_v_s, True)
            add("gain_retract", r.retract.gain if r.retract else None, t.gain_retract_m_v_s, True)
        if "sensor" in result.tests:
            add("sensor_gain", r.sensor_gain_m_per_v, t.sensor_gain_m_per_v, True)
            add("sensor_offset_m", r.sensor_offset_m, t.sensor_offset_m, False)
        if "delay" in result.tests:
            d = r.plant.delay if r.plant else None
            value = nan if d is None else d.value  # not rounded: within one tick of the truth
            err = value - t.delay_ticks
            rows.append(Row(r.leg, "delay_ticks", value, nan if d is None else d.sigma,
                            t.delay_ticks, err, FLOORS["delay_ticks"]))  # fmt: skip
        if "bandwidth" in result.tests:
            bw = r.bandwidth_hz
            truth = nan if r.bandwidth_true_hz is None else r.bandwidth_true_hz
            add("bandwidth", bw, truth, True)
    return rows


def _est(e) -> dict[str, float] | None:
    return None if e is None else e.as_dict()


def leg_json(r: LegResult) -> dict[str, Any]:
    def line(v):
        if v is None:
            return None
        return {"gain_m_v_s": v.gain.as_dict(), "friction_v": v.friction_v.as_dict(),
                "nonlinearity": v.nonlinearity,
                "lag_s": v.lag_s, "samples": v.samples,
                "levels_v": [float(x) for x in v.u_v],
                "levels_m_s": [float(x) for x in v.v_m_s]}  # fmt: skip

    return {
        "leg": r.leg + 1,
        "hold_command_v": _est(r.hold_v),
        "null_offset_v": _est(r.null_v),
        "deadband_v": _est(r.deadband_v),
        "valve_null_offset_v": _est(r.valve_null_v),
        "proposed_null_offset_v": _est(proposed_null(r)),
        "ramps": None if r.ramp is None else {
            "edges_v": list(r.ramp.edges_v), "band_speed_m_s": r.ramp.band_m_s,
            "slopes_m_v_s": list(r.ramp.slopes_m_v_s), "lag_s": r.ramp.lag_s,
            "unbanded_hold_v": r.ramp.unbanded_v.as_dict(),
            "rms_m_s": r.ramp.rms_m_s},
        "extend": line(r.extend),
        "retract": line(r.retract),
        "breakaway_v": None if r.breakaway_v is None else {
            "extend": r.breakaway_v[0].as_dict(), "retract": r.breakaway_v[1].as_dict()},
        "plant": None if r.plant is None else {
            "gain_m_v_s": r.plant.gain_m_v_s, "pole_rad_s": r.plant.pole_rad_s,
            "lag_s": r.plant.lag_s, "delay_ticks": r.plant.delay.as_dict(), "rms": r.plant.rms},
        "sensor_gain_m_per_v": _est(r.sensor_gain_m_per_v),
        "sensor_offset_m": _est(r.sensor_offset_m),
        "load_sensitivity_v_per_m": r.load_sensitivity_v_per_m,
        "load_sensitivity_v_per_n": _est(r.load_sensitivity),
        "bandwidth_hz": _est(r.bandwidth_hz),
        "phase_margin_deg": _est(r.phase_margin_deg),
        "crossover_hz": _est(r.crossover_hz),
        "gain_margin_db": _est(r.gain_margin_db),
        "phase_crossover_hz": _est(r.phase_crossover_hz),
        "modulus_margin": _est(r.modulus_margin),
        "resonance_hz": None if r.plant is None else _est(r.plant.resonance_hz),
        "resonance_damping": None if r.plant is None else r.plant.damping,
        "notes": r.notes,
    }  # fmt: skip


def _fmt(x: float) -> str:
    return "—" if not math.isfinite(x) else f"{x:.6g}"


def figure_lines(result: Result, truths: list[LegTruth] | None = None) -> list[str]:
    """The identified figures without a floor in issue 31, each ± 1σ, one line a leg (the
    simulated rig's truth where it knows one)."""
    out = []
    for r in result.legs:
        t = truths[r.leg] if truths else None
        parts = []
        if r.phase_margin_deg is not None:
            parts.append(f"phase margin {_pm(r.phase_margin_deg)} ° at {_pm(r.crossover_hz)} Hz")
            parts.append(
                f"gain margin {_pm(r.gain_margin_db)} dB at {_pm(r.phase_crossover_hz)} Hz; "
                f"min |1 + L| {_pm(r.modulus_margin)}"
            )
        if r.plant is not None:
            known = f", one leg's formula {t.resonance_hz:.3g}" if t else ""
            parts.append(f"resonance {_pm(r.plant.resonance_hz)} Hz (ζ {r.plant.damping:.2g}"
                         f"{known})")  # fmt: skip
        if r.extend is not None and r.retract is not None:
            known = (f" (truth {t.friction_extend_v:.3g} / {t.friction_retract_v:.3g})"
                     if t else "")  # fmt: skip
            ext, ret = r.extend.friction_v, r.retract.friction_v
            past = ""
            null = proposed_null(r)
            if null is not None and null is r.valve_null_v and r.hold_v is not None:
                # the lines' intercepts are from the hold, inside the band: from the band
                moved = null.value - r.hold_v.value - result.config.valves.null_offset_v[r.leg]
                db = r.deadband_v.value
                past = (f" from the hold; past the deadband {ext.value - moved - db:.3g} / "
                        f"{ret.value + moved - db:.3g} V")  # fmt: skip
            parts.append(f"Coulomb friction ext/ret {_pm(ext)} / {_pm(ret)} V{past}{known}")
        if r.valve_null_v is not None:
            which = "the band's centre" if proposed_null(r) is r.valve_null_v else "the hold's"
            known = f" (truth {t.valve_null_v:.4g})" if t else ""
            parts.append(f"valve null (the band's centre) {_pm(r.valve_null_v)} V{known}; the "
                         f"null proposed: {which}")  # fmt: skip
        if r.breakaway_v is not None:
            known = f" (truth {t.breakaway_v:.3g}: no static friction)" if t else ""
            parts.append(f"breakaway ext/ret {_pm(r.breakaway_v[0])} / "
                         f"{_pm(r.breakaway_v[1])} V{known}")  # fmt: skip
        if r.load_sensitivity is not None:
            known = f" (truth {t.load_sensitivity_v_per_n * 1e6:.4g})" if t else ""
            parts.append(f"load sensitivity {_pm(r.load_sensitivity, 1e6)} µV/N{known}")
        if parts:
            out.append(f"leg {r.leg + 1}: " + "; ".join(parts))
    return out


def verdict_lines(rows: list[Row]) -> list[str]:
    """The floors table (Markdown) and the verdict line."""
    out = ["| leg | figure | identified | ±1σ | truth | error | floor | |",
           "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for row in rows:
        out.append(
            f"| {row.leg + 1} | {row.name} | {_fmt(row.identified)} | {_fmt(row.sigma)} | "
            f"{_fmt(row.truth)} | {_fmt(row.error)} | {row.floor:g} | "
            f"{'MET' if row.met else 'NOT MET'} |"
        )
    met = sum(r.met for r in rows)
    out.append("")
    out.append(f"floors: {met} of {len(rows)} met — {'MET' if met == len(rows) else 'NOT MET'}")
    return out


def write(out: Path, result: Result, rows: list[Row] | None, when: str) -> None:
    """report.md, result.json, rig.patch.yaml and the plots into ``out`` (created)."""
    out.mkdir(parents=True, exist_ok=True)
    config = result.config
    data = {
        "rig": config.source,
        "when": when,
        "form": "quick" if result.quick else "full",
        "tests": list(result.tests),
        "loop_time_s": result.ticks * config.loop.period_s,
        "legs": [leg_json(r) for r in result.legs],
    }
    if rows is not None:
        data["floors"] = [{**row.__dict__, "leg": row.leg + 1, "met": row.met} for row in rows]
    (out / "result.json").write_text(json.dumps(data, indent=1, allow_nan=True) + "\n")
    (out / "rig.patch.yaml").write_text(patch_text(config, result, when))
    md = [
        f"# Commissioning of {config.name}",
        "",
        f"Rig file `{config.source}`, {when}, {data['form']} form, tests "
        f"{', '.join(result.tests)}; {data['loop_time_s']:.1f} s of loop time.",
        "",
        "| leg | null V | deadband V | valve null V | ext. gain mm/(V·s) | ret. gain mm/(V·s) | "
        "friction ext/ret V | "
        "breakaway ext/ret V | "
        "sensor gain mm/V | sensor offset mm | delay ticks | bandwidth Hz | phase margin ° | "
        "resonance Hz | load sensitivity µV/N |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result.legs:
        md.append(
            f"| {r.leg + 1} | {_pm(r.null_v)} | {_pm(r.deadband_v)} | {_pm(r.valve_null_v)} | "
            f"{_pm(r.extend.gain if r.extend else None, 1e3)} | "
            f"{_pm(r.retract.gain if r.retract else None, 1e3)} | "
            f"{_pm(r.extend.friction_v if r.extend else None)} / "
            f"{_pm(r.retract.friction_v if r.retract else None)} | "
            f"{_pm(r.breakaway_v[0] if r.breakaway_v else None)} / "
            f"{_pm(r.breakaway_v[1] if r.breakaway_v else None)} | "
            f"{_pm(r.sensor_gain_m_per_v, 1e3)} | {_pm(r.sensor_offset_m, 1e3)} | "
            f"{_pm(r.plant.delay if r.plant else None)} | {_pm(r.bandwidth_hz)} | "
            f"{_pm(r.phase_margin_deg)} | {_pm(r.plant.resonance_hz if r.plant else None)} | "
            f"{_pm(r.load_sensitivity, 1e6)} |"
        )
    notes = [f"- leg {r.leg + 1}: {n}" for r in result.legs for n in r.notes]
    notes += speed_notes(result)
    if notes:
        md += ["", "Notes:", *notes]
    if rows is not None:
        md += ["", "## Against the simulated rig's truth (issue 31's floors)", "",
               *verdict_lines(rows)]  # fmt: skip
    plots = write_plots(out, result)
    md += [
        "",
        "Plots: "
        + (
            ", ".join(f"`{p}`" for p in plots)
            if plots
            else "none (the optional plot extra: pip install 'stewartd[plot]')"
        ),
    ]
    md += ["", "The proposed rig-file patch is `rig.patch.yaml` (docs/commissioning.md)."]
    (out / "report.md").write_text("\n".join(md) + "\n")


WEAK_VALVE_RATIO = 0.9
"""A leg whose speed at the valve's limit is below this share of the tested legs' median is
named in the report's notes."""


def speed_notes(result: Result) -> list[str]:
    """A note for each leg whose valve, at its limit, gives less than
    :data:`WEAK_VALVE_RATIO` of the tested legs' median speed, each way. The rig moves its
    legs together, so a motion the others follow can ask more than that leg gives: it then
    lags, at the valve's limit, until the motion slows. The speed is gain × (limit − |null| −
    friction): the gain is the slope at 4.5–9 mm/s, and the docking rig's leg gives ~1 % less
    at 10 V (rig seed 6, leg 5: 67.2 against 66.6 mm/s)."""
    c = result.config
    out = []
    for word in ("extend", "retract"):
        speeds = {}
        for r in result.legs:
            line = getattr(r, word)
            if line is None or not math.isfinite(line.gain.value):
                continue
            null = abs(r.null_v.value) if r.null_v is not None else 0.0
            friction = line.friction_v.value if math.isfinite(line.friction_v.value) else 0.0
            speeds[r.leg] = line.gain.value * (c.valves.limit_v[r.leg] - null - friction)
        if len(speeds) < 2:
            continue
        median = statistics.median(speeds.values())
        for n, v in speeds.items():
            if v < WEAK_VALVE_RATIO * median:
                out.append(
                    f"- leg {n + 1}: {word}ing, its valve gives ~{v * 1e3:.3g} mm/s at "
                    f"{c.valves.limit_v[n]:g} V, {(1.0 - v / median) * 100:.0f} % less than the "
                    f"tested legs' median ({median * 1e3:.3g} mm/s): a motion the others "
                    f"follow can ask more than it gives, and it lags there"
                )
    return out


def _pm(e, scale: float = 1.0) -> str:
    if e is None or not math.isfinite(e.value):
        return "—"
    return f"{e.value * scale:.6g} ± {abs(e.sigma * scale):.2g}"
