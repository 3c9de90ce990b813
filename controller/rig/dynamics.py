"""Does the rig have the force and the flow? Inverse dynamics of a trajectory, per leg.

For each sample of a pose trajectory (platform + payload as one rigid body, the numbers of
``hal.sim.platform`` and ``hal.sim.cylinder`` / ``hal.sim.hydraulics`` when the rig file
has them, else the paper's: 1200 kg, Table 1, 7 MPa):

1. **Leg forces.** Newton–Euler from the pose's finite-difference twist and acceleration:
   the wrench the legs must apply, m·(a_c − g) and I_c·α + ω × I_c·ω about the centre of
   mass, moved to the platform origin, solved through Jᵀ·f = w; plus each leg's friction
   B·v + Fc·tanh(v/v_c): the cylinder force F = A1·P1 − A2·P2 it takes.
2. **Chamber pressures.** Moving at v, the two metering edges of the valve (the square-root
   law, calibrated as the nonlinear model is: :func:`hal.metering.metering_gains`) pass A1·|v| and
   A2·|v|, which with F fixes P1, P2 and the spool opening s. Extending, with
   X = A1³/K_PA² + A2³/K_BT²: (v/s)²·X = A1·Ps − F, P1 = Ps − (A1·v/(K_PA·s))²,
   P2 = (A2·v/(K_BT·s))²; retracting, mirrored (X = A1³/K_AT² + A2³/K_PB², F + A2·Ps). The
   opening judged against the valve's limit is that closed form refined to the simulated
   valve's own flow law and leakages (:func:`valve_opening_v`: within 0.5 % of the opening the
   simulated leg takes, where the pure square root was 2–7 % short under load).
3. **Limits.** The valve opening within ``valves.limit_v``; the force within what supply
   pressure gives (F < Ps·A1 extending, F > −Ps·A2 retracting: beyond, no opening moves the
   leg that way); every chamber pressure within [0, relief] (above: the relief opens and the
   leg gives way; below: it cavitates). At rest (|v| < 1 mm/s) the closed chambers hold any
   F within [−A2, A1]·P_relief.

Pump flow is reported, not refused: a rig of this kind rides its peaks on accumulators.
Not real-time (numpy, vectorised over the samples).
"""

from __future__ import annotations

import contextlib
import math
import warnings
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np

from hal.kinematics import Kinematics
from hal.metering import metering_gains, null_leak_coefficients

LoadKind = Literal["valve", "supply", "relief", "cavitation"]
_REST_M_S = 1e-3


