"""The ``status`` reply: state, fault, each leg, the pose, loop statistics (docs/protocol.md).

Built from the newest telemetry row the companion drained and the loop's statistics block;
the pose is the forward kinematics of the measured legs, warm-started from the last one.
Also what each state accepts (the loop's sequencer has the final word). Not real-time.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from controller.config.records import RigConfig
from controller.config.schema import N_CHANNELS
from controller.ipc.protocol import (
    COL_R,
    COL_U,
    COL_Y,
    COL_YM,
    TELEMETRY_COLUMNS,
    FaultCode,
    LoopState,
    fault_message,
)
from controller.rig.kinematics import Kinematics

__all__ = ["ACCEPTS", "PoseTracker", "accepts", "adaptive_columns", "fault_info", "legs_info"]

ALWAYS = ("status", "estop", "motions", "gains", "record", "subscribe")
# Commands that change the rig, by the state that accepts them.
ACCEPTS: dict[int, tuple[str, ...]] = {
    LoopState.OFF: (),
    LoopState.READY: ("engage", "park", "set_gains"),
    LoopState.ENGAGING: ("park",),
    LoopState.ENGAGED: ("park", "play", "stop", "stream"),
    LoopState.PARKING: ("park",),
    LoopState.FAULT: ("ack",),
    LoopState.EXITED: (),
}
_BASE_COLUMNS = {
    "t_s", "tick", "state", "fault", "motion", "wake_latency_s", "compute_s",
    *(f"{p}{n}" for p in ("r_m", "y_m", "ym_m", "u_v", "true_stroke_m", "load_force_n")
      for n in range(1, 7)),
}  # fmt: skip


def accepts(state: int) -> list[str]:
    """Every command the socket takes in ``state`` (state-changing ones first)."""
    return [*ACCEPTS.get(state, ()), *ALWAYS]


def adaptive_columns() -> list[tuple[int, str]]:
    """(index, name) of the telemetry columns that are the law's own (adaptive parameters)."""
    return [(k, c) for k, c in enumerate(TELEMETRY_COLUMNS) if c not in _BASE_COLUMNS]


def fault_info(
    fault: int, leg: int, value: float, detail: str | None = None
) -> dict[str, Any] | None:
    """The latched fault; ``detail``: the backend's words for a HAL fault (an EMCY decoded)."""
    if fault == FaultCode.NONE:
        return None
    try:
        name = FaultCode(fault).name
    except ValueError:
        name = str(fault)
    return {"code": int(fault), "name": name, "message": fault_message(fault),
            "leg": leg or None, "value": value, "detail": detail}  # fmt: skip


def legs_info(row: np.ndarray | None, config: RigConfig) -> list[dict[str, Any]]:
    """Per leg: y, r, y_m, u and the two errors (m, V); NaN before the first row."""
    soft, hard = config.stroke.soft_limit_m, config.stroke.hard_limit_m
    out = []
    for n in range(N_CHANNELS):
        if row is None:
            y = r = ym = u = math.nan
        else:
            y, r, ym, u = (float(row[c + n]) for c in (COL_Y, COL_R, COL_YM, COL_U))
        out.append({"leg": n + 1, "y_m": y, "r_m": r, "ym_m": ym, "u_v": u,
                    "y_minus_r_m": y - r, "y_minus_ym_m": y - ym,
                    "soft_limit_m": soft, "hard_limit_m": hard})  # fmt: skip
    return out


class PoseTracker:
    """Platform pose (x, y, z m; roll, pitch, yaw rad) from measured legs, warm-started."""

    def __init__(self, config: RigConfig) -> None:
        self.kin = Kinematics(config.geometry)
        self.home = list(config.geometry.home.as_tuple())
        self.pose = list(self.home)

    def update(self, legs_m: Any) -> list[float] | None:
        legs = [float(v) for v in legs_m]
        if not all(math.isfinite(v) for v in legs):
            return None
        guess = list(self.pose)
        if not self.kin.forward(legs, guess, max_iterations=20).converged:
            guess = list(self.home)
            if not self.kin.forward(legs, guess, max_iterations=50).converged:
                return None
        self.pose = guess
        return list(guess)
