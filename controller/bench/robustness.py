"""``stewartd bench robustness``: the floors of issue 9 §3 for each law, as a matrix.

Lockstep, coupled platform, the rig file as given (config/sim.yaml: the realistic rig), worst
of the six legs, every run through the one harness (:mod:`controller.bench.closed_loop`).
Deterministic, so the floors are correctness checks, not timings. Rows:

- nominal: 10 mm step up and down (settling into 2 % and overshoot of the true stroke, so
  sensor noise is not counted as motion; steady error = mean of the measured y over the
  last 0.5 s of a 2 s hold, in % of the step; the true stroke's beside it), 50 mm /
  0.25 Hz sine on all legs (max |y − r| and |y − y_m| after 1 s), 2000 N step on every
  leg while holding (steady error after 1 s, in % of 10 mm as the issue counts it, and peak
  deviation), 0.2 V valve null offset (the step's steady error);
- robustness, default gains, each change alone: valve gain ×0.6 and ×1.5, leakage Kc ×3,
  bulk modulus ×0.5 (on the nonlinear cylinder a lower, less damped resonance), payload
  ×1.5, noise ×5, 2 ticks of delay, valve bandwidth halved, 12-bit sensors, supply pressure
  −30 % and internal leakage ×10 (issue 27 §4): valve ripple while holding (u RMS about its
  mean), step settling and steady error (< 0.1 %; on the 12-bit row within one A/D count,
  73 µm, of both the reading and the true stroke, as the issue counts it), sine max |y − r|
  (30 mm with valve gain ×0.6);
- perturbations (issue 28: mild, realistic differences the floors must hold), each alone:
  per-leg valve gains ×0.85–1.15, per-leg null offsets ±0.3 V, the payload's centre of mass
  0.18 m off the axis, payload ×2, friction ×3, the slow valve (16 Hz, 3 ticks): step
  overshoot < 2 %, steady error < 0.05 %, six-leg 50 mm sine max |y − r| < 1 mm;
- adaptation: valve gain ×0.6 from mid-motion (30 mm / 0.25 Hz sine), |y − y_m| 2 s later;
  random feasible pose motion with noise (``--minutes``), every adaptive parameter in its
  bounds;
- grid (issue 28, ``--no-grid`` skips it): valve bandwidth 16, 20, 25, 40 Hz × 1–3 ticks of
  delay, each cell steps, the 50 mm sine and the demo: nothing may latch (a sustained
  oscillation latches ``OSCILLATION``); its max |y − y_m| is printed beside it;
- platform (our floor, not the issue's): the demo motion (heave, roll and yaw through the
  IK) and then 3 s at home. Yaw and sway barely change the nearly upright legs' strokes, so
  the legs hold them only through large forces on their leaky oil columns: seen from a leg,
  a slow extra pole (Kc/Ap² times the platform's inertia in that mode, 3–11 rad/s) that a
  fast adaptation can drive into a growing oscillation after the motion. Max |y − r| during
  the demo; holding, the valve ripple and max |y − y_m| over the last second.

A sine the load-aware motion check (:func:`controller.rig.feasibility.check_motion`, with the
row's payload and its weakest valve) refuses on a row's rig is reported "n/a" with the refusal:
infeasible, neither passed nor failed, and not counted among the floors met.

The demo soaks of every row are ``stewartd bench soak`` (:mod:`controller.bench.soak`).

Every run goes through the daemon's own loop (:func:`controller.bench.closed_loop.run`): a
run in which the supervisor latched a fault adds a failing "latched ..." check to its row.

Exit 1 if a floor of ``fuzzy_mrac`` fails (``paper`` and ``pid`` are printed for
comparison), 2 for a bad rig file. ``--quick`` runs only ``fuzzy_mrac``.
"""

from __future__ import annotations

import argparse
import math
import random
from dataclasses import dataclass, replace

import numpy as np

from controller.bench import closed_loop as cl
from controller.config.load import derive, load
from controller.config.records import ConfigError, RigConfig
from controller.law.fuzzy_mrac.params import adaptive_bounds
from controller.law.registry import law_names
from controller.rig.feasibility import check_motion
from controller.rig.motions import Motion, make_motion
from hal.schema import N_CHANNELS
from hal.sim import SimBackend

