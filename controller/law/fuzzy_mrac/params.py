"""One channel's gains of ``fuzzy_mrac`` (``controller.fuzzy_mrac`` of the rig file), its
adaptive parameters' names, seeds and projection bounds (docs/control.md).

Bounds and the reason for each are declared at the field (:mod:`hal.schema`);
the seeds of an adaptation file are checked against the bounds of the gains they seed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from controller.law.bounds import KP_MAX_V_PER_M, NYQUIST_MAX_HZ, WHY_FILTER, WHY_KP
from hal.schema import N_CHANNELS, CrossFieldError, num

__all__ = [
    "ADAPTIVE_NAMES",
    "N_BIAS_RULES",
    "AdaptationSeed",
    "FuzzyMracGains",
    "adaptive_bounds",
    "kff_bounds",
    "seed_problems",
]

_WHY_KFF = "at 1e4 V·s/m a model speed of 1 mm/s alone asks the full 10 V"
_WHY_DIFFERENTIAL = (
    "above 0 so the legs can still differ (the Lyapunov argument needs it); the coupled "
    "platform's yaw and sway reach the legs as those differences, through the valves' leak: "
    "a slow pole the full rate sets oscillating (docs/control.md)"
)
_WHY_DIRECTION = "above 0 so the two directions can still differ (the Lyapunov argument needs it)"


def _differential(default: float, family: str, gain: str) -> Any:
    """A ``*_differential_ratio`` field: the legs' differences' share of ``gain``."""
    doc = f"{family}'s rate on the legs' differences from their mean, as a share of {gain}"
    return num(default, gt=0.0, le=1.0, doc=doc, why=_WHY_DIFFERENTIAL)


def _direction(default: float, pair: str, gain: str) -> Any:
    """A ``*_direction_ratio`` field: the share of ``gain`` the pair's ratio adapts at."""
    doc = f"{pair}'s rate on their ratio (away from the seeds'), as a share of {gain}"
    return num(default, gt=0.0, le=1.0, doc=doc, why=_WHY_DIRECTION)


