"""``stewartd bench commission``: the lockstep commissioning on ten random perturbed rigs.

Each rig is the rig file with issue 31's per-leg differences (valve gains ×0.7…×1.3, null
offsets ±0.3 V, two sensors 2 % off in gain and one 0.5 mm in offset, friction ×0.5…×2;
:func:`~controller.commission.truth.perturbed`, seeds 1…N); every identified figure is
printed against the simulated rig's truth with its floor, and the six-leg 50 mm / 0.25 Hz
sine's worst |y − r| and a six-leg 10 mm step's settling times (the true stroke) on the rig
with the shipped file and with the proposed patch applied. Exit 1 if any floor is not met.

The valve's deadband (``gain``: the ramps through null) is judged against ours, 0.02 V (the
null's; the issue gives none); the issue's rigs have none (the truth 0). ``--deadband-v
0.05..0.2`` gives each leg one, drawn apart from the issue's draws, so that its
identification and the null proposed with it are judged on rigs that have one.
"""

from __future__ import annotations

import argparse
import math
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import yaml

from controller.bench.closed_loop import Reference, Trace, step_reference
from controller.bench.closed_loop import run as closed_loop
from controller.commission.args import parse_legs, parse_tests
from controller.commission.lockstep import CommissionAbortedError, LockstepSession
from controller.commission.patch import PATCH_KEY, patch_text
from controller.commission.procedure import commission
from controller.commission.report import figure_lines, judge, verdict_lines
from controller.commission.truth import perturbed, truth
from controller.config.backend import rig_io
from controller.config.load import derive, load
from controller.config.records import RigConfig
from controller.rig.motions import FADE_S, make_motion
from hal.base import Status
from hal.schema import N_CHANNELS
from hal.sim import SimBackend

SINE_M, SINE_HZ, SINE_S = 0.050, 0.25, 4.0
SINE_FLOOR = 0.30
"""Issue 31: with the applied patch the six-leg sine's worst |y − r| at least 30 % lower."""
BOUND_SLACK_M = 1e-7
"""How far (m) another command may get the bound's leg ahead of the full valve (rounding)."""
PRODUCT_SINE = "sine_50mm_0.25hz"
"""The built-in motion of the same sine, printed beside the judged one (docs/commissioning.md,
"Floors": why the floor reads the plain sine)."""
STEP_M, STEP_AT_S, STEP_S, STEP_BAND = 0.010, 0.2, 3.0, 0.02
STEP_FLOOR = 0.01
"""Issue 31: with the applied patch "the legs are within 1 % of each other in step
settling": read here as the six legs' settling times (into ±2 % of a 10 mm six-leg step about
each leg's final value, on the true stroke) spread by at most 1 % of their mean. The legs'
final strokes (a steady offset, the sensor calibration's) are printed beside it."""
STEP_DRAWS = 5
"""Each leg's settling time is the median of this many runs of the step, each with its own
draw of sensor noise (``hal.sim.seed``). The leg enters the band at ~2.5 mm/s, so 1 % of the
time (3.9 ms) is ~10 µm of stroke: one draw of the 14 µm sensor noise moves six identical
legs' settling times 1.1–2.0 % apart (config/sim.yaml unperturbed, seeds 0–3)."""
FINAL_S = 1.0
"""A leg's final value is its true stroke's mean over the step run's last second."""
NOISE_SEED_STEP = 1000
"""The k-th draw runs the rig with ``hal.sim.seed`` + k × this (the first: the rig's own)."""


def _sine(t_s: float, out: list[float]) -> None:
    value = SINE_M * math.sin(2.0 * math.pi * SINE_HZ * t_s)
    for n in range(6):
        out[n] = value


def sine_trace(config: RigConfig):
    """The six-leg 50 mm / 0.25 Hz sine from home, one period (a closed-loop trace)."""
    return closed_loop(config, _sine, SINE_S)


def worst_error_m(trace) -> float:
    """The sine's worst |y − r| over the period, y the true stroke."""
    return float(np.max(np.abs(trace.stroke_m - trace.r_m)))


Command = Callable[[int, float], float]
"""A forced leg's valve volts at tick k of the motion (0: the tick that starts it), in the
valve's extending sense, given what the loop wrote for it (in that sense too)."""


