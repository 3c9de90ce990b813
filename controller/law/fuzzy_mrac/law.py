"""The T-S fuzzy model-reference adaptive law (``controller.law: fuzzy_mrac``, the default).

Per channel, at tick k (r the leg reference, y the measured leg output, m; T the period;
the equations, the Lyapunov argument and the margins are in docs/control.md):

    prefilter  ṙ_c = clip(L_v²·clip₂((r − r⁻)/T), −v_ret, v_ext)
               r̈_c = clip(L_a·(ṙ_c − ṙ_c⁻)/T, ±a_max)
               r̃ = r + (2ζ/ωn)·(ṙ_c + τ_v·r̈_c) + r̈_c/ωn²   (Gm⁻¹ on the feasible part of r)
               (L_v: a first-order low-pass at ``prefilter_speed_filter_hz``, twice; L_a: one
               at ``prefilter_accel_filter_hz``; τ_v: L_v²'s group delay, led back through
               r̈_c; clip₂: to twice the leg speed limits, :data:`FRAME_TICKS`. A setpoint
               staircase, such as a host stream slower than the loop, is not differentiated
               into valve steps)
               known: on a tick given r with its exact ṙ, r̈ (:meth:`known_reference`, a
               built-in motion played by the sequencer, :mod:`controller.loop.preview`) r̃ =
               r + (2ζ/ωn)·ṙ_c + r̈_c/ωn², ṙ_c = ṙ within ±v (beyond: v, r̈_c = 0), r̈_c =
               clip(r̈, ±a_max); a ṙ beyond clip₂'s bounds is a jump (a step motion), ṙ_c =
               r̈_c = 0, and Gm shapes it. The filters' states are set to ṙ_c, r̈_c, so
               filtering takes over bumplessly when the motion ends
    model      y_m, ẏ_m from Gm driven by r̃ (the one :class:`RefModel`), ÿ_m = ωn²(r̃ − y_m)
               − 2ζωn·ẏ_m; so y_m ≈ r wherever r is a motion the legs can follow
    error      e = y_m − y,  ė_f: the difference of e through two first-order low-passes at
               ``edot_filter_hz`` (differenced noise rises with frequency: one stage would
               pass its top octaves, two take them out for the same phase at crossover)
    feedback   u_fb = (1 − λ(e))·Kp·e + λ(e)·Kp_far·e + Kd·ė_f,  λ = ε²/(1 + ε²), ε = e/e_far
               (two T-S rules, smooth: the slope at e = 0 is Kp, bounded everywhere)
    adaptive   w = ẏ_m + τ_ff·ÿ_m,  c = L_c(x/(|x| + w_c)), x = w + τ_c·ÿ_m  (L_c: a
               first-order low-pass at ``friction_filter_hz``, so a halt's fast crossing of
               w = 0 is no valve step; τ_c: its group delay, led back)
               u_ad = k⁺·max(w, 0) + k⁻·min(w, 0) + k_c⁺·max(c, 0) + k_c⁻·min(c, 0)
                      + Σ_i μ_i(y)·b_i
               (μ_i: three triangular sets over the stroke, retracted / mid / extended; c: a
               smooth sign of the model's motion, so k_c± are the volts seal friction costs
               while the leg moves each way: the leak of the pressure Fc/Ap it takes)
    command    u = sat±limit(u_fb + u_ad)
    adaptation θ ← Proj(θ + T·(Γ·(M ⊗ M_d)·φ·g − σ·(θ − θ₀)))   for θ = (k⁺, k⁻, b_1..b_3,
               k_c±), φ = (max(w, 0), min(w, 0), ρ·μ_1..ρ·μ_3, ρ_c·max(c, 0), ρ_c·min(c, 0)),
               ρ_c = 1/(1 + (w/w_f)²), w_f = ``friction_learn_speed_m_s`` (0: ρ_c = 1): at
               speed c is nearly a constant and k±'s w⁺ nearly a multiple of it, so k_c± learn
               where they differ (starts, reversals, slow motion) and k± what moving costs;
               Γ = γ_ff for k±, γ_bias for b_i, γ_friction for k_c±; g = s(e)·e with s = s₀ +
               λ·(1 − s₀), s₀ = ``adaptation_near_ratio`` (λ the feedback's membership; the
               default 1 is no schedule: a rate that rose with |e| overshot a load step, then
               crept back at s₀);
               ρ = 1/(1 + (q/w_b)²) with q = max(|w|, q⁻·e^(−T/τ_h)), the model's speed
               remembered for τ_h = ``bias_hold_s``: the bias learns what holding
               costs (load, leakage, null) once the leg has had time to arrive, not the lag
               of the motion that just ended; the feedforward gains learn what moving costs,
               so the two do not trade errors; skipped while frozen (outside ENGAGED, in
               FAULT: :meth:`freeze`) and on a tick whose command saturated; Proj clips to
               the rig file's bounds.
               M_d (:func:`direction_mixing`) couples each pair k±, k_c± along its seeds'
               ratio: what one direction learns the other learns in proportion, their ratio
               at ``*_direction_ratio`` of the rate. M (:meth:`_adapt`): the six legs adapt
               together, the legs' mean drive at the full rate, each leg's difference from it
               at ``*_differential_ratio`` of it: a change that every leg shares (supply
               pressure, oil temperature, a payload's weight) is learnt fast, while the
               coupled platform's yaw and sway, which reach the legs as differences through
               the leak, are not set oscillating.

θ₀ are the seeds: ``controller.adaptation`` (an adaptation file) or the gains' own seeds;
:meth:`reset` (on engage) puts θ back to them. Plain floats; ``update`` allocates nothing
that outlives it (tests/unit/test_fuzzy_mrac.py measures it).
"""

