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
settling": read here as the six legs' settling times (into ±2 % of a 10 mm six-leg step, on
the true stroke) spread by at most 1 % of their mean."""


def _sine(t_s: float, out: list[float]) -> None:
    value = SINE_M * math.sin(2.0 * math.pi * SINE_HZ * t_s)
    for n in range(6):
        out[n] = value


def worst_error_m(config: RigConfig) -> float:
    """The six-leg 50 mm / 0.25 Hz sine's worst |y − r| over one period, y the true stroke."""
    trace = closed_loop(config, _sine, SINE_S)
    return float(np.max(np.abs(trace.stroke_m - trace.r_m)))


def settling_s(config: RigConfig) -> np.ndarray:
    """Each leg's settling time (s) into ±2 % of a 10 mm step of every leg, true stroke."""
    trace = closed_loop(config, step_reference(STEP_AT_S, 0.0, STEP_M), STEP_S)
    after = trace.t_s >= STEP_AT_S
    t, y = trace.t_s[after] - STEP_AT_S, trace.stroke_m[after]
    out = np.zeros(6)
    for n in range(6):
        outside = np.nonzero(np.abs(y[:, n] - STEP_M) > STEP_BAND * STEP_M)[0]
        out[n] = t[outside[-1]] + (t[1] - t[0]) if len(outside) else 0.0
    return out


def spread(times: np.ndarray) -> float:
    """(max − min) / mean."""
    return float((times.max() - times.min()) / times.mean()) if times.mean() > 0 else math.nan


def patched(config: RigConfig, result) -> RigConfig:
    """``config`` with the patch commissioning proposes merged (as ``commission apply``)."""
    data = yaml.safe_load(patch_text(config, result, "bench"))
    data.pop(PATCH_KEY)
    return derive(config, data)


def _ms(times: np.ndarray) -> str:
    return "/".join(f"{x * 1e3:.0f}" for x in times) + " ms"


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
            shipped, mended = worst_error_m(config), worst_error_m(patched(config, result))
            cut = 1.0 - mended / shipped
            ok_sine = cut >= SINE_FLOOR
            met += ok_sine
            total += 1
            print(f"sine {SINE_M * 1e3:g} mm / {SINE_HZ:g} Hz, worst |y − r| (true stroke): "
                  f"shipped file {shipped * 1e3:.3f} mm, patched {mended * 1e3:.3f} mm, "
                  f"{cut * 100:.0f} % lower (floor {SINE_FLOOR * 100:g} %) "
                  f"{'MET' if ok_sine else 'NOT MET'}")  # fmt: skip
            a, b = settling_s(config), settling_s(patched(config, result))
            ok_step = spread(b) <= STEP_FLOOR
            met += ok_step
            total += 1
            print(f"step {STEP_M * 1e3:g} mm, six legs, settling into ±{STEP_BAND * 100:g} % "
                  f"(true stroke): shipped file {_ms(a)} (spread {spread(a) * 100:.1f} %), "
                  f"patched {_ms(b)} (spread {spread(b) * 100:.1f} %; floor "
                  f"{STEP_FLOOR * 100:g} %) {'MET' if ok_step else 'NOT MET'}")  # fmt: skip
        print()
    ok = met == total
    print(f"bench commission: {met} of {total} figures within their floors over {args.rigs} "
          f"rigs — {'MET' if ok else 'NOT MET'}")  # fmt: skip
    return 0 if ok else 1
