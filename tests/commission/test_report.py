"""The commissioning report's notes: a leg whose valve is weak against the others is named."""

from __future__ import annotations

import numpy as np

from controller.commission.identify import Estimate, VelocityLine
from controller.commission.procedure import LegResult, Result
from controller.commission.report import write
from controller.config.load import load
from tests.conftest import SIM_YAML


def _leg(n: int, valve: float) -> LegResult:
    u = np.array([0.5, 1.0])

    def line(gain: float) -> VelocityLine:
        return VelocityLine(Estimate(gain, 1e-6), Estimate(0.01, 1e-3), 0.01, 0.0, 2, u,
                            gain * (u - 0.01))  # fmt: skip

    return LegResult(n, null_v=Estimate(0.1, 1e-3), extend=line(0.0096 * valve),
                     retract=line(0.024 * valve))  # fmt: skip


def test_a_leg_whose_valve_gives_a_quarter_less_speed_than_the_others_is_named(tmp_path):
    legs = [_leg(n, v) for n, v in enumerate((1.0, 1.1, 0.95, 0.7, 1.05, 0.92))]
    write(tmp_path, Result(load(SIM_YAML), False, ("null", "gain"), legs), None, "a test")
    notes = [x for x in (tmp_path / "report.md").read_text().splitlines() if "median" in x]
    assert len(notes) == 2 and all(x.startswith("- leg 4: ") for x in notes), notes
    assert "extending, its valve gives ~66.5 mm/s at 10 V, 28 % less" in notes[0], notes