class Forced(SimBackend):
    """The simulated rig whose valves in ``commands`` (leg 0-5 → :data:`Command`) take those
    volts from the motion's first tick on (:attr:`start`, the tick count then; set by the
    harness's schedule), whatever the loop writes; the other legs get the loop's."""

    def __init__(self, config: RigConfig, commands: dict[int, Command]) -> None:
        super().__init__(config.hal.params, rig_io(config))
        self.start: int | None = None
        self._commands = commands
        self._volts = np.zeros(N_CHANNELS)

    def write(self, valve_v: np.ndarray) -> Status:
        if self.start is None:
            return super().write(valve_v)
        k, pol = self.ticks - self.start, self._polarity
        self._volts[:] = valve_v
        for n, command in self._commands.items():
            self._volts[n] = pol[n] * command(k, pol[n] * float(valve_v[n]))
        return super().write(self._volts)


def forced_quarter(
    config: RigConfig, commands: dict[int, Command], reference: Reference = _sine
) -> Trace:
    """The sine's first quarter on ``config``'s simulated rig (its delay, spool, chambers and
    platform) with the valves of ``commands``' legs forced (:class:`Forced`), the others as
    the loop drives them (to ``reference``: the sine unless told)."""
    sim = Forced(config, commands)

    def arm(backend: SimBackend, _t0_s: float) -> None:
        backend.start = backend.ticks

    return closed_loop(config, reference, 0.25 / SINE_HZ, backend=sim, schedule=arm)


def _lag_m(trace: Trace) -> np.ndarray:
    return np.max(trace.r_m - trace.stroke_m, axis=0)


@dataclass(frozen=True)
class ValveBound:
    """The least worst |y − r| any command of one leg gives the sine on a rig, the other legs
    as the law drives them (:func:`valve_bound`): the leg (0-5), its lag (m) and its true
    stroke over the first quarter (m, a tick a row), both with its valve at the limit."""

    leg: int
    lag_m: float
    stroke_m: np.ndarray = field(repr=False)


def valve_bound(config: RigConfig) -> ValveBound:
    """The least worst |y − r| any command of the slowest leg can give the sine on
    ``config``'s simulated rig, by simulation. The sine starts from rest at home at its peak
    speed, so every leg lags at first; the fastest a flow-controlled leg extends is its valve
    at the limit, so no command puts its true stroke further at any instant of the first
    quarter than the valve held at the limit from the first tick (checked on every rig, not
    assumed: :func:`bound_checks`), and its lag there bounds the run's worst |y − r| for any
    command of that leg. The other legs run as ``config``'s law drives them: they reach the
    slow leg only through the platform's load, and within the floor's allowance of r that
    moved its lag by ≤ 0.03 mm where probed (:func:`coupling_checks`; docs/commissioning.md).
    The leg is the one that lags most with all six valves at the limit."""
    limit = config.hal.params.cylinder.input_limit_v

    def full(_k: int, _volts: float) -> float:
        return limit

    leg = int(np.argmax(_lag_m(forced_quarter(config, dict.fromkeys(range(N_CHANNELS), full)))))
    alone = forced_quarter(config, {leg: full})
    return ValveBound(leg, float(_lag_m(alone)[leg]), alone.stroke_m[:, leg])


COUPLING_OFFSETS_M = (-0.0025, 0.0025)
"""The other legs' references beside r for :func:`coupling_checks` (ramped in over 50 ms):
within the floor's allowance of the bench's sine (≥ 2.9 mm on every rig)."""


def coupling_checks(config: RigConfig, bound: ValveBound) -> list[tuple[float, float, float]]:
    """How much the other legs can help the bound's leg through the platform: per offset of
    :data:`COUPLING_OFFSETS_M`, the others following r plus it while the bound's leg is at
    full valve: (the offset, the bound leg's lag, the others' worst |y − r|) (m)."""
    w, leg = 2.0 * math.pi * SINE_HZ, bound.leg
    limit = config.hal.params.cylinder.input_limit_v
    out = []
    for offset in COUPLING_OFFSETS_M:

        def beside(t_s: float, ref: list[float], d: float = offset) -> None:
            r = SINE_M * math.sin(w * t_s)
            for n in range(N_CHANNELS):
                ref[n] = r if n == leg else r + d * min(1.0, t_s / 0.05)

        trace = forced_quarter(config, {leg: lambda _k, _volts: limit}, beside)
        r = SINE_M * np.sin(w * trace.t_s)
        error = np.max(np.abs(trace.stroke_m - r[:, None]), axis=0)
        out.append((offset, float(np.max(r - trace.stroke_m[:, leg])),
                    float(np.delete(error, leg).max())))  # fmt: skip
    return out