from __future__ import annotations

import math
from collections.abc import MutableSequence, Sequence

from controller.config.records import RigConfig
from controller.law.filters import law_timing, lowpass_alpha
from controller.law.fuzzy_mrac.params import (
    ADAPTIVE_NAMES,
    N_BIAS_RULES,
    AdaptationSeed,
    FuzzyMracGains,
    adaptive_bounds,
)
from controller.law.refmodel import RefModel
from hal.schema import N_CHANNELS

__all__ = ["FuzzyMracChannels", "bias_memberships", "direction_mixing"]

_CHANNELS = range(N_CHANNELS)
FRAME_TICKS = 2
"""The prefilter's raw difference is clipped to this many ticks' worth of leg speed before its
low-pass: a setpoint that holds for two ticks (a host stream at half the loop rate) is led in
full at any feasible speed, one that holds for four (250 Hz) up to half the speed limit; a
larger jump is a step, not a motion, and only that much of it leads the model (the model
then stays within a millimetre of the leg through a 10 mm step)."""
_PER_LEG = len(ADAPTIVE_NAMES)
_SIXTH = 1.0 / N_CHANNELS
_BAND_STATE = 7


def adaptation_rates(g: FuzzyMracGains, period_s: float) -> list[float]:
    """Γ·T per parameter in :data:`ADAPTIVE_NAMES` order: γ_ff for k±, γ_bias for b_i,
    γ_friction for k_c±."""
    rates = (g.gamma_ff,) * 2 + (g.gamma_bias,) * N_BIAS_RULES + (g.gamma_friction,) * 2
    return [r * period_s for r in rates]


def differential_ratios(g: FuzzyMracGains) -> list[float]:
    """κ per parameter in :data:`ADAPTIVE_NAMES` order: the share of its rate that the legs'
    differences from their mean drive adapt at."""
    ratios = (
        (g.feedforward_differential_ratio,) * 2
        + (g.bias_differential_ratio,) * N_BIAS_RULES
        + (g.friction_differential_ratio,) * 2
    )
    return list(ratios)


def direction_mixing(extend: float, retract: float, ratio: float) -> tuple[float, float, float]:
    """M_d = κ·1 + (1 − κ)·v̂v̂ᵀ as (m₀₀, m₀₁, m₁₁), v̂ the unit vector of the seeds
    (``extend``, ``retract``), κ = ``ratio``: a drive on one direction's parameter moves the
    pair along the seeds' ratio (a valve gain or supply pressure changes both alike; the
    areas that set the ratio do not change) and apart at κ of the rate. Positive definite for
    κ > 0. Seeds both zero: no direction to keep, M_d = 1; one seed zero: that parameter
    learns at κ of the rate (the seeds say it costs nothing)."""
    norm2 = extend * extend + retract * retract
    if norm2 == 0.0:
        return 1.0, 0.0, 1.0
    share = (1.0 - ratio) / norm2
    return (
        ratio + share * extend * extend,
        share * extend * retract,
        ratio + share * retract * retract,
    )


def bias_memberships(y_m: float, half_stroke_m: float) -> tuple[float, float, float]:
    """μ of the retracted, mid and extended sets at stroke ``y_m`` (a partition of unity)."""
    x = y_m / half_stroke_m
    x = 1.0 if x > 1.0 else (-1.0 if x < -1.0 else x)
    if x >= 0.0:
        return 0.0, 1.0 - x, x
    return -x, 1.0 + x, 0.0