__all__ = [
    "Check",
    "adaptation_recovery",
    "matrix",
    "perturbations",
    "platform_hold_checks",
    "random_motion_bounds",
    "run",
]

LAWS = ("fuzzy_mrac", *(n for n in law_names() if n != "fuzzy_mrac"))
"""The law whose floors are judged first, then every other registered law for comparison."""
STEP_M = 0.01
STEP_AT_S = 0.1
HOLD_S = 2.0
PLATFORM_HOLD_S = 3.0
QUANTISED_ROW = "12-bit sensors"
"""The DAQ example card's A/D (PCI-1710): its steady-error floor is one count (73 µm)."""


@dataclass(frozen=True)
class Check:
    """One measured value against its floor (``value < limit`` passes)."""

    row: str
    name: str
    value: float
    limit: float
    unit: str
    infeasible: str = ""
    """Why the rig cannot do what this check asks (the load-aware motion check's first
    refusal), or "": an infeasible check is reported, neither passed nor failed."""

    @property
    def ok(self) -> bool:
        return bool(self.infeasible or self.value < self.limit)

    def line(self) -> str:
        mark = "n/a " if self.infeasible else ("ok  " if self.ok else "FAIL")
        text = f"    {mark} {self.name:<34} {self.value:10.4f} {self.unit:<4} (< {self.limit:g})"
        return f"{text}  infeasible: {self.infeasible}" if self.infeasible else text


def latched(row: str, trace: cl.Trace) -> list[Check]:
    """A failing check when the loop's supervisor latched a fault during ``trace`` (then the
    run's other figures are of valves at null), else none."""
    if not trace.fault:
        return []
    what = f"latched {trace.fault.split(':')[0]} at {trace.fault_at_s:.2f} s"
    return [Check(row, what, 1.0, 0.0, "")]


def load_sim_rig(config_path: str, bench: str) -> RigConfig | None:
    """The rig file a lockstep bench runs on; None (the reason printed) if it cannot be
    loaded or is not a simulated rig."""
    try:
        config = load(config_path)
    except ConfigError as exc:
        print(exc)
        return None
    if config.hal.backend != "sim":
        print(f"{config_path}: bench {bench} needs hal.backend: sim")
        return None
    return config


def _sim(config: RigConfig, **params: object) -> RigConfig:
    return replace(config, hal=replace(config.hal, params=replace(config.hal.params, **params)))


def _cylinder(config: RigConfig, **changes: float) -> RigConfig:
    p = config.hal.params
    return _sim(config, cylinder=replace(p.cylinder, **changes))


def _hydraulics(config: RigConfig, **changes: float) -> RigConfig:
    return _sim(config, hydraulics=replace(config.hal.params.hydraulics, **changes))


def variants(config: RigConfig) -> dict[str, tuple[RigConfig, cl.Schedule | None, float]]:
    """The robustness rows: (config, the faults the harness schedules or None, sine amplitude
    in m)."""
    p = config.hal.params
    c, h = p.cylinder, p.hydraulics

    def gain(factor: float) -> cl.Schedule:
        def setup(sim: SimBackend, t0_s: float) -> None:  # the rig as it is, engage included
            for ch in range(1, N_CHANNELS + 1):
                sim.faults.valve_gain_factor(ch, factor, at_s=0.0)

        return setup

    plat = p.platform
    heavy = replace(
        plat,
        mass_kg=plat.mass_kg * 1.5,
        inertia_kg_m2=tuple(1.5 * i for i in plat.inertia_kg_m2),
    )
    return {
        "valve gain ×0.6": (config, gain(0.6), 0.03),
        "valve gain ×1.5": (config, gain(1.5), 0.05),
        "leakage Kc ×3": (_cylinder(config, kc_m5_per_n_s=3 * c.kc_m5_per_n_s), None, 0.05),
        "bulk modulus ×0.5": (_cylinder(config, beta_pa=0.5 * c.beta_pa), None, 0.05),
        "payload ×1.5": (_sim(config, platform=heavy), None, 0.05),
        "noise ×5": (
            _sim(config, sensor_noise_v=tuple(5 * s for s in p.sensor_noise_v)),
            None,
            0.05,
        ),
        "delay 2 ticks": (_sim(config, delay_ticks=2), None, 0.05),
        "valve bandwidth ×0.5": (
            _cylinder(config, valve_bandwidth_hz=0.5 * c.valve_bandwidth_hz),
            None,
            0.05,
        ),
        QUANTISED_ROW: (_quantised(config), None, 0.05),
        # issue 27 §4, the nonlinear cylinder's own (no effect on fidelity: linear)
        "supply pressure −30 %": (_hydraulics(config, supply_pa=0.7 * h.supply_pa), None, 0.05),
        "internal leakage ×10": (
            _hydraulics(config, internal_leakage_m3_per_pa_s=10 * h.internal_leakage_m3_per_pa_s),
            None,
            0.05,
        ),
    }


