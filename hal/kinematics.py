"""Stewart-platform kinematics (PAPER §2, eqs 1–4).

Pose q = (x, y, z, θx, θy, θz) in m and rad, R = Rz(θz)·Ry(θy)·Rx(θx). Leg n:
a_n = R·a'_n + r, l_n = a_n − b_n, leg output p_n = |l_n| − l_n0 (m, positive = extended).

The per-tick functions work on plain floats and write into caller-owned sequences: for six
legs that is about three times faster than numpy, whose per-call overhead outweighs the maths
(measured by ``stewartd bench kinematics``). :func:`leg_outputs_batch` is the numpy form for
whole sampled trajectories. :meth:`Kinematics.leg_outputs_into`, the loop's inverse
kinematics every tick, runs kinematics.c when gcc can build it (:mod:`hal.native`), the same
statements in C with bit-identical results (tests/unit/test_kinematics_kernel.py); the
Python form stays the reference and the fallback.

Here in ``hal``, below the controller, because the simulated rig moves its platform with the
same maths the controller's inverse kinematics uses (:mod:`hal.sim.platform`).

The Jacobian is ∂p/∂q with respect to the pose coordinates themselves (Euler-angle rates, not
angular velocity), so leg speeds are ṗ = J(q)·q̇. Row n is [u_n, (w_n × u_n)·ω_x,
(w_n × u_n)·ω_y, (w_n × u_n)·ω_z] with u_n = l_n/|l_n|, w_n = R·a'_n and ω_k the axis of the
k-th elementary rotation expressed in the base frame.
"""

from __future__ import annotations

import functools
import math
import struct
from collections.abc import MutableSequence, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Protocol

import numpy as np

from hal import native
from hal.schema import N_CHANNELS

SOURCE = Path(__file__).with_name("kinematics.c")


@functools.cache
def load_kernel(cc: str = "gcc") -> ModuleType | None:
    """kinematics.c built on first use (:func:`hal.native.build_module`); None without gcc."""
    return native.build_module(SOURCE, "kinematics_kernel", cc)


class HomePose(Protocol):
    """A pose that gives its six coordinates (x, y, z in m, θx, θy, θz in rad)."""

    def as_tuple(self) -> tuple[float, ...]: ...


class Geometry(Protocol):
    """What the kinematics needs of a rig's geometry: the config's ``Geometry`` record, or
    any object with these fields (b_n in the base frame, a'_n in the platform frame, m)."""

    @property
    def base_joints_m(self) -> Sequence[Sequence[float]]: ...
    @property
    def platform_joints_m(self) -> Sequence[Sequence[float]]: ...
    @property
    def mid_stroke_length_m(self) -> Sequence[float]: ...
    @property
    def home(self) -> HomePose: ...


def rotation(theta_x: float, theta_y: float, theta_z: float) -> tuple[float, ...]:
    """R = Rz·Ry·Rx as nine floats, row-major."""
    cx, sx = math.cos(theta_x), math.sin(theta_x)
    cy, sy = math.cos(theta_y), math.sin(theta_y)
    cz, sz = math.cos(theta_z), math.sin(theta_z)
    return (
        cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx,
        sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx,
        -sy, cy * sx, cy * cx,
    )  # fmt: skip


def rotation_matrix(theta_x: float, theta_y: float, theta_z: float) -> np.ndarray:
    """R = Rz·Ry·Rx as a 3×3 array."""
    return np.array(rotation(theta_x, theta_y, theta_z)).reshape(3, 3)


@dataclass(frozen=True)
class ForwardResult:
    """Outcome of one forward-kinematics solve."""

    converged: bool
    iterations: int
    residual_m: float