@dataclass(frozen=True)
class FuzzyMracGains:
    """One channel of the T-S fuzzy model-reference adaptive law (docs/control.md).

    u = sat(u_fb + k⁺·w⁺ + k⁻·w⁻ + Σ μ_i(y)·b_i): a smooth two-rule T-S feedback on the
    model-following error e = y_m − y, adaptive feedforward gains k± per direction on the
    model's velocity led by its acceleration (w = ẏ_m + τ_ff·ÿ_m), adaptive T-S bias
    consequents b_i over the stroke. The seeds (initial values) and bounds of the adaptive
    parameters are part of the rig file. Defaults: tools/tune_control.py on config/sim.yaml.
    """

    kp_v_per_m: float = num(
        4000.0, ge=0.0, le=KP_MAX_V_PER_M, unit="V/m", doc="feedback slope at e = 0", why=WHY_KP
    )
    kp_far_v_per_m: float = num(
        7000.0, ge=0.0, le=KP_MAX_V_PER_M, unit="V/m", doc="slope of the large-|e| rule",
        why=WHY_KP,
    )  # fmt: skip
    far_error_m: float = num(
        0.0001, gt=0.0, le=0.01, unit="m", doc="|e| where the two rules weigh equally",
        why="beyond 10 mm the large-error rule would never act inside the tracking limit",
    )  # fmt: skip
    error_filter_hz: float = num(
        450.0, ge=0.0, le=NYQUIST_MAX_HZ, unit="Hz",
        doc="corner of the low-pass on e that the two feedback rules see (0: none)",
        why=WHY_FILTER,
    )  # fmt: skip
    kd_v_s_per_m: float = num(
        40.0, ge=0.0, le=1e4, unit="V·s/m", doc="feedback on ė",
        why="at 1e4 V·s/m an error rate of 1 mm/s alone is the full 10 V",
    )  # fmt: skip
    edot_filter_hz: float = num(
        32.8, gt=0.0, le=NYQUIST_MAX_HZ, unit="Hz", doc="corner of the two-stage ė low-pass",
        why=WHY_FILTER,
    )  # fmt: skip
    feedforward_lead_s: float = num(0.00774, ge=0.0, le=0.1, unit="s", doc="τ_ff")
    prefilter: bool = True
    prefilter_accel_max_m_s2: float = num(2.0, gt=0.0, le=100.0, unit="m/s²", doc="bound on r̈")
    prefilter_speed_filter_hz: float = num(
        30.0, gt=0.0, le=NYQUIST_MAX_HZ, unit="Hz", doc="corner of the two-stage ṙ low-pass",
        why=WHY_FILTER,
    )  # fmt: skip
    prefilter_accel_filter_hz: float = num(
        10.0, gt=0.0, le=NYQUIST_MAX_HZ, unit="Hz", doc="corner of the r̈ low-pass",
        why=WHY_FILTER,
    )  # fmt: skip
    kff_extend_v_s_per_m: float = num(
        93.3, gt=0.0, le=1e4, unit="V·s/m", doc="seed of k⁺ (Ap1/Ku)", why=_WHY_KFF
    )
    kff_retract_v_s_per_m: float = num(
        47.6, gt=0.0, le=1e4, unit="V·s/m", doc="seed of k⁻ (Ap2/Ku)", why=_WHY_KFF
    )
    kff_bounds_ratio: tuple[float, float] = (0.4, 2.5)
    bias_limit_v: float = num(9.0, gt=0.0, le=10.0, unit="V", doc="|b_i| bound")
    gamma_ff: float = num(
        5.0e6, ge=0.0, le=1e10, unit="V·s/m per m²", doc="adaptation gain of k± (the legs' mean)",
        why="at 1e10 one tick's update at 1 mm of error and 0.1 m/s is already 1 V·s/m",
    )  # fmt: skip
    feedforward_differential_ratio: float = _differential(0.24, "k±", "gamma_ff")
    feedforward_direction_ratio: float = _direction(0.1, "k±", "gamma_ff")
    gamma_bias: float = num(
        21750.0, ge=0.0, le=1e8, unit="V/(m·s)", doc="adaptation gain of b_i (the legs' mean)",
        why="at 1e8 one tick's update at 1 mm of error is already 0.1 V",
    )  # fmt: skip
    bias_differential_ratio: float = _differential(0.1, "b_i", "gamma_bias")
    adaptation_near_ratio: float = num(
        1.0, gt=0.0, le=1.0,
        doc="s at e = 0: Γ is scaled by s(e) = s0 + λ(e)·(1 − s0), the near rule's share (1: none)",
    )  # fmt: skip
    bias_speed_m_s: float = num(
        0.000728, gt=0.0, le=1.0, unit="m/s", doc="w_b: the bias adapts at half rate at this speed"
    )
    bias_hold_s: float = num(
        0.248, ge=0.0, le=10.0, unit="s",
        doc="decay time of the model-speed memory that gates the bias (0: the speed itself)",
    )  # fmt: skip
    sigma_per_s: float = num(0.01, ge=0.0, le=10.0, unit="1/s", doc="σ-modification leakage")
    adaptation_dead_zone_m: float = num(
        0.0, ge=0.0, le=0.01, unit="m",
        doc="k± and k_c± learn from e beyond ±this only (the bias from all of e; 0: no dead zone)",
    )  # fmt: skip
    friction_extend_v: float = num(
        0.92, ge=0.0, le=10.0, unit="V",
        doc="seed of k_c⁺, the volts seal friction costs extending (~Kc·Fc/(Ap1·Ku))",
    )  # fmt: skip
    friction_retract_v: float = num(
        1.79, ge=0.0, le=10.0, unit="V",
        doc="seed of k_c⁻, the volts seal friction costs retracting (~Kc·Fc/(Ap2·Ku))",
    )  # fmt: skip
    friction_limit_v: float = num(4.0, ge=0.0, le=10.0, unit="V", doc="projection: k_c± <= this")
    friction_speed_m_s: float = num(
        0.001, gt=0.0, le=0.1, unit="m/s", doc="w_c: k_c±'s regressor is x/(|x| + w_c)"
    )
    friction_learn_speed_m_s: float = num(
        0.0, ge=0.0, le=1.0, unit="m/s",
        doc="k_c± learn at half rate at this model speed |w|, ρ_c = 1/(1 + (w/this)²): at "
        "speed the friction's and k±'s regressors are nearly one, and k± explain it "
        "(0: at every speed)",
    )  # fmt: skip
    friction_filter_hz: float = num(
        10.0, gt=0.0, le=NYQUIST_MAX_HZ, unit="Hz", doc="corner of the low-pass on c",
        why=WHY_FILTER,
    )  # fmt: skip
    gamma_friction: float = num(
        30000.0, ge=0.0, le=1e8, unit="V/(m·s)", doc="adaptation gain of k_c± (the legs' mean)",
        why="at 1e8 one tick's update at 1 mm of error is already 0.1 V",
    )  # fmt: skip
    friction_differential_ratio: float = _differential(0.0097, "k_c±", "gamma_friction")
    friction_direction_ratio: float = _direction(0.4, "k_c±", "gamma_friction")
    margin_band_hz: float = num(
        5.0, gt=0.0, le=NYQUIST_MAX_HZ, unit="Hz",
        doc="the margin watch's high-pass on the law's own command: what is faster is not motion",
        why=WHY_FILTER,
    )  # fmt: skip
    margin_amplitude_v: float = num(
        2.0, ge=0.0, le=20.0, unit="V",
        doc="a swing of the band's command past ±this counts (0: never back off)",
    )  # fmt: skip
    margin_confirm_swings: int = num(
        6, ge=1, le=100,
        doc="swings at amplitude in a row, each within 0.75/band s of the last, that confirm a "
        "limit cycle (a 10 mm step's ring on config/sim.yaml is up to six)",
    )  # fmt: skip
    margin_period_ratio: float = num(
        10.0, gt=0.0, le=10.0,
        doc="a chain's swings count only while each interval is within ±this share of the one "
        "before (10: effectively any; 0.4 let the 16 Hz / 1-tick grid cell latch OSCILLATION)",
    )  # fmt: skip
    margin_backoff_ratio: float = num(
        0.9, gt=0.0, lt=1.0,
        doc="each swing of a confirmed limit cycle multiplies the feedback scale by this",
    )  # fmt: skip
    margin_min_ratio: float = num(
        0.4, gt=0.0, le=1.0,
        doc="projection: the feedback scale (Kp, Kp_far, Kd, the bias rate) stays at or above this",
    )  # fmt: skip

    def __post_init__(self) -> None:
        for key in ("friction_extend_v", "friction_retract_v"):
            if getattr(self, key) > self.friction_limit_v:
                allowed = f"must be within [0, friction_limit_v] ({self.friction_limit_v:g} V)"
                raise CrossFieldError((key, getattr(self, key), allowed))
        lo, hi = self.kff_bounds_ratio
        if not 0.0 < lo <= 1.0 <= hi:
            allowed = "expected [low, high] with 0 < low <= 1 <= high"
            raise CrossFieldError(("kff_bounds_ratio", [lo, hi], allowed))