def _quantised(config: RigConfig) -> RigConfig:
    """The rig with 12-bit sensors, as a 12-bit rig file sets its law: k± and k_c± learn only
    from errors beyond one A/D count (``adaptation_dead_zone_m``, docs/control.md)."""
    coarse = _sim(config, adc_bits=12)
    zone = {"fuzzy_mrac": {"adaptation_dead_zone_m": _lsb_m(coarse)}}
    return derive(coarse, {"controller": zone})


LEG_VALVE_GAINS = (0.85, 1.15, 0.95, 1.05, 0.9, 1.1)
LEG_NULL_OFFSETS_V = (0.3, -0.3, 0.3, -0.3, 0.3, -0.3)
PERTURBATION_SINE_M = 0.05


def perturbations(config: RigConfig) -> dict[str, RigConfig]:
    """Issue 28's rows: the rig with one mild, realistic difference each (``hal.sim`` keys)."""
    p = config.hal.params
    c, plat = p.cylinder, p.platform
    com = (plat.com_m[0] + 0.18, plat.com_m[1], plat.com_m[2])
    inertia = tuple(2 * i for i in plat.inertia_kg_m2)
    heavy = replace(plat, mass_kg=2 * plat.mass_kg, inertia_kg_m2=inertia)
    null = tuple(
        v + o for v, o in zip(config.valves.null_offset_v, LEG_NULL_OFFSETS_V, strict=True)
    )
    return {
        "per-leg valve gains ×0.85–1.15": _sim(config, valve_gain=LEG_VALVE_GAINS),
        "per-leg null offsets ±0.3 V": _sim(config, valve_null_offset_v=null),
        "payload CoM 0.18 m off axis": _sim(config, platform=replace(plat, com_m=com)),
        "payload ×2": _sim(config, platform=heavy),
        "friction ×3": _sim(config, friction_n=(3 * c.coulomb_friction_n,) * N_CHANNELS),
        "slow valve (16 Hz, 3 ticks)": _sim(
            _cylinder(config, valve_bandwidth_hz=16.0), delay_ticks=3
        ),
    }


def sine(amplitude_m: float, hz: float = 0.25) -> cl.Reference:
    def ref(t_s: float, out: list[float]) -> None:
        value = amplitude_m * math.sin(2.0 * math.pi * hz * t_s)
        for n in range(N_CHANNELS):
            out[n] = value

    return ref


def _hold_window(trace: cl.Trace, end_s: float) -> np.ndarray:
    return (trace.t_s >= end_s - 0.5) & (trace.t_s < end_s)