class Kinematics:
    """Inverse and forward kinematics of one rig geometry; all set-up done here, once."""

    def __init__(self, geometry: Geometry, *, compiled: bool = True) -> None:
        self.base = tuple(tuple(map(float, b)) for b in geometry.base_joints_m)
        self.platform = tuple(tuple(map(float, a)) for a in geometry.platform_joints_m)
        self.mid_length = tuple(map(float, geometry.mid_stroke_length_m))
        self.home = geometry.home.as_tuple()
        self.characteristic_length_m = sum(math.hypot(*a) for a in self.platform) / N_CHANNELS
        self._base_np = np.array(self.base)
        self._platform_np = np.array(self.platform)
        self._mid_np = np.array(self.mid_length)
        # Scratch for the Newton solver, so forward() allocates no lists per call.
        self._jac = [[0.0] * N_CHANNELS for _ in range(N_CHANNELS)]
        self._res = [0.0] * N_CHANNELS
        self._step = [0.0] * N_CHANNELS
        self._rot_np = np.empty((3, 3))
        self._legs_np = np.empty((N_CHANNELS, 3))
        self._len_np = np.empty(N_CHANNELS)
        kernel = load_kernel() if compiled else None
        self.compiled = kernel is not None
        """leg_outputs_into runs kinematics.c (False: the Python statements below)."""
        if kernel is not None:
            rows = (a + b + (m,) for a, b, m in zip(self.platform, self.base, self.mid_length,
                                                   strict=True))  # fmt: skip
            self._geometry = struct.pack("42d", *(v for row in rows for v in row))
            self._leg_outputs = kernel.leg_outputs
            self.leg_outputs_into = self._compiled_leg_outputs  # type: ignore[method-assign]

    # ---- inverse kinematics -------------------------------------------------------------

    def leg_outputs_into(self, pose: Sequence[float], out: MutableSequence[float]) -> None:
        """Write p_n(q) (m) into ``out``. Real-time safe (plain floats, no allocation)."""
        x, y, z, tx, ty, tz = pose
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotation(tx, ty, tz)
        base, mid = self.base, self.mid_length
        for n, (ax, ay, az) in enumerate(self.platform):
            bx, by, bz = base[n]
            lx = r00 * ax + r01 * ay + r02 * az + x - bx
            ly = r10 * ax + r11 * ay + r12 * az + y - by
            lz = r20 * ax + r21 * ay + r22 * az + z - bz
            out[n] = math.sqrt(lx * lx + ly * ly + lz * lz) - mid[n]

    def _compiled_leg_outputs(self, pose: Sequence[float], out: MutableSequence[float]) -> None:
        """:meth:`leg_outputs_into` by kinematics.c (bit-identical). Real-time safe."""
        self._leg_outputs(self._geometry, pose, out)

    def leg_outputs_np_into(self, pose: Sequence[float], out: np.ndarray) -> None:
        """The same as :meth:`leg_outputs_into`, vectorised over the legs with numpy.

        Allocation-free (every step writes into preallocated scratch), but each numpy call
        costs about a microsecond, so for six legs this is slower than the plain-float form;
        kept as the measured baseline of ``stewartd bench kinematics``.
        """
        self._rot_np.flat[:] = rotation(pose[3], pose[4], pose[5])
        legs = self._legs_np
        np.matmul(self._platform_np, self._rot_np.T, out=legs)
        legs += pose[:3]
        legs -= self._base_np
        np.square(legs, out=legs)
        np.sum(legs, axis=1, out=self._len_np)
        np.sqrt(self._len_np, out=self._len_np)
        np.subtract(self._len_np, self._mid_np, out=out)

    def leg_outputs(self, pose: Sequence[float]) -> list[float]:
        """p_n(q) (m) as a new list (convenience; not for the cyclic path)."""
        out = [0.0] * N_CHANNELS
        self.leg_outputs_into(pose, out)
        return out

    def leg_outputs_batch(self, poses: np.ndarray) -> np.ndarray:
        """p_n for many poses at once: ``poses`` (N, 6) → (N, 6) (m). Vectorised numpy."""
        poses = np.atleast_2d(np.asarray(poses, dtype=float))
        R = rotation_matrices(poses[:, 3], poses[:, 4], poses[:, 5])
        ax, ay, az = self._platform_np.T
        square = np.zeros((len(poses), N_CHANNELS))
        for i in range(3):  # x, y, z of every leg: (R·a_n)_i + q_i − b_n,i, as leg_outputs_into
            part = R[:, i, 0:1] * ax + R[:, i, 1:2] * ay + R[:, i, 2:3] * az
            part += poses[:, i : i + 1]
            part -= self._base_np[:, i]
            part *= part
            square += part
        np.sqrt(square, out=square)
        square -= self._mid_np
        return square

    # ---- Jacobian and leg speeds --------------------------------------------------------

    def jacobian_into(
        self,
        pose: Sequence[float],
        jac: Sequence[MutableSequence[float]],
        out_p: MutableSequence[float],
    ) -> None:
        """Write J = ∂p/∂q (6×6, rows = legs) into ``jac`` and p(q) into ``out_p``."""
        x, y, z, tx, ty, tz = pose
        cy, sy = math.cos(ty), math.sin(ty)
        cz, sz = math.cos(tz), math.sin(tz)
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = rotation(tx, ty, tz)
        oxx, oxy, oxz = cz * cy, sz * cy, -sy
        oyx, oyy = -sz, cz
        base, mid = self.base, self.mid_length
        for n, (ax, ay, az) in enumerate(self.platform):
            bx, by, bz = base[n]
            wx = r00 * ax + r01 * ay + r02 * az
            wy = r10 * ax + r11 * ay + r12 * az
            wz = r20 * ax + r21 * ay + r22 * az
            lx, ly, lz = wx + x - bx, wy + y - by, wz + z - bz
            length = math.sqrt(lx * lx + ly * ly + lz * lz)
            ux, uy, uz = lx / length, ly / length, lz / length
            mx, my, mz = wy * uz - wz * uy, wz * ux - wx * uz, wx * uy - wy * ux
            row = jac[n]
            row[0], row[1], row[2] = ux, uy, uz
            row[3] = mx * oxx + my * oxy + mz * oxz
            row[4] = mx * oyx + my * oyy
            row[5] = mz
            out_p[n] = length - mid[n]

    def jacobian(self, pose: Sequence[float]) -> np.ndarray:
        """J = ∂p/∂q at ``pose`` as a (6, 6) array (rows = legs; m/m and m/rad)."""
        jac = [[0.0] * N_CHANNELS for _ in range(N_CHANNELS)]
        self.jacobian_into(pose, jac, [0.0] * N_CHANNELS)
        return np.array(jac)

    def leg_velocities(self, pose: Sequence[float], pose_rate: Sequence[float]) -> np.ndarray:
        """ṗ = J(q)·q̇ (m/s) for pose rate q̇ = (ẋ, ẏ, ż, θ̇x, θ̇y, θ̇z) (m/s, rad/s)."""
        return self.jacobian(pose) @ np.asarray(pose_rate, dtype=float)

    def condition_number(self, pose: Sequence[float]) -> float:
        """cond(J) with rotation columns scaled by the platform's mean joint radius.

        Scaling makes the number unit-free (a rotation of 1 rad moves a joint about one
        characteristic length); large values mean the pose is near a singularity.
        """
        jac = self.jacobian(pose)
        jac[:, 3:] /= self.characteristic_length_m
        return float(np.linalg.cond(jac))

    # ---- forward kinematics -------------------------------------------------------------

    def forward(
        self,
        measured_p: Sequence[float],
        pose: MutableSequence[float],
        *,
        tolerance_m: float = 1e-7,
        max_iterations: int = 5,
    ) -> ForwardResult:
        """Solve p(q) = ``measured_p`` by Newton–Raphson, in place from the guess in ``pose``.

        Stops when every leg residual is below ``tolerance_m``. On failure (no convergence,
        singular Jacobian, non-finite input) ``pose`` is left at the guess and the result
        says so; nothing is raised, so this may sit in a cyclic path.
        """
        jac, res, step = self._jac, self._res, self._step
        guess = tuple(pose)
        for iteration in range(max_iterations + 1):
            self.jacobian_into(pose, jac, res)
            worst = 0.0
            for n in range(N_CHANNELS):
                res[n] -= measured_p[n]
                a = abs(res[n])
                if not a <= worst:  # also catches NaN, which max() would drop
                    worst = a
                    if a != a:
                        break
            if worst < tolerance_m:
                return ForwardResult(True, iteration, worst)
            if iteration == max_iterations or not math.isfinite(worst):
                break
            if not _solve_in_place(jac, res, step):
                break
            for k in range(N_CHANNELS):
                pose[k] -= step[k]
        pose[:] = guess
        return ForwardResult(False, max_iterations, worst)