@dataclass(frozen=True)
class LoadModel:
    """What the load check needs of the rig (SI). Defaults: the paper's rig and payload."""

    mass_kg: float = 1200.0
    com_m: tuple[float, float, float] = (0.0, 0.0, 0.25)
    inertia_kg_m2: tuple[float, float, float] = (100.0, 100.0, 110.0)
    gravity_m_s2: float = 9.80665
    a1_m2: float = 1.96e-3
    a2_m2: float = 1.00e-3
    ku_m3_per_v_s: float = 2.10e-5
    supply_pa: float = 7.0e6
    tank_pa: float = 0.0
    relief_pa: float = 10.5e6
    laminar_pa: float = 2.0e5
    damping_n_s_per_m: float = 0.0
    coulomb_friction_n: float = 0.0
    coulomb_velocity_m_s: float = 1e-3
    valve_limit_v: float = 10.0
    internal_leakage_m3_per_pa_s: float = 0.0
    external_leakage_m3_per_pa_s: float = 0.0
    valve_null_leakage_m3_s: float = 0.0

    @classmethod
    def of(cls, config: Any) -> LoadModel:
        """From the rig file: ``hal.sim``'s platform, cylinder and hydraulics if it has them
        (read by name: this layer does not import the HAL), the valve limit from ``valves``."""
        sim = config.hal.params
        limit = float(min(config.valves.limit_v))
        cyl, plat, hyd = (getattr(sim, k, None) for k in ("cylinder", "platform", "hydraulics"))
        if cyl is None or plat is None or hyd is None:
            return cls(valve_limit_v=limit)
        friction = getattr(sim, "friction_n", None)
        fc = max(friction) if friction is not None else cyl.coulomb_friction_n
        weakest = min(getattr(sim, "valve_gain", None) or (1.0,))  # the slowest leg's valve
        return cls(
            mass_kg=plat.mass_kg, com_m=tuple(plat.com_m), inertia_kg_m2=tuple(plat.inertia_kg_m2),
            gravity_m_s2=plat.gravity_m_s2, a1_m2=cyl.ap_extend_m2, a2_m2=cyl.ap_retract_m2,
            ku_m3_per_v_s=cyl.ku_m3_per_v_s * weakest, supply_pa=hyd.supply_pa,
            tank_pa=hyd.tank_pa, relief_pa=hyd.relief_pa, laminar_pa=hyd.laminar_pa,
            damping_n_s_per_m=cyl.damping_n_s_per_m, coulomb_friction_n=float(fc),
            coulomb_velocity_m_s=cyl.coulomb_velocity_m_s,
            valve_limit_v=min(limit, cyl.input_limit_v),
            internal_leakage_m3_per_pa_s=hyd.internal_leakage_m3_per_pa_s,
            external_leakage_m3_per_pa_s=hyd.external_leakage_m3_per_pa_s,
            valve_null_leakage_m3_s=hyd.valve_null_leakage_m3_s,
        )  # fmt: skip


@dataclass(frozen=True)
class LoadBreach:
    """The worst breach of one load limit on one leg (1–6)."""

    kind: LoadKind
    leg: int
    time_s: float
    value: float  # V of opening, N of force, Pa of pressure
    limit: float
    speed_m_s: float
    force_n: float
    fits_ratio: float  # the share of speed (valve) or of inertial force that would fit

    def message(self) -> str:
        when = f"leg {self.leg} at t = {self.time_s:.3f} s"
        moving = (
            f"{'extending' if self.speed_m_s > 0 else 'retracting'} at {abs(self.speed_m_s):.3f}"
            f" m/s against {self.force_n / 1e3:+.2f} kN"
        )
        if self.kind == "valve":
            return (
                f"{when}: {moving} needs {self.value:.1f} V of valve opening, over the "
                f"{self.limit:g} V limit by {self.value - self.limit:.1f} V; it would fit at "
                f"≤ {self.fits_ratio * 100:.0f} % of the speed"
            )
        fits = (
            f"; it would fit with ≤ {self.fits_ratio * 100:.0f} % of the inertial force "
            f"(≤ {math.sqrt(max(self.fits_ratio, 0.0)) * 100:.0f} % of the speed, or "
            f"{self.fits_ratio * 100:.0f} % of the size)"
            if self.fits_ratio > 0.0
            else "; the static load alone is beyond it"
        )
        if self.kind == "supply":
            return (
                f"{when}: {moving} needs {abs(self.value) / 1e3:.2f} kN, more than supply "
                f"pressure gives ({abs(self.limit) / 1e3:.2f} kN){fits}"
            )
        chamber = "a chamber"
        if self.kind == "relief":
            return (
                f"{when}: {moving} needs {self.value / 1e6:.2f} MPa in {chamber}, over the "
                f"relief {self.limit / 1e6:.2f} MPa{fits}"
            )
        return (
            f"{when}: {moving} would pull {chamber} to {self.value / 1e6:.2f} MPa "
            f"(cavitation){fits}"
        )


@dataclass(frozen=True)
class LoadResult:
    """Per leg peaks along the trajectory, and the breaches (worst per leg and kind)."""

    breaches: tuple[LoadBreach, ...]
    peak_force_n: tuple[float, ...]
    peak_opening_v: tuple[float, ...]
    peak_pressure_pa: float
    peak_supply_flow_m3_s: float
    valve_share: float  # peak opening / limit, worst leg
    force_share: float  # peak |F| / the supply's force that way, worst leg

    def summary(self) -> str:
        return (
            f"load: valve ≤ {self.valve_share * 100:.0f} % open, force ≤ "
            f"{self.force_share * 100:.0f} % of supply's, chambers ≤ "
            f"{self.peak_pressure_pa / 1e6:.1f} MPa, pump ≤ "
            f"{self.peak_supply_flow_m3_s * 6e4:.0f} L/min"
        )


