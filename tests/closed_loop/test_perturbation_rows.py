"""Issue 28's perturbation rows on the default rig (config/sim.yaml, the docking rig): the 10 mm
steps' steady error < 0.05 % and overshoot < 2 %, the six-leg 50 mm sine within 1 mm of r,
nothing latched (``bench robustness``'s checks, lockstep, coupled)."""

from __future__ import annotations

from pathlib import Path

import pytest

from controller.bench import closed_loop as cl
from controller.bench import robustness as rb
from controller.config.load import load

CONFIG = cl.with_gains(load(Path(__file__).resolve().parents[2] / "config" / "sim.yaml"),
                       "fuzzy_mrac")  # fmt: skip
ROWS = rb.perturbations(CONFIG)


@pytest.mark.parametrize("row", list(ROWS))
def test_a_perturbation_row_holds_the_floors(row: str) -> None:
    checks = rb.step_checks(ROWS[row], None, row, False, True)
    checks += rb.sine_checks(ROWS[row], None, row, rb.PERTURBATION_SINE_M, 1.0)
    assert [c.line() for c in checks if not c.ok] == []