def rotation_matrices(theta_x: np.ndarray, theta_y: np.ndarray, theta_z: np.ndarray) -> np.ndarray:
    """Rz·Ry·Rx for arrays of angles: shape (N, 3, 3)."""
    cx, sx = np.cos(theta_x), np.sin(theta_x)
    cy, sy = np.cos(theta_y), np.sin(theta_y)
    cz, sz = np.cos(theta_z), np.sin(theta_z)
    R = np.empty((np.size(theta_x), 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 0, 2] = cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx
    R[:, 1, 0], R[:, 1, 1], R[:, 1, 2] = sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx
    R[:, 2, 0], R[:, 2, 1], R[:, 2, 2] = -sy, cy * sx, cy * cx
    return R


def _solve_in_place(
    a: list[list[float]], b: MutableSequence[float], x: MutableSequence[float]
) -> bool:
    """Solve a·x = b (6×6) by Gaussian elimination with partial pivoting; a, b destroyed.

    Returns False for a (numerically) singular matrix.
    """
    n = N_CHANNELS
    for col in range(n):
        pivot = max(range(col, n), key=lambda r: abs(a[r][col]))
        if abs(a[pivot][col]) < 1e-12:
            return False
        if pivot != col:
            a[col], a[pivot] = a[pivot], a[col]
            b[col], b[pivot] = b[pivot], b[col]
        row_c = a[col]
        inv = 1.0 / row_c[col]
        for r in range(col + 1, n):
            row_r = a[r]
            f = row_r[col] * inv
            if f != 0.0:
                for k in range(col + 1, n):
                    row_r[k] -= f * row_c[k]
                b[r] -= f * b[col]
    for r in range(n - 1, -1, -1):
        row = a[r]
        acc = b[r]
        for k in range(r + 1, n):
            acc -= row[k] * x[k]
        x[r] = acc / row[r]
    return True
