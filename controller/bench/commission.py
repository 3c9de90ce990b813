"""``stewartd bench commission``: the lockstep commissioning on ten random perturbed rigs.

Each rig is the rig file with issue 31's per-leg differences (valve gains ×0.7…×1.3, null
offsets ±0.3 V, two sensors 2 % off in gain and one 0.5 mm in offset, friction ×0.5…×2;
:func:`~controller.commission.truth.perturbed`, seeds 1…N); every identified figure is
printed against the simulated rig's truth with its floor, and the six-leg 50 mm / 0.25 Hz
sine's worst |y − r| and a six-leg 10 mm step's settling times (the true stroke) on the rig
with the shipped file and with the proposed patch applied. Exit 1 if any floor is not met.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import yaml

from controller.bench.closed_loop import run as closed_loop
from controller.bench.closed_loop import step_reference
from controller.commission.args import parse_legs, parse_tests
from controller.commission.lockstep import CommissionAbortedError, LockstepSession
from controller.commission.patch import PATCH_KEY, patch_text
from controller.commission.procedure import commission
from controller.commission.report import figure_lines, judge, verdict_lines
from controller.commission.truth import perturbed, truth
from controller.config.load import derive, load
from controller.config.records import RigConfig

SINE_M, SINE_HZ, SINE_S = 0.050, 0.25, 4.0
SINE_FLOOR = 0.30
"""Issue 31: with the applied patch the six-leg sine's worst |y − r| at least 30 % lower."""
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


def valve_bound(trace, limit_v: Sequence[float]) -> tuple[int, float, float] | None:
    """The leg the sine asks more speed of than its valve gives, if any: (leg 0-5, the
    speed it reached at the valve's limit (m/s), the least worst |y − r| any law could reach
    on it (m)). The sine starts from rest at home at t = 0 at its peak speed A·ω (no time
    before it to lead, even knowing the motion ahead), so a leg held to v < A·ω falls behind
    until A·ω·cos(ωt₁) = v: by A·sin(ωt₁) − v·t₁ at least, as if it reached v at once (no
    delay, no inertia)."""
    w = 2.0 * math.pi * SINE_HZ
    peak = SINE_M * w
    dt = float(trace.t_s[1] - trace.t_s[0])
    speed = np.gradient(trace.stroke_m, dt, axis=0)
    worst = None
    for n in range(6):
        for sign in (1.0, -1.0):
            held = sign * trace.u_v[:, n] >= 0.999 * limit_v[n] - 0.35  # within the nulls' ±0.3 V
            if held.sum() < 50:
                continue
            v = float(np.median(sign * speed[held, n]))
            if 0.0 < v < peak:
                t1 = math.acos(v / peak) / w
                bound = SINE_M * math.sin(w * t1) - v * t1
                if worst is None or bound > worst[2]:
                    worst = (n, v, bound)
    return worst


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


def run(config_path: str, argv: Sequence[str]) -> int:
    p = argparse.ArgumentParser(prog="stewartd bench commission", description=__doc__)
    p.add_argument("--rigs", type=int, default=10)
    p.add_argument("--first", type=int, default=1, help="the first rig's seed (then the next)")
    p.add_argument("--legs", default="1,2,3,4,5,6")
    p.add_argument("--tests", default="all")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--no-sine", dest="sine", action="store_false",
                   help="skip the six-leg sine, shipped file against patched")  # fmt: skip
    args = p.parse_args(argv)
    legs, tests = parse_legs(args.legs), parse_tests(args.tests)
    base = load(config_path)
    met = total = 0
    for seed in range(args.first, args.first + args.rigs):
        config = perturbed(base, seed)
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
            mended_trace = sine_trace(patched(config, result))
            shipped, mended = worst_error_m(sine_trace(config)), worst_error_m(mended_trace)
            cut = 1.0 - mended / shipped
            ok_sine = cut >= SINE_FLOOR
            met += ok_sine
            total += 1
            print(f"sine {SINE_M * 1e3:g} mm / {SINE_HZ:g} Hz, worst |y − r| (true stroke): "
                  f"shipped file {shipped * 1e3:.3f} mm, patched {mended * 1e3:.3f} mm, "
                  f"{cut * 100:.0f} % lower (floor {SINE_FLOOR * 100:g} %) "
                  f"{'MET' if ok_sine else 'NOT MET'}")  # fmt: skip
            bound = valve_bound(mended_trace, config.valves.limit_v)
            if bound is not None:
                n, v, least = bound
                print(f"  leg {n + 1} reaches {v * 1e3:.1f} mm/s at its valve's limit where the "
                      f"sine asks {SINE_M * 2e3 * math.pi * SINE_HZ:.1f} from its start: no "
                      f"law gets below {least * 1e3:.2f} mm "
                      f"({(1.0 - least / shipped) * 100:.0f} % lower at most)")  # fmt: skip
            a, b = settling_s(config), settling_s(patched(config, result))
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
