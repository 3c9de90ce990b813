"""What the simulated rig knows: perturbed rigs and the true figures commissioning identifies.

:func:`perturbed` builds a rig from a rig file with the per-leg differences of issue 31's
floors, drawn from a seeded generator: valve gains ×0.7…×1.3, null offsets ±0.3 V, two
sensors 2 % off in gain and one 0.5 mm off in offset, friction ×0.5…×2 (``hal.sim``'s
per-leg keys). :func:`truth` gives, per leg, what each identified figure should be on such a
rig: with ``fidelity: linear`` the cylinder's steady state (:mod:`hal.sim.cylinder`); with
``nonlinear`` (config/sim.yaml's) the same figures from the simulated leg itself
(:func:`_nonlinear`): one leg of :mod:`hal.sim.hydraulics` carrying its share of the
platform's weight at home, run to its steady speed at the gain test's speeds. There the
chambers are closed at null: seal friction costs no flow, so the friction's command is ~0,
and the null *as the loop sees it* (the command that holds the loaded leg still, what
``valves.null_offset_v`` must be for u = 0 to flow nothing at home) is the valve's null
plus the command that balances its null leakage against the load (0.06-0.09 V on seed 1).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from controller.config.backend import rig_io
from controller.config.load import derive
from controller.config.records import RigConfig
from hal.schema import N_CHANNELS
from hal.sim.hydraulics import Hydraulics, hydraulic_frequency_rad_s
from hal.sim.platform import Platform

__all__ = ["LegTruth", "perturbed", "truth"]


def perturbed(config: RigConfig, seed: int, sensors: bool = True) -> RigConfig:
    """``config`` (a sim rig) with seeded per-leg differences (see the module doc);
    ``sensors=False`` leaves the sensors as the rig file has them (the rest drawn alike)."""
    rng = random.Random(seed)
    p = config.hal.params
    gain = [round(rng.uniform(0.7, 1.3), 4) for _ in range(N_CHANNELS)]
    null = [round(rng.uniform(-0.3, 0.3), 4) for _ in range(N_CHANNELS)]
    fc = p.cylinder.coulomb_friction_n
    friction = [round(fc * 2.0 ** rng.uniform(-1.0, 1.0), 2) for _ in range(N_CHANNELS)]
    sg = list(config.sensors.gain_m_per_v)
    so = list(config.sensors.offset_m)
    legs = rng.sample(range(N_CHANNELS), 3)
    for n in legs[:2]:
        sg[n] *= 1.0 + rng.choice((-0.02, 0.02))
    so[legs[2]] += rng.choice((-0.0005, 0.0005))
    if not sensors:
        sg, so = list(config.sensors.gain_m_per_v), list(config.sensors.offset_m)
    return derive(config, {"hal": {"sim": {
        "valve_gain": gain,
        "valve_null_offset_v": [config.valves.null_offset_v[n] + null[n] for n in range(6)],
        "friction_n": friction,
        "sensor_gain_m_per_v": sg,
        "sensor_offset_m": so,
        "seed": seed,
    }}})  # fmt: skip


@dataclass(frozen=True)
class LegTruth:
    """One leg's true figures: the valve null (V, in the rig file's terms), the velocity gain
    each way (m/(V·s)), the friction (N) and its command each way (V), the sensor's gain (m/V)
    and offset (m), the I/O delay (periods)."""

    null_v: float
    gain_extend_m_v_s: float
    gain_retract_m_v_s: float
    friction_n: float
    friction_extend_v: float
    friction_retract_v: float
    sensor_gain_m_per_v: float
    sensor_offset_m: float
    delay_ticks: int
    load_sensitivity_v_per_n: float = math.nan
    """The hold command's change per newton of static load about the load at home (V/N)."""
    breakaway_v: float = 0.0
    """The command past the hold at which the leg at rest starts to move, each way (V): 0 on
    the simulated rig, whose seal friction Fc·tanh(v/v_c) has no static part and whose
    valve is zero-lapped with a laminar null leakage, so any command past the one that holds
    the leg moves it (creeping off at first: below v_c the friction is a steep damper).
    Its friction is the Coulomb one, ``friction_extend_v``/``friction_retract_v``."""
    deadband_v: float = 0.0
    """The valve's deadband (``hal.sim.valve_deadband_v``, V): its spool's overlap about its
    true null. The null above is then the command that holds the loaded leg at the band's
    edge: the leakage balance's command past it (on the linear rig, which has no null
    leakage against a load, the hold is anywhere in the band and the null is its centre)."""
    valve_null_v: float = math.nan
    """The valve's own null (``hal.sim.valve_null_offset_v``, V in the rig file's terms): the
    band's centre, where the spool is centred."""
    resonance_hz: float = math.nan
    """The closed-chamber mode's ω_h = √(β·(A1²/V1 + A2²/V2)/Mt) at the delay test's stroke
    (:data:`RESONANCE_STROKE_M`), over 2π: the one leg's formula, not the coupled platform's
    modes."""


