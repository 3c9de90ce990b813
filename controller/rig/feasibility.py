"""Can the rig do it? Stroke, leg-speed, singularity and load checks for a pose or a trajectory.

Limits come from the config: every |p_n| inside ``stroke.soft_limit_m``; every leg speed
inside what the valve delivers (``motion.extend_speed_max_m_s`` for ṗ > 0,
``motion.retract_speed_max_m_s`` for ṗ < 0; PAPER §3: 0.107 and 0.21 m/s at 10 V); the
scaled Jacobian condition number under ``motion.condition_max``; and the load
(:mod:`controller.rig.dynamics`: the leg forces the platform and payload need, the chamber
pressures and valve opening those take, within the valve, the supply and the relief). A
refusal names the leg, the time and the excess. Not for the cyclic path (numpy, allocation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

import numpy as np

from controller.law.refmodel import RefModel
from controller.rig.dynamics import (
    LoadModel,
    LoadResult,
    check_load,
    forward_batch,
    forward_each,
    gradient,
    pose_jacobians,
)
from hal.kinematics import Kinematics

if TYPE_CHECKING:
    from controller.config.records import RigConfig
    from controller.rig.motions import Motion

Kind = Literal["stroke", "speed", "condition", "unreachable"]


@dataclass(frozen=True)
class Violation:
    """The worst breach of one limit on one leg (leg 1–6, or 0 for the whole platform)."""

    kind: Kind
    leg: int
    time_s: float
    value: float
    limit: float

    def message(self) -> str:
        when = f"at t = {self.time_s:.3f} s"
        if self.kind == "stroke":
            excess = (abs(self.value) - self.limit) * 1e3
            return (
                f"leg {self.leg} {when}: stroke {self.value * 1e3:+.1f} mm is outside the soft "
                f"limit ±{self.limit * 1e3:.1f} mm by {excess:.1f} mm"
            )
        if self.kind == "speed":
            direction = "extending" if self.value > 0 else "retracting"
            excess = abs(self.value) - self.limit
            return (
                f"leg {self.leg} {when}: {direction} at {abs(self.value):.3f} m/s, over the "
                f"valve's {self.limit:.3f} m/s by {excess:.3f} m/s"
            )
        if self.kind == "condition":
            return (
                f"platform {when}: Jacobian condition number {self.value:.1f} exceeds "
                f"{self.limit:.1f} (too close to a singular pose)"
            )
        return f"platform {when}: no pose reaches these leg outputs (forward kinematics failed)"


@dataclass(frozen=True)
class Feasibility:
    """The outcome of a check, with the peaks seen (per leg) whether or not they fail."""

    violations: tuple[Violation, ...]
    peak_stroke_m: tuple[float, ...]
    peak_extend_speed_m_s: tuple[float, ...]
    peak_retract_speed_m_s: tuple[float, ...]
    peak_condition: float
    load: LoadResult | None = None

    @property
    def ok(self) -> bool:
        return not self.violations and not (self.load is not None and self.load.breaches)

    def report(self) -> str:
        load = f"; {self.load.summary()}" if self.load is not None else ""
        if self.ok:
            return (
                f"feasible: peak stroke {max(map(abs, self.peak_stroke_m)) * 1e3:.1f} mm, "
                f"peak speed +{max(self.peak_extend_speed_m_s):.3f} / "
                f"-{max(self.peak_retract_speed_m_s):.3f} m/s, "
                f"peak condition {self.peak_condition:.1f}{load}"
            )
        lines = [v.message() for v in self.violations]
        lines += [b.message() for b in self.load.breaches] if self.load is not None else []
        return "not feasible:\n" + "\n".join("  " + line for line in lines)


def check_pose(config: RigConfig, pose: tuple[float, ...] | list[float]) -> Feasibility:
    """Stroke and condition-number check of one pose (no speeds)."""
    return check_trajectory(config, np.zeros(1), np.asarray([pose], dtype=float), "pose")


def check_motion(config: RigConfig, motion: Motion) -> Feasibility:
    """Sample ``motion`` at the loop rate and check what the legs are asked to do.

    The legs follow the reference model's output y_m, not the raw reference (PAPER §4), so
    the leg references go through Gm first: a 10 mm step is then a smooth 0.055 m/s move,
    while a 2 Hz sine still asks for more than the valve has.
    """

    period = config.loop.period_s
    times = np.arange(0.0, motion.duration_s + 0.5 * period, period)
    values = motion.sample_batch(times)
    legs = (
        Kinematics(config.geometry).leg_outputs_batch(values) if motion.space == "pose" else values
    )
    rm = config.controller.reference_model
    model = RefModel(rm.wn_rad_s, rm.zeta, period)
    model.reset(legs[0])
    demanded = np.empty_like(legs)
    for k, row in enumerate(legs.tolist()):  # Python floats: the same sums as on numpy scalars
        demanded[k] = model.y_m
        model.step(row)
    return check_trajectory(config, times, demanded, "legs", smooth=False)


def check_trajectory(
    config: RigConfig,
    times_s: np.ndarray,
    values: np.ndarray,
    space: Literal["pose", "legs"],
    *,
    condition_every: int = 10,
    first: bool = False,
    smooth: bool = True,
    period_s: float | None = None,
) -> Feasibility:
    """Check a sampled trajectory: ``values`` (N, 6) are poses or leg outputs at ``times_s``.

    Leg speeds are finite differences of the sampled leg outputs; the condition number is
    evaluated every ``condition_every`` samples (leg-space trajectories via forward
    kinematics, which also proves that a pose exists). ``first``: give each breach the time
    it begins (where a file goes wrong) instead of the time of its worst value. The load is
    checked once the kinematics pass, on the poses through the reference model Gm as the
    legs will follow them (``smooth``; False: ``values`` are already what the legs do).
    """
    kin = Kinematics(config.geometry)
    times_s = np.asarray(times_s, dtype=float)
    values = np.asarray(values, dtype=float)
    legs = kin.leg_outputs_batch(values) if space == "pose" else values
    violations: list[Violation] = []
    soft = config.stroke.soft_limit_m
    violations += _worst_per_leg("stroke", times_s, legs, np.abs(legs) - soft, legs, soft, first)
    speeds = gradient(legs, times_s)
    for sign, limit in ((1.0, config.motion.extend_speed_max_m_s),
                        (-1.0, config.motion.retract_speed_max_m_s)):  # fmt: skip
        violations += _worst_per_leg("speed", times_s, legs, sign * speeds - limit, speeds, limit,
                                     first)  # fmt: skip
    peak_condition, cond_violations = _condition_check(config, kin, times_s, values, space,
                                                       condition_every)  # fmt: skip
    violations += cond_violations
    load = None
    if len(times_s) > 2 and not violations:  # what the legs can reach, then what they carry
        poses = _load_poses(config, kin, times_s, values, space, smooth, period_s)
        if poses is not None:
            load = check_load(kin, LoadModel.of(config), *poses, first=first)
    return Feasibility(
        violations=tuple(sorted(violations, key=lambda v: (v.time_s, v.leg))),
        peak_stroke_m=tuple(legs[np.argmax(np.abs(legs), axis=0), range(6)]),
        peak_extend_speed_m_s=tuple(np.maximum(speeds.max(axis=0), 0.0)),
        peak_retract_speed_m_s=tuple(np.maximum(-speeds.min(axis=0), 0.0)),
        peak_condition=peak_condition,
        load=load,
    )


LOAD_RATE_HZ = 100.0
"""The load check's sampling rate: the motion is decimated to it, then through Gm (its
accelerations are those of a 100 Hz finite difference, ample for what the valves follow:
Gm's own bandwidth is 2.4 Hz)."""


