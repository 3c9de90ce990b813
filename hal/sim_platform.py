"""Rigid platform carried by the six legs (being built; coupling off until then)."""

from __future__ import annotations

from dataclasses import dataclass

from controller.schema import Vec3, num


@dataclass(frozen=True)
class PlatformParams:
    """Moving platform plus payload as one rigid body (platform frame, SI units)."""

    mass_kg: float = num(1200.0, gt=0.0, unit="kg", doc="1000 kg payload + 200 kg platform")
    com_m: Vec3 = (0.0, 0.0, 0.25)
    inertia_kg_m2: Vec3 = (250.0, 250.0, 420.0)
    leg_mass_kg: float = num(0.0, ge=0.0, unit="kg", doc="cylinder's own moving mass")
    gravity_m_s2: float = num(9.80665, ge=0.0, unit="m/s²")


class Platform:
    def __init__(self, config, params) -> None:
        raise NotImplementedError("platform coupling is not built yet; set hal.sim.coupling: false")
