"""The moving platform: one rigid body under gravity carried by the six legs.

What F_l is (PAPER §3 "Decision"): the cylinder model is linear about the static load at
home, and its Mt = 200 kg is the leg's equivalent moving mass *including* its share of the
payload (6 × 200 kg = the default 1200 kg: 1000 kg payload + 200 kg moving platform). So the
load force a leg sees is the force it exerts on the platform minus what the linear model
already contains::

    F_l,n = f_n − f0_n − (Mt − m_leg)·p̈_n

with f_n the leg force pushing on the platform along the leg (N), f0_n its static part and
m_leg the cylinder's own moving mass (``leg_mass_kg``; default 0: all of Mt is payload share).
External disturbances on a leg (:mod:`hal.sim.faults`) are added on top.

``static_load`` says what f0_n is (the linear model's; the nonlinear legs of
:mod:`hal.sim.hydraulics` carry the whole weight in their chamber pressures, so with them,
``carries_weight``, f0_n = 0 and F_l is the whole leg force f_n − (Mt − m_leg)·p̈_n):

- ``home`` (PAPER §3 "Decision" read literally): the static leg force at the home pose, so
  F_l also carries the change of weight distribution with pose. Measured consequence on the
  default geometry (long, nearly upright legs: ∂p/∂θz = ±0.046 m/rad): gravity's geometric
  stiffness (+3.1 kN·m/rad in yaw, destabilising) acts through the linear model's leak
  Kc/Ap², so at null the platform twists and sways away from home (linearised growth
  +2.4 rad/s in yaw, +2.2 rad/s in sway; same at 1 ms and 0.2 ms steps, so physical, not
  numerical), and leg P gains of a few hundred V/m do not hold the paper's yaw motion.
- ``pose`` (the default): the static leg force at the *current* pose, so F_l carries the
  inertial, centripetal and gyroscopic forces and the disturbances, and the weight is held
  at every pose. This is the same argument as the paper's Decision ("at null the chambers
  are closed and hold the load") applied to every slowly changing load: a real leg's oil
  column holds a static load with a stiffness (4βAp²/Vt ≈ 66 MN/m) that makes the
  geometric effect negligible, while the linear model would leak it away.

Why implicit: the platform's inertia seen from one leg is up to ten times Mt (the legs stand
nearly upright, so sway and yaw need large leg forces for small strokes), so feeding back
forces computed from the previous tick's accelerations is an unstable delayed algebraic
loop. Instead each tick solves for the end-of-tick twist ν⁺ = (v_o, ω) of the platform and
the six held load forces together: each leg's exact-ZOH step is affine in its held F_l
(v⁺_n = v_free,n + b_n·F_l,n, :class:`hal.sim.cylinder.Cylinders`), the platform obeys
Newton–Euler with a backward difference, M·(ν⁺ − ν)/h + bias = Jᵀ·f + w_g, and the legs
follow the platform, v⁺_n = J_n·ν⁺ + h·κ_n (κ_n the velocity-product part of p̈_n). That
gives one 6×6 symmetric positive definite system (M/h − Jᵀ·D·J)·ν⁺ = rhs, with
D_n = 1/b_n + (Mt − m_leg)/h ≤ 0, solved by Cholesky. A leg held at an end stop or jammed is
a stiff constraint (b_n → −h/(10⁴·Mt)). The pose is advanced with the trapezoidal twist and
pulled back onto the legs' strokes (Baumgarte, a fraction of the drift per tick) so the
platform pose and the sensors never disagree by more than micrometres.

Everything per tick is plain floats in preallocated lists (for 6×6 work numpy's per-call
overhead costs more than the maths, see ``stewartd bench plant``): real-time safe. The step
after ``legs.prepare`` (geometry, assembly, solve, leg loads, pose) runs platform.c when gcc
can build it (:mod:`hal.native`), the same statements in C with bit-identical results
(tests/unit/test_sim_platform_kernel.py); the Python form stays the reference and the
fallback. It was ~35 % of a lockstep tick on config/sim.yaml.
"""

from __future__ import annotations

import functools
import math
import struct
from collections.abc import MutableSequence, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from hal import native
from hal.kinematics import Kinematics, rotation
from hal.schema import N_CHANNELS, Vec3, num
from hal.sim.linalg import spd_solve, sub_jtdj, symv

if TYPE_CHECKING:
    from hal.kinematics import Geometry
    from hal.sim.cylinder import Cylinders