N_BIAS_RULES = 3
ADAPTIVE_NAMES: tuple[str, ...] = (
    "kff_extend",
    "kff_retract",
    *(f"bias{i + 1}" for i in range(N_BIAS_RULES)),
    "friction_ext",
    "friction_ret",
)
"""The adaptive parameters of one ``fuzzy_mrac`` leg, in θ and telemetry order: k⁺, k⁻
(V·s/m), the stroke-scheduled bias consequents b_1..b_3 (V), the friction feedforward
k_c⁺, k_c⁻ (V)."""


@dataclass(frozen=True)
class AdaptationSeed:
    """One leg's adaptive parameters of ``fuzzy_mrac`` (saved by ``--save-adaptation``)."""

    kff_extend_v_s_per_m: float = num(gt=0.0, unit="V·s/m")
    kff_retract_v_s_per_m: float = num(gt=0.0, unit="V·s/m")
    bias_v: tuple[float, float, float] = (0.0, 0.0, 0.0)
    friction_v: tuple[float, float] | None = None
    """k_c⁺, k_c⁻ in V (absent: the rig file's friction_extend_v, friction_retract_v)."""

    @classmethod
    def from_row(cls, row: Sequence[float]) -> AdaptationSeed:
        """The seed of one leg's θ in ``ADAPTIVE_NAMES`` order (k±, b_1..b_3, k_c±)."""
        r = [float(x) for x in row]
        return cls(r[0], r[1], (r[2], r[3], r[4]), (r[5], r[6]))

    def row(self, g: FuzzyMracGains) -> list[float]:
        """θ in ``ADAPTIVE_NAMES`` order, k_c± from ``g`` where this seed has none."""
        friction = self.friction_v or (g.friction_extend_v, g.friction_retract_v)
        return [self.kff_extend_v_s_per_m, self.kff_retract_v_s_per_m, *self.bias_v, *friction]


