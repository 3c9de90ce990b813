"""``stewartd bench paper --out DIR``: every scenario of PAPER §6, three laws, two rigs, figures.

Each scenario runs in lockstep through the one harness (:func:`controller.bench.closed_loop.run`:
the daemon's own loop, supervisor included) for the laws ``paper`` (the paper's literal law),
``fuzzy_mrac`` and ``pid``, on the paper's ideal channel (``--preset``, default
``config/paper.yaml``) and on the realistic default rig (``--config``, default
``config/sim.yaml``). Lockstep is deterministic, so the numbers are the
same on every machine; only the wall time differs. Writes:

- ``DIR/paper.json``: ``{"generated", "machine", "rigs", "notes", "results": [...]}``, one
  result per scenario × law × rig with the fields of :data:`FIELDS` (``asymmetry_pct`` only on
  the paired up/down scenarios);
- ``DIR/paper.md``: per scenario and rig the paper's claim, the three laws and pass/fail, and
  a sentence wherever ``pid`` or ``paper`` beats ``fuzzy_mrac``;
- ``DIR/<scenario>.png`` (with the optional ``.[plot]`` extra, matplotlib): desired, the three
  laws and the error r − y underneath, for each rig, like the paper's figures.

Metrics are of the true stroke behind the sensors (on the realistic rig a 12-bit reading is
73 µm a count, 0.7 % of the step). Steps settle into ±2 % of the step (s after the step),
overshoot and steady error (mean 1.5–2 s after the step) in % of the step, worst of six legs;
|y − y_m| (the law's model-following error) and |y − r| (the commanded pose) in mm, max and
rms of the worst leg over the whole run. A run in which the supervisor latched a fault says
so (``fault`` in paper.json: code, leg and time; "FAULT" in the table) and fails the claim
for ``fuzzy_mrac``; a ``pid`` that latched loses the comparison. Exit status 1 if a
``fuzzy_mrac`` floor on the paper preset fails (:data:`FLOORS`), 2 on a bad rig file.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import multiprocessing
import os
import platform
import resource
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from controller.bench import closed_loop as harness
from controller.config.load import derive, load
from controller.config.records import ConfigError, RigConfig
from controller.law.registry import law_names
from controller.rig.dynamics import forward_each
from controller.rig.feasibility import check_motion
from controller.rig.motions import TWO_PI, Motion, envelope
from hal.kinematics import Kinematics
from hal.schema import N_CHANNELS

RIGS = ("paper", "realistic")
FIELDS = (
    "scenario",
    "law",
    "rig",
    "settling_time_s",
    "overshoot_pct",
    "steady_state_error_pct",
    "max_model_error_mm",
    "rms_model_error_mm",
    "max_ref_error_mm",
    "rms_ref_error_mm",
    "max_pose_error_mm",
    "max_pose_error_mrad",
    "max_locked_mm",
    "peak_load_error_mm",
    "saturated_pct",
    "fault",
)
STEP_AT_S = 0.1
STEP_M = 0.010
LOAD_N = 2000.0
LOAD_STEP_AT_S = 1.0
HOLD_LOAD_AT_S = 1.0  # hold_load_2000n: the load arrives here, the legs at +10 mm since STEP_AT_S
HOLD_RECOVER_S = 0.5  # ... and is judged from this long after it
YAW_HZ = 0.5
YAW_MAX_DEG = 20.0  # the paper's yaw (Figs 17-19); smaller where check-motion refuses it
YAW_RESOLUTION_DEG = 0.1
POSE_EVERY = 10  # ticks between two forward-kinematics samples of the pose error
PLOT_EVERY = 5
Reference = Callable[[float, list[float]], None]


@dataclass(frozen=True)
class Scenario:
    """One figure of PAPER §6: what runs, what the paper claims, how the claim is judged."""

    name: str
    title: str
    claim: str
    seconds: float
    kind: str  # "step", "square", "load", "track"
    channel: int = 0  # the leg plotted (0-based)
    pair: str | None = None  # the opposite-direction scenario (asymmetry)


def _scenarios() -> tuple[Scenario, ...]:
    sines = (
        ("50mm_0.25hz", 0.050, 0.25, 12.0),
        ("30mm_0.5hz", 0.030, 0.5, 8.0),
        ("10mm_2hz", 0.010, 2.0, 5.0),
    )
    out = [
        Scenario(
            "step_up_10mm",
            "10 mm step up, all legs (Figs 12-13)",
            "settles < 0.8 s, overshoot < 2 %, steady error < 0.1 % (PID > 0.7 %)",
            2.2,
            "step",
            pair="step_down_10mm",
        ),
        Scenario(
            "step_down_10mm",
            "10 mm step down, all legs (Figs 12-13)",
            "settles < 0.8 s, overshoot < 2 %, steady error < 0.1 %; up and down within 10 %",
            2.2,
            "step",
            pair="step_up_10mm",
        ),
        Scenario(
            "square_10mm",
            "square wave 0 / +10 mm, 4 s period, all legs (Figs 14, 23)",
            "up and down steps symmetric (PID is not)",
            8.1,
            "square",
        ),
    ]
    for tag, amp, hz, dur in sines:
        out.append(
            Scenario(
                f"leg1_sine_{tag}",
                f"leg 1 sine {amp * 1e3:g} mm at {hz:g} Hz (Figs 24-26)",
                "keeps tracking as the frequency rises; PID drifts",
                dur,
                "track",
            )
        )
    for tag, amp, hz, dur in sines:
        claim = (
            "largest error among the six < 0.5 mm"
            if tag == "50mm_0.25hz"
            else "not in the paper (Figs 21-22 at other frequencies): tracks better than PID"
        )
        out.append(
            Scenario(
                f"six_sine_{tag}",
                f"all six legs sine {amp * 1e3:g} mm at {hz:g} Hz (Figs 21-22)",
                claim,
                dur,
                "track",
            )
        )
    out += [
        Scenario(
            "hold_load_2000n",
            "2000 N applied to every leg while holding +10 mm (issue 27 §4)",
            "peak ≤ 0.5 mm, ≤ 0.02 % off 0.5 s after (closed chambers hold a load)",
            2.5,
            "hold",
        ),
        Scenario(
            "load_step_2000n",
            "10 mm step under a constant 2000 N load (Fig 16)",
            "much better disturbance rejection than PID",
            3.2,
            "load",
        ),
        Scenario(
            "yaw_0.5hz",
            "platform yaw at 0.5 Hz, 1000 kg payload (Figs 17-19)",
            "tracks well under the coupled load, PID poorly",
            10.0,
            "track",
        ),
    ]
    return tuple(out)


SCENARIOS = _scenarios()
FLOORS = (
    "step_up_10mm and step_down_10mm settle < 0.8 s, overshoot < 2 %, steady error < 0.1 %, "
    "settling times within 10 % of each other",
    "load_step_2000n: steady error below PID's",
    "six_sine_50mm_0.25hz: max |y − y_m| < 0.5 mm on every leg",
)


def available_laws() -> tuple[str, ...]:
    """Every registered law (:mod:`controller.law.registry`), built-ins first."""
    return law_names()


def with_law(config: RigConfig, law: str) -> RigConfig:
    """``config`` running ``law`` with the rig file's own gains and channel overrides."""
    return derive(config, {"controller": {"law": law}})