def alternatives(limit_v: float) -> list[tuple[str, Command]]:
    """Other commands for the bound's leg (:func:`bound_checks`): what the law does, the full
    valve late, less than full, dips (to null, reversed, to half) and random volts."""
    rng = np.random.default_rng(1)

    def at(level: float, lo: int = 0, hi: int = 1 << 30, rest: float = limit_v) -> Command:
        return lambda k, _volts: level if lo <= k < hi else rest

    return [
        ("the law's own command", lambda _k, volts: volts),
        ("0 V, full from tick 1", at(0.0, 0, 1)),
        ("0 V, full from tick 3", at(0.0, 0, 3)),
        ("95 % of full", at(0.95 * limit_v)),
        ("0 V for ticks 5-9", at(0.0, 5, 10)),
        ("reversed for ticks 0-2", at(-limit_v, 0, 3)),
        ("half for ticks 100-129", at(0.5 * limit_v, 100, 130)),
        ("random 80-100 %", lambda _k, _volts: float(rng.uniform(0.8, 1.0)) * limit_v),
    ]


def bound_checks(config: RigConfig, bound: ValveBound) -> list[tuple[str, float, float]]:
    """The bound's premise, checked: per :func:`alternatives` command of the bound's leg (the
    other legs as the law drives them), how far its true stroke gets ahead of the full valve's
    at any tick of the first quarter (m; ≤ 0 where the premise holds) and the lag it leaves."""
    out = []
    leg = bound.leg
    for name, command in alternatives(config.hal.params.cylinder.input_limit_v):
        trace = forced_quarter(config, {leg: command})
        ahead = float(np.max(trace.stroke_m[:, leg] - bound.stroke_m))
        out.append((name, ahead, float(_lag_m(trace)[leg])))
    return out


def sine_lines(config: RigConfig, mended: RigConfig) -> tuple[bool, list[str]]:
    """The sine's floor on ``config``'s rig, the shipped file against ``mended`` (the patched
    file): whether it is met, and the bench's lines (the floor, the full-valve bound, its
    checks, the product's motion beside)."""
    shipped = worst_error_m(sine_trace(config))
    worst = worst_error_m(sine_trace(mended))
    cut = 1.0 - worst / shipped
    ok = cut >= SINE_FLOOR
    lines = [f"sine {SINE_M * 1e3:g} mm / {SINE_HZ:g} Hz, worst |y − r| (true stroke): shipped "
             f"file {shipped * 1e3:.3f} mm, patched {worst * 1e3:.3f} mm, {cut * 100:.0f} % "
             f"lower (floor {SINE_FLOOR * 100:g} %) {'MET' if ok else 'NOT MET'}"]  # fmt: skip
    vb = valve_bound(mended)
    most = 1.0 - vb.lag_m / shipped
    beyond = "" if most >= SINE_FLOOR else ": the floor is out of reach on this rig"
    lines.append(f"  full valve from the sine's first tick (the rig's delay, spool, chambers and "
                 f"platform): leg {vb.leg + 1} still lags {vb.lag_m * 1e3:.3f} mm, the other "
                 f"legs as the law drives them: no command of it gets below that, at most "
                 f"{most * 100:.1f} % lower{beyond}")  # fmt: skip
    coupled = coupling_checks(mended, vb)
    lines.append("  the other legs beside r (through the platform's load): " + "; ".join(
        f"{d * 1e3:+g} mm: leg {vb.leg + 1} lags {lag * 1e3:.3f} mm, the others within "
        f"{others * 1e3:.2f}" for d, lag, others in coupled))  # fmt: skip
    checks = bound_checks(mended, vb)
    held = all(ahead <= BOUND_SLACK_M for _, ahead, _ in checks)
    lines.append(f"  {'no' if held else 'NOT A BOUND: some'} other command of leg {vb.leg + 1} "
                 f"gets it further at any tick of the quarter (µm ahead of full valve, lag "
                 f"mm): " + "; ".join(f"{name} {ahead * 1e6:+.2f}, {lag * 1e3:.3f}"
                                      for name, ahead, lag in checks))  # fmt: skip
    motion = make_motion(PRODUCT_SINE, config)
    product = [worst_error_m(closed_loop(c, motion, motion.duration_s)) for c in (config, mended)]
    lower = 1.0 - product[1] / product[0]
    lines.append(f"  the product's {PRODUCT_SINE} ({motion.duration_s:g} s, {FADE_S:g} s fades; "
                 f"not judged): shipped file {product[0] * 1e3:.3f} mm, patched "
                 f"{product[1] * 1e3:.3f} mm, {abs(lower) * 100:.0f} % "
                 f"{'lower' if lower >= 0.0 else 'higher'}")  # fmt: skip
    return ok, lines


