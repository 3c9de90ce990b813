"""The null hold: the law frozen, and the hold long enough for a ringing rig to settle.

On the emulated CAN nodes' plant (the docking geometry on PAPER Table 1's leaky cylinder)
the platform's sway is a ~0.7 Hz mode with ζ ≈ 0.04 under the law's feedback. With a leg's
null 0.2 V off the rig file's, the engage rings it, and while the null hold adapted the
law's bias the ring grew into a limit cycle: the null came out -3.2 ± 1.8 V (the real-time
form, tests/process/test_commission_emulated.py; docs/commissioning.md, "null"). Here a
session whose commands ring as that rig's did, and (slow) the same plant in lockstep.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

from controller.commission.lockstep import LockstepSession
from controller.commission.procedure import NULL_ADAPT_S, NULL_MAX_S, commission
from controller.config.load import load
from controller.ipc.protocol import COL_T, COL_U, N_COLUMNS
from tests.conftest import SIM_YAML

NULL_V = (0.2, -0.1, 0.05, 0.0, 0.3, -0.25)  # the command that holds each leg still (V)
RING_HZ, RING_TAU_S = 0.7, 6.5  # the CAN plant's sway under the law: ζ ≈ 0.035


class _Channels:
    adapt = True  # as the lockstep and live sessions leave it after engaging


class RingingSession:
    """A session whose legs hold at :data:`NULL_V` under a decaying ring of ``ring_v``; it
    records whether the law was let adapt in each hold."""

    def __init__(self, ring_v: float, tau_s: float = RING_TAU_S) -> None:
        self.channels = _Channels()
        self.ring_v, self.tau_s = ring_v, tau_s
        self.t_s = 0.0
        self.adapting: list[bool] = []

    def hold(self, seconds: float) -> np.ndarray:
        self.adapting.append(self.channels.adapt)
        t = self.t_s + np.arange(round(seconds * 1000)) * 1e-3
        self.t_s = float(t[-1]) + 1e-3
        rows = np.zeros((len(t), N_COLUMNS))
        rows[:, COL_T] = t
        decay = np.exp(-t / self.tau_s) if math.isfinite(self.tau_s) else 1.0
        for n, null in enumerate(NULL_V):
            phase = 2.0 * math.pi * (RING_HZ * t + n / 6.0)
            rows[:, COL_U + n] = null + self.ring_v * decay * np.sin(phase)
        return rows


def _null_run(session: RingingSession):
    config = load(SIM_YAML)
    result = commission(session, config, range(6), ("null",), quick=True)
    file_null = config.valves.null_offset_v
    errors = [leg.null_v.value - file_null[leg.leg] - NULL_V[leg.leg] for leg in result.legs]
    return result, errors


def test_the_null_hold_lets_a_ringing_rig_settle_with_the_law_frozen_and_adapts_only_after():
    session = RingingSession(ring_v=2.5)  # the CAN rig's ring after its engage
    result, errors = _null_run(session)
    tail = round(NULL_ADAPT_S)
    frozen = session.adapting[1:-tail]  # the first: the settle before the null hold
    assert len(frozen) > 20 and not any(frozen) and all(session.adapting[-tail:]), frozen
    assert max(abs(e) for e in errors) < 0.005, errors
    assert not any(leg.notes for leg in result.legs)


def test_a_null_hold_that_never_settles_ends_and_says_so():
    session = RingingSession(ring_v=0.5, tau_s=math.inf)
    result, _ = _null_run(session)
    assert session.t_s <= NULL_MAX_S + NULL_ADAPT_S + 1.0
    assert all("had not settled" in " ".join(leg.notes) for leg in result.legs)


LEAKY_CAN_PLANT = """
hal:
  backend: sim
  sim:                    # the emulated CAN nodes' plant: PAPER Table 1's linear cylinder
    fidelity: linear
    delay_ticks: 2        # read at one SYNC, written for the next
    adc_bits: 15          # the CiA 401 input module's 0-10 V = 0...32767
    initial_stroke_m: [-0.011, 0.0, 0.0, 0.0, 0.0, 0.0]   # leg 1 crept in READY
    valve_null_offset_v: [0.23, -0.02, 0.00, 0.05, -0.04, 0.01]   # leg 1's 0.2 V off the file's
"""


@pytest.mark.slow
@pytest.mark.skipif(os.environ.get("STEWARTD_SOAK") != "1", reason="~2 CPU-s: STEWARTD_SOAK=1")
def test_the_null_hold_finds_a_null_0_2_v_off_on_the_leaky_can_plant_in_lockstep(tmp_path: Path):
    """config/can-udp.yaml's rig on the sim backend as the CAN peer's plant (before: 1.78 ±
    1.99 V; now 0.226 V against 0.23 V, ~40 s of loop time)."""
    text = (Path(SIM_YAML).parent / "can-udp.yaml").read_text()
    rig = tmp_path / "leaky.yaml"
    rig.write_text(text[: text.index("\nhal:")] + LEAKY_CAN_PLANT)
    config = load(rig)
    with LockstepSession(config) as session:
        result = commission(session, config, (0, 3), ("null",), quick=True)
    nulls = [leg.null_v.value for leg in result.legs]
    assert abs(nulls[0] - 0.23) < 0.02 and abs(nulls[1] - 0.05) < 0.02, nulls
