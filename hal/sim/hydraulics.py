"""Six two-chamber valve-controlled cylinders, nonlinear (``hal.sim.fidelity: nonlinear``).

Per leg, with y the stroke (m, 0 = mid-stroke, + = extended), v = ẏ, P1 the cap-side and
P2 the rod-side chamber pressure (Pa, gauge), s the spool in volts of command (the same
second-order spool as :mod:`hal.sim.cylinder`, exact at every sub-step), F the held load
force (N, > 0 opposes extension)::

    V1 = V01 + A1·(L + y),      V2 = V02 + A2·(L − y)              (L: half the stroke)
    Ṗ1 = β/V1·(Q_A − A1·v),     Ṗ2 = β/V2·(Q_B + A2·v)
    M·v̇ = A1·P1 − A2·P2 − B·v − F − F_cushion

Q_A and Q_B are the flows into the chambers: the metering edges by the square-root law,
s ≥ 0 opening P→A and B→T, s < 0 opening P→B and A→T, each K·|s|·g(Δp) with
g(Δp) = Δp/√(|Δp| + p_tr) (the square root, laminar within ``laminar_pa`` of Δp = 0, so
the flow stays smooth when a chamber reaches supply or tank); the valve's null leakage,
laminar through all four edges; the piston's internal leakage Ci·(P1 − P2) from A to B;
external leakage Ce·P out of each chamber; a relief valve on each chamber, Kr·(P − P_relief)
above its set pressure; and an anti-cavitation check valve from tank below zero. End-stop
cushions add damping over the last ``cushion_m`` before each stop, rising linearly to
``cushion_damping_n_s_per_m`` at the stop; the stop itself holds the leg (v = 0) while the
net force pushes into it, as in the linear model.

Calibration (docs/control.md, "The nonlinear cylinder"): the null pressures P1₀, P2₀ hold
the unloaded piston still, A1·P1₀ = A2·P2₀, with P1₀ + P2₀ = Ps (the valve's null leakage
splits the supply in that ratio). Each metering edge's K is chosen so that its flow at
those pressures is Ku·s on the supply side and Ku·s·A_out/A_in on the return side: the
steady unloaded leg speed is exactly Ku/A1·s extending and Ku/A2·s retracting, eqs 7–8,
and linearised about null (where a zero-lapped orifice has no flow–pressure coefficient)
the velocity gains are the same. The stall force is Ps·A1.

Integration: each tick is sub-stepped with classic RK4, the spool exact at every sub-step
point (its own ZOH, u held). The sub-step count is chosen per leg per tick from a bound on
the stiffness (the hydraulic frequency and the chamber pressures' own pole, which grows as
an orifice's Δp goes to zero), so a leg at a stop or at the relief pressure takes more
sub-steps, and a moving leg two. Friction (Coulomb, from the backend) and the platform's
load are held over the tick, as in the linear model.

Coupling to the platform (:mod:`hal.sim.platform`): :meth:`prepare` integrates the tick
with the load guessed as last tick's, and gives ``v_free_m_s`` and ``dv_dF`` such that the
end-of-tick speed is ``v_free + dv_dF·F`` for a held F; ``dv_dF`` (and the stroke's and
pressures' sensitivities) is the tick response of the leg's mass on its oil spring
k = β·(A1²/V1 + A2²/V2), damped by B, to a held force. :meth:`finish` adds the response to
the difference between the solved F and the guess, which is small, so the linearisation
costs little.

Per tick: plain floats in preallocated lists, no allocation, no raise.
"""

from __future__ import annotations

import ctypes
import functools
import math
from collections.abc import Callable, MutableSequence, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hal import native
from hal.metering import metering_gains, null_leak_coefficients
from hal.schema import N_CHANNELS, num
from hal.sim.cylinder import CylinderParams, discretise

_MAX_SUBSTEPS = 64