# ---- references ------------------------------------------------------------------------


def _constant(value: float) -> Reference:
    def ref(t_s: float, out: list[float]) -> None:
        for n in range(N_CHANNELS):
            out[n] = value

    return ref


def _square(at_s: float, half_s: float, level_m: float, end_s: float) -> Reference:
    """0 until ``at_s``, then ``level_m`` and 0 alternately for ``half_s`` each, 0 after."""

    def ref(t_s: float, out: list[float]) -> None:
        on = at_s <= t_s < end_s and int((t_s - at_s) // half_s) % 2 == 0
        for n in range(N_CHANNELS):
            out[n] = level_m if on else 0.0

    return ref


def _legs_sine(amplitude_m: float, hz: float, seconds: float, legs: Iterable[int]) -> Reference:
    w, legs = TWO_PI * hz, tuple(legs)

    def ref(t_s: float, out: list[float]) -> None:
        s = amplitude_m * envelope(t_s, seconds) * math.sin(w * t_s)
        for n in range(N_CHANNELS):
            out[n] = s if n in legs else 0.0

    return ref


def _yaw_motion(config: RigConfig, amplitude_deg: float, seconds: float) -> Motion:
    home, amp = config.geometry.home.as_tuple(), math.radians(amplitude_deg)
    w = TWO_PI * YAW_HZ

    def sample(t_s: float, out: list[float]) -> None:
        out[:] = home
        out[5] = home[5] + amp * envelope(t_s, seconds) * math.sin(w * t_s)

    return Motion(f"yaw_{amplitude_deg:g}deg_0.5hz", "pose", seconds, "yaw", sample)


def reference(scenario: Scenario, config: RigConfig, yaw_deg: float) -> Reference | Motion:
    """The six leg references of ``scenario`` on ``config`` (the yaw: a pose motion, for the
    loop's inverse kinematics)."""
    name, seconds = scenario.name, scenario.seconds
    if name == "step_up_10mm":
        return harness.step_reference(STEP_AT_S, 0.0, STEP_M)
    if name == "step_down_10mm":
        return harness.step_reference(STEP_AT_S, 0.0, -STEP_M)
    if name == "square_10mm":
        return _square(STEP_AT_S, 2.0, STEP_M, seconds)
    if name == "load_step_2000n":
        return harness.step_reference(LOAD_STEP_AT_S, 0.0, STEP_M)
    if name == "hold_load_2000n":
        return harness.step_reference(STEP_AT_S, 0.0, STEP_M)
    if name == "yaw_0.5hz":
        return _yaw_motion(config, yaw_deg, seconds)
    if name.startswith(("leg1_sine_", "six_sine_")):
        tag = name.split("_sine_")[1]
        amp_mm, hz = tag.replace("mm", "").replace("hz", "").split("_")
        legs = (0,) if name.startswith("leg1") else range(N_CHANNELS)
        return _legs_sine(float(amp_mm) * 1e-3, float(hz), seconds, legs)
    return _constant(0.0)


# ---- metrics -----------------------------------------------------------------------------


def _window(trace: harness.Trace, t0_s: float, t1_s: float) -> harness.Trace:
    keep = (trace.t_s >= t0_s) & (trace.t_s < t1_s)
    return replace(
        trace,
        t_s=trace.t_s[keep],
        r_m=trace.r_m[keep],
        y_m=trace.y_m[keep],
        ym_m=trace.ym_m[keep],
        u_v=trace.u_v[keep],
        stroke_m=trace.stroke_m[keep],
    )


def _edges(trace: harness.Trace, scenario: Scenario) -> list[tuple[float, float, float, float]]:
    """(at_s, until_s, before_m, after_m) of each step of a step, square or load scenario."""
    if scenario.kind == "step":
        after = STEP_M if scenario.name == "step_up_10mm" else -STEP_M
        return [(STEP_AT_S, math.inf, 0.0, after)]
    if scenario.kind == "load":
        return [(LOAD_STEP_AT_S, math.inf, 0.0, STEP_M)]
    r = trace.r_m[:, 0]
    jumps = np.nonzero(np.abs(np.diff(r)) > 0.5 * STEP_M)[0] + 1
    times = [float(trace.t_s[k]) for k in jumps] + [math.inf]
    return [
        (times[i], times[i + 1], float(r[k - 1]), float(r[k]))
        for i, k in enumerate(jumps)
        if times[i + 1] - times[i] >= 2.0 - 1e-9
    ]


def metrics(trace: harness.Trace, scenario: Scenario) -> dict[str, Any]:
    """The :data:`FIELDS` of one run (without scenario, law and rig), plus per-leg extras.

    ``_up_settle_s`` / ``_down_settle_s``: per-leg settling of the up and down steps (for the
    asymmetry); ``_leg_model_error_mm``: max |y − y_m| per leg. Keys starting with ``_`` stay
    out of paper.json.
    """
    model = np.abs(trace.y_m - trace.ym_m)
    ref = np.abs(trace.y_m - trace.r_m)
    out: dict[str, Any] = {
        "settling_time_s": None,
        "overshoot_pct": None,
        "steady_state_error_pct": None,
        "max_model_error_mm": float(np.max(model)) * 1e3,
        "rms_model_error_mm": float(np.max(np.sqrt(np.mean(model**2, axis=0)))) * 1e3,
        "max_ref_error_mm": float(np.max(ref)) * 1e3,
        "rms_ref_error_mm": float(np.max(np.sqrt(np.mean(ref**2, axis=0)))) * 1e3,
        "_leg_model_error_mm": [float(x) * 1e3 for x in np.max(model, axis=0)],
        "max_locked_mm": None,
        "peak_load_error_mm": None,
    }
    if scenario.name.startswith("leg1_"):  # the other five legs are locked at r = 0
        out["max_locked_mm"] = float(np.max(ref[:, 1:])) * 1e3
    if scenario.kind == "hold":
        loaded = trace.t_s >= HOLD_LOAD_AT_S
        held = trace.t_s >= HOLD_LOAD_AT_S + HOLD_RECOVER_S
        off = np.abs(np.mean(trace.y_m[held] - trace.r_m[held], axis=0))
        out["peak_load_error_mm"] = float(np.max(ref[loaded])) * 1e3
        out["steady_state_error_pct"] = float(np.max(off)) / STEP_M * 100.0
    if scenario.kind in ("step", "square", "load"):
        settle: dict[str, list[float]] = {"up": [0.0] * N_CHANNELS, "down": [0.0] * N_CHANNELS}
        worst = [0.0, 0.0, 0.0]
        for at_s, until_s, before, after in _edges(trace, scenario):
            part = _window(trace, 0.0, until_s)
            legs = harness.step_metrics(part, at_s, before, after)
            side = settle["up" if after > before else "down"]
            for n, m in enumerate(legs):
                side[n] = max(side[n], m.settle_s)
                worst = [
                    max(worst[0], m.settle_s),
                    max(worst[1], m.overshoot_pct),
                    max(worst[2], m.steady_error_pct),
                ]
        out["settling_time_s"], out["overshoot_pct"], out["steady_state_error_pct"] = worst
        out["_up_settle_s"], out["_down_settle_s"] = settle["up"], settle["down"]
    return out


def asymmetry_pct(up_s: list[float], down_s: list[float]) -> float:
    """Worst leg: |t_up − t_down| / max(t_up, t_down) in %, of the settling times."""
    worst = 0.0
    for up, down in zip(up_s, down_s, strict=True):
        if max(up, down) > 0.0:
            worst = max(worst, abs(up - down) / max(up, down) * 100.0)
    return worst


# ---- the runs ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Job:
    scenario: str
    law: str
    rig: str
    config_path: str
    yaw_deg: float
    seconds_scale: float


def run_job(job: Job) -> dict[str, Any]:
    """One scenario × law × rig: metrics and the plotted leg, decimated (a pool worker)."""
    scenario = next(s for s in SCENARIOS if s.name == job.scenario)
    config = with_law(load(job.config_path), job.law)
    seconds = scenario.seconds if scenario.kind != "track" else scenario.seconds * job.seconds_scale
    scenario = replace(scenario, seconds=seconds)
    force = LOAD_N if scenario.kind in ("load", "hold") else 0.0
    force_from = HOLD_LOAD_AT_S if scenario.kind == "hold" else 0.0
    trace = harness.run(config, reference(scenario, config, job.yaw_deg), seconds, force_n=force,
                        force_from_s=force_from)  # fmt: skip
    trace = replace(trace, y_m=trace.stroke_m)  # judge the leg, not its noisy 12-bit reading
    limit = config.valves.limit_v[0]
    row = metrics(trace, scenario)
    row["_saturated"] = float(np.mean(np.any(np.abs(trace.u_v) >= 0.999 * limit, axis=1)))
    row["saturated_pct"] = row["_saturated"] * 100.0
    row["max_pose_error_mm"], row["max_pose_error_mrad"] = pose_error(config, trace)
    n, k = scenario.channel, PLOT_EVERY
    row["_plot"] = {
        "t_s": trace.t_s[::k].tolist(),
        "r_mm": (trace.r_m[::k, n] * 1e3).tolist(),
        "y_mm": (trace.y_m[::k, n] * 1e3).tolist(),
    }
    row["_cpu_s"] = trace.cpu_s
    row["fault"] = _fault_text(trace) if trace.fault else None
    return {"scenario": job.scenario, "law": job.law, "rig": job.rig, **row}


def pose_error(config: RigConfig, trace: harness.Trace) -> tuple[float, float]:
    """Worst platform pose error of a run: |Δ position| (mm) and |Δ Euler angles| (mrad)
    between the forward kinematics of the true legs and of the leg references, every
    :data:`POSE_EVERY` ticks (NaN where forward kinematics does not converge)."""
    kin = Kinematics(config.geometry)
    home = np.asarray(config.geometry.home.as_tuple())
    legs = np.concatenate((trace.y_m[::POSE_EVERY], trace.r_m[::POSE_EVERY]))
    poses, converged = forward_each(kin, legs, home)
    if not converged.all():
        return math.nan, math.nan
    measured, commanded = np.split(poses, 2)
    delta = measured - commanded
    translation = float(np.max(np.linalg.norm(delta[:, :3], axis=1))) * 1e3
    rotation = float(np.max(np.linalg.norm(delta[:, 3:], axis=1))) * 1e3
    return translation, rotation


def _fault_text(trace: harness.Trace) -> str:
    """The fault the loop's supervisor latched during ``trace``, short: code, leg, time."""
    return f"{trace.fault.split(':')[0]} at {trace.fault_at_s:.3f} s"


def yaw_amplitude(config_path: str, seconds: float) -> tuple[float, str]:
    """The largest yaw amplitude (°, to :data:`YAW_RESOLUTION_DEG`, at most
    :data:`YAW_MAX_DEG`) at 0.5 Hz that ``check-motion`` passes on the rig, and why not more.

    ``check-motion`` judges stroke, leg speed, conditioning and the load (inverse dynamics of
    platform and payload: forces, chamber pressures, valve openings), issue 27 §4. Feasibility
    grows monotonically smaller with the amplitude, so a bisection finds the edge.
    """
    config = with_law(load(config_path), "fuzzy_mrac")

    def check(deg: float) -> Any:
        return check_motion(config, _yaw_motion(config, deg, seconds))

    top = check(YAW_MAX_DEG)
    if top.ok:
        return YAW_MAX_DEG, "within check-motion"
    lo, hi = 0, round(YAW_MAX_DEG / YAW_RESOLUTION_DEG)  # in steps: lo passes, hi does not
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if check(mid * YAW_RESOLUTION_DEG).ok else (lo, mid)
    deg, refused = lo * YAW_RESOLUTION_DEG, check(hi * YAW_RESOLUTION_DEG)
    lines = refused.report().splitlines()
    return round(
        deg, 6
    ), f"{hi * YAW_RESOLUTION_DEG:.1f}° refused: {lines[min(1, len(lines) - 1)].strip()}"


def _yaw_job(args: tuple[str, str, float]) -> tuple[str, float, str]:
    rig, path, seconds = args
    deg, why = yaw_amplitude(path, seconds)
    return rig, deg, why


# ---- judging ---------------------------------------------------------------------------


def _get_any(results: list[dict], scenario: str) -> bool:
    return any(row["scenario"] == scenario for row in results)


def _get(results: list[dict], scenario: str, law: str, rig: str) -> dict | None:
    for row in results:
        if (row["scenario"], row["law"], row["rig"]) == (scenario, law, rig):
            return row
    return None


def verdict(results: list[dict], scenario: Scenario, rig: str) -> tuple[bool | None, str]:
    """Whether ``fuzzy_mrac`` meets the paper's claim on ``rig``, and the criterion used."""
    f, p = _get(results, scenario.name, "fuzzy_mrac", rig), _get(results, scenario.name, "pid", rig)
    if f is None:
        return None, "fuzzy_mrac not run"
    if f.get("fault"):
        return False, f"the loop latched {f['fault']}"
    if scenario.kind == "step":
        ok = f["settling_time_s"] < 0.8 and f["overshoot_pct"] < 2.0
        ok = ok and f["steady_state_error_pct"] < 0.1 and f.get("asymmetry_pct", 0.0) <= 10.0
        return ok, "settle < 0.8 s, overshoot < 2 %, steady < 0.1 %, asymmetry ≤ 10 %"
    if scenario.kind == "square":
        return f["asymmetry_pct"] <= 10.0, "up/down settling within 10 %"
    if scenario.kind == "hold":
        ok = f["peak_load_error_mm"] <= 0.5 and f["steady_state_error_pct"] <= 0.02
        return ok, "peak ≤ 0.5 mm, ≤ 0.02 % off from 0.5 s after the load (issue 27)"
    if scenario.kind == "load":
        if p is None:
            return None, "pid not run"
        if p.get("fault"):
            return True, f"holds where pid latched {p['fault']}"
        return f["steady_state_error_pct"] < p["steady_state_error_pct"], "steady error < PID's"
    if scenario.name == "six_sine_50mm_0.25hz":
        return max(f["_leg_model_error_mm"]) < 0.5, "max |y − y_m| < 0.5 mm every leg"
    if p is None:
        return None, "pid not run"
    if p.get("fault"):
        return True, f"tracks where pid latched {p['fault']}"
    return f["rms_ref_error_mm"] <= p["rms_ref_error_mm"], "rms |y − r| ≤ PID's"


def floors_met(results: list[dict]) -> list[tuple[str, bool]]:
    """The ``fuzzy_mrac`` floors of :data:`FLOORS` on the paper preset."""
    named = {s.name: s for s in SCENARIOS}
    out = []
    for text, names in zip(
        FLOORS,
        (("step_up_10mm", "step_down_10mm"), ("load_step_2000n",), ("six_sine_50mm_0.25hz",)),
        strict=True,
    ):
        oks = [verdict(results, named[n], "paper")[0] for n in names]
        out.append((text, all(ok is True for ok in oks)))
    return out


COMPARED = (
    ("settling_time_s", "settles in {b} s (fuzzy_mrac {a} s)"),
    ("overshoot_pct", "overshoots {b} % (fuzzy_mrac {a} %)"),
    ("steady_state_error_pct", "has a steady error of {b} % (fuzzy_mrac {a} %)"),
    ("max_ref_error_mm", "stays within {b} mm of r (fuzzy_mrac {a} mm)"),
    ("rms_ref_error_mm", "has an rms |y − r| of {b} mm (fuzzy_mrac {a} mm)"),
)


def beats(results: list[dict], scenario: Scenario, rig: str) -> list[str]:
    """A sentence for each law (``pid``, ``paper``) clearly better than fuzzy_mrac somewhere.

    Clearly: lower by more than 10 % and by more than 0.01 (s, %, mm).
    """
    f = _get(results, scenario.name, "fuzzy_mrac", rig)
    if f is None:
        return []
    out = []
    for law in ("pid", "paper"):
        other = _get(results, scenario.name, law, rig)
        if other is None or other.get("fault") or f.get("fault"):
            continue
        wins = []
        for key, text in COMPARED:
            a, b = f.get(key), other.get(key)
            if a is not None and b is not None and b < 0.9 * a and a - b > 0.01:
                wins.append(text.format(a=_num(a), b=_num(b)))
        if wins:
            out.append(
                f"{scenario.title}, {rig} rig: `{law}` beats `fuzzy_mrac`: it "
                + ", ".join(wins)
                + "."
            )
    return out


def _num(x: float | None) -> str:
    if x is None:
        return "—"
    if x == 0.0:
        return "0"
    return f"{x:.3g}" if abs(x) < 100 else f"{x:.0f}"


# ---- writing -----------------------------------------------------------------------------


def public(row: dict) -> dict:
    """A result as written to paper.json: :data:`FIELDS` (+ ``asymmetry_pct`` if paired)."""
    out = {k: row.get(k) for k in FIELDS}
    if "asymmetry_pct" in row:
        out["asymmetry_pct"] = row["asymmetry_pct"]
    return out


def add_asymmetry(results: list[dict]) -> None:
    """``asymmetry_pct`` on the paired step scenarios and on the square wave."""
    named = {s.name: s for s in SCENARIOS}
    for row in results:
        s = named[row["scenario"]]
        if s.pair:
            other = _get(results, s.pair, row["law"], row["rig"])
            if other is not None:
                up, down = (row, other) if s.name == "step_up_10mm" else (other, row)
                row["asymmetry_pct"] = asymmetry_pct(up["_up_settle_s"], down["_down_settle_s"])
        elif s.kind == "square":
            row["asymmetry_pct"] = asymmetry_pct(row["_up_settle_s"], row["_down_settle_s"])


def markdown(results: list[dict], meta: dict) -> str:
    """paper.md: the claim, the three laws and pass/fail per scenario and rig."""
    laws = meta["laws"]
    lines = [
        "# PAPER §6 reproduced (`stewartd bench paper`)",
        "",
        f"Generated {meta['generated']} on {meta['machine']}, lockstep (deterministic), "
        f"{meta['wall_s']:.0f} s wall time, {meta['cpu_s']:.0f} CPU-s over {meta['workers']} "
        f"worker processes (load average {meta['load']}).",
        f"Rigs: **paper** = `{meta['rigs']['paper']}` (the paper's ideal channel), **realistic** = "
        f"`{meta['rigs']['realistic']}` (the default rig). Laws: "
        + ", ".join(f"`{law}`" for law in laws)
        + ".",
        "",
        "Each cell: settling s / overshoot % / steady error % for steps; max \\|y − r\\| / max "
        "\\|y − y_m\\| (mm) for motions, then the platform's worst pose error (forward kinematics "
        "of the legs against that of r: mm, mrad), the locked legs' max \\|y\\| (mm) and the share "
        "of ticks with a valve at its limit. Pass/fail judges `fuzzy_mrac` against the claim.",
        "",
    ]
    lines += [f"- {note}" for note in meta["notes"]]
    lines += [
        "",
        "| scenario | rig | the paper's claim | " + " | ".join(laws) + " | fuzzy_mrac |",
        "|---|---|---|" + "---|" * len(laws) + "---|",
    ]
    sentences = []
    for s in SCENARIOS:
        for rig in RIGS:
            cells = []
            for law in laws:
                row = _get(results, s.name, law, rig)
                cells.append(_cell(row, s))
            ok, how = verdict(results, s, rig)
            mark = "—" if ok is None else ("pass" if ok else "**FAIL**")
            lines.append(
                f"| {s.name} | {rig} | {_cell_text(s.claim)} | "
                + " | ".join(cells)
                + f" | {mark} ({_cell_text(how)}) |"
            )
            sentences += beats(results, s, rig)
    lines += ["", "## fuzzy_mrac floors (paper preset)", ""]
    lines += [f"- {text}: {'met' if ok else '**NOT met**'}" for text, ok in floors_met(results)]
    lines += ["", "## Where `pid` or `paper` beats `fuzzy_mrac`", ""]
    lines += [f"- {text}" for text in sentences] or ["- nowhere, on any figure."]
    lines += ["", "## Figures", ""]
    lines += (
        [f"![{s.title}]({s.name}.png)" for s in SCENARIOS if _get_any(results, s.name)]
        if meta["plots"]
        else ["- not drawn: matplotlib is not installed (`pip install -e '.[plot]'`)."]
    )
    return "\n".join(lines) + "\n"


def _cell_text(text: str) -> str:
    """``text`` safe inside a Markdown table cell (|y − r| would end the cell)."""
    return text.replace("|", "\\|")


def _cell(row: dict | None, s: Scenario) -> str:
    if row is None:
        return "—"
    if row.get("fault"):
        return f"FAULT {row['fault']}"
    if s.kind in ("step", "square", "load"):
        text = (
            f"{_num(row['settling_time_s'])} / {_num(row['overshoot_pct'])} / "
            f"{_num(row['steady_state_error_pct'])}"
        )
        if "asymmetry_pct" in row:
            text += f" (asym {_num(row['asymmetry_pct'])} %)"
        return text
    if s.kind == "hold":
        return (
            f"peak {_num(row['peak_load_error_mm'])} mm / {_num(row['steady_state_error_pct'])} % "
            f"from {HOLD_RECOVER_S:g} s after"
        )
    text = f"{_num(row['max_ref_error_mm'])} / {_num(row['max_model_error_mm'])}"
    if row.get("max_pose_error_mm") is not None:
        mm, mrad = _num(row["max_pose_error_mm"]), _num(row["max_pose_error_mrad"])
        text += f"; pose {mm} mm {mrad} mrad"
    if row.get("max_locked_mm") is not None:
        text += f"; locked {_num(row['max_locked_mm'])}"
    if row.get("saturated_pct"):
        text += f"; {_num(row['saturated_pct'])} % at the limit"
    return text


COLOURS = {"paper": "tab:orange", "fuzzy_mrac": "tab:blue", "pid": "tab:green"}


def plot(results: list[dict], out_dir: Path, dpi: int = 90) -> bool:
    """One PNG per scenario: per rig, desired and the three laws, the error r − y underneath.

    False (nothing drawn) without matplotlib, an optional extra.
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    for s in SCENARIOS:
        if not _get_any(results, s.name):
            continue
        fig, axes = plt.subplots(
            2, 2, figsize=(9, 4.6), sharex="col", gridspec_kw={"height_ratios": [2, 1]}
        )
        for col, rig in enumerate(RIGS):
            top, bottom = axes[0][col], axes[1][col]
            drawn_desired = False
            for law in available_laws():
                row = _get(results, s.name, law, rig)
                if row is None:
                    continue
                p = row["_plot"]
                t, r, y = np.array(p["t_s"]), np.array(p["r_mm"]), np.array(p["y_mm"])
                if not drawn_desired:
                    top.plot(t, r, color="black", lw=1.2, ls="--", label="desired r")
                    drawn_desired = True
                top.plot(t, y, color=COLOURS.get(law), lw=1.0, label=law)
                bottom.plot(t, r - y, color=COLOURS.get(law), lw=0.9, label=law)
            top.set_title(f"{rig} rig", fontsize=10)
            top.set_ylabel(f"leg {s.channel + 1} (mm)")
            bottom.set_ylabel("r − y (mm)")
            bottom.set_xlabel("t (s)")
            for ax in (top, bottom):
                ax.grid(True, lw=0.3)
            top.legend(fontsize=7, loc="best")
        fig.suptitle(s.title, fontsize=11)
        fig.tight_layout()
        save_small_png(fig, out_dir / f"{s.name}.png", dpi)
        plt.close(fig)
    return True


def save_small_png(fig: Any, path: Path, dpi: int) -> None:
    """``fig`` as a 64-colour palette PNG (a third of the size; line plots lose nothing)."""
    from PIL import Image  # matplotlib's own dependency

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    buffer.seek(0)
    with Image.open(buffer) as image:
        small = image.convert("RGB").quantize(colors=64, method=Image.Quantize.MEDIANCUT)
        small.save(path, optimize=True)


def machine() -> str:
    """CPU model, core count, kernel and Python (for the report's header)."""
    model = platform.processor() or "unknown CPU"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return (
        f"{model}, {os.cpu_count()} CPUs, {platform.system()} {platform.release()}, "
        f"Python {platform.python_version()}"
    )


def _progress(done: int, total: int, row: dict, started: float) -> None:
    elapsed = time.perf_counter() - started
    left = elapsed / done * (total - done)
    print(
        f"bench paper: scenario {done} of {total} done ({row['scenario']}, {row['law']}, "
        f"{row['rig']} rig), {elapsed:.0f} s so far, ~{left:.0f} s left",
        file=sys.stderr,
        flush=True,
    )


def run_all(
    rigs: dict[str, str], workers: int, seconds_scale: float = 1.0, scenarios: Iterable[str] = ()
) -> tuple[list[dict], dict]:
    """Every job (yaw amplitude first), over ``workers`` processes; (results, meta)."""
    started = time.perf_counter()
    chosen = [s for s in SCENARIOS if not scenarios or s.name in scenarios]
    laws = available_laws()
    yaw_s = next(s.seconds for s in SCENARIOS if s.name == "yaw_0.5hz") * seconds_scale
    ctx = multiprocessing.get_context("spawn")
    cpu_before = resource.getrusage(resource.RUSAGE_CHILDREN)
    with ctx.Pool(workers) as pool:
        yaw: dict[str, tuple[float, str]] = {}
        if any(s.name == "yaw_0.5hz" for s in chosen):
            print(
                "bench paper: finding the largest feasible yaw amplitude on each rig",
                file=sys.stderr,
                flush=True,
            )
            for rig, deg, why in pool.map(_yaw_job, [(r, p, yaw_s) for r, p in rigs.items()]):
                yaw[rig] = (deg, why)
        jobs = [
            Job(s.name, law, rig, path, yaw.get(rig, (20.0, ""))[0], seconds_scale)
            for s in chosen
            for rig, path in rigs.items()
            for law in laws
        ]
        jobs.sort(key=lambda j: -next(s.seconds for s in SCENARIOS if s.name == j.scenario))
        results = []
        for row in pool.imap_unordered(run_job, jobs):
            results.append(row)
            _progress(len(results), len(jobs), row, started)
        pool.close()
        pool.join()
    cpu_after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_s = sum(getattr(cpu_after, k) - getattr(cpu_before, k) for k in ("ru_utime", "ru_stime"))
    add_asymmetry(results)
    notes = []
    for rig, (deg, why) in yaw.items():
        stated = "" if deg == 20.0 else f"; 20° is not feasible ({why})"
        notes.append(f"Yaw on the {rig} rig: ±{deg:g}° at 0.5 Hz{stated}.")
    if seconds_scale != 1.0:
        notes.append(f"Short form: motions cut to {seconds_scale:g} of their length.")
    meta = {
        "generated": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "machine": machine(),
        "rigs": rigs,
        "laws": list(laws),
        "notes": notes,
        "yaw_deg": {rig: deg for rig, (deg, _) in yaw.items()},
        "wall_s": time.perf_counter() - started,
        "cpu_s": cpu_s,
        "workers": workers,
        "load": " ".join(f"{x:.1f}" for x in os.getloadavg()),
    }
    return results, meta


def write(results: list[dict], meta: dict, out_dir: Path) -> None:
    """paper.json, the PNGs (if matplotlib is there) and paper.md into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    order = {s.name: i for i, s in enumerate(SCENARIOS)}
    results.sort(
        key=lambda r: (order[r["scenario"]], RIGS.index(r["rig"]), meta["laws"].index(r["law"]))
    )
    meta = {**meta, "plots": plot(results, out_dir)}
    doc = {
        **{k: meta[k] for k in ("generated", "machine", "rigs", "laws", "notes", "yaw_deg")},
        "results": [public(r) for r in results],
    }
    (out_dir / "paper.json").write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    (out_dir / "paper.md").write_text(markdown(results, meta), encoding="utf-8")


def run(config_path: str, argv: list[str]) -> int:
    """CLI entry: ``stewartd bench paper --out DIR [--preset FILE] [--workers N] [--short]``."""
    parser = argparse.ArgumentParser(
        prog="stewartd bench paper",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--out", required=True, type=Path, help="directory for the report")
    parser.add_argument(
        "--preset",
        default="config/paper.yaml",
        help="the paper's ideal channel (default config/paper.yaml)",
    )
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument(
        "--short",
        type=float,
        default=1.0,
        metavar="FRACTION",
        help="cut the motions to this fraction of their length (tests)",
    )
    parser.add_argument("--scenarios", default="", help="comma-separated subset")
    args = parser.parse_args(argv)
    rigs = {"paper": args.preset, "realistic": config_path}
    try:
        for path in rigs.values():
            load(path)
    except ConfigError as exc:
        print("\n".join(exc.lines), file=sys.stderr)
        return 2
    known = {s.name for s in SCENARIOS}
    wanted = [n for n in args.scenarios.split(",") if n]
    if any(n not in known for n in wanted) or not 0.0 < args.short <= 1.0:
        print(
            f"bench paper: --scenarios takes {', '.join(sorted(known))}; --short (0, 1]",
            file=sys.stderr,
        )
        return 2
    results, meta = run_all(rigs, max(1, args.workers), args.short, wanted)
    write(results, meta, args.out)
    floors = floors_met(results) if not wanted else []
    for text, ok in floors:
        print(f"floor (fuzzy_mrac, paper preset) {text}: {'met' if ok else 'NOT met'}")
    print(
        f"bench paper: {len(results)} runs in {meta['wall_s']:.0f} s wall, {meta['cpu_s']:.0f} "
        f"CPU-s over {meta['workers']} workers (load average {meta['load']}); report in {args.out}"
    )
    return 0 if all(ok for _, ok in floors) else 1