def settle_time_s(t_s: np.ndarray, y_m: np.ndarray, target_m: float, band_m: float) -> float:
    """When ``y_m`` (sampled at ``t_s``) last enters ±``band_m`` of ``target_m``: the crossing
    of the band's edge interpolated between the last sample outside and the next (not the
    next sample's time: a tick is 0.26 % of a 0.39 s settling); ``t_s[0]`` if never
    outside, the end if it never settles."""
    d = y_m - target_m
    outside = np.nonzero(np.abs(d) > band_m)[0]
    if not len(outside):
        return float(t_s[0])
    i = int(outside[-1])
    if i + 1 >= len(d):
        return float(t_s[-1])
    edge = band_m if d[i] > 0.0 else -band_m
    frac = (d[i] - edge) / (d[i] - d[i + 1])
    return float(t_s[i] + frac * (t_s[i + 1] - t_s[i]))


@dataclass(frozen=True)
class StepFigures:
    """Per leg, the median over the noise draws (:data:`STEP_DRAWS`) of: the settling time
    into ±2 % of the step about the leg's own final value (s; the textbook settling time, the
    judged figure), the same about the target (s; a steady offset shifts it: 4 µm, a tenth
    of the gauge's 10 µm resolution that the sensor test calibrates with, is 1.6 ms), and the
    final stroke (m, the mean of the run's last second)."""

    settle_s: np.ndarray
    settle_target_s: np.ndarray
    final_m: np.ndarray


def settling_s(config: RigConfig, draws: int = STEP_DRAWS) -> StepFigures:
    """A 10 mm step of every leg on the true stroke, ``draws`` times, each run with its own
    sensor noise (:class:`StepFigures`)."""
    seed = config.hal.params.seed
    out = np.zeros((3, draws, 6))
    band = STEP_BAND * STEP_M
    for k in range(draws):
        noise = {"hal": {"sim": {"seed": seed + NOISE_SEED_STEP * k}}}
        run = derive(config, noise) if k else config
        trace = closed_loop(run, step_reference(STEP_AT_S, 0.0, STEP_M), STEP_S)
        after = trace.t_s >= STEP_AT_S
        t, y = trace.t_s[after] - STEP_AT_S, trace.stroke_m[after]
        final = y[t >= t[-1] - FINAL_S].mean(axis=0)
        for n in range(6):
            out[0, k, n] = settle_time_s(t, y[:, n], final[n], band)
            out[1, k, n] = settle_time_s(t, y[:, n], STEP_M, band)
            out[2, k, n] = final[n]
    return StepFigures(*np.median(out, axis=1))


def spread(times: np.ndarray) -> float:
    """(max − min) / mean."""
    return float((times.max() - times.min()) / times.mean()) if times.mean() > 0 else math.nan


def patched(config: RigConfig, result) -> RigConfig:
    """``config`` with the patch commissioning proposes merged (as ``commission apply``)."""
    data = yaml.safe_load(patch_text(config, result, "bench"))
    data.pop(PATCH_KEY)
    return derive(config, data)


def _um(final_m: np.ndarray) -> str:
    return f"{(final_m.max() - final_m.min()) * 1e6:.0f} µm"


def _ms(times: np.ndarray) -> str:
    return "/".join(f"{x * 1e3:.1f}" for x in times) + " ms"


DEADBAND_SEED = 7919
"""``--deadband-v LO..HI`` draws each leg's deadband from a generator of the rig's seed plus
this, apart from :func:`~controller.commission.truth.perturbed`'s draws (which every other
floor is judged on, so they stay as they are)."""