@dataclass(frozen=True)
class HydraulicParams:
    """``hal.sim.hydraulics``: what the nonlinear model adds to ``hal.sim.cylinder``."""

    supply_pa: float = num(7.0e6, gt=0.0, le=5e7, unit="Pa", doc="supply pressure Ps")
    tank_pa: float = num(0.0, ge=0.0, le=1e6, unit="Pa", doc="return pressure")
    relief_pa: float = num(10.5e6, gt=0.0, le=1e8, unit="Pa", doc="chamber relief set pressure")
    relief_gain_m5_per_n_s: float = num(
        5.0e-11, gt=0.0, le=1e-8, unit="m⁵/(N·s)", doc="relief flow per Pa above the set"
    )
    dead_volume_cap_m3: float = num(
        3.0e-5, gt=0.0, le=0.1, unit="m³", doc="cap chamber volume at the retracted stop"
    )
    dead_volume_rod_m3: float = num(
        3.0e-5, gt=0.0, le=0.1, unit="m³", doc="rod chamber volume at the extended stop"
    )
    internal_leakage_m3_per_pa_s: float = num(
        2.0e-13, ge=0.0, le=1e-9, unit="m³/(Pa·s)", doc="piston leakage Ci, A to B"
    )
    external_leakage_m3_per_pa_s: float = num(
        0.0, ge=0.0, le=1e-9, unit="m³/(Pa·s)", doc="rod-seal leakage Ce per chamber"
    )
    valve_null_leakage_m3_s: float = num(
        5.0e-6, ge=0.0, le=1e-3, unit="m³/s", doc="valve leakage at null, both ports, at Ps"
    )
    laminar_pa: float = num(2.0e5, gt=0.0, le=5e6, unit="Pa", doc="p_tr of g(Δp)")
    cushion_m: float = num(0.010, ge=0.0, le=0.1, unit="m", doc="cushion length at each end")
    cushion_damping_n_s_per_m: float = num(
        2.0e5, ge=0.0, le=1e7, unit="N·s/m", doc="cushion damping at the stop"
    )
    substep_stiffness: float = num(
        2.0, gt=0.0, le=2.5, doc="largest |λ|·dt a sub-step may take (RK4 is stable to 2.78)"
    )
    min_substeps: int = num(1, ge=1, le=_MAX_SUBSTEPS, doc="sub-steps a tick at least")


def _slope(dp: float, p_tr: float) -> float:
    """dg/dΔp, with Δp a quarter of the way to zero (the pressure can move within a tick)."""
    a = 0.25 * abs(dp)
    return (0.5 * a + p_tr) / (a + p_tr) ** 1.5


def flow_g(dp: float, p_tr: float) -> float:
    """g(Δp) = Δp/√(|Δp| + p_tr): the square-root law, laminar near Δp = 0 (√Pa)."""
    return dp / math.sqrt(abs(dp) + p_tr)


@dataclass(frozen=True)
class Calibration:
    """The edge coefficients that make the unloaded leg match eqs 7–8 (derived, SI)."""

    p1_null_pa: float
    p2_null_pa: float
    k_pa: float  # P→A, m³/(s·V·√Pa)
    k_bt: float  # B→T
    k_pb: float  # P→B
    k_at: float  # A→T
    c_pa: float  # null leakage P→A, m³/(s·Pa)
    c_at: float
    c_pb: float
    c_bt: float

    @classmethod
    def of(cls, cyl: CylinderParams, hyd: HydraulicParams) -> Calibration:
        a1, a2 = cyl.ap_extend_m2, cyl.ap_retract_m2
        ps, pt = hyd.supply_pa, hyd.tank_pa
        p1, p2, k_pa, k_bt, k_pb, k_at = metering_gains(
            a1, a2, cyl.ku_m3_per_v_s, ps, pt, hyd.laminar_pa
        )
        c_pa, c_at, c_pb, c_bt = null_leak_coefficients(p1, p2, ps, pt, hyd.valve_null_leakage_m3_s)
        return cls(
            p1_null_pa=p1, p2_null_pa=p2, k_pa=k_pa, k_bt=k_bt, k_pb=k_pb, k_at=k_at,
            c_pa=c_pa, c_at=c_at, c_pb=c_pb, c_bt=c_bt,
        )  # fmt: skip


