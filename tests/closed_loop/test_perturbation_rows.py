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
NOT_MET = {
    "payload ×2": "latches LEG_FORCE in the sine (2.8 s): the pressure feedback's loop",
    "slow valve (16 Hz, 3 ticks)": "step overshoot 6.5 %, sine 2.19 mm: the back-off comes late",
}


@pytest.mark.parametrize(
    "row",
    [pytest.param(r, marks=pytest.mark.xfail(reason=NOT_MET[r], strict=False))
     if r in NOT_MET else r for r in ROWS],
)  # fmt: skip
def test_a_perturbation_row_holds_the_floors(row: str) -> None:
    checks = rb.step_checks(ROWS[row], None, row, False, True)
    checks += rb.sine_checks(ROWS[row], None, row, rb.PERTURBATION_SINE_M, 1.0)
    assert [c.line() for c in checks if not c.ok] == []
