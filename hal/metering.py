"""The valve's metering edges: the square-root orifice law, calibrated to the paper's speeds.

One calibration shared by the simulated rig's nonlinear legs (:mod:`hal.sim.hydraulics`) and
the controller's load check (:mod:`controller.rig.dynamics`), so the check refuses exactly
what the simulated valve cannot do. Plain floats, called once at set-up; not real-time.
"""

from __future__ import annotations

import math


def metering_gains(
    a1_m2: float, a2_m2: float, ku_m3_per_v_s: float, supply_pa: float, tank_pa: float,
    laminar_pa: float,
) -> tuple[float, float, float, float, float, float]:  # fmt: skip
    """(P1₀, P2₀, K_PA, K_BT, K_PB, K_AT): the null pressures (A1·P1₀ = A2·P2₀, P1₀ + P2₀ =
    Ps + Pt) and each metering edge's K (m³/(s·V·√Pa)) such that at them the supply edge
    passes Ku·s and the return edge Ku·s·A_out/A_in: the unloaded speed per volt is Ku/A1
    and Ku/A2 (PAPER eqs 7–8). Flow through an edge is K·s·Δp/√(|Δp| + p_tr)."""
    span = supply_pa - tank_pa
    p1 = tank_pa + span * a2_m2 / (a1_m2 + a2_m2)
    p2 = tank_pa + span * a1_m2 / (a1_m2 + a2_m2)

    def g(dp: float) -> float:
        return dp / math.sqrt(abs(dp) + laminar_pa)

    ku = ku_m3_per_v_s
    return (
        p1, p2, ku / g(supply_pa - p1), ku * a2_m2 / a1_m2 / g(p2 - tank_pa),
        ku / g(supply_pa - p2), ku * a1_m2 / a2_m2 / g(p1 - tank_pa),
    )  # fmt: skip


def null_leak_coefficients(
    p1_null_pa: float, p2_null_pa: float, supply_pa: float, tank_pa: float, leak_m3_s: float
) -> tuple[float, float, float, float]:
    """(c_PA, c_AT, c_PB, c_BT), m³/(s·Pa): the spool's null leakage ``leak_m3_s`` (both ports
    together, at the null pressures) as four laminar paths, half through each port's two edges,
    each c·Δp: a chamber then gets q0 − c·P with q0 = c_P·Ps + c_T·Pt, c = c_P + c_T."""
    leak = 0.5 * leak_m3_s
    return (
        leak / (supply_pa - p1_null_pa), leak / (p1_null_pa - tank_pa),
        leak / (supply_pa - p2_null_pa), leak / (p2_null_pa - tank_pa),
    )  # fmt: skip