def hydraulic_frequency_rad_s(
    cyl: CylinderParams, hyd: HydraulicParams, half_stroke_m: float, y_m: float = 0.0,
    mass_kg: float | None = None,
) -> float:  # fmt: skip
    """ω_h = √(β·(A1²/V1 + A2²/V2)/M) at stroke ``y_m`` (rad/s); M defaults to Mt."""
    v1 = hyd.dead_volume_cap_m3 + cyl.ap_extend_m2 * (half_stroke_m + y_m)
    v2 = hyd.dead_volume_rod_m3 + cyl.ap_retract_m2 * (half_stroke_m - y_m)
    k = cyl.beta_pa * (cyl.ap_extend_m2**2 / v1 + cyl.ap_retract_m2**2 / v2)
    return math.sqrt(k / (mass_kg or cyl.mt_kg))


def _spool_maps(cyl: CylinderParams, dt: float) -> tuple[float, ...] | None:
    """ZOH of the spool over ``dt``: (a00, a01, a10, a11, b0, b1), or None if s = u."""
    if cyl.valve_bandwidth_hz > 0.0:
        wv = 2.0 * math.pi * cyl.valve_bandwidth_hz
        a = np.array([[0.0, 1.0], [-wv * wv, -2.0 * cyl.valve_damping * wv]])
        b = np.array([[0.0], [wv * wv]])
    elif cyl.valve_lag_s > 0.0:
        a = np.array([[-1.0 / cyl.valve_lag_s, 0.0], [0.0, 0.0]])
        b = np.array([[1.0 / cyl.valve_lag_s], [0.0]])
    else:
        return None
    ad, bd = discretise(a, b, dt)
    return (ad[0, 0], ad[0, 1], ad[1, 0], ad[1, 1], bd[0, 0], bd[1, 0])