def with_deadband(config: RigConfig, text: str, seed: int) -> RigConfig:
    """``config`` with ``hal.sim.valve_deadband_v`` from ``text``: one value (V) for every
    leg, or ``LO..HI`` drawn per leg (:data:`DEADBAND_SEED`)."""
    lo, _, hi = text.partition("..")
    try:
        a, b = float(lo), float(hi or lo)
    except ValueError:
        raise ValueError(f"--deadband-v {text!r}: expected volts, e.g. 0.1 or 0.05..0.2") from None
    if not 0.0 <= a <= b <= 1.0:
        raise ValueError(f"--deadband-v {text!r}: expected 0 <= LO <= HI <= 1 V")
    rng = random.Random(seed + DEADBAND_SEED)
    band = [round(rng.uniform(a, b), 4) for _ in range(6)]
    return derive(config, {"hal": {"sim": {"valve_deadband_v": band}}})


def run(config_path: str, argv: Sequence[str]) -> int:
    p = argparse.ArgumentParser(prog="stewartd bench commission", description=__doc__)
    p.add_argument("--rigs", type=int, default=10)
    p.add_argument("--first", type=int, default=1, help="the first rig's seed (then the next)")
    p.add_argument("--legs", default="1,2,3,4,5,6")
    p.add_argument("--tests", default="all")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--no-sine", dest="sine", action="store_false",
                   help="skip the six-leg sine, shipped file against patched")  # fmt: skip
    p.add_argument("--deadband-v", default=None, metavar="V|LO..HI",
                   help="give every valve this deadband (V), or one drawn per leg from LO..HI "
                   "(the issue's rigs have none)")  # fmt: skip
    args = p.parse_args(argv)
    legs, tests = parse_legs(args.legs), parse_tests(args.tests)
    base = load(config_path)
    if args.deadband_v is not None:
        try:
            with_deadband(base, args.deadband_v, 0)
        except ValueError as exc:
            p.error(str(exc))
    met = total = 0
    for seed in range(args.first, args.first + args.rigs):
        config = perturbed(base, seed)
        if args.deadband_v is not None:
            config = with_deadband(config, args.deadband_v, seed)
            print(f"rig {seed}: valve deadbands " + ", ".join(
                f"{x:.3f}" for x in config.hal.params.valve_deadband_v) + " V")  # fmt: skip
        cpu = time.process_time()
        try:
            with LockstepSession(config) as session:
                result = commission(session, config, legs, tests, args.quick)
        except CommissionAbortedError as exc:
            print(f"rig {seed}: stopped, the loop latched a fault: {exc}  NOT MET")
            total += 1
            continue
        truths = truth(config)
        rows = judge(result, truths)
        met += sum(r.met for r in rows)
        total += len(rows)
        print(f"## rig {seed} ({result.ticks * config.loop.period_s:.1f} s of loop time, "
              f"{time.process_time() - cpu:.1f} s CPU)")  # fmt: skip
        print("\n".join(verdict_lines(rows)))
        print("\n".join(figure_lines(result, truths)))
        if args.sine:
            mended_config = patched(config, result)
            ok_sine, lines = sine_lines(config, mended_config)
            met += ok_sine
            total += 1
            print("\n".join(lines))
            a, b = settling_s(config), settling_s(mended_config)
            ok_step = spread(b.settle_s) <= STEP_FLOOR
            met += ok_step
            total += 1
            print(f"step {STEP_M * 1e3:g} mm, six legs, settling into ±{STEP_BAND * 100:g} % of "
                  f"the step about each leg's final value (true stroke, median of {STEP_DRAWS} "
                  f"noise draws): shipped file {_ms(a.settle_s)} (spread "
                  f"{spread(a.settle_s) * 100:.2f} %), patched {_ms(b.settle_s)} (spread "
                  f"{spread(b.settle_s) * 100:.2f} %; floor {STEP_FLOOR * 100:g} %) "
                  f"{'MET' if ok_step else 'NOT MET'}")  # fmt: skip
            print(f"  about the target: shipped file {_ms(a.settle_target_s)} (spread "
                  f"{spread(a.settle_target_s) * 100:.2f} %), patched {_ms(b.settle_target_s)} "
                  f"(spread {spread(b.settle_target_s) * 100:.2f} %); final strokes "
                  f"{_um(a.final_m)} apart with the shipped file, {_um(b.final_m)} "
                  f"patched")  # fmt: skip
        print()
    ok = met == total
    print(f"bench commission: {met} of {total} figures within their floors over {args.rigs} "
          f"rigs — {'MET' if ok else 'NOT MET'}")  # fmt: skip
    return 0 if ok else 1
