"""``stewartd commission``: the lockstep form (``--lockstep``) and ``apply PATCH``.

Exit 0 when the run completed (and, in lockstep against a perturbed rig, every floor was
met), 1 when a floor was not met, 2 for a usage or configuration mistake, 3 when the loop
latched a fault and commissioning stopped (valves null).
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
from pathlib import Path

from controller.commission import patch as patches
from controller.commission.args import parse_legs, parse_tests
from controller.commission.lockstep import CommissionAbortedError, LockstepSession
from controller.commission.procedure import commission
from controller.commission.report import judge, verdict_lines, write
from controller.commission.truth import perturbed, truth
from controller.config.load import load
from controller.config.records import ConfigError

__all__ = ["run"]

EXIT_NOT_MET, EXIT_USAGE, EXIT_ABORTED = 1, 2, 3


def run(args: argparse.Namespace) -> int:
    if args.action == "apply":
        if not args.patch:
            print("stewartd commission apply: give the patch file", file=sys.stderr)
            return EXIT_USAGE
        out = patches.apply(args.patch)
        print(f"wrote {out} (the original is unchanged)")
        return 0
    if not args.lockstep:
        print(
            "stewartd commission: give --lockstep (the simulated rig); on a running daemon, "
            "stewartctl commission start (docs/commissioning.md)",
            file=sys.stderr,
        )
        return EXIT_USAGE
    try:
        legs, tests = parse_legs(args.legs), parse_tests(args.tests)
    except ValueError as exc:
        print(f"stewartd commission: {exc}", file=sys.stderr)
        return EXIT_USAGE
    config = load(args.config)
    if config.hal.backend != "sim":
        raise ConfigError([f"{args.config}: --lockstep needs hal.backend sim, not "
                           f"{config.hal.backend!r}"])  # fmt: skip
    if args.perturb is not None:
        config = perturbed(config, args.perturb)
    when = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC") + ", lockstep"
    try:
        with LockstepSession(config) as session:
            result = commission(session, config, legs, tests, args.quick)
    except CommissionAbortedError as exc:
        print(f"stewartd commission: stopped, the loop latched a fault: {exc}", file=sys.stderr)
        return EXIT_ABORTED
    rows = judge(result, truth(config))
    write(Path(args.out), result, rows, when)
    print("\n".join(verdict_lines(rows)))
    print(f"wrote {args.out}/report.md, result.json, rig.patch.yaml")
    return 0 if all(r.met for r in rows) else EXIT_NOT_MET