class PyHydraulics:
    """State and stepping of the six nonlinear legs in Python; the interface of ``Cylinders``.

    State lists (plain floats, index 0–5): ``y_m``, ``v_m_s``, ``p1_pa``, ``p2_pa``,
    ``spool_v``, ``spool_rate_v_s``; ``p_pa`` is the load pressure P1 − (A2/A1)·P2 (the
    linear model's P_L as a cap-side pressure). ``substeps`` is each leg's sub-step count of
    the last tick. See :class:`hal.sim.cylinder.Cylinders` for prepare/finish. The same
    kernel in C is :class:`Hydraulics`, twenty times faster; this one is what it is tested
    against, and what runs where no C compiler is.
    """

    def __init__(
        self, params: CylinderParams, hydraulics: HydraulicParams, period_s: float,
        hard_limit_m: float,
    ) -> None:  # fmt: skip
        self.params = params
        self.hyd = hydraulics
        self.cal = Calibration.of(params, hydraulics)
        self.period_s = period_s
        self.limit_m = hard_limit_m
        self.umax = params.input_limit_v
        self._spool_cache: dict[int, tuple[tuple[float, ...] | None, tuple[float, ...] | None]]
        self._spool_cache = {}
        for n_sub in range(1, _MAX_SUBSTEPS + 1):
            dt = period_s / n_sub
            self._spool_cache[n_sub] = (_spool_maps(params, 0.5 * dt), _spool_maps(params, dt))
        self.y_m = [0.0] * N_CHANNELS
        self.v_m_s = [0.0] * N_CHANNELS
        self.p1_pa = [0.0] * N_CHANNELS
        self.p2_pa = [0.0] * N_CHANNELS
        self.p_pa = [0.0] * N_CHANNELS
        self.spool_v = [0.0] * N_CHANNELS
        self.spool_rate_v_s = [0.0] * N_CHANNELS
        self.jammed = [False] * N_CHANNELS
        self.ku_scale = [1.0] * N_CHANNELS
        self.held = [False] * N_CHANNELS
        self.v_free_m_s = [0.0] * N_CHANNELS
        self.dv_dF = [0.0] * N_CHANNELS
        self.substeps = [0] * N_CHANNELS
        self._guess = [0.0] * N_CHANNELS
        self._sens = [[0.0] * 4 for _ in range(N_CHANNELS)]  # dy, dv, dP1, dP2 per N
        self._end = [[0.0] * 6 for _ in range(N_CHANNELS)]
        self._rates = self._make_rates()

    def reset(self, y_m: Sequence[float], force_n: Sequence[float] | None = None) -> None:
        """Every leg at rest at ``y_m`` (clipped to the stops), spool at null, chambers at
        the null pressures shifted to hold ``force_n`` (N, default none)."""
        cal, a1, a2 = self.cal, self.params.ap_extend_m2, self.params.ap_retract_m2
        for n in range(N_CHANNELS):
            self.y_m[n] = min(self.limit_m, max(-self.limit_m, float(y_m[n])))
            self.v_m_s[n] = self.spool_v[n] = self.spool_rate_v_s[n] = 0.0
            f = 0.0 if force_n is None else float(force_n[n])
            self.p1_pa[n] = cal.p1_null_pa + 0.5 * f / a1
            self.p2_pa[n] = cal.p2_null_pa - 0.5 * f / a2
            self.p_pa[n] = self.p1_pa[n] - a2 / a1 * self.p2_pa[n]
            self.held[n] = False
            self._guess[n] = f

    # ---- per tick (real-time safe) -------------------------------------------------------

    def prepare(self, u_v: Sequence[float]) -> None:
        """Advance each leg one period with its command held and F = last tick's load."""
        for n in range(N_CHANNELS):
            self._advance(n, u_v[n], self._guess[n])
            self._sensitivity(n)
            self.v_free_m_s[n] = self._end[n][1] - self.dv_dF[n] * self._guess[n]

    def finish(self, force_n: Sequence[float]) -> None:
        """Add the response to the solved load ``force_n`` (N) minus the guess. RT safe."""
        limit = self.limit_m
        ratio = self.params.ap_retract_m2 / self.params.ap_extend_m2
        for n in range(N_CHANNELS):
            end, sens, f = self._end[n], self._sens[n], force_n[n]
            df = f - self._guess[n]
            self._guess[n] = f
            y = end[0] + sens[0] * df
            v = end[1] + sens[1] * df
            if y > limit:
                y, v = limit, 0.0
            elif y < -limit:
                y, v = -limit, 0.0
            self.y_m[n], self.v_m_s[n] = y, v
            p1 = self.p1_pa[n] = end[2] + sens[2] * df
            p2 = self.p2_pa[n] = end[3] + sens[3] * df
            self.p_pa[n] = p1 - ratio * p2
            self.spool_v[n], self.spool_rate_v_s[n] = end[4], end[5]

    def step(self, u_v: Sequence[float], force_n: Sequence[float]) -> None:
        """One period with commands ``u_v`` (V) and load forces ``force_n`` (N) held: the
        load is known, so each leg is integrated with it (no linearisation)."""
        for n in range(N_CHANNELS):
            self._guess[n] = force_n[n]
        self.prepare(u_v)
        self.finish(force_n)

    def load_force_into(self, out: MutableSequence[float]) -> None:
        """A1·P1 − A2·P2 (N), the force the chambers exert on each piston."""
        a1, a2 = self.params.ap_extend_m2, self.params.ap_retract_m2
        for n in range(N_CHANNELS):
            out[n] = a1 * self.p1_pa[n] - a2 * self.p2_pa[n]

    # ---- one leg -------------------------------------------------------------------------

    def _substeps(self, n: int, s_max: float) -> int:
        """Sub-steps for leg n this tick: |λ|·dt ≤ ``substep_stiffness`` for the largest
        pole bound: the hydraulic frequency, and each chamber's own pressure pole
        β/V·∂Q/∂P (the orifice slope at the current Δp, which grows as Δp → 0, the
        leakages and the relief)."""
        p, h, cal = self.params, self.hyd, self.cal
        a1, a2, beta, lim, ptr = (
            p.ap_extend_m2,
            p.ap_retract_m2,
            p.beta_pa,
            self.limit_m,
            h.laminar_pa,
        )
        y, p1, p2 = self.y_m[n], self.p1_pa[n], self.p2_pa[n]
        v1 = h.dead_volume_cap_m3 + a1 * max(0.0, lim + y)
        v2 = h.dead_volume_rod_m3 + a2 * max(0.0, lim - y)
        k = beta * (a1 * a1 / v1 + a2 * a2 / v2)
        leak = (
            h.relief_gain_m5_per_n_s
            + h.internal_leakage_m3_per_pa_s
            + h.external_leakage_m3_per_pa_s
        )
        slope1 = s_max * max(
            cal.k_pa * _slope(h.supply_pa - p1, ptr), cal.k_at * _slope(p1 - h.tank_pa, ptr)
        )
        slope2 = s_max * max(
            cal.k_pb * _slope(h.supply_pa - p2, ptr), cal.k_bt * _slope(p2 - h.tank_pa, ptr)
        )
        lam = max(
            math.sqrt(k / p.mt_kg),
            beta * (slope1 + cal.c_pa + cal.c_at + leak) / v1,
            beta * (slope2 + cal.c_pb + cal.c_bt + leak) / v2,
            (p.damping_n_s_per_m + h.cushion_damping_n_s_per_m) / p.mt_kg,
        )
        need = math.ceil(lam * self.period_s / h.substep_stiffness)
        return min(_MAX_SUBSTEPS, max(h.min_substeps, need))

    def _make_rates(self) -> Callable[..., tuple[float, float, float, float]]:
        """rates(y, v, p1, p2, s, force, stuck) -> (ẏ, v̇, Ṗ1, Ṗ2): the leg's equations."""
        p, h, cal = self.params, self.hyd, self.cal
        a1, a2, beta, lim, inv_m = (
            p.ap_extend_m2, p.ap_retract_m2, p.beta_pa, self.limit_m, 1.0 / p.mt_kg
        )  # fmt: skip
        ps, pt, ptr = h.supply_pa, h.tank_pa, h.laminar_pa
        pr, kr = h.relief_pa, h.relief_gain_m5_per_n_s
        ci, ce = h.internal_leakage_m3_per_pa_s, h.external_leakage_m3_per_pa_s
        v01, v02 = h.dead_volume_cap_m3 + a1 * lim, h.dead_volume_rod_m3 + a2 * lim
        k_pa, k_bt, k_pb, k_at = cal.k_pa, cal.k_bt, cal.k_pb, cal.k_at
        c_pa, c_at, c_pb, c_bt = cal.c_pa, cal.c_at, cal.c_pb, cal.c_bt
        # null leakage and the rod seal, as Q = q0 − c·P per chamber
        qa0, ca = c_pa * ps + c_at * pt, c_pa + c_at + ce
        qb0, cb = c_pb * ps + c_bt * pt, c_pb + c_bt + ce
        b_visc = p.damping_n_s_per_m
        cush_len, cush_b = h.cushion_m, h.cushion_damping_n_s_per_m
        cush_from = lim - cush_len
        cush_gain = cush_b / cush_len if cush_len > 0.0 else 0.0
        sqrt = math.sqrt

        def rates(
            y: float, v: float, p1: float, p2: float, s: float, force: float, stuck: bool
        ) -> tuple[float, float, float, float]:
            if s >= 0.0:
                d = ps - p1
                qa = k_pa * s * d / sqrt((d if d >= 0.0 else -d) + ptr)
                d = p2 - pt
                qb = -k_bt * s * d / sqrt((d if d >= 0.0 else -d) + ptr)
            else:
                d = p1 - pt
                qa = k_at * s * d / sqrt((d if d >= 0.0 else -d) + ptr)
                d = ps - p2
                qb = -k_pb * s * d / sqrt((d if d >= 0.0 else -d) + ptr)
            qi = ci * (p1 - p2)
            qa += qa0 - ca * p1 - qi
            qb += qb0 - cb * p2 + qi
            if p1 > pr or p1 < 0.0:
                qa -= kr * (p1 - pr if p1 > pr else p1)
            if p2 > pr or p2 < 0.0:
                qb -= kr * (p2 - pr if p2 > pr else p2)
            if stuck:
                v = acc = 0.0
            else:
                f = a1 * p1 - a2 * p2 - b_visc * v - force
                if y > cush_from and v > 0.0:
                    f -= cush_gain * min(cush_len, y - cush_from) * v
                elif y < -cush_from and v < 0.0:
                    f -= cush_gain * min(cush_len, -cush_from - y) * v
                acc = f * inv_m
            return (
                v,
                acc,
                beta * (qa - a1 * v) / (v01 + a1 * y),
                beta * (qb + a2 * v) / (v02 - a2 * y),
            )

        return rates

    def _advance(self, n: int, u: float, force: float) -> None:
        """Integrate leg n over one period (RK4 sub-steps, spool exact) into ``_end[n]``."""
        umax, lim, a1, a2 = (
            self.umax,
            self.limit_m,
            self.params.ap_extend_m2,
            self.params.ap_retract_m2,
        )
        u = (umax if u > umax else (-umax if u < -umax else u)) * self.ku_scale[n]
        s, sd = self.spool_v[n], self.spool_rate_v_s[n]
        n_sub = self._substeps(n, max(abs(s) + 0.001 * abs(sd), abs(u)))
        self.substeps[n] = n_sub
        half_map, full_map = self._spool_cache[n_sub]
        dt = self.period_s / n_sub
        hdt, w = 0.5 * dt, dt / 6.0
        rates = self._rates
        stuck = self.jammed[n]
        y, v, p1, p2 = self.y_m[n], self.v_m_s[n], self.p1_pa[n], self.p2_pa[n]
        held = stuck
        for _ in range(n_sub):
            if half_map is None:
                s0 = sm = s1 = u
                sd1 = 0.0
            else:
                m00, m01, m10, m11, b0, b1 = half_map
                sm = m00 * s + m01 * sd + b0 * u
                m00, m01, m10, m11, b0, b1 = full_map
                s0 = s
                s1, sd1 = m00 * s + m01 * sd + b0 * u, m10 * s + m11 * sd + b1 * u
            y1, v1, q1, r1 = rates(y, v, p1, p2, s0, force, stuck)
            y2, v2, q2, r2 = rates(
                y + hdt * y1, v + hdt * v1, p1 + hdt * q1, p2 + hdt * r1, sm, force, stuck
            )
            y3, v3, q3, r3 = rates(
                y + hdt * y2, v + hdt * v2, p1 + hdt * q2, p2 + hdt * r2, sm, force, stuck
            )
            y4, v4, q4, r4 = rates(
                y + dt * y3, v + dt * v3, p1 + dt * q3, p2 + dt * r3, s1, force, stuck
            )
            y += w * (y1 + 2.0 * (y2 + y3) + y4)
            v += w * (v1 + 2.0 * (v2 + v3) + v4)
            p1 += w * (q1 + 2.0 * (q2 + q3) + q4)
            p2 += w * (r1 + 2.0 * (r2 + r3) + r4)
            s, sd = s1, sd1
            if stuck:
                v = 0.0
            elif y >= lim and v >= 0.0:
                y, v = lim, 0.0
                held = held or a1 * p1 - a2 * p2 - force > 0.0
            elif y <= -lim and v <= 0.0:
                y, v = -lim, 0.0
                held = held or a1 * p1 - a2 * p2 - force < 0.0
        self.held[n] = held
        end = self._end[n]
        end[0], end[1], end[2], end[3], end[4], end[5] = y, v, p1, p2, s, sd

    def _sensitivity(self, n: int) -> None:
        """Tick response of leg n's end state to one newton of held load: its mass on the
        oil spring k = β·(A1²/V1 + A2²/V2), damped by B; zero if held at a stop or jammed."""
        sens = self._sens[n]
        if self.held[n]:
            sens[0] = sens[1] = sens[2] = sens[3] = 0.0
            self.dv_dF[n] = 0.0
            return
        p, h = self.params, self.hyd
        a1, a2, beta, lim = p.ap_extend_m2, p.ap_retract_m2, p.beta_pa, self.limit_m
        y = self._end[n][0]
        g1 = beta * a1 / (h.dead_volume_cap_m3 + a1 * max(0.0, lim + y))
        g2 = beta * a2 / (h.dead_volume_rod_m3 + a2 * max(0.0, lim - y))
        k = a1 * g1 + a2 * g2
        m, t = p.mt_kg, self.period_s
        w0 = math.sqrt(k / m)
        sigma = 0.5 * p.damping_n_s_per_m / m
        decay = math.exp(-sigma * t)
        if sigma < w0:
            wd = math.sqrt(w0 * w0 - sigma * sigma)
            sn, cs = math.sin(wd * t), math.cos(wd * t)
            dv = -decay * sn / (m * wd)
            dy = -(1.0 - decay * (cs + sigma / wd * sn)) / k
        else:
            wd = math.sqrt(sigma * sigma - w0 * w0)
            sn, cs = math.sinh(wd * t), math.cosh(wd * t)
            dv = -decay * sn / (m * wd)
            dy = -(1.0 - decay * (cs + sigma / wd * sn)) / k
        sens[0], sens[1], sens[2], sens[3] = dy, dv, -g1 * dy, g2 * dy
        self.dv_dF[n] = dv