def step_checks(config: RigConfig, setup: cl.Schedule | None, row: str, nominal: bool,
                strict: bool = False) -> list[Check]:  # fmt: skip
    """10 mm up and down from mid-stroke, held 2 s: settling, overshoot, steady error, ripple.
    ``strict``: a perturbation row, with the nominal overshoot and steady-error floors."""
    out = []
    settle_max = 0.5 if nominal else 0.6
    error_max = 0.05 if nominal or strict else 0.1
    worst: dict[str, float] = {"settle": 0.0, "over": 0.0, "err": 0.0, "true": 0.0, "rip": 0.0}
    for size in (STEP_M, -STEP_M):
        trace = cl.run(config, cl.step_reference(STEP_AT_S, 0.0, size), STEP_AT_S + HOLD_S,
                       schedule=setup)  # fmt: skip
        out += latched(row, trace)
        metrics = cl.step_metrics(replace(trace, y_m=trace.stroke_m), STEP_AT_S, 0.0, size)
        keep = _hold_window(trace, STEP_AT_S + HOLD_S)
        err = np.abs(trace.y_m[keep].mean(axis=0) - size) / STEP_M * 100.0
        true = np.abs(trace.stroke_m[keep].mean(axis=0) - size)
        worst["settle"] = max(worst["settle"], max(m.settle_s for m in metrics))
        worst["over"] = max(worst["over"], max(m.overshoot_pct for m in metrics))
        worst["err"] = max(worst["err"], float(err.max()))
        worst["true"] = max(worst["true"], float(true.max()))
        worst["rip"] = max(worst["rip"], float(trace.u_v[keep].std(axis=0).max()))
    out.append(Check(row, "step settling (2 %)", worst["settle"], settle_max, "s"))
    if nominal or strict:
        out.append(Check(row, "step overshoot", worst["over"], 2.0, "%"))
    lsb_mm = _lsb_m(config) * 1e3
    if row == QUANTISED_ROW:  # the floor for this row: within one A/D count
        error_max = lsb_mm / (STEP_M * 1e3) * 100.0
    out.append(Check(row, "step steady error (measured y)", worst["err"], error_max, "%"))
    limit = lsb_mm if row == QUANTISED_ROW else math.inf
    out.append(Check(row, "step steady error (true stroke)", worst["true"] * 1e3, limit, "mm"))
    out.append(Check(row, "valve ripple holding (u RMS)", worst["rip"], 0.5, "V"))
    return out


def _lsb_m(config: RigConfig) -> float:
    lo, hi = config.sensors.full_scale_v
    gain = max(abs(g) for g in config.sensors.gain_m_per_v)
    return (hi - lo) / (2**config.hal.params.adc_bits - 1) * gain


def sine_checks(config: RigConfig, setup: cl.Schedule | None, row: str, amplitude_m: float,
                limit_mm: float) -> list[Check]:  # fmt: skip
    """Sine on all six legs at 0.25 Hz: max |y − r| (the floor) and |y − y_m| after 1 s; the
    floor is reported infeasible if the load-aware motion check refuses the sine on this rig."""
    trace = cl.run(config, sine(amplitude_m), 5.0, schedule=setup)
    keep = trace.t_s >= 1.0
    ref = float(np.abs(trace.y_m[keep] - trace.r_m[keep]).max()) * 1e3
    model = float(np.abs(trace.y_m[keep] - trace.ym_m[keep]).max()) * 1e3
    name = f"sine {amplitude_m * 1e3:g} mm max |y − r|"
    return [
        *latched(row, trace),
        Check(row, name, ref, limit_mm, "mm", infeasible_reason(config, sine(amplitude_m), 5.0)),
        Check(row, "  (beside it: max |y − y_m|)", model, math.inf, "mm"),
    ]


def infeasible_reason(config: RigConfig, reference: cl.Reference, seconds: float) -> str:
    """The load-aware motion check's first refusal of the leg ``reference`` on ``config``
    (its stroke, speed and load limits, the payload and valves of ``hal.sim``), or ""."""
    result = check_motion(config, Motion("row", "legs", seconds, "the row's motion", reference))
    if result.ok:
        return ""
    return result.report().split("\n")[1].strip()


def load_checks(config: RigConfig) -> list[Check]:
    """2000 N on every leg from 0.5 s while holding mid-stroke: steady error after 1 s, peak."""
    at, end = 0.5, 2.5
    trace = cl.run(config, sine(0.0), end, force_n=2000.0, force_from_s=at)
    after = trace.t_s >= at
    peak = float(np.abs(trace.y_m[after]).max()) * 1e3
    late = (trace.t_s >= at + 1.0) & (trace.t_s < end)
    err = float(np.abs(trace.y_m[late].mean(axis=0)).max()) / STEP_M * 100.0
    return [
        *latched("nominal", trace),
        Check("nominal", "2000 N step: steady error after 1 s", err, 0.05, "%"),
        Check("nominal", "2000 N step: peak deviation", peak, 1.5, "mm"),
    ]