RESONANCE_STROKE_M = -0.031
"""The delay test's mean stroke on config/sim.yaml (it extends from −40 mm)."""
LOAD_STEP_N = 200.0
"""The load sensitivity's truth: the hold command at home's load and this much more."""
TRUTH_SPEEDS_M_S = (0.005, 0.009)
"""The nonlinear leg's gain is the slope between its steady speeds near these (the gain
test's levels are 4.5-9 mm/s)."""


def _nonlinear(config: RigConfig, fc: tuple[float, ...]) -> list[tuple[float, ...]]:
    """Per leg (hold command, gain⁺, gain⁻, friction command⁺, friction command⁻) of the
    nonlinear legs at home, each carrying its static share of the platform (see the doc)."""
    p, rig = config.hal.params, rig_io(config)
    cyl = p.cylinder
    f0 = Platform(rig.geometry, rig.period_s, p, carries_weight=True).home_force_n
    legs = Hydraulics(cyl, p.hydraulics, rig.period_s, rig.hard_limit_m)
    vc = cyl.coulomb_velocity_m_s
    load = [0.0] * N_CHANNELS

    def steady(s: list[float], friction: bool, seconds: float = 0.4, extra: float = 0.0):
        base = [f + extra for f in f0]
        legs.reset([0.0] * N_CHANNELS, base)
        for n in range(N_CHANNELS):
            legs.ku_scale[n] = p.valve_gain[n]
        for _ in range(round(seconds / rig.period_s)):
            for n in range(N_CHANNELS):
                f = fc[n] * math.tanh(legs.v_m_s[n] / vc) if friction else 0.0
                load[n] = base[n] + f
            legs.step(s, load)
        return list(legs.v_m_s)

    def holding(extra: float) -> list[float]:
        # the hold: v is linear in s about rest (no friction at v = 0)
        a = steady([0.0] * N_CHANNELS, False, extra=extra)
        b = steady([0.02] * N_CHANNELS, False, extra=extra)
        return [-a[n] * 0.02 / (b[n] - a[n]) for n in range(N_CHANNELS)]

    hold = holding(0.0)
    more = holding(LOAD_STEP_N)
    out = [[h] for h in hold]
    lo, hi = TRUTH_SPEEDS_M_S
    for sign, ap in ((1.0, cyl.ap_extend_m2), (-1.0, cyl.ap_retract_m2)):
        g0 = [cyl.ku_m3_per_v_s * p.valve_gain[n] / ap for n in range(N_CHANNELS)]
        s1 = [hold[n] + sign * lo / g0[n] for n in range(N_CHANNELS)]
        s2 = [hold[n] + sign * hi / g0[n] for n in range(N_CHANNELS)]
        v1, v2 = steady(s1, True), steady(s2, True)
        for n in range(N_CHANNELS):
            g = (v2[n] - v1[n]) / (s2[n] - s1[n])
            out[n] += [g, sign * (s1[n] - hold[n]) - abs(v1[n]) / g]
    return [(o[0], o[1], o[3], o[2], o[4], (m - o[0]) / LOAD_STEP_N)
            for o, m in zip(out, more, strict=True)]  # fmt: skip


def truth(config: RigConfig) -> list[LegTruth]:
    """Per leg, the figures of ``config``'s simulated rig (``hal.sim``)."""
    p = config.hal.params
    cyl = p.cylinder
    null = p.valve_null_offset_v or config.valves.null_offset_v
    sg = p.sensor_gain_m_per_v or config.sensors.gain_m_per_v
    so = p.sensor_offset_m or config.sensors.offset_m
    fc = p.friction_n or (cyl.coulomb_friction_n,) * N_CHANNELS
    db = p.valve_deadband_v
    if p.fidelity == "nonlinear":
        wh = hydraulic_frequency_rad_s(cyl, p.hydraulics, rig_io(config).hard_limit_m,
                                       RESONANCE_STROKE_M)  # fmt: skip
        fh = wh / (2.0 * math.pi)
        return [
            LegTruth(
                null[n] + h + math.copysign(db[n], h),
                ge,
                gr,
                fc[n],
                fe,
                fr,
                sg[n],
                so[n],
                p.delay_ticks,
                ls,
                deadband_v=db[n],
                valve_null_v=null[n],
                resonance_hz=fh,
            )
            for n, (h, ge, gr, fe, fr, ls) in enumerate(_nonlinear(config, tuple(fc)))
        ]
    out = []
    for n in range(N_CHANNELS):
        ku = cyl.ku_m3_per_v_s * p.valve_gain[n]
        gains, fric = [], []
        for ap in (cyl.ap_extend_m2, cyl.ap_retract_m2):
            # Ku·u = Ap·v + Kc·P, Ap·P = B·v + F: v = (Ku·u − Kc·F/Ap) / (Ap + Kc·B/Ap)
            gains.append(ku / (ap + cyl.kc_m5_per_n_s * cyl.damping_n_s_per_m / ap))
            fric.append(cyl.kc_m5_per_n_s * fc[n] / (ap * ku))
        out.append(LegTruth(null[n], gains[0], gains[1], fc[n], fric[0], fric[1], sg[n], so[n],
                            p.delay_ticks, deadband_v=db[n], valve_null_v=null[n]))  # fmt: skip
    return out