# ---- the same kernel in C (hydraulics.c), through ctypes -----------------------------------

SOURCE = Path(__file__).with_name("hydraulics.c")
_PARAM_NAMES = (
    "A1", "A2", "BETA", "LIM", "MT", "BVISC", "PS", "PT", "PTR", "PR", "KR", "CI", "CE", "VD1",
    "VD2", "K_PA", "K_BT", "K_PB", "K_AT", "C_PA", "C_AT", "C_PB", "C_BT", "CUSH_LEN",
    "CUSH_B", "STIFF", "MIN_SUB", "MAX_SUB", "SPOOL", "PERIOD", "UMAX",
)  # fmt: skip
_Six = ctypes.c_double * N_CHANNELS


@functools.cache
def load_library(cc: str = "gcc") -> ctypes.CDLL | None:
    """The compiled kernel, built on first use (:func:`hal.native.build`); None if it cannot
    be built."""
    lib = native.build(SOURCE, cc)
    if lib is None:
        return None
    ptr = ctypes.c_void_p  # addresses of the preallocated buffers: nothing converted a call
    lib.hyd_prepare.argtypes = [ptr] * 7
    lib.hyd_prepare.restype = None
    lib.hyd_finish.argtypes = [ptr] * 6
    lib.hyd_finish.restype = None
    return lib