def kff_bounds(g: FuzzyMracGains) -> tuple[tuple[float, float], tuple[float, float]]:
    """The projection bounds of k⁺ and k⁻ (V·s/m): the seeds times ``kff_bounds_ratio``."""
    lo, hi = g.kff_bounds_ratio
    ext, ret = g.kff_extend_v_s_per_m, g.kff_retract_v_s_per_m
    return (lo * ext, hi * ext), (lo * ret, hi * ret)


def adaptive_bounds(g: FuzzyMracGains) -> tuple[list[float], list[float]]:
    """One leg's projection bounds (low, high) in ``ADAPTIVE_NAMES`` order: k±, b_1..b_3,
    k_c±."""
    (elo, ehi), (rlo, rhi) = kff_bounds(g)
    b, c = g.bias_limit_v, g.friction_limit_v
    return [elo, rlo] + [-b] * N_BIAS_RULES + [0.0, 0.0], [ehi, rhi] + [b] * N_BIAS_RULES + [c, c]


def seed_problems(
    seeds: Sequence[AdaptationSeed], gains: Sequence[FuzzyMracGains]
) -> list[tuple[str, Any, str]]:
    """Adaptation seeds outside the bounds of the rig's ``fuzzy_mrac`` gains."""
    problems: list[tuple[str, Any, str]] = []
    if len(seeds) != N_CHANNELS:
        return [("adaptation", len(seeds), f"expected {N_CHANNELS} legs")]
    for n, (seed, g) in enumerate(zip(seeds, gains, strict=True)):
        (elo, ehi), (rlo, rhi) = kff_bounds(g)
        for key, value, lo, hi in (
            ("kff_extend_v_s_per_m", seed.kff_extend_v_s_per_m, elo, ehi),
            ("kff_retract_v_s_per_m", seed.kff_retract_v_s_per_m, rlo, rhi),
        ):
            if not lo <= value <= hi:
                allowed = f"must be within the rig's bounds [{lo:.4g}, {hi:.4g}]"
                problems.append((f"adaptation.channels.{n + 1}.{key}", value, allowed))
        for i, b in enumerate(seed.bias_v):
            if abs(b) > g.bias_limit_v:
                allowed = f"must be within ±bias_limit_v ({g.bias_limit_v:g} V)"
                problems.append((f"adaptation.channels.{n + 1}.bias_v[{i}]", b, allowed))
        for i, k in enumerate(seed.friction_v or ()):
            if not 0.0 <= k <= g.friction_limit_v:
                allowed = f"must be within [0, friction_limit_v] ({g.friction_limit_v:g} V)"
                problems.append((f"adaptation.channels.{n + 1}.friction_v[{i}]", k, allowed))
    return problems
