"""Stability of the coupled simulated rig under the shipped control law, every paper motion.

Short form by default (a few simulated seconds each); ``STEWARTD_SOAK=1`` runs the issue's
60 s of each motion (repeated back to back). Stable means: every state stays finite, the
platform pose stays on the legs (drift in micrometres) and the legs keep following the
reference model instead of running away.
"""

from __future__ import annotations

import os

import pytest

from controller.config import load
from hal.bench_plant import PAPER_MOTIONS, closed_loop

CONFIG = load("config/sim.yaml")
SOAK = os.environ.get("STEWARTD_SOAK") == "1"


@pytest.mark.slow
@pytest.mark.parametrize("motion", PAPER_MOTIONS)
def test_coupled_rig_stays_stable_through_the_paper_motion(motion):
    result = closed_loop(CONFIG, motion, 60.0 if SOAK else 2.5)
    assert result.finite
    assert result.worst_drift_m < 1e-5
    assert result.worst_error_m < 0.05
    assert result.final_error_m < 0.05