class Hydraulics(PyHydraulics):
    """The six nonlinear legs with the C kernel (falls back to Python without a compiler:
    ``compiled`` says which). State lists are views of one ctypes buffer."""

    def __init__(
        self, params: CylinderParams, hydraulics: HydraulicParams, period_s: float,
        hard_limit_m: float,
    ) -> None:  # fmt: skip
        super().__init__(params, hydraulics, period_s, hard_limit_m)
        self._lib = load_library()
        self.compiled = self._lib is not None
        if not self.compiled:
            return
        p, h, cal = params, hydraulics, self.cal
        values = {
            "A1": p.ap_extend_m2, "A2": p.ap_retract_m2, "BETA": p.beta_pa, "LIM": hard_limit_m,
            "MT": p.mt_kg, "BVISC": p.damping_n_s_per_m, "PS": h.supply_pa, "PT": h.tank_pa,
            "PTR": h.laminar_pa, "PR": h.relief_pa, "KR": h.relief_gain_m5_per_n_s,
            "CI": h.internal_leakage_m3_per_pa_s, "CE": h.external_leakage_m3_per_pa_s,
            "VD1": h.dead_volume_cap_m3, "VD2": h.dead_volume_rod_m3, "K_PA": cal.k_pa,
            "K_BT": cal.k_bt, "K_PB": cal.k_pb, "K_AT": cal.k_at, "C_PA": cal.c_pa,
            "C_AT": cal.c_at, "C_PB": cal.c_pb, "C_BT": cal.c_bt, "CUSH_LEN": h.cushion_m,
            "CUSH_B": h.cushion_damping_n_s_per_m, "STIFF": h.substep_stiffness,
            "MIN_SUB": h.min_substeps, "MAX_SUB": _MAX_SUBSTEPS,
            "SPOOL": 1.0 if self._spool_cache[1][0] is not None else 0.0,
            "PERIOD": period_s, "UMAX": self.umax,
        }  # fmt: skip
        self._q = (ctypes.c_double * len(_PARAM_NAMES))(*(values[k] for k in _PARAM_NAMES))
        maps = []
        for n_sub in range(1, _MAX_SUBSTEPS + 1):
            half, full = self._spool_cache[n_sub]
            maps += list(half or (0.0,) * 6) + list(full or (0.0,) * 6)
        self._maps = (ctypes.c_double * len(maps))(*maps)
        self._state = (ctypes.c_double * 42)()
        self._io = (ctypes.c_double * 24)()
        self._c_end = (ctypes.c_double * 36)()
        self._c_sens = (ctypes.c_double * 24)()
        self._out = (ctypes.c_double * 24)()
        self._force = _Six()

        def view(buf: ctypes.Array, k: int) -> ctypes.Array:
            return _Six.from_buffer(buf, 8 * N_CHANNELS * k)

        self.y_m, self.v_m_s, self.p1_pa, self.p2_pa = (view(self._state, k) for k in range(4))
        self.spool_v, self.spool_rate_v_s, self.p_pa = (view(self._state, k) for k in (4, 5, 6))
        self._u, self.ku_scale, self.jammed, self._guess = (view(self._io, k) for k in range(4))
        self.held, self.v_free_m_s, self.dv_dF, self.substeps = (
            view(self._out, k) for k in range(4)
        )  # fmt: skip
        for n in range(N_CHANNELS):
            self.ku_scale[n] = 1.0
        at = ctypes.addressof
        prepare = (self._q, self._maps, self._state, self._io, self._c_end, self._c_sens, self._out)
        finish = (self._q, self._force, self._guess, self._c_end, self._c_sens, self._state)
        self._args_prepare = tuple(at(b) for b in prepare)
        self._args_finish = tuple(at(b) for b in finish)

    def prepare(self, u_v: Sequence[float]) -> None:
        if not self.compiled:
            super().prepare(u_v)
            return
        u = self._u
        for n in range(N_CHANNELS):
            u[n] = u_v[n]
        self._lib.hyd_prepare(*self._args_prepare)

    def finish(self, force_n: Sequence[float]) -> None:
        if not self.compiled:
            super().finish(force_n)
            return
        f = self._force
        for n in range(N_CHANNELS):
            f[n] = force_n[n]
        self._lib.hyd_finish(*self._args_finish)