def null_offset_checks(config: RigConfig) -> list[Check]:
    """0.2 V of valve null offset the calibration does not know: the step's steady error."""
    offset = _sim(config, valve_null_offset_v=tuple(v - 0.2 for v in config.valves.null_offset_v))
    checks = step_checks(offset, None, "nominal", True)
    err = next(c for c in checks if c.name.startswith("step steady error"))
    return [replace(err, name="0.2 V null offset: steady error")]


def adaptation_recovery(config: RigConfig, drop_at_s: float = 3.0) -> Check:
    """Valve gain ×0.6 on every leg mid-motion (30 mm sine): max |y − y_m| from 2 s later."""

    def setup(sim: SimBackend, t0_s: float) -> None:
        for ch in range(1, N_CHANNELS + 1):
            sim.faults.valve_gain_factor(ch, 0.6, at_s=t0_s + drop_at_s)

    trace = cl.run(config, sine(0.03), drop_at_s + 5.0, schedule=setup)
    keep = trace.t_s >= drop_at_s + 2.0
    value = float(np.abs(trace.y_m[keep] - trace.ym_m[keep]).max()) * 1e3
    if trace.fault:
        value = math.inf
    return Check("adaptation", "gain ×0.6 mid-motion: |y − y_m| +2 s", value, 0.2, "mm")


def platform_hold_checks(config: RigConfig) -> list[Check]:
    """The demo, then holding home for :data:`PLATFORM_HOLD_S` (module doc, "platform")."""
    demo = make_motion("demo", config)
    home = config.geometry.home.as_tuple()

    def then_home(t_s: float, out: list[float]) -> None:
        if t_s < demo.duration_s:
            demo.sample_into(t_s, out)
        else:
            out[:] = home

    seconds = demo.duration_s + PLATFORM_HOLD_S
    ref = Motion("demo, then home", "pose", seconds, "the demo, then holding home", then_home)
    trace = cl.run(config, ref, seconds)
    during = trace.t_s < demo.duration_s
    late = trace.t_s >= demo.duration_s + PLATFORM_HOLD_S - 1.0
    follow = float(np.abs(trace.y_m[during] - trace.r_m[during]).max()) * 1e3
    ripple = float(trace.u_v[late].std(axis=0).max())
    drift = float(np.abs(trace.y_m[late] - trace.ym_m[late]).max()) * 1e3
    return [
        *latched("platform", trace),
        Check("platform", "demo: max |y − r|", follow, 2.0, "mm"),
        Check("platform", "then holding: valve ripple (u RMS)", ripple, 0.5, "V"),
        Check("platform", "then holding: max |y − y_m|", drift, 0.2, "mm"),
    ]


def single_leg_hold(config: RigConfig, force_n: float) -> np.ndarray:
    """The valve commands (V, the last 0.5 s of 6 s: a limit cycle, not the load step's decaying
    transient, which a slow bias takes seconds to absorb) while one uncoupled leg (its Table 1
    mass), with no noise or friction, holds a ``force_n`` load step from 0.5 s, the slope at
    e = 0 raised by half and the far rule's by a fifth: a gain margin the coupled platform
    and the friction hide (+: the cap side holds, −: the rod side, twice the speed per volt)."""
    g = config.controller.fuzzy_mrac
    bare = _cylinder(_sim(config, coupling=False, sensor_noise_v=(0.0,) * 6),
                     coulomb_friction_n=0.0)  # fmt: skip
    raised = cl.with_gains(bare, "fuzzy_mrac", kp_v_per_m=1.5 * g.kp_v_per_m,
                           kp_far_v_per_m=1.2 * g.kp_far_v_per_m)  # fmt: skip
    trace = cl.run(raised, sine(0.0), 6.0, force_n=force_n, force_from_s=0.5)
    return trace.u_v[trace.t_s >= 5.5]


RANDOM_REACH = (0.015, 0.015, 0.015, math.radians(1.5), math.radians(1.5), math.radians(1.5))
"""Per pose axis (m, m, m, rad, rad, rad): how far the random motion goes from home, at most."""


