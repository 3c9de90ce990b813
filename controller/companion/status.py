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
from controller.law.registry import law_spec
from hal.kinematics import Kinematics
from hal.schema import N_CHANNELS

__all__ = [
    "ACCEPTS",
    "PoseTracker",
    "accepts",
    "adaptive_bounds_info",
    "adaptive_columns",
    "adaptive_values",
    "axis_limits",
    "drift_info",
    "fault_info",
    "hydraulics_info",
    "legs_info",
]

POSE_AXES = ("x", "y", "z", "roll", "pitch", "yaw")
_ACTIVE = (LoopState.ENGAGING, LoopState.ENGAGED, LoopState.PARKING)

ALWAYS = ("status", "estop", "motions", "gains", "record", "subscribe")
# Commands that change the rig, by the state that accepts them.
ACCEPTS: dict[int, tuple[str, ...]] = {
    LoopState.OFF: (),
    LoopState.READY: ("engage", "park", "set_gains", "commission"),
    LoopState.ENGAGING: ("park",),
    LoopState.ENGAGED: ("park", "play", "stop", "home", "stream"),
    LoopState.PARKING: ("park",),
    LoopState.FAULT: ("ack",),
    LoopState.EXITED: (),
    LoopState.COMMISSIONING: ("commission",),  # status, confirm, abort (or stop)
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


_ADAPTIVE = adaptive_columns()


def adaptive_values(row: np.ndarray | None) -> dict[str, float]:
    """The law's adaptive parameters in one telemetry row, by name (None: none yet)."""
    if row is None:
        return {}
    return {name: float(row[k]) for k, name in _ADAPTIVE}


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


def drift_info(drifting: dict[int, tuple[float, float]]) -> list[dict[str, Any]]:
    """The legs reported moving with the valves null (LEG_DRIFT events not yet ended), by
    leg: where (m) and how fast (m/s, + extending) when reported."""
    return [{"leg": leg, "position_m": y, "speed_m_s": speed}
            for leg, (y, speed) in sorted(drifting.items())]  # fmt: skip


def legs_info(row: np.ndarray | None, config: RigConfig) -> list[dict[str, Any]]:
    """Per leg: y, r, y_m, u and the two errors (m, V); NaN before the first row."""
    soft, hard = config.stroke.soft_limit_m, config.stroke.hard_limit_m
    tracking = config.safety.tracking_error_max_m
    out = []
    for n in range(N_CHANNELS):
        if row is None:
            y = r = ym = u = math.nan
        else:
            y, r, ym, u = (float(row[c + n]) for c in (COL_Y, COL_R, COL_YM, COL_U))
        out.append({"leg": n + 1, "y_m": y, "r_m": r, "ym_m": ym, "u_v": u,
                    "y_minus_r_m": y - r, "y_minus_ym_m": y - ym,
                    "soft_limit_m": soft, "hard_limit_m": hard,
                    "tracking_limit_m": tracking})  # fmt: skip
    return out


def adaptive_bounds_info(config: RigConfig) -> dict[str, list[float]]:
    """Each adaptive parameter's projection bounds (``<name>_<leg>``: [low, high], the law's
    own names); empty for a law without adaptive parameters."""
    law = law_spec(config.controller.law)
    if law.adaptive_bounds is None:
        return {}
    out = {}
    for n, gains in enumerate(config.controller.channel_gains[law.name], start=1):
        low, high = law.adaptive_bounds(gains)
        for name, lo, hi in zip(law.adaptive_names, low, high, strict=True):
            out[f"{name}_{n}"] = [lo, hi]
    return out


def hydraulics_info(config: RigConfig, state: int, fault: int) -> dict[str, str]:
    """The hydraulic enable as the loop commands it (asserted while the law drives and
    nothing is latched), whether the backend has one fitted, and the interlock input."""
    fitted = bool(getattr(config.hal.params, "safety_output", None))
    if not fitted:
        enable = "not fitted (hydraulics always on)"
    else:
        on = state in _ACTIVE and fault == FaultCode.NONE
        enable = "on (commanded)" if on else "off (commanded)"
    return {"enable": enable, "interlock": "no interlock input on this backend"}


def axis_limits(config: RigConfig, steps: int = 40) -> dict[str, list[float]]:
    """Per pose axis alone, the excursion from home (lower, upper; m or rad, absolute) that
    keeps every leg inside the soft stroke and the Jacobian's condition under
    ``motion.condition_max``: the single-axis workspace an operator reads against the pose."""
    kin = Kinematics(config.geometry)
    home = list(config.geometry.home.as_tuple())
    soft, cond_max = config.stroke.soft_limit_m, config.motion.condition_max

    def inside(pose: list[float]) -> bool:
        try:
            legs = kin.leg_outputs(tuple(pose))
            return (
                max(abs(v) for v in legs) <= soft and kin.condition_number(tuple(pose)) <= cond_max
            )
        except (ValueError, ArithmeticError):
            return False

    limits = {}
    for axis, name in enumerate(POSE_AXES):
        span = 1.0 if axis < 3 else math.pi / 2
        ends = []
        for sign in (-1.0, 1.0):
            lo, hi = 0.0, span
            for _ in range(steps):
                mid = 0.5 * (lo + hi)
                pose = list(home)
                pose[axis] += sign * mid
                lo, hi = (mid, hi) if inside(pose) else (lo, mid)
            ends.append(home[axis] + sign * lo)
        limits[name] = ends
    return limits


def pose_error(pose: Any, commanded: Any) -> dict[str, float] | None:
    """|Δ position| (mm) and |Δ roll, pitch, yaw| (mrad) of the measured pose from the
    commanded one (both from forward kinematics of the legs), or None without both."""
    if pose is None or commanded is None:
        return None
    d = [a - b for a, b in zip(pose, commanded, strict=True)]
    return {
        "mm": math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2) * 1e3,
        "mrad": math.sqrt(d[3] ** 2 + d[4] ** 2 + d[5] ** 2) * 1e3,
    }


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