SOURCE = Path(__file__).with_name("platform.c")
_DRIFT_GAIN = 0.2
_RIGID = 1e4
_ZERO = (0.0, 0.0, 0.0)
_ZEROS = (0.0,) * N_CHANNELS


@functools.cache
def load_kernel(cc: str = "gcc") -> ModuleType | None:
    """platform.c built on first use (:func:`hal.native.build_module`); None without gcc."""
    return native.build_module(SOURCE, "platform_kernel", cc)


@dataclass(frozen=True)
class PlatformParams:
    """Moving platform plus payload as one rigid body (platform frame, SI units)."""

    mass_kg: float = num(1200.0, gt=0.0, unit="kg", doc="1000 kg payload + 200 kg platform")
    com_m: Vec3 = (0.0, 0.0, 0.25)
    inertia_kg_m2: Vec3 = (100.0, 100.0, 110.0)
    leg_mass_kg: float = num(0.0, ge=0.0, unit="kg", doc="cylinder's own moving mass")
    gravity_m_s2: float = num(9.80665, ge=0.0, unit="m/s²")
    static_load: Literal["home", "pose"] = "pose"


def _cross(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float]:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


class Platform:
    """Pose, twist and leg forces of the platform; steps the cylinders with it coupled.

    Public state: ``position_m`` (3), ``rotation`` (9, row-major R), ``twist`` (6: v_o in
    m/s, ω in rad/s, base frame), ``leg_force_n`` (f_n, N, > 0 pushes the platform),
    ``load_force_n`` (F_l,n from the platform, N), ``static_force_n`` (f0_n at home, N),
    ``dynamic_force_n`` (f_n minus its static part, N), ``drift_m`` (legs' y minus the
    platform pose's leg outputs, m).
    """

    def __init__(
        self,
        geometry: Geometry,
        period_s: float,
        params: Any,
        carries_weight: bool = False,
        *,
        compiled: bool = True,
    ) -> None:
        plat: PlatformParams = params.platform
        cyl = params.cylinder
        self.kin = Kinematics(geometry)
        self.h = period_s
        self.mass = plat.mass_kg
        self.com_local = tuple(float(x) for x in plat.com_m)
        self.inertia_local = tuple(float(x) for x in plat.inertia_kg_m2)
        self.gravity = (0.0, 0.0, -plat.gravity_m_s2)
        self.carries_weight = carries_weight
        self.static_at_pose = plat.static_load == "pose" and not carries_weight
        self.share_kg = cyl.mt_kg - plat.leg_mass_kg
        self.rigid_b = -self.h / (_RIGID * cyl.mt_kg)
        self.position_m = [0.0, 0.0, 0.0]
        self.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        self.twist = [0.0] * 6
        self.dynamic_force_n = [0.0] * N_CHANNELS
        self.load_force_n = [0.0] * N_CHANNELS
        self.drift_m = [0.0] * N_CHANNELS
        self._jac = [[0.0] * 6 for _ in range(N_CHANNELS)]
        self._a = [0.0] * 36
        self._rhs = [0.0] * 6
        self._g = [0.0] * N_CHANNELS
        self._d = [0.0] * N_CHANNELS
        self._total = [0.0] * N_CHANNELS
        mid_stroke = list(self.kin.home)
        self.kin.forward([0.0] * N_CHANNELS, mid_stroke, tolerance_m=1e-13, max_iterations=30)
        self.static_force_n = tuple(self._static_forces(mid_stroke))
        self.home_force_n = self.static_force_n
        if carries_weight:
            self.static_force_n = _ZEROS
        kernel = load_kernel() if compiled else None
        self.compiled = kernel is not None
        """step runs platform.c after ``legs.prepare`` (False: the Python statements below)."""
        if kernel is not None:
            at_pose = self.static_at_pose
            values = (
                self.h, _DRIFT_GAIN / self.h, self.mass, *self.com_local, *self.inertia_local,
                *(_ZERO if at_pose else self.gravity), self.share_kg, self.rigid_b,
                *(_ZEROS if at_pose else self.static_force_n),
                *(v for a in self.kin.platform for v in a), *(v for b in self.kin.base for v in b),
                *self.kin.mid_length,
            )  # fmt: skip
            self._constants = struct.pack(f"{len(values)}d", *values)
            self._kernel_step = kernel.step
            self.step = self._compiled_step  # type: ignore[method-assign]

    # ---- set-up (not real-time) ----------------------------------------------------------

    def _static_forces(self, pose: Sequence[float]) -> list[float]:
        """Leg forces f (N) holding the platform still at ``pose``: Jᵀ·f = −w_g."""
        r = np.array(self._rot_of(pose)).reshape(3, 3)
        c = r @ np.array(self.com_local)
        weight = self.mass * np.array(self.gravity)
        wrench = np.concatenate([weight, np.cross(c, weight)])
        jac = np.array(self._twist_jacobian(pose))
        return [float(f) for f in np.linalg.solve(jac.T, -wrench)]

    @staticmethod
    def _rot_of(pose: Sequence[float]) -> tuple[float, ...]:

        return rotation(pose[3], pose[4], pose[5])

    def _twist_jacobian(self, pose: Sequence[float]) -> list[list[float]]:
        rot = self._rot_of(pose)
        rows = []
        for n, a in enumerate(self.kin.platform):
            w = [sum(rot[3 * i + j] * a[j] for j in range(3)) for i in range(3)]
            leg = [pose[i] + w[i] - self.kin.base[n][i] for i in range(3)]
            length = math.sqrt(sum(x * x for x in leg))
            u = [x / length for x in leg]
            rows.append(u + list(_cross(w, u)))
        return rows

    def reset(self, stroke_m: Sequence[float]) -> None:
        """Platform at rest at the pose whose leg outputs are ``stroke_m``."""
        pose = list(self.kin.home)
        self.kin.forward(stroke_m, pose, tolerance_m=1e-13, max_iterations=30)
        self.position_m[:] = [float(x) for x in pose[:3]]
        self.rotation[:] = self._rot_of(pose)
        self.twist[:] = [0.0] * 6
        held = self.holding_force_n if self.carries_weight else _ZEROS
        for n in range(N_CHANNELS):
            self.dynamic_force_n[n] = self.load_force_n[n] = held[n]
            self.drift_m[n] = 0.0

    @property
    def holding_force_n(self) -> tuple[float, ...]:
        """Leg forces f (N) that hold the platform still at its current pose. Not RT."""
        return tuple(self._static_forces(self.pose))

    # ---- per tick (real-time safe) -------------------------------------------------------

    def pose_into(self, out: MutableSequence[float]) -> None:
        """(x, y, z, θx, θy, θz) of the platform (m, rad; R = Rz·Ry·Rx)."""
        r = self.rotation
        out[0], out[1], out[2] = self.position_m
        out[3] = math.atan2(r[7], r[8])
        out[4] = -math.asin(max(-1.0, min(1.0, r[6])))
        out[5] = math.atan2(r[3], r[0])

    @property
    def leg_force_n(self) -> tuple[float, ...]:
        """f_n (N, > 0 pushes the platform): static part at home (or at the current pose with
        ``static_load: pose``) plus ``dynamic_force_n``. Not real-time."""
        static = self._static_forces(self.pose) if self.static_at_pose else self.static_force_n
        return tuple(float(s + d) for s, d in zip(static, self.dynamic_force_n, strict=True))

    @property
    def pose(self) -> tuple[float, ...]:
        out = [0.0] * 6
        self.pose_into(out)
        return tuple(out)

    def step(self, legs: Cylinders, u_v: Sequence[float], external_n: Sequence[float]) -> None:
        """Advance platform and legs one period, coupled; ``external_n`` adds to F_l."""
        h = self.h
        legs.prepare(u_v)
        self._geometry(legs)
        self._assemble(legs, external_n)
        self._solve()
        nu = self._rhs
        n0, n1, n2, n3, n4, n5 = nu
        jac, g, total, share_h = self._jac, self._g, self._total, self.share_kg / h
        v_old, v_free, dv_df = legs.v_m_s, legs.v_free_m_s, legs.dv_dF
        loads, dynamic = self.load_force_n, self.dynamic_force_n
        for n in range(N_CHANNELS):
            r0, r1, r2, r3, r4, r5 = jac[n]
            v_new = r0 * n0 + r1 * n1 + r2 * n2 + r3 * n3 + r4 * n4 + r5 * n5 + g[n]
            b = dv_df[n]
            if b != 0.0:
                load = (v_new - v_free[n]) / b - external_n[n]
            else:
                load = (v_new - v_free[n]) / self.rigid_b
            loads[n] = load
            dynamic[n] = load + share_h * (v_new - v_old[n])
            total[n] = load + external_n[n]
        legs.finish(total)
        self._advance_pose(nu)

    def _compiled_step(
        self, legs: Cylinders, u_v: Sequence[float], external_n: Sequence[float]
    ) -> None:
        """:meth:`step` by platform.c (bit-identical). Real-time safe."""
        legs.prepare(u_v)
        total = self._total
        self._kernel_step(
            self._constants, self.position_m, self.rotation, self.twist, legs.y_m, legs.v_m_s,
            legs.v_free_m_s, legs.dv_dF, external_n, self.load_force_n, self.dynamic_force_n,
            total, self.drift_m,
        )  # fmt: skip
        legs.finish(total)

    def _geometry(self, legs: Cylinders) -> None:
        """Jacobian rows, velocity-product terms κ and drift, at the start of the tick."""
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = self.rotation
        x, y, z = self.position_m
        vx, vy, vz, wx, wy, wz = self.twist
        h, gain = self.h, _DRIFT_GAIN / self.h
        base, mid, strokes, jac, g, drifts = (
            self.kin.base, self.kin.mid_length, legs.y_m, self._jac, self._g, self.drift_m
        )  # fmt: skip
        for n, (ax, ay, az) in enumerate(self.kin.platform):
            px = r00 * ax + r01 * ay + r02 * az
            py = r10 * ax + r11 * ay + r12 * az
            pz = r20 * ax + r21 * ay + r22 * az
            bx, by, bz = base[n]
            lx, ly, lz = x + px - bx, y + py - by, z + pz - bz
            length = math.sqrt(lx * lx + ly * ly + lz * lz)
            ux, uy, uz = lx / length, ly / length, lz / length
            row = jac[n]
            row[0], row[1], row[2] = ux, uy, uz
            row[3], row[4], row[5] = py * uz - pz * uy, pz * ux - px * uz, px * uy - py * ux
            # joint velocity va = v_o + ω × w and centripetal ω × (ω × w)
            cx, cy, cz = wy * pz - wz * py, wz * px - wx * pz, wx * py - wy * px
            ax_, ay_, az_ = vx + cx, vy + cy, vz + cz
            along = ux * ax_ + uy * ay_ + uz * az_
            across = (ax_ * ax_ + ay_ * ay_ + az_ * az_ - along * along) / length
            cen = ux * (wy * cz - wz * cy) + uy * (wz * cx - wx * cz) + uz * (wx * cy - wy * cx)
            drift = strokes[n] - (length - mid[n])
            drifts[n] = drift
            g[n] = h * (across + cen) - gain * drift

    def _assemble(self, legs: Cylinders, external_n: Sequence[float]) -> None:
        """A = M/h − Jᵀ·D·J (flat, lower triangle) and rhs = M·ν/h − bias + Jᵀ·(f0 + e) + w_g."""
        inv_h, m = 1.0 / self.h, self.mass
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = self.rotation
        lx, ly, lz = self.com_local
        ia, ib, ic = self.inertia_local
        cx = r00 * lx + r01 * ly + r02 * lz
        cy = r10 * lx + r11 * ly + r12 * lz
        cz = r20 * lx + r21 * ly + r22 * lz
        # I_c = R·diag(ia, ib, ic)·Rᵀ about the centre of mass, base frame
        i00 = ia * r00 * r00 + ib * r01 * r01 + ic * r02 * r02
        i11 = ia * r10 * r10 + ib * r11 * r11 + ic * r12 * r12
        i22 = ia * r20 * r20 + ib * r21 * r21 + ic * r22 * r22
        i10 = ia * r10 * r00 + ib * r11 * r01 + ic * r12 * r02
        i20 = ia * r20 * r00 + ib * r21 * r01 + ic * r22 * r02
        i21 = ia * r20 * r10 + ib * r21 * r11 + ic * r22 * r12
        # M/h: [[m·1, −m[c]×], [m[c]×, I_c + m(|c|²·1 − c·cᵀ)]] / h, lower triangle
        a, mh = self._a, m * inv_h
        cc = cx * cx + cy * cy + cz * cz
        a[0] = a[7] = a[14] = mh
        a[6] = a[12] = a[13] = 0.0
        a[18], a[19], a[20] = 0.0, -mh * cz, mh * cy
        a[24], a[25], a[26] = mh * cz, 0.0, -mh * cx
        a[30], a[31], a[32] = -mh * cy, mh * cx, 0.0
        a[21] = (i00 + m * (cc - cx * cx)) * inv_h
        a[27] = (i10 - m * cy * cx) * inv_h
        a[28] = (i11 + m * (cc - cy * cy)) * inv_h
        a[33] = (i20 - m * cz * cx) * inv_h
        a[34] = (i21 - m * cz * cy) * inv_h
        a[35] = (i22 + m * (cc - cz * cz)) * inv_h
        nu, rhs = self.twist, self._rhs
        symv(a, nu, rhs)
        wx, wy, wz = nu[3], nu[4], nu[5]
        # bias: centripetal m·ω×(ω×c) and gyroscopic ω×(I_c·ω)
        ux, uy, uz = wy * cz - wz * cy, wz * cx - wx * cz, wx * cy - wy * cx
        px, py, pz = wy * uz - wz * uy, wz * ux - wx * uz, wx * uy - wy * ux
        jx = i00 * wx + i10 * wy + i20 * wz
        jy = i10 * wx + i11 * wy + i21 * wz
        jz = i20 * wx + i21 * wy + i22 * wz
        gx, gy, gz = _ZERO if self.static_at_pose else self.gravity
        fx, fy, fz = m * (gx - px), m * (gy - py), m * (gz - pz)
        rhs[0] += fx
        rhs[1] += fy
        rhs[2] += fz
        rhs[3] += cy * fz - cz * fy - (wy * jz - wz * jy)
        rhs[4] += cz * fx - cx * fz - (wz * jx - wx * jz)
        rhs[5] += cx * fy - cy * fx - (wx * jy - wy * jx)
        share_h, rigid_b = self.share_kg * inv_h, self.rigid_b
        d, jac, g = self._d, self._jac, self._g
        f0 = _ZEROS if self.static_at_pose else self.static_force_n
        for n in range(N_CHANNELS):
            b = legs.dv_dF[n]
            v_free = legs.v_free_m_s[n] + b * external_n[n]
            if b == 0.0:
                b = rigid_b
            d[n] = 1.0 / b + share_h
            e = (g[n] - v_free) / b + share_h * (g[n] - legs.v_m_s[n]) + f0[n]
            row = jac[n]
            rhs[0] += row[0] * e
            rhs[1] += row[1] * e
            rhs[2] += row[2] * e
            rhs[3] += row[3] * e
            rhs[4] += row[4] * e
            rhs[5] += row[5] * e
        sub_jtdj(a, jac, d)

    def _solve(self) -> None:
        """Cholesky solve of the SPD system in place: ``_rhs`` becomes ν⁺."""
        spd_solve(self._a, self._rhs)

    def _advance_pose(self, nu: Sequence[float]) -> None:
        """Trapezoidal twist: r += h·(v + v⁺)/2, R ← exp(h·(ω + ω⁺)/2 ×)·R; ν ← ν⁺."""
        h2 = 0.5 * self.h
        tw, pos, r = self.twist, self.position_m, self.rotation
        for i in range(3):
            pos[i] += h2 * (tw[i] + nu[i])
        kx, ky, kz = h2 * (tw[3] + nu[3]), h2 * (tw[4] + nu[4]), h2 * (tw[5] + nu[5])
        for i in range(6):
            tw[i] = nu[i]
        theta2 = kx * kx + ky * ky + kz * kz
        if theta2 == 0.0:
            return
        theta = math.sqrt(theta2)
        if theta < 1e-4:
            s, c1 = 1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0
        else:
            s, c1 = math.sin(theta) / theta, (1.0 - math.cos(theta)) / theta2
        # Rodrigues: E = 1 + s·K + c1·K², K = [k]×
        e00, e11, e22 = (
            1.0 - c1 * (ky * ky + kz * kz),
            1.0 - c1 * (kx * kx + kz * kz),
            1.0 - c1 * (kx * kx + ky * ky),
        )
        e01, e10 = c1 * kx * ky - s * kz, c1 * kx * ky + s * kz
        e02, e20 = c1 * kx * kz + s * ky, c1 * kx * kz - s * ky
        e12, e21 = c1 * ky * kz - s * kx, c1 * ky * kz + s * kx
        for j in range(3):
            r0, r1, r2 = r[j], r[3 + j], r[6 + j]
            r[j] = e00 * r0 + e01 * r1 + e02 * r2
            r[3 + j] = e10 * r0 + e11 * r1 + e12 * r2
            r[6 + j] = e20 * r0 + e21 * r1 + e22 * r2