def random_reference(config: RigConfig, seconds: float, seed: int = 9) -> Motion:
    """A random pose motion: per axis a sum of three sines (0.05–0.6 Hz, random phases) within
    :data:`RANDOM_REACH` of home, faded in and out over 2 s; ``check-motion`` passes it on
    config/sim.yaml. (Independent random leg strokes, tried first, drive the upright legs'
    heavy sway and yaw modes past the valves within 2 s: TRACKING_ERROR in the loop.)"""
    rng = random.Random(seed)
    home = config.geometry.home.as_tuple()
    waves = []
    for axis in range(N_CHANNELS):
        terms = []
        for _ in range(3):
            hz = rng.uniform(0.05, 0.6)
            terms.append(
                (RANDOM_REACH[axis] / 3.0, 2.0 * math.pi * hz, rng.uniform(0.0, 2.0 * math.pi))
            )
        waves.append(terms)

    def sample(t_s: float, out: list[float]) -> None:
        fade = min(1.0, t_s / 2.0, max(0.0, (seconds - t_s) / 2.0))
        for n in range(N_CHANNELS):
            out[n] = home[n] + fade * sum(
                a * (math.sin(w * t_s + p) - math.sin(p)) for a, w, p in waves[n]
            )

    return Motion("random", "pose", seconds, "random pose motion", sample)


def random_motion_bounds(config: RigConfig, seconds: float) -> tuple[Check, cl.Trace]:
    """Random feasible motion with the rig's noise: how far the adaptive parameters went
    past their bounds over the run (0 = inside), and the run."""
    config = cl.with_gains(config, "fuzzy_mrac")
    trace = cl.run(config, random_reference(config, seconds), seconds)
    worst = -math.inf
    for n, g in enumerate(config.controller.channel_gains["fuzzy_mrac"]):
        lo, hi = (np.array(b) for b in adaptive_bounds(g))
        worst = max(worst, float(np.max(trace.theta_max[n] - hi)),
                    float(np.max(lo - trace.theta_min[n])))  # fmt: skip
    if trace.fault:
        worst = math.inf
    check = Check("adaptation", f"{seconds / 60:g} min random motion: past bounds",
                  max(worst, 0.0), 1e-12, "")  # fmt: skip
    return check, trace


GRID_HZ = (16.0, 20.0, 25.0, 40.0)
GRID_DELAYS = (1, 2, 3)
GRID_STEPS_M = (0.0, -0.01, 0.0, 0.01, 0.0)
GRID_STEP_S = 1.5
GRID_SINE_S = 4.0


def grid_cell(config: RigConfig, bandwidth_hz: float, delay_ticks: int) -> RigConfig:
    """``config`` with the simulated valve's bandwidth and the transport delay replaced."""
    return _sim(_cylinder(config, valve_bandwidth_hz=bandwidth_hz), delay_ticks=delay_ticks)