def load_every(dt_s: float) -> int:
    """Every how many samples at ``dt_s`` the load check takes one (``LOAD_RATE_HZ``)."""
    return max(1, round(1.0 / (LOAD_RATE_HZ * dt_s))) if dt_s > 0.0 else 1


def gm_model(config: RigConfig, dt_s: float, every: int) -> RefModel:
    """Gm at the load check's period, as the legs will follow the decimated samples."""
    rm = config.controller.reference_model
    return RefModel(rm.wn_rad_s, rm.zeta, dt_s * every)


GM_RUN = 64  # samples gm_filter steps side by side


def gm_filter(model: RefModel, values: np.ndarray) -> np.ndarray:
    """y_m at each sample of ``values`` (N, 6) before stepping on it (the held input), and the
    model left after the last, as :meth:`RefModel.step` steps it. Vectorised: runs of
    ``GM_RUN`` samples are stepped side by side from rest, then each run is given the free
    response A^j·x of the state x it starts from (carried run to run). In exact arithmetic
    that is the recurrence; in floats it differs by a few ulp, not bit for bit."""
    values = np.asarray(values, dtype=float).reshape(-1, 6)
    n, d = len(values), model.d
    if n == 0:
        return np.empty((0, 6))
    runs = -(-n // GM_RUN)
    r = np.zeros((runs * GM_RUN, 6))
    r[:n] = values
    r = r.reshape(runs, GM_RUN, 6)
    y = np.empty((runs, GM_RUN + 1, 6))  # forced response from rest; [:, j] before step j
    v = np.empty((runs, GM_RUN + 1, 6))
    y[:, 0] = v[:, 0] = 0.0
    for j in range(GM_RUN):
        yj, vj, rj = y[:, j], v[:, j], r[:, j]
        y[:, j + 1] = d.p11 * yj + d.p12 * vj + d.g1 * rj
        v[:, j + 1] = d.p21 * yj + d.p22 * vj + d.g2 * rj
    power = np.empty((GM_RUN + 1, 4))  # A^j as (a11, a12, a21, a22)
    power[0] = (1.0, 0.0, 0.0, 1.0)
    for j in range(GM_RUN):
        a11, a12, a21, a22 = power[j]
        power[j + 1] = (d.p11 * a11 + d.p12 * a21, d.p11 * a12 + d.p12 * a22,
                        d.p21 * a11 + d.p22 * a21, d.p21 * a12 + d.p22 * a22)  # fmt: skip
    start_y, start_v = np.empty((runs, 6)), np.empty((runs, 6))
    sy, sv = np.array(model.y_m), np.array(model.v_m_s)
    e11, e12, e21, e22 = power[GM_RUN]
    for k in range(runs):  # each run's starting state
        start_y[k], start_v[k] = sy, sv
        sy, sv = e11 * sy + e12 * sv + y[k, -1], e21 * sy + e22 * sv + v[k, -1]
    a11, a12, a21, a22 = (power[:, c][None, :, None] for c in range(4))
    y += a11 * start_y[:, None] + a12 * start_v[:, None]
    v += a21 * start_y[:, None] + a22 * start_v[:, None]
    last, at = divmod(n, GM_RUN)  # the state after the last sample
    if at == 0:
        last, at = last - 1, GM_RUN
    model.y_m[:], model.v_m_s[:] = y[last, at].tolist(), v[last, at].tolist()
    return y[:, :GM_RUN].reshape(-1, 6)[:n]


def _load_poses(
    config: RigConfig, kin: Kinematics, times_s: np.ndarray, values: np.ndarray, space: str,
    smooth: bool, period_s: float | None = None,
) -> tuple[np.ndarray, np.ndarray] | None:  # fmt: skip
    """(times, poses) decimated to ``LOAD_RATE_HZ`` (then through Gm at that period if
    ``smooth``, the samples held between); leg outputs through batched forward
    kinematics; None if a pose cannot be found."""
    dt = float(np.median(np.diff(times_s))) if period_s is None else period_s
    every = load_every(dt)
    index = np.unique(np.r_[np.arange(0, len(times_s), every), len(times_s) - 1])
    times_s, values = times_s[index], values[index]
    if smooth:
        model = gm_model(config, dt, every)
        model.reset(values[0])
        values = gm_filter(model, values)
    if space == "pose":
        return times_s, values
    poses = forward_batch(kin, values, np.array(config.geometry.home.as_tuple()))
    return None if poses is None else (times_s, poses)


def _worst_per_leg(kind: Kind, times_s: np.ndarray, legs: np.ndarray, excess: np.ndarray,
                   values: np.ndarray, limit: float,
                   first: bool = False) -> list[Violation]:  # fmt: skip
    found = []
    for n in range(legs.shape[1]):
        k = int(np.argmax(excess[:, n]))
        if excess[k, n] > 0.0:
            at = int(np.argmax(excess[:, n] > 0.0)) if first else k
            found.append(Violation(kind, n + 1, float(times_s[at]), float(values[k, n]), limit))
    return found


def condition_numbers(
    kin: Kinematics, values: np.ndarray, space: str, home: np.ndarray
) -> tuple[np.ndarray, int | None]:  # fmt: skip
    """(cond of each sample before the first that no pose reaches, that one or None): poses
    as given, or leg outputs through forward kinematics from home (20 Newton steps, 0.1 µm),
    the rotation columns scaled as :meth:`Kinematics.condition_number` does. Vectorised."""
    values = np.asarray(values, dtype=float).reshape(-1, 6)
    if space == "pose":
        poses, reached = values, np.ones(len(values), dtype=bool)
    else:
        poses, reached = forward_each(kin, values, home, iterations=20, tolerance_m=1e-7)
    bad = np.flatnonzero(~reached)
    first_bad = int(bad[0]) if len(bad) else None
    jac = pose_jacobians(kin, poses[:first_bad])
    jac[:, :, 3:] /= kin.characteristic_length_m
    with np.errstate(invalid="ignore", divide="ignore"):
        cond = np.linalg.cond(jac) if len(jac) else np.empty(0)
    return cond, first_bad


def _condition_check(
    config: RigConfig, kin: Kinematics, times_s: np.ndarray, values: np.ndarray, space: str,
    every: int,
) -> tuple[float, list[Violation]]:  # fmt: skip
    bound = config.motion.condition_max
    indices = np.array(sorted({*range(0, len(times_s), every), len(times_s) - 1}))
    home = np.array(config.geometry.home.as_tuple())
    cond, unreachable = condition_numbers(kin, values[indices], space, home)
    seen = cond[:unreachable] if unreachable is not None else cond
    k = int(np.argmax(seen)) if len(seen) else 0
    worst = float(seen[k]) if len(seen) else 0.0
    if unreachable is not None:
        return worst, [Violation("unreachable", 0, float(times_s[indices[unreachable]]), 0.0, 0.0)]
    if worst > bound:
        return worst, [Violation("condition", 0, float(times_s[indices[k]]), worst, bound)]
    return worst, []


class SetpointCheck:
    """One streamed pose at a time: soft stroke, condition number, leg speed, and every
    ``load_interval_s`` the load (companion side).

    Speeds are the leg-output change since the last accepted pose over the time between
    them (the sender's clock). The load (:func:`controller.rig.dynamics.check_load`) is
    judged on the last two accepted poses ``load_interval_s`` apart (sender's clock) and
    this one: finite differences over 20 ms, at 50 Hz whatever the stream's rate, ~0.5 ms a
    time. :meth:`check` returns None if the pose may go to the loop, else the reason, and
    leaves the legs in ``legs_m``; :meth:`accept` makes it the last one. ~30 µs a call
    otherwise (numpy condition number); not for the cyclic path.
    """

    load_interval_s = 0.02

    def __init__(
        self,
        config: RigConfig,
        extend_speed_m_s: float | None = None,
        retract_speed_m_s: float | None = None,
    ) -> None:
        self.kin = Kinematics(config.geometry)
        self.soft_m = config.stroke.soft_limit_m
        self.extend_m_s = extend_speed_m_s or config.motion.extend_speed_max_m_s
        self.retract_m_s = retract_speed_m_s or config.motion.retract_speed_max_m_s
        self.condition_max = config.motion.condition_max
        self.load_model = LoadModel.of(config)
        self.legs_m = [0.0] * 6
        self._last_m = [0.0] * 6
        self._last_t: float | None = None
        self._pose: tuple[float, ...] = ()
        self._history: list[tuple[float, tuple[float, ...]]] = []

    def reset(self) -> None:
        """Forget the last pose: the next one is checked for its place only."""
        self._last_t = None
        self._history.clear()

    def check(self, t_s: float, pose: tuple[float, ...] | list[float]) -> str | None:
        if not all(math.isfinite(v) for v in (t_s, *pose)):
            return "not finite"
        self.kin.leg_outputs_into(pose, self.legs_m)
        for n, p in enumerate(self.legs_m):
            if not abs(p) <= self.soft_m:
                return (
                    f"leg {n + 1} at {p * 1e3:+.1f} mm, outside stroke.soft_limit_m "
                    f"±{self.soft_m * 1e3:g} mm"
                )
        cond = self.kin.condition_number(pose)
        if not cond <= self.condition_max:
            return f"condition number {cond:.1f}, above motion.condition_max {self.condition_max:g}"
        if self._last_t is None:
            return None
        dt = t_s - self._last_t
        if not dt > 0.0:
            return "time does not advance"
        for n, p in enumerate(self.legs_m):
            speed = (p - self._last_m[n]) / dt
            limit = self.extend_m_s if speed > 0 else self.retract_m_s
            if abs(speed) > limit:
                return f"leg {n + 1} asks {abs(speed):.3f} m/s, above {limit:.3f}"
        self._pose = tuple(float(x) for x in pose)
        history = self._history
        if len(history) == 2 and t_s - history[-1][0] >= self.load_interval_s:
            times = np.array([history[0][0], history[1][0], t_s])
            poses = np.array([history[0][1], history[1][1], self._pose])
            breaches = check_load(self.kin, self.load_model, times, poses).breaches
            if breaches:
                return "load: " + breaches[-1].message()
        return None

    def accept(self, t_s: float) -> None:
        """The pose just checked went to the loop."""
        self._last_m[:] = self.legs_m
        self._last_t = t_s
        history = self._history
        if self._pose and (not history or t_s - history[-1][0] >= self.load_interval_s):
            history.append((t_s, self._pose))
            del history[:-2]

    def distance_m(self, legs_m: list[float] | tuple[float, ...]) -> float:
        """The largest leg difference between the pose just checked and ``legs_m``."""
        return max(abs(a - b) for a, b in zip(self.legs_m, legs_m, strict=True))