class FuzzyMracChannels:
    """The six channels of the adaptive law, gains, state and adaptive parameters per leg.

    ``theta[n]`` is leg n's parameter list in :data:`ADAPTIVE_NAMES` order (k⁺, k⁻ in
    V·s/m, b_1..b_3 in V).
    """

    def __init__(
        self,
        gains: Sequence[FuzzyMracGains],
        wn_rad_s: float,
        zeta: float,
        period_s: float,
        limit_v: Sequence[float],
        *,
        half_stroke_m: float,
        speed_max_m_s: tuple[float, float],
        seeds: Sequence[AdaptationSeed] | None = None,
    ) -> None:
        if seeds is None:
            seeds = [AdaptationSeed(g.kff_extend_v_s_per_m, g.kff_retract_v_s_per_m) for g in gains]
        self.period_s = period_s
        self._inv_t = 1.0 / period_s
        self.model = RefModel(wn_rad_s, zeta, period_s)
        self._model_step = self.model.sample_and_step  # bound once: no per-tick method object
        self.wn2 = wn_rad_s * wn_rad_s
        self.two_zeta_wn = 2.0 * zeta * wn_rad_s
        self.c1 = 2.0 * zeta / wn_rad_s
        self.c2 = 1.0 / self.wn2
        self.v_ext, self.v_ret = speed_max_m_s
        self.frame_speed_m_s = (FRAME_TICKS * self.v_ext, -FRAME_TICKS * self.v_ret)
        self.half_stroke = half_stroke_m
        self.kp = [g.kp_v_per_m for g in gains]
        self.kp_far = [g.kp_far_v_per_m for g in gains]
        self.inv_far = [1.0 / g.far_error_m for g in gains]
        self.kd = [g.kd_v_s_per_m for g in gains]
        self.alpha = [lowpass_alpha(g.edot_filter_hz, period_s) for g in gains]
        self.alpha_p = [
            lowpass_alpha(g.error_filter_hz, period_s) if g.error_filter_hz else 1.0 for g in gains
        ]
        self.lead = [g.feedforward_lead_s for g in gains]
        self.prefilter = [g.prefilter for g in gains]
        self.a_max = [g.prefilter_accel_max_m_s2 for g in gains]
        self.alpha_v = [lowpass_alpha(g.prefilter_speed_filter_hz, period_s) for g in gains]
        self.alpha_a = [lowpass_alpha(g.prefilter_accel_filter_hz, period_s) for g in gains]
        # the ṙ filter's group delay (two stages and the half tick of the difference), led
        # back through r̈: r̃ = r + c1·(ṙ_c + τ_v·r̈_c) + c2·r̈_c
        tau_v = [period_s * (2.0 * (1.0 - a) / a + 0.5) for a in self.alpha_v]
        self.c_acc = [self.c1 * t + self.c2 for t in tau_v]
        self.direction_ff = [
            direction_mixing(g.kff_extend_v_s_per_m, g.kff_retract_v_s_per_m,
                             g.feedforward_direction_ratio)
            for g in gains
        ]  # fmt: skip
        self.direction_c = [
            direction_mixing(g.friction_extend_v, g.friction_retract_v, g.friction_direction_ratio)
            for g in gains
        ]
        self._drive = [[0.0] * _PER_LEG for _ in _CHANNELS]
        """Per leg, this tick's adaptation drive of each parameter (the regressor times the error,
        mixed across the two directions); 0 for a leg not adapting."""
        self._adapting = [False] * N_CHANNELS
        """Per leg, whether it adapts this tick (its command did not saturate)."""
        self.stroke_ratio = [0.0] * N_CHANNELS
        """Per leg, this tick's y/half-stroke, clipped to ±1 (the bias sets' input)."""
        self.rho = [0.0] * N_CHANNELS
        self.u_fb_v = [0.0] * N_CHANNELS
        self.gate_m = [0.0] * N_CHANNELS
        """Per leg, the adaptation's error signal s(e)·e of this tick (m), before the scale."""
        self.near = [g.adaptation_near_ratio for g in gains]
        self.dead_zone_m = [g.adaptation_dead_zone_m for g in gains]
        """Per leg, the dead zone on the k± and k_c± drive (m of s(e)·e)."""
        self.inv_wb = [1.0 / g.bias_speed_m_s for g in gains]
        self.hold_decay = [math.exp(-period_s / g.bias_hold_s) if g.bias_hold_s else 0.0
                           for g in gains]  # fmt: skip
        self.inv_wc = [1.0 / g.friction_speed_m_s for g in gains]
        self.inv_wf = [1.0 / g.friction_learn_speed_m_s if g.friction_learn_speed_m_s else 0.0
                       for g in gains]  # fmt: skip
        """Per leg, 1/w_f: k_c± learn at ρ_c = 1/(1 + (w/w_f)²) of their rate (0: at all)."""
        self.alpha_c = [lowpass_alpha(g.friction_filter_hz, period_s) for g in gains]
        self.c_filtered = [0.0] * N_CHANNELS
        # L_c's group delay, (1 − a)/a ticks, led back through ÿ_m
        self.tau_c = [period_s * (1.0 - a) / a for a in self.alpha_c]
        self.lo: list[list[float]] = []
        self.hi: list[list[float]] = []
        for g in gains:
            lo, hi = adaptive_bounds(g)
            self.lo.append(lo)
            self.hi.append(hi)
        self.theta0 = [s.row(g) for s, g in zip(seeds, gains, strict=True)]
        # θ ← θ·(1 − σT) + σT·θ₀ + Γ(1 − κ)T·mean(d) + ΓκT·d: the update's factors, once
        self.keep, self.pull, self.gain_mean, self.gain_own = [], [], [], []
        for g, t0 in zip(gains, self.theta0, strict=True):
            sigma_t = g.sigma_per_s * period_s
            self.keep.append(1.0 - sigma_t)
            self.pull.append([sigma_t * x for x in t0])
            rates, ratios = adaptation_rates(g, period_s), differential_ratios(g)
            self.gain_mean.append([r * (1.0 - k) for r, k in zip(rates, ratios, strict=True)])
            self.gain_own.append([r * k for r, k in zip(rates, ratios, strict=True)])
        self.theta = [list(t) for t in self.theta0]
        self.hp_a = [math.exp(-2.0 * math.pi * g.margin_band_hz * period_s) for g in gains]
        self.margin_amp = [g.margin_amplitude_v if g.margin_amplitude_v > 0.0 else math.inf
                           for g in gains]  # fmt: skip
        self.margin_gap = [0.75 / g.margin_band_hz / period_s for g in gains]
        self.margin_confirm = [float(g.margin_confirm_swings) for g in gains]
        self.period_lo = [1.0 - g.margin_period_ratio for g in gains]
        self.period_hi = [1.0 + g.margin_period_ratio for g in gains]
        self.backoff = [g.margin_backoff_ratio for g in gains]
        self.scale_min = [g.margin_min_ratio for g in gains]
        self.feedback_scale = [1.0] * N_CHANNELS
        """Per leg, the margin watch's factor on Kp, Kp_far, Kd and the bias rate (1: as
        configured). It only falls, and :meth:`reset` keeps it: what this rig's valve and
        delay allow, measured (docs/control.md, "Margins that survive real valves")."""
        self._band = [[0.0, 0.0, 0.0, 0.0, 1e9, 0.0, 0.0] for _ in _CHANNELS]
        """Per leg: the last command, the high-pass's two stages, the sign of the last swing at
        amplitude, ticks since it, swings in the chain it ends, ticks between it and the one
        before."""
        self.limit = [float(v) for v in limit_v]
        self.ym_m = [0.0] * N_CHANNELS
        self.tracked_m = self.ym_m
        self.e_m = [0.0] * N_CHANNELS
        self.e_filtered_m = [0.0] * N_CHANNELS
        self.edot_m_s = [0.0] * N_CHANNELS
        self.edot1_m_s = [0.0] * N_CHANNELS
        self.r_prev_m = [0.0] * N_CHANNELS
        self.rdot_prev_m_s = [0.0] * N_CHANNELS
        self.rdot1_m_s = [0.0] * N_CHANNELS
        self.rdot2_m_s = [0.0] * N_CHANNELS
        self.rddot_m_s2 = [0.0] * N_CHANNELS
        self.known = [0.0]
        """1.0 on a tick whose reference came with its derivatives (:meth:`known_reference`);
        the prefilter clears it."""
        self.known_r_m = [0.0] * N_CHANNELS
        self.known_v_m_s = [0.0] * N_CHANNELS
        self.known_a_m_s2 = [0.0] * N_CHANNELS
        self.r_model_m = [0.0] * N_CHANNELS
        self.w_m_s = [0.0] * N_CHANNELS
        self.a_m_s2 = [0.0] * N_CHANNELS
        self.moved_m_s = [0.0] * N_CHANNELS
        self._state_at_rest = (
            self.e_m, self.e_filtered_m, self.edot_m_s, self.edot1_m_s, self.rdot_prev_m_s,
            self.rdot1_m_s, self.rdot2_m_s, self.rddot_m_s2, self.w_m_s, self.a_m_s2,
            self.moved_m_s, self.c_filtered,
        )  # fmt: skip
        """The per-channel filter and memory states that :meth:`reset` puts to 0."""
        self.frozen = True
        self._bind_passes()

    def _bind_passes(self) -> None:
        """What each pass of :meth:`update` reads, as one tuple a pass (one attribute load and
        an unpack a tick instead of a load per name). The lists are updated in place, never
        rebound; the numbers are fixed at construction."""
        fv_ext, fv_ret = self.frame_speed_m_s
        self._prefilter_of = (
            self._inv_t, self.c1, self.c_acc, self.wn2, self.two_zeta_wn, self.v_ext,
            -self.v_ret, fv_ext, fv_ret, self.r_prev_m, self.rdot_prev_m_s, self.r_model_m,
            self.w_m_s, self.a_m_s2, self.model.y_m, self.model.v_m_s, self.prefilter,
            self.a_max, self.lead, self.alpha_v, self.alpha_a, self.rdot1_m_s, self.rdot2_m_s,
            self.rddot_m_s2, self.known, self.known_r_m, self.known_v_m_s, self.known_a_m_s2,
            self.c2,
        )  # fmt: skip
        self._feedback_of = (
            self._inv_t, self.ym_m, self.e_m, self.edot_m_s, self.edot1_m_s, self.e_filtered_m,
            self.kp, self.kp_far, self.inv_far, self.kd, self.alpha, self.alpha_p, self.near,
            self.feedback_scale, self.u_fb_v, self.gate_m,
        )  # fmt: skip
        self._feedforward_of = (
            self.w_m_s, self.a_m_s2, self.theta, self.half_stroke, self.limit, self.moved_m_s,
            self.hold_decay, self.inv_wb, self.inv_wc, self.c_filtered, self.alpha_c,
            self.tau_c, self.u_fb_v, self.stroke_ratio, self.rho, self._adapting,
            self.feedback_scale, self._band, self.hp_a, self.margin_amp, self.margin_gap,
            self.margin_confirm, self.backoff, self.scale_min, self.period_lo, self.period_hi,
        )  # fmt: skip
        self._adapt_of = (
            self._drive, self._adapting, self.w_m_s, self.c_filtered, self.stroke_ratio,
            self.rho, self.gate_m, self.feedback_scale, self.direction_ff, self.direction_c,
            self.theta, self.lo, self.hi, self.keep, self.pull, self.gain_mean, self.gain_own,
            self.dead_zone_m, self.inv_wf,
        )  # fmt: skip

    @classmethod
    def from_config(cls, config: RigConfig) -> FuzzyMracChannels:
        c = config.controller
        return cls(
            c.channel_gains["fuzzy_mrac"],
            *law_timing(config),
            half_stroke_m=config.stroke.soft_limit_m,
            speed_max_m_s=(config.motion.extend_speed_max_m_s, config.motion.retract_speed_max_m_s),
            seeds=c.adaptation if c.adaptation_law == "fuzzy_mrac" else None,
        )

    # ---- not real-time -------------------------------------------------------------------

    def reset(self, y_m: Sequence[float]) -> None:
        """Start from rest at the measured ``y_m`` with θ = θ₀ (bumpless: u = u_ad(θ₀))."""
        self.model.reset(y_m)
        for n in _CHANNELS:
            self.ym_m[n] = self.r_prev_m[n] = float(y_m[n])
            for state in self._state_at_rest:
                state[n] = 0.0
            self.theta[n][:] = self.theta0[n]
            self._band[n][:] = [0.0] * _BAND_STATE
            self._band[n][4] = 1e9

    def seeds(self) -> tuple[AdaptationSeed, ...]:
        """The current adaptive parameters as six seeds (what ``--save-adaptation`` writes)."""
        return tuple(AdaptationSeed.from_row(t) for t in self.theta)

    # ---- real time -----------------------------------------------------------------------

    def freeze(self, frozen: bool) -> None:
        """Hold the adaptive parameters (True: outside ENGAGED, in FAULT). RT safe."""
        self.frozen = frozen

    def adaptation_into(self, out: MutableSequence[float], start: int) -> None:
        """The 6 × 7 adaptive parameters, leg-major, from ``out[start]``. RT safe."""
        i = start
        for t in self.theta:
            for value in t:
                out[i] = value
                i += 1

    def known_reference(
        self, r_m: Sequence[float], rdot_m_s: Sequence[float], rddot_m_s2: Sequence[float]
    ) -> None:
        """The next :meth:`update`'s reference with its exact speed and acceleration (a known
        motion, :mod:`controller.loop.preview`): the prefilter takes ``r_m`` and these instead
        of the r passed to update and its filtered differences, for that one tick. RT safe."""
        self.known_r_m[:] = r_m
        self.known_v_m_s[:] = rdot_m_s
        self.known_a_m_s2[:] = rddot_m_s2
        self.known[0] = 1.0

    def update(
        self, r_m: Sequence[float], y_m: Sequence[float], out_u_v: MutableSequence[float]
    ) -> None:
        """One tick of all six channels; writes the saturated valve commands (V). RT safe.

        The passes, each over the six legs: the prefilter (r̃ and the model's w, ÿ_m), the
        reference model, the feedback (e, ė, u_fb), the feedforward and the command (u_ad,
        u, the margin watch on u), and the adaptation (the drive, then θ)."""
        self._prefilter(r_m)
        self._model_step(self.r_model_m, self.ym_m)
        self._feedback(y_m)
        self._feedforward(y_m, out_u_v)
        if not self.frozen:
            self._adapt()

    def _prefilter(self, r_m: Sequence[float]) -> None:
        """r̃ = r + c1·ṙ_c + c_acc·r̈_c per leg (Gm⁻¹ on the feasible part of r) into
        ``r_model_m``; the model's ÿ_m and w = ẏ_m + τ_ff·ÿ_m (before it steps) into
        ``a_m_s2``, ``w_m_s``. RT safe."""
        (
            inv_t,
            c1,
            c_acc,
            wn2,
            tzw,
            v_ext,
            v_ret,
            fv_ext,
            fv_ret,
            rp,
            rdp,
            rm,
            w_out,
            a_out,
            model_y,
            model_v,
            prefilter,
            a_max,
            lead,
            av,
            aa,
            rd1,
            rd2,
            rdd_f,
            known,
            rk,
            vk,
            ak,
            c2,
        ) = self._prefilter_of
        exact = known[0] != 0.0
        known[0] = 0.0
        for n in _CHANNELS:
            r = r_m[n]
            if exact:
                r = rk[n]
                rd = vk[n]
                if rd > fv_ext or rd < fv_ret:  # a jump (a step motion): the model shapes it
                    rd = 0.0
                    rdd = 0.0
                elif rd > v_ext:
                    rd = v_ext
                    rdd = 0.0
                elif rd < v_ret:
                    rd = v_ret
                    rdd = 0.0
                else:  # ṙ rises at most a_max a tick: a motion may start at speed (a sine)
                    am = a_max[n]
                    rdd = ak[n]
                    rdd = am if rdd > am else (-am if rdd < -am else rdd)
                    rise = am / inv_t
                    prev = rdp[n]
                    if rd > prev + rise:
                        rd = prev + rise
                        rdd = am
                    elif rd < prev - rise:
                        rd = prev - rise
                        rdd = -am
                rd1[n] = rd
                rd2[n] = rd
                rdd_f[n] = rdd
                rp[n], rdp[n] = r, rd
                if prefilter[n]:
                    r = r + c1 * rd + c2 * rdd
            elif prefilter[n]:
                a = av[n]
                rd = (r - rp[n]) * inv_t
                rd = fv_ext if rd > fv_ext else (fv_ret if rd < fv_ret else rd)
                rd = rd1[n] = rd1[n] + a * (rd - rd1[n])
                rd = rd2[n] = rd2[n] + a * (rd - rd2[n])
                rd = v_ext if rd > v_ext else (v_ret if rd < v_ret else rd)
                rdd = rdd_f[n] = rdd_f[n] + aa[n] * ((rd - rdp[n]) * inv_t - rdd_f[n])
                am = a_max[n]
                rdd = am if rdd > am else (-am if rdd < -am else rdd)
                rp[n], rdp[n] = r, rd
                r = r + c1 * rd + c_acc[n] * rdd
            rm[n] = r
            vm = model_v[n]
            am = a_out[n] = wn2 * (r - model_y[n]) - tzw * vm
            w_out[n] = vm + lead[n] * am

    def _feedback(self, y_m: Sequence[float]) -> None:
        """e = y_m − y, ė_f (two low-passes), the two T-S rules' λ and u_fb (times the margin
        scale) into ``u_fb_v``; the adaptation's error gate s(e)·e into ``gate_m``. RT safe."""
        (
            inv_t,
            ym,
            ep,
            ed,
            ed1,
            ef,
            kp,
            kp_far,
            inv_far,
            kd,
            alpha,
            alpha_p,
            near,
            scale,
            u_fb,
            gate,
        ) = self._feedback_of
        for n in _CHANNELS:
            e = ym[n] - y_m[n]
            a = alpha[n]
            edot = ed1[n] = ed1[n] + a * ((e - ep[n]) * inv_t - ed1[n])
            edot = ed[n] = ed[n] + a * (edot - ed[n])
            ep[n] = e
            e_p = ef[n] = ef[n] + alpha_p[n] * (e - ef[n])
            x = e_p * inv_far[n]
            lam = x * x / (1.0 + x * x)
            u_fb[n] = (((1.0 - lam) * kp[n] + lam * kp_far[n]) * e_p + kd[n] * edot) * scale[n]
            gate[n] = e * (near[n] + lam * (1.0 - near[n]))

    def _feedforward(self, y_m: Sequence[float], out_u_v: MutableSequence[float]) -> None:
        """The regressor φ (w± of ``w_m_s``, the bias sets μ_i of y/half-stroke, kept in
        ``stroke_ratio``, the friction sign c± of ``c_filtered``), ρ into ``rho``, and
        u = sat±limit(u_fb + θ·φ) into ``out_u_v``; a saturated
        leg does not adapt this tick. The margin watch then runs the command through the
        band high-pass and counts its swings: each swing of a confirmed limit cycle lowers
        the leg's feedback scale (from the next tick's feedback on). RT safe."""
        (
            w_out,
            a_out,
            theta,
            half,
            limit,
            moved,
            decay,
            inv_wb,
            inv_wc,
            cf,
            alpha_c,
            tau_c,
            u_fb,
            stroke,
            rho_all,
            adapting,
            scale,
            band,
            hp_a,
            amp_all,
            gap_all,
            confirm,
            backoff,
            scale_min,
            period_lo,
            period_hi,
        ) = self._feedforward_of
        for n in _CHANNELS:
            w = w_out[n]
            c = (w + tau_c[n] * a_out[n]) * inv_wc[n]
            c = c / (1.0 + c) if c > 0.0 else c / (1.0 - c)
            c = cf[n] = cf[n] + alpha_c[n] * (c - cf[n])
            wp = w if w > 0.0 else 0.0
            wn = w - wp
            speed = wp - wn
            q = moved[n] * decay[n]
            q = moved[n] = speed if speed > q else q
            q *= inv_wb[n]
            rho_all[n] = 1.0 / (1.0 + q * q)
            s = y_m[n] / half
            s = 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
            if s >= 0.0:
                m0, m1, m2 = 0.0, 1.0 - s, s
            else:
                m0, m1, m2 = -s, 1.0 + s, 0.0
            cp = c if c > 0.0 else 0.0
            cn = c - cp
            stroke[n] = s
            th = theta[n]
            u = u_fb[n]
            u += th[0] * wp + th[1] * wn + th[2] * m0 + th[3] * m1 + th[4] * m2
            u += th[5] * cp + th[6] * cn
            lim = limit[n]
            if u > lim:
                u = lim
                adapting[n] = False
            elif u < -lim:
                u = -lim
                adapting[n] = False
            else:
                adapting[n] = True
            out_u_v[n] = u
            x = band[n]
            a = hp_a[n]
            h1 = a * (x[1] + u - x[0])
            h = a * (x[2] + h1 - x[1])
            x[0] = u
            x[1] = h1
            x[2] = h
            since = x[4] = x[4] + 1.0
            if (h > amp_all[n] and x[3] <= 0.0) or (h < -amp_all[n] and x[3] >= 0.0):
                x[3] = 1.0 if h > 0.0 else -1.0
                last = x[6]
                if since <= gap_all[n] and (
                    x[5] < 2.0 or (since >= period_lo[n] * last and since <= period_hi[n] * last)
                ):
                    x[5] += 1.0
                    if x[5] >= confirm[n]:
                        sc = scale[n] * backoff[n]
                        scale[n] = sc if sc > scale_min[n] else scale_min[n]
                else:
                    x[5] = 1.0
                x[6] = since
                x[4] = 0.0

    def _adapt(self) -> None:
        """θ ← Proj(θ + T·(Γ·(M ⊗ 1)·d − σ·(θ − θ₀))) for the legs adapting this tick (not
        saturated), d = M_d·(φ·g) each such leg's drive: g = s(e)·e·scale, φ this tick's
        regressor (ρ on the bias sets, ρ_c on the friction's) rebuilt from the feedforward's
        state, M_d the directions' mixing. M = κ·1 + (1 − κ)·(1/6)·11ᵀ per parameter (κ its
        ``*_differential_ratio``): the legs' mean drive at the full rate, each leg's
        difference from it at κ of it. M is symmetric positive definite, so with one Γ and κ
        for all legs the Lyapunov argument holds with Γ·M for Γ (docs/control.md; channel
        overrides of them make it approximate). RT safe."""
        (
            drive,
            adapting,
            w_out,
            cf,
            stroke,
            rho_all,
            gate,
            scale,
            dir_ff,
            dir_c,
            theta,
            lo_all,
            hi_all,
            keep_all,
            pull_all,
            gain_mean,
            gain_own,
            dead_zone,
            inv_wf,
        ) = self._adapt_of
        s0 = s1 = s2 = s3 = s4 = s5 = s6 = 0.0  # the drives' sums over the legs, in leg order
        for n in _CHANNELS:
            if not adapting[n]:
                continue
            d = drive[n]
            g = gate[n] * scale[n]
            gd, dz = gate[n], dead_zone[n]
            gz = (gd - dz if gd > dz else (gd + dz if gd < -dz else 0.0)) * scale[n]
            w = w_out[n]
            wp = w if w > 0.0 else 0.0
            x0 = gz * wp
            x1 = gz * (w - wp)
            m00, m01, m11 = dir_ff[n]
            v = d[0] = m00 * x0 + m01 * x1
            s0 += v
            v = d[1] = m01 * x0 + m11 * x1
            s1 += v
            g_rho = g * rho_all[n]
            x = stroke[n]
            if x >= 0.0:
                v = d[2] = g_rho * 0.0
                s2 += v
                v = d[3] = g_rho * (1.0 - x)
                s3 += v
                v = d[4] = g_rho * x
                s4 += v
            else:
                v = d[2] = g_rho * -x
                s2 += v
                v = d[3] = g_rho * (1.0 + x)
                s3 += v
                v = d[4] = g_rho * 0.0
                s4 += v
            c = cf[n]
            cp = c if c > 0.0 else 0.0
            q = w * inv_wf[n]
            gzc = gz / (1.0 + q * q)
            x0 = gzc * cp
            x1 = gzc * (c - cp)
            m00, m01, m11 = dir_c[n]
            v = d[5] = m00 * x0 + m01 * x1
            s5 += v
            v = d[6] = m01 * x0 + m11 * x1
            s6 += v
        m0, m1, m2, m3 = s0 * _SIXTH, s1 * _SIXTH, s2 * _SIXTH, s3 * _SIXTH
        m4, m5, m6 = s4 * _SIXTH, s5 * _SIXTH, s6 * _SIXTH
        # Unrolled over the seven parameters: a for loop's iterator allocates, and a while loop
        # over them cost 1.2 µs more a tick (median, bench control's inputs, five runs).
        for n in _CHANNELS:
            if not adapting[n]:
                continue
            th, lo, hi, d, pull = theta[n], lo_all[n], hi_all[n], drive[n], pull_all[n]
            a, b, keep = gain_mean[n], gain_own[n], keep_all[n]
            v = th[0] * keep + pull[0] + a[0] * m0 + b[0] * d[0]
            th[0] = hi[0] if v > hi[0] else (lo[0] if v < lo[0] else v)
            v = th[1] * keep + pull[1] + a[1] * m1 + b[1] * d[1]
            th[1] = hi[1] if v > hi[1] else (lo[1] if v < lo[1] else v)
            v = th[2] * keep + pull[2] + a[2] * m2 + b[2] * d[2]
            th[2] = hi[2] if v > hi[2] else (lo[2] if v < lo[2] else v)
            v = th[3] * keep + pull[3] + a[3] * m3 + b[3] * d[3]
            th[3] = hi[3] if v > hi[3] else (lo[3] if v < lo[3] else v)
            v = th[4] * keep + pull[4] + a[4] * m4 + b[4] * d[4]
            th[4] = hi[4] if v > hi[4] else (lo[4] if v < lo[4] else v)
            v = th[5] * keep + pull[5] + a[5] * m5 + b[5] * d[5]
            th[5] = hi[5] if v > hi[5] else (lo[5] if v < lo[5] else v)
            v = th[6] * keep + pull[6] + a[6] * m6 + b[6] * d[6]
            th[6] = hi[6] if v > hi[6] else (lo[6] if v < lo[6] else v)