def grid_reference(t_s: float, out: list[float]) -> None:
    """Every leg: setpoints 0, −10, 0, +10, 0 mm for 1.5 s each, then the 50 mm / 0.25 Hz
    sine."""
    k = int(t_s // GRID_STEP_S)
    if k < len(GRID_STEPS_M):
        value = GRID_STEPS_M[k]
    else:
        since = t_s - GRID_STEP_S * len(GRID_STEPS_M)
        value = PERTURBATION_SINE_M * math.sin(0.5 * math.pi * since)
    for n in range(N_CHANNELS):
        out[n] = value


GRID_CELLS = tuple((hz, ticks) for hz in GRID_HZ for ticks in GRID_DELAYS)


def grid_checks(config: RigConfig,
                cells: tuple[tuple[float, int], ...] = GRID_CELLS) -> list[Check]:  # fmt: skip
    """Issue 28's grid: valve bandwidth 16, 20, 25, 40 Hz × 1–3 ticks of delay, each cell the
    steps and the sine of :func:`grid_reference`, then the demo, in the lockstep loop with the
    supervisor on: no cell may latch (a sustained oscillation latches ``OSCILLATION``).
    ``tools/loop_margins.py --grid`` prints the same cells' linearised margins."""
    out = []
    steps_s = GRID_STEP_S * len(GRID_STEPS_M) + GRID_SINE_S
    demo = make_motion("demo", config)
    for hz, ticks in cells:
        cell = grid_cell(config, hz, ticks)
        row = f"grid {hz:g} Hz, {ticks} tick(s)"
        worst = 0.0
        for reference, seconds in ((grid_reference, steps_s), (demo, demo.duration_s)):
            trace = cl.run(cell, reference, seconds)
            out += latched(row, trace)
            late = trace.t_s >= 1.0  # from the model: a step is 10 mm from r when it is set
            worst = max(worst, float(np.abs(trace.y_m[late] - trace.ym_m[late]).max()))
        out.append(Check(row, "steps, sine, demo: max |y − y_m|", worst * 1e3, math.inf, "mm"))
    return out


def matrix(config: RigConfig, law: str, *, rows: tuple[str, ...] | None = None,
           minutes: float = 0.5, grid: bool = False) -> list[Check]:  # fmt: skip
    """Every check of §3 for ``law`` on ``config`` (``rows``: only these robustness rows;
    ``grid``: and issue 28's valve × delay grid, :func:`grid_checks`)."""
    c = cl.with_gains(config, law)
    checks = step_checks(c, None, "nominal", True)
    checks += sine_checks(c, None, "nominal", 0.05, 1.0)
    checks += load_checks(c)
    checks += null_offset_checks(c)
    for row, (vc, setup, amplitude) in variants(c).items():
        if rows is not None and row not in rows:
            continue
        checks += step_checks(vc, setup, row, False)
        checks += sine_checks(vc, setup, row, amplitude, 2.0)
    for row, vc in perturbations(c).items():
        if rows is not None and row not in rows:
            continue
        checks += step_checks(vc, None, row, False, strict=True)
        checks += sine_checks(vc, None, row, PERTURBATION_SINE_M, 1.0)
    checks += platform_hold_checks(c)
    checks.append(adaptation_recovery(c))
    if law == "fuzzy_mrac" and minutes > 0:
        checks.append(random_motion_bounds(c, minutes * 60.0)[0])
    if law == "fuzzy_mrac" and grid:
        checks += grid_checks(c)
    return checks


def report(law: str, checks: list[Check]) -> str:
    lines = [f"{law}:"]
    row = None
    for check in checks:
        if check.row != row:
            row = check.row
            lines.append(f"  {row}")
        lines.append(check.line().replace("(< inf)", "").replace("ok   ", "     ", 1)
                     if math.isinf(check.limit) else check.line())  # fmt: skip
    failed = [c for c in checks if not c.ok]
    infeasible = sum(1 for c in checks if c.infeasible)
    judged = len(checks) - infeasible
    tail = f"; {infeasible} infeasible on their rig, not judged" if infeasible else ""
    lines.append(f"  {judged - len(failed)} of {judged} floors met{tail}")
    return "\n".join(lines)


def run(config_path: str, argv: list[str]) -> int:
    """Print the matrix; 1 if a ``fuzzy_mrac`` floor fails, 2 for a bad rig file."""
    parser = argparse.ArgumentParser(prog="stewartd bench robustness")
    parser.add_argument("--quick", action="store_true", help="fuzzy_mrac only")
    parser.add_argument("--minutes", type=float, default=10.0,
                        help="simulated minutes of random motion (fuzzy_mrac)")  # fmt: skip
    parser.add_argument("--no-grid", action="store_true",
                        help="skip the valve × delay grid (fuzzy_mrac; 12 cells)")  # fmt: skip
    args = parser.parse_args(argv)
    config = load_sim_rig(config_path, "robustness")
    if config is None:
        return 2
    print(f"robustness floors (issue 9 §3), lockstep, coupled, worst leg, {config.source}:")
    code = 0
    for law in LAWS[:1] if args.quick else LAWS:
        checks = matrix(config, law, minutes=args.minutes if law == "fuzzy_mrac" else 0.0,
                        grid=not args.no_grid)  # fmt: skip
        print(report(law, checks), flush=True)
        if law == "fuzzy_mrac" and not all(c.ok for c in checks):
            code = 1
    print("result: every fuzzy_mrac floor met" if code == 0 else "result: fuzzy_mrac floor FAILED")
    return code