def _euler_rates_to_omega(theta: np.ndarray, rates: np.ndarray) -> np.ndarray:
    """ω (base frame) of R = Rz·Ry·Rx from the angles' rates (rows of 3)."""
    sy, cy = np.sin(theta[:, 1]), np.cos(theta[:, 1])
    sz, cz = np.sin(theta[:, 2]), np.cos(theta[:, 2])
    dx, dy, dz = rates[:, 0], rates[:, 1], rates[:, 2]
    return np.stack([cz * cy * dx - sz * dy, sz * cy * dx + cz * dy, -sy * dx + dz], axis=1)


def _rotations(theta: np.ndarray) -> np.ndarray:
    cx, sx = np.cos(theta[:, 0]), np.sin(theta[:, 0])
    cy, sy = np.cos(theta[:, 1]), np.sin(theta[:, 1])
    cz, sz = np.cos(theta[:, 2]), np.sin(theta[:, 2])
    r = np.empty((len(theta), 3, 3))
    r[:, 0] = np.stack([cz * cy, cz * sy * sx - sz * cx, cz * sy * cx + sz * sx], axis=1)
    r[:, 1] = np.stack([sz * cy, sz * sy * sx + cz * cx, sz * sy * cx - cz * sx], axis=1)
    r[:, 2] = np.stack([-sy, cy * sx, cy * cx], axis=1)
    return r


def _jacobians(kin: Kinematics, q: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(J, joints): J rows [u_n, w_n × u_n] per sample (N, 6, 6), w_n = R·a'_n (N, 6, 3).
    Written out per component (N, 6) rather than einsum and cross: several times faster."""
    px, py, pz = np.array(kin.platform).T
    base = np.array(kin.base)
    w = [rot[:, i, 0:1] * px + rot[:, i, 1:2] * py + rot[:, i, 2:3] * pz for i in range(3)]
    legs = [q[:, i : i + 1] + w[i] - base[:, i] for i in range(3)]
    length = np.sqrt(legs[0] * legs[0] + legs[1] * legs[1] + legs[2] * legs[2])
    u = [leg / length for leg in legs]
    moment = [w[1] * u[2] - w[2] * u[1], w[2] * u[0] - w[0] * u[2], w[0] * u[1] - w[1] * u[0]]
    return np.stack(u + moment, axis=2), np.stack(w, axis=2)


def gradient(f: np.ndarray, t: np.ndarray) -> np.ndarray:
    """df/dt along axis 0: second order inside, first order at both ends (np.gradient's
    uneven-spacing formula, used whatever the spacing, so a window of samples gets the values
    of the whole array bit for bit: np.gradient switches formula when the spacing is even)."""
    f = np.asarray(f, dtype=float)
    t = np.asarray(t, dtype=float)
    out = np.zeros_like(f)
    if len(t) < 2:
        return out
    dt = np.diff(t).reshape((-1,) + (1,) * (f.ndim - 1))
    d1, d2 = dt[:-1], dt[1:]
    out[1:-1] = (
        -d2 / (d1 * (d1 + d2)) * f[:-2] + (d2 - d1) / (d1 * d2) * f[1:-1]
        + d1 / (d2 * (d1 + d2)) * f[2:]
    )  # fmt: skip
    out[0] = (f[1] - f[0]) / dt[0]
    out[-1] = (f[-1] - f[-2]) / dt[-1]
    return out


def forward_batch(
    kin: Kinematics, legs_m: np.ndarray, start: np.ndarray, iterations: int = 12,
    tolerance_m: float = 1e-9,
) -> np.ndarray | None:  # fmt: skip
    """Poses (N, 6) whose leg outputs are ``legs_m`` (N, 6) (:func:`forward_each`); None if
    a sample does not converge (the condition check reports where)."""
    q, converged = forward_each(kin, legs_m, start, iterations, tolerance_m)
    return q if converged.all() else None


def forward_each(
    kin: Kinematics, legs_m: np.ndarray, start: np.ndarray, iterations: int = 12,
    tolerance_m: float = 1e-9,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """(poses (N, 6), converged (N,)): Newton on every sample at once from ``start`` (a
    pose), the twist Jacobian's step mapped to Euler-angle rates; a sample stops once every
    leg is within ``tolerance_m``, so its pose does not depend on the others in the batch."""
    legs_m = np.asarray(legs_m, dtype=float)
    start = np.asarray(start, dtype=float)
    q = np.tile(start, (len(legs_m), 1))
    if len(legs_m):  # the first step from ``start`` for all at once: one Jacobian
        jac0 = pose_jacobians(kin, start[None, :])[0]
        with contextlib.suppress(np.linalg.LinAlgError):
            q += np.linalg.solve(jac0, (legs_m - kin.leg_outputs_batch(start[None, :])).T).T
    converged = np.zeros(len(legs_m), dtype=bool)
    active = np.arange(len(legs_m))
    for step in range(iterations + 1):
        qa = q[active]
        residual = kin.leg_outputs_batch(qa) - legs_m[active]
        going = ~(np.max(np.abs(residual), axis=1) < tolerance_m)
        converged[active[~going]] = True
        if not going.any() or step == iterations:
            break
        active, qa, residual = active[going], qa[going], residual[going]
        rot = _rotations(qa[:, 3:])
        jac, _ = _jacobians(kin, qa, rot)
        with np.errstate(invalid="ignore", over="ignore"):
            try:
                twist = np.linalg.solve(jac, -residual[..., None])[..., 0]
            except np.linalg.LinAlgError:  # a singular sample: solve one at a time
                twist = _solve_each(jac, -residual)
        qa[:, :3] += twist[:, :3]
        qa[:, 3:] += _omega_to_euler_rates(qa[:, 3:], twist[:, 3:])
        q[active] = qa
    return q, converged


def _solve_each(jac: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    out = np.full(rhs.shape, np.nan)
    for k in range(len(jac)):
        with contextlib.suppress(np.linalg.LinAlgError):
            out[k] = np.linalg.solve(jac[k], rhs[k])
    return out


def pose_jacobians(kin: Kinematics, q: np.ndarray) -> np.ndarray:
    """∂p/∂q (N, 6, 6) at poses ``q`` (Euler-angle rates, as :meth:`Kinematics.jacobian`)."""
    rot = _rotations(q[:, 3:])
    twist, _ = _jacobians(kin, q, rot)
    m = twist[:, :, 3:]  # w_n × u_n
    sy, cy = np.sin(q[:, 4])[:, None], np.cos(q[:, 4])[:, None]
    sz, cz = np.sin(q[:, 5])[:, None], np.cos(q[:, 5])[:, None]
    jac = twist.copy()
    jac[:, :, 3] = m[..., 0] * (cz * cy) + m[..., 1] * (sz * cy) + m[..., 2] * -sy
    jac[:, :, 4] = m[..., 0] * -sz + m[..., 1] * cz
    jac[:, :, 5] = m[..., 2]
    return jac


def _omega_to_euler_rates(theta: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """The inverse of :func:`_euler_rates_to_omega` (R = Rz·Ry·Rx, away from θy = ±90°)."""
    sy, cy = np.sin(theta[:, 1]), np.cos(theta[:, 1])
    sz, cz = np.sin(theta[:, 2]), np.cos(theta[:, 2])
    wx, wy, wz = omega[:, 0], omega[:, 1], omega[:, 2]
    dx = (cz * wx + sz * wy) / cy
    dy = -sz * wx + cz * wy
    dz = wz + sy * dx
    return np.stack([dx, dy, dz], axis=1)


def leg_forces(
    kin: Kinematics, model: LoadModel, times_s: np.ndarray, poses: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(f, f_static, v): leg forces on the platform (N, > 0 pushes), their static part (the
    weight alone at each pose) and the leg speeds (m/s), shape (N, 6) each."""
    t = np.asarray(times_s, dtype=float)
    q = np.asarray(poses, dtype=float)
    rot = _rotations(q[:, 3:])
    rates = gradient(q, t)
    omega = _euler_rates_to_omega(q[:, 3:], rates[:, 3:])
    alpha = gradient(omega, t)
    com = q[:, :3] + rot @ np.array(model.com_m)
    acc = gradient(gradient(com, t), t)
    gravity = np.array([0.0, 0.0, -model.gravity_m_s2])
    inertia = rot @ np.diag(model.inertia_kg_m2) @ np.transpose(rot, (0, 2, 1))
    arm = com - q[:, :3]
    force = model.mass_kg * (acc - gravity)
    spin = np.einsum("nij,nj->ni", inertia, omega)
    moment = np.einsum("nij,nj->ni", inertia, alpha) + np.cross(omega, spin)
    static_force = np.broadcast_to(-model.mass_kg * gravity, force.shape)
    jac, _ = _jacobians(kin, q, rot)
    twist = np.concatenate([rates[:, :3], omega], axis=1)
    speeds = np.einsum("nkj,nj->nk", jac, twist)
    jt = np.transpose(jac, (0, 2, 1))
    total = np.concatenate([force, moment + np.cross(arm, force)], axis=1)
    static = np.concatenate([static_force, np.cross(arm, static_force)], axis=1)
    f = np.linalg.solve(jt, total[..., None])[..., 0]
    f0 = np.linalg.solve(jt, static[..., None])[..., 0]
    return f, f0, speeds


def check_load(
    kin: Kinematics, model: LoadModel, times_s: np.ndarray, poses: np.ndarray,
    first: bool = False,
) -> LoadResult:  # fmt: skip
    """Leg forces, chamber pressures and valve openings along ``poses`` (N, 6) at
    ``times_s``; the worst breach per leg and kind (``first``: its time is where it begins)."""
    tally = LoadTally(model, first)
    tally.add(kin, times_s, poses)
    return tally.result()


_RANK = {"valve": 0, "supply_hi": 1, "supply_lo": 2, "relief": 3, "cavitation": 4}


class LoadTally:
    """:func:`check_load` over a trajectory given in windows: the worst breach per leg and
    kind, and the peaks, kept across :meth:`add` calls (each judging ``[lo, hi)`` of its
    window, the samples around them only for the finite differences), so windows that
    overlap by two samples each side give what one call over the whole gives."""

    def __init__(self, model: LoadModel, first: bool = False) -> None:
        self.model, self.first = model, first
        self._worst: dict[tuple[str, int], tuple[float, LoadBreach]] = {}
        self._first_t: dict[tuple[str, int], float] = {}
        self.samples = 0
        self._peak_force = np.zeros(6)
        self._peak_opening = np.full(6, np.nan)
        self._peak_pressure = self._peak_flow = self._force_share = 0.0
        self._moved = False

    def add(
        self, kin: Kinematics, times_s: np.ndarray, poses: np.ndarray, lo: int = 0,
        hi: int | None = None,
    ) -> None:  # fmt: skip
        """Judge samples ``[lo, hi)`` of this window of ``poses`` at ``times_s``."""
        m = self.model
        f, f0, v = leg_forces(kin, m, times_s, poses)
        friction = m.damping_n_s_per_m * v + m.coulomb_friction_n * np.tanh(
            v / m.coulomb_velocity_m_s
        )
        force = f + friction  # the cylinder's A1·P1 − A2·P2
        static = f0
        _, _, k_pa, k_bt, k_pb, k_at = metering_gains(
            m.a1_m2, m.a2_m2, m.ku_m3_per_v_s, m.supply_pa, m.tank_pa, m.laminar_pa
        )
        a1, a2, ps, pt, pr = m.a1_m2, m.a2_m2, m.supply_pa, m.tank_pa, m.relief_pa
        ext = v > _REST_M_S
        ret = v < -_REST_M_S
        x_ext = a1**3 / k_pa**2 + a2**3 / k_bt**2
        x_ret = a1**3 / k_at**2 + a2**3 / k_pb**2
        drive = np.where(ext, a1 * ps - force, np.where(ret, force + a2 * (ps - pt), 1.0))
        x = np.where(ext, x_ext, x_ret)
        with np.errstate(invalid="ignore", divide="ignore"):
            # beyond what supply pressure gives (drive ≤ 0) no opening suffices: "supply"
            opening = valve_opening_v(m, v, force)
            # chamber pressures: (A·v/(K·s))² = A²·drive/(K²·X)
            q1 = a1**2 * drive / x
            q2 = a2**2 * drive / x
        p1 = np.where(ext, ps - q1 / k_pa**2, np.where(ret, pt + q1 / k_at**2, np.nan))
        p2 = np.where(ext, pt + q2 / k_bt**2, np.where(ret, ps - q2 / k_pb**2, np.nan))
        # force limits: supply (drive > 0), relief and cavitation as limits on F
        f_hi_supply = np.where(ext, a1 * ps, np.where(ret, np.inf, a1 * pr))
        f_lo_supply = np.where(ret, -a2 * ps, np.where(ext, -np.inf, -a2 * pr))
        t = np.asarray(times_s, dtype=float)
        hi = len(t) if hi is None else hi
        part = slice(lo, hi)

        def worst(key: str, kind: LoadKind, excess: np.ndarray, value: np.ndarray, limit: Any,
                  ratio: np.ndarray) -> None:  # fmt: skip
            excess = excess[part]
            for n in range(6):
                col = excess[:, n]
                if not np.any(col > 0.0):
                    continue
                k = int(np.nanargmax(col))
                at = int(np.argmax(col > 0.0))
                name = (key, n)
                self._first_t.setdefault(name, float(t[lo + at]))
                if name in self._worst and not col[k] > self._worst[name][0]:
                    continue
                j = lo + k
                lim = float(limit[j, n]) if np.ndim(limit) else float(limit)
                self._worst[name] = (float(col[k]), LoadBreach(
                    kind, n + 1, float(t[j]), float(value[j, n]), lim, float(v[j, n]),
                    float(force[j, n]), float(np.clip(ratio[j, n], 0.0, 1.0))))  # fmt: skip

        dynamic = force - static
        with np.errstate(invalid="ignore", divide="ignore"):
            supply_hi_ratio = (f_hi_supply - static) / dynamic
            supply_lo_ratio = (f_lo_supply - static) / dynamic
            # pressures are affine in F through drive: the F at which each reaches its limit
            p_max = np.fmax(p1, p2)
            p_min = np.fmin(p1, p2)
            # relief: solve for F with p = pr (p1 or p2 is the higher one) by linearity in F
            higher, lower = _pressures(force + 1.0, ext, ret, m, k_pa, k_bt, k_pb, k_at, x)
            slope = higher - p_max
            f_relief = force + (pr - p_max) / np.where(slope == 0.0, np.nan, slope)
            over_ratio = (f_relief - static) / dynamic
            slope_lo = lower - p_min
            f_cav = force + (0.0 - p_min) / np.where(slope_lo == 0.0, np.nan, slope_lo)
            cav_ratio = (f_cav - static) / dynamic
            valve_ratio = m.valve_limit_v / np.where(opening > 0.0, opening, np.inf)
        worst("valve", "valve", np.nan_to_num(opening - m.valve_limit_v, nan=-1.0), opening,
              m.valve_limit_v, valve_ratio)  # fmt: skip
        worst("supply_hi", "supply", force - f_hi_supply, force, f_hi_supply, supply_hi_ratio)
        worst("supply_lo", "supply", f_lo_supply - force, force, f_lo_supply, supply_lo_ratio)
        moving = ext | ret
        driven = moving & (drive > 0.0)  # beyond the supply's force the pressures mean nothing
        worst("relief", "relief", np.where(driven, p_max - pr, -1.0), p_max, pr, over_ratio)
        worst("cavitation", "cavitation", np.where(driven, -p_min, -1.0), p_min, 0.0, cav_ratio)
        stall = np.where(force >= 0.0, a1 * ps, a2 * ps)[part]
        flow = np.sum(np.where(ext, a1 * v, np.where(ret, -a2 * v, 0.0)), axis=1)[part]
        force, opening, moving = force[part], opening[part], moving[part]
        if len(force) == 0:
            return
        self.samples += len(force)
        self._peak_force = np.maximum(self._peak_force, np.max(np.abs(force), axis=0))
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a leg at rest throughout: NaN
            self._peak_opening = np.fmax(self._peak_opening, np.nanmax(opening, axis=0))
        if np.any(moving):
            self._moved = True
            peak = float(np.nanmax(np.fmax(p1, p2)[part]))
            self._peak_pressure = max(self._peak_pressure, peak)
        self._peak_flow = max(self._peak_flow, float(np.max(flow)))
        self._force_share = max(self._force_share, float(np.max(np.abs(force) / stall)))

    def result(self) -> LoadResult:
        """The breaches (time: where each begins if ``first``) and peaks so far."""
        breaches = []
        for name, (_, breach) in self._worst.items():
            if self.first:
                breach = replace(breach, time_s=self._first_t[name])
            breaches.append((breach.time_s, breach.leg, _RANK[name[0]], breach))
        return LoadResult(
            breaches=tuple(b for *_, b in sorted(breaches, key=lambda b: b[:3])),
            peak_force_n=tuple(float(x) for x in self._peak_force),
            peak_opening_v=tuple(float(x) for x in self._peak_opening),
            peak_pressure_pa=self._peak_pressure if self._moved else 0.0,
            peak_supply_flow_m3_s=self._peak_flow if self.samples else 0.0,
            valve_share=float(np.nanmax(self._peak_opening) / self.model.valve_limit_v)
            if not np.all(np.isnan(self._peak_opening)) else float("nan"),
            force_share=self._force_share,
        )  # fmt: skip


METERING_ITERATIONS = 4
"""Fixed-point passes of :func:`valve_opening_v` (each the closed form with the edges' laminar
share at the pressures of the pass before)."""


def valve_opening_v(m: LoadModel, v: np.ndarray, force: np.ndarray) -> np.ndarray:
    """The spool opening (V, ≥ 0; 0 at rest, |v| < 1 mm/s; NaN beyond what supply pressure
    gives) that moves each leg at ``v`` (m/s) against ``force`` (N, A1·P1 − A2·P2) through the
    simulated valve's own edges. The closed form of the module docstring (flow K·s·√Δp, no
    leakage), refined by :data:`METERING_ITERATIONS` passes of the same closed form with each
    edge's K scaled by √(Δp/(Δp + p_tr)) (the plant's flow is K·s·Δp/√(|Δp| + p_tr),
    :func:`hal.metering.metering_gains`) and with the flows that the valve must add for the
    spool's null leakage and the piston and rod seals (:mod:`hal.sim.hydraulics`' chamber
    equations at steady speed, at the closed form's pressures). Under load the pure square root
    overstates an edge's flow: at 2.6 kN extending, 10 V moves the simulated leg at 0.0947 m/s,
    where the closed form alone said 0.0975."""
    v, force = np.asarray(v, dtype=float), np.asarray(force, dtype=float)
    ext, ret = v > _REST_M_S, v < -_REST_M_S
    a1, a2, ps, pt, ptr = m.a1_m2, m.a2_m2, m.supply_pa, m.tank_pa, m.laminar_pa
    p1n, p2n, k_pa, k_bt, k_pb, k_at = metering_gains(a1, a2, m.ku_m3_per_v_s, ps, pt, ptr)
    c_pa, c_at, c_pb, c_bt = null_leak_coefficients(p1n, p2n, ps, pt, m.valve_null_leakage_m3_s)
    qa0, ca = c_pa * ps + c_at * pt, c_pa + c_at + m.external_leakage_m3_per_pa_s
    qb0, cb = c_pb * ps + c_bt * pt, c_pb + c_bt + m.external_leakage_m3_per_pa_s
    ci, speed = m.internal_leakage_m3_per_pa_s, np.abs(v)
    drive = np.where(ext, a1 * ps - a2 * pt - force, force + a2 * ps - a1 * pt)
    tiny = 1.0  # Pa: an edge's Δp is never taken below it (drive > 0 keeps Δp > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        x = np.where(ext, a1**3 / k_pa**2 + a2**3 / k_bt**2, a1**3 / k_at**2 + a2**3 / k_pb**2)
        s = speed * np.sqrt(x / drive)
        # the pressures of the pure square root at this opening, the first pass's
        p1 = np.where(ext, ps - (a1 * speed / (k_pa * s)) ** 2, pt + (a1 * speed / (k_at * s)) ** 2)
        p2 = np.where(ext, pt + (a2 * speed / (k_bt * s)) ** 2, ps - (a2 * speed / (k_pb * s)) ** 2)
        # the leakages at those pressures, held (fed back, they make the passes diverge at
        # creep speed, where they are as large as the flow the motion takes)
        qi = ci * (p1 - p2)
        q_a = np.where(ext, a1 * speed - qa0 + ca * p1 + qi, a1 * speed + qa0 - ca * p1 - qi)
        q_b = np.where(ext, a2 * speed + qb0 - cb * p2 + qi, a2 * speed - qb0 + cb * p2 - qi)
        q_a, q_b = np.maximum(q_a, 0.0), np.maximum(q_b, 0.0)
        for _ in range(METERING_ITERATIONS):
            dp_a = np.maximum(np.where(ext, ps - p1, p1 - pt), tiny)
            dp_b = np.maximum(np.where(ext, p2 - pt, ps - p2), tiny)
            k_a = np.where(ext, k_pa, k_at) * np.sqrt(dp_a / (dp_a + ptr))
            k_b = np.where(ext, k_bt, k_pb) * np.sqrt(dp_b / (dp_b + ptr))
            s = np.sqrt((a1 * (q_a / k_a) ** 2 + a2 * (q_b / k_b) ** 2) / drive)
            ks_a = k_a * np.where(s > 0.0, s, np.inf)  # the leakages alone move it: s = 0
            ks_b = k_b * np.where(s > 0.0, s, np.inf)
            p1 = np.where(ext, ps - (q_a / ks_a) ** 2, pt + (q_a / ks_a) ** 2)
            p2 = np.where(ext, pt + (q_b / ks_b) ** 2, ps - (q_b / ks_b) ** 2)
    return np.where(ext | ret, np.where(drive > 0.0, s, np.nan), 0.0)


def _pressures(
    force: np.ndarray, ext: np.ndarray, ret: np.ndarray, m: LoadModel, k_pa: float,
    k_bt: float, k_pb: float, k_at: float, x: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """(the higher, the lower) chamber pressure needed against ``force``, moving."""
    a1, a2, ps, pt = m.a1_m2, m.a2_m2, m.supply_pa, m.tank_pa
    drive = np.where(ext, a1 * ps - force, np.where(ret, force + a2 * (ps - pt), 1.0))
    q1, q2 = a1**2 * drive / x, a2**2 * drive / x
    p1 = np.where(ext, ps - q1 / k_pa**2, pt + q1 / k_at**2)
    p2 = np.where(ext, pt + q2 / k_bt**2, ps - q2 / k_pb**2)
    return np.fmax(p1, p2), np.fmin(p1, p2)
