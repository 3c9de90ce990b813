"""The commissioning fits: from one test's samples to identified figures with uncertainties.

Pure numpy on arrays of one leg (time s, measured stroke m, valve command V, reference m),
no loop, no rig: the same code judges a lockstep run and a real one. Every result is an
:class:`Estimate` (value and one-σ uncertainty, in SI units).

- :func:`hold_command`: the mean command while the leg holds still and unloaded, the valve's
  null as the loop sees it (u = 0 flows nothing once it is added to ``valves.null_offset_v``).
- :func:`steady_speed` and :func:`velocity_levels`: the leg's speed at constant commands,
  by least squares on the stroke over the same late part of every level's run (so a
  transient that scales with the speed cancels), and the line through them: the velocity
  gain (m/(V·s)) and the friction as the command it costs (V).
- :func:`velocity_line`: the same from ramps of the command (kept for a fast rig; on one
  whose leg drags the platform through the leakage its lag makes ramps useless).
- :func:`response`: a multisine's transfer function at its own frequencies (projection of
  whole periods, trends removed).
- :func:`plant_fit`: K·e^(−jωτ)·S(jω)/(jω·(1 + jω/p)·R(jω)) fitted to the open-loop
  response, S the valve's data-sheet second order, R the hydraulic resonance's: R from the
  magnitude, then the lag τ from the phase left over; τ minus the zero-order hold's half
  period is the I/O delay.
- :func:`bandwidth_hz`: where |T| falls below 1/√2 for good (log-log interpolation);
  :func:`bandwidth` with its σ.
- :func:`breakaway`: when a leg at rest starts to move on a slow ramp of its command.
- :func:`ramp_band`: the valve's deadband and null from slow ramps through null: the leg's
  speed against the command, a flat band between two lines.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Estimate",
    "PlantFit",
    "RampBand",
    "VelocityLine",
    "at_home",
    "bandwidth",
    "bandwidth_hz",
    "breakaway",
    "delay_from_force",
    "hold_command",
    "phase_margin_deg",
    "plant_fit",
    "ramp_band",
    "response",
    "speeds",
    "stability_margins",
    "steady_speed",
    "two_levels",
    "velocity_levels",
    "velocity_line",
]


@dataclass(frozen=True)
class Estimate:
    """An identified figure: ``value`` ± ``sigma`` (one standard deviation), SI units."""

    value: float
    sigma: float

    def scaled(self, factor: float) -> Estimate:
        return Estimate(self.value * factor, abs(self.sigma * factor))

    def as_dict(self) -> dict[str, float]:
        return {"value": self.value, "sigma": self.sigma}


def _blocks_mean(x: np.ndarray, blocks: int = 5) -> Estimate:
    """The mean and the standard error from the spread of ``blocks`` block means (the samples
    of a closed loop are correlated; whole blocks much longer than its time constants are not)."""
    parts = np.array_split(np.asarray(x, dtype=float), blocks)
    means = np.array([p.mean() for p in parts if len(p)])
    sigma = float(means.std(ddof=1) / math.sqrt(len(means))) if len(means) > 1 else math.nan
    return Estimate(float(np.mean(x)), sigma)


def hold_command(u_v: np.ndarray) -> Estimate:
    """The mean valve command (V) over a hold, with its standard error."""
    return _blocks_mean(u_v)


def speeds(t_s: np.ndarray, y_m: np.ndarray, half: int = 10) -> np.ndarray:
    """The local slope of y (m/s) by a least-squares line over ±``half`` samples (NaN at the
    ends): a 1 kHz stroke's noise differentiated sample by sample would drown the speed."""
    n = len(y_m)
    out = np.full(n, math.nan)
    w = 2 * half + 1
    if n < w:
        return out
    k = np.arange(-half, half + 1, dtype=float)
    h = float(np.median(np.diff(t_s)))
    kernel = k[::-1] / (np.sum(k * k) * h)
    out[half : n - half] = np.convolve(y_m, kernel, mode="valid")
    return out


@dataclass(frozen=True)
class VelocityLine:
    """One direction's v = gain·(u − friction·sign): ``gain_m_v_s`` (m/(V·s), > 0),
    ``friction_v`` (the command it takes to move at all, V, ≥ 0 on either direction),
    ``breakaway_v`` (the smallest |u| at which the leg moved on the ramp up),
    ``nonlinearity`` (the largest deviation of the binned speed from the line, over the
    largest speed), ``samples`` the number of samples fitted (``u_v``, lagged, and
    ``v_m_s``), ``lag_s`` the flow lag fitted. ``friction_v`` is measured from the ramps'
    start command; :func:`null_from_lines` moves it to the null."""

    gain: Estimate
    friction_v: Estimate
    breakaway_v: float
    nonlinearity: float
    samples: int
    u_v: np.ndarray
    v_m_s: np.ndarray
    lag_s: float = 0.0


def _line(u: np.ndarray, v: np.ndarray) -> tuple[float, float]:
    a, b = np.polyfit(u, v, 1)
    return float(a), float(b)


def lagged(u: np.ndarray, lag_s: float, period_s: float) -> np.ndarray:
    """``u`` through a first-order lag of ``lag_s`` (from its first value)."""
    if lag_s <= 0.0:
        return u
    a = 1.0 - math.exp(-period_s / lag_s)
    out = np.empty_like(u)
    acc = float(u[0])
    for k, x in enumerate(u):
        acc += a * (x - acc)
        out[k] = acc
    return out


LAGS_S = tuple(float(x) for x in np.geomspace(0.005, 3.0, 40))
"""The flow lag a leg's speed follows its command with (the leakage against the moved mass,
Mt·Kc/Ap², 10-100 ms here), fitted from this grid."""


def velocity_line(
    ramps: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
    sign: float,
    moving_m_s: float,
) -> VelocityLine:
    """Fit one direction (``sign`` +1 extend, −1 retract) from its ramps, each (t, y, u) with
    u relative to the leg's hold command; samples moving faster than ``moving_m_s`` that way.

    The speed follows the command through the leg's flow lag, fitted first (the lag of
    :data:`LAGS_S` whose line leaves the least residual), so the ramp up and the ramp down
    give one line. The uncertainty of the gain and the friction is half the difference
    between the ramps up and down combined with the line's own standard error."""
    t0, _, _ = ramps[0]
    h = float(np.median(np.diff(t0)))
    best = None
    for lag in LAGS_S:
        us, vs, per_ramp = [], [], []
        breakaway = math.nan
        for k, (t, y, u) in enumerate(ramps):
            v = speeds(t, y)
            uf = lagged(u, lag, h)
            keep = np.isfinite(v) & (sign * v > moving_m_s) & (sign * uf > 0)
            if k == 0 and keep.any():
                breakaway = float(abs(u[np.argmax(keep)]))
            if keep.sum() >= 20:
                per_ramp.append(_line(uf[keep], v[keep]))
            us.append(uf[keep])
            vs.append(v[keep])
        u, v = np.concatenate(us), np.concatenate(vs)
        if len(u) < 40:
            continue
        (a, b), cov = np.polyfit(u, v, 1, cov=True)
        rss = float(np.mean((v - (a * u + b)) ** 2))
        if best is None or rss < best[0]:
            best = (rss, lag, a, b, cov, per_ramp, breakaway, u, v)
    if best is None:
        nan = Estimate(math.nan, math.nan)
        return VelocityLine(nan, nan, math.nan, math.nan, 0, np.empty(0), np.empty(0), math.nan)
    _, lag, a, b, cov, per_ramp, breakaway, u, v = best
    friction = -b / a * sign
    sa = math.sqrt(max(cov[0, 0], 0.0))
    sf = math.sqrt(max(cov[1, 1], 0.0)) / abs(a)
    if len(per_ramp) == 2:
        (a1, b1), (a2, b2) = per_ramp
        sa = math.hypot(sa, (a1 - a2) / 2.0)
        sf = math.hypot(sf, (-b1 / a1 + b2 / a2) / 2.0)
    edges = np.linspace(u.min(), u.max(), 9)
    worst = 0.0
    for lo, hi in itertools.pairwise(edges):
        inside = (u >= lo) & (u <= hi)
        if inside.sum() >= 5:
            worst = max(worst, abs(float(np.mean(v[inside] - (a * u[inside] + b)))))
    nonlin = worst / float(np.max(np.abs(v)))
    return VelocityLine(
        Estimate(float(a), sa),
        Estimate(float(friction), sf),
        breakaway,
        nonlin,
        len(u),
        u,
        v,
        lag,
    )


def steady_speed(t_s: np.ndarray, y_m: np.ndarray, from_s: float) -> Estimate:
    """The slope of ``y_m`` (m/s) by least squares over the samples ``from_s`` after the
    first and later, with its standard error from the residual (white noise assumed: a lower
    bound when the residual is the leg's own ripple)."""
    t = np.asarray(t_s, dtype=float)
    keep = t - t[0] >= from_s
    t, y = t[keep], np.asarray(y_m, dtype=float)[keep]
    if len(t) < 10:
        return Estimate(math.nan, math.nan)
    tc = t - t.mean()
    slope = float(np.dot(tc, y - y.mean()) / np.dot(tc, tc))
    res = y - y.mean() - slope * tc
    sigma = float(np.sqrt(np.dot(res, res) / (len(t) - 2) / np.dot(tc, tc)))
    return Estimate(slope, sigma)


def velocity_levels(u_v: Sequence[float], v: Sequence[Estimate], sign: float) -> VelocityLine:
    """One direction's line v = gain·(u − sign·friction) through its levels (constant
    commands ``u_v`` relative to the hold command, their steady speeds ``v``): the gain from
    a weighted least-squares line, the friction its command intercept, σ from the speeds'."""
    u = np.asarray(u_v, dtype=float)
    vs = np.array([e.value for e in v])
    sv = np.array([max(e.sigma, 1e-9) for e in v])
    nan = Estimate(math.nan, math.nan)
    if len(u) < 2 or not np.all(np.isfinite(vs)) or np.ptp(u) <= 0.0:
        return VelocityLine(nan, nan, math.nan, math.nan, len(u), u, vs, math.nan)
    w = 1.0 / sv**2
    A = np.vstack([u, np.ones_like(u)]).T
    cov = np.linalg.inv(A.T @ (A * w[:, None]))
    a, b = cov @ (A.T @ (w * vs))
    friction = -b / a * sign
    sf = math.sqrt(max(cov[1, 1], 0.0)) / abs(a)
    worst = float(np.max(np.abs(vs - (a * u + b)))) if len(u) > 2 else math.nan
    return VelocityLine(
        Estimate(float(a), math.sqrt(max(cov[0, 0], 0.0))),
        Estimate(float(friction), sf),
        math.nan,
        worst / float(np.max(np.abs(vs))) if len(u) > 2 else math.nan,
        len(u),
        u,
        vs,
        math.nan,
    )


def two_levels(u_v: Sequence[Estimate], v: Sequence[Estimate], sign: float) -> VelocityLine:
    """One direction's line v = gain·(u − sign·friction) through two points, each a mean
    command ``u_v`` (relative to the hold command) and a speed ``v`` measured over the same
    stretch of stroke: σ of the gain and the friction propagated from both points' σ."""
    nan = Estimate(math.nan, math.nan)
    (u1, u2), (v1, v2) = u_v, v
    du, dv = u2.value - u1.value, v2.value - v1.value
    if not (math.isfinite(du) and math.isfinite(dv)) or du == 0.0:
        return VelocityLine(nan, nan, math.nan, math.nan, 2, np.array([u1.value, u2.value]),
                            np.array([v1.value, v2.value]))  # fmt: skip
    g = dv / du
    sdu, sdv = math.hypot(u1.sigma, u2.sigma), math.hypot(v1.sigma, v2.sigma)
    sg = abs(g) * math.hypot(sdv / dv if dv else math.inf, sdu / du)
    f = sign * (u1.value - v1.value / g)
    sf = math.hypot(u1.sigma, v1.sigma / abs(g), abs(v1.value) * sg / (g * g))
    return VelocityLine(Estimate(g, sg), Estimate(f, sf), math.nan, math.nan, 2,
                        np.array([u1.value, u2.value]), np.array([v1.value, v2.value]),
                        math.nan)  # fmt: skip


def at_home(
    t_s: np.ndarray, y_m: np.ndarray, u_v: np.ndarray, home_m: float, half_m: float
) -> tuple[Estimate, Estimate] | None:
    """(the mean command, the speed) over the samples within ``half_m`` of ``home_m`` of one
    pass through it (the speed the least-squares slope, the command's σ from block means);
    None if fewer than 50 samples are there."""
    keep = np.abs(y_m - home_m) <= half_m
    if keep.sum() < 50:
        return None
    return _blocks_mean(u_v[keep], 10), steady_speed(t_s[keep], y_m[keep], 0.0)


def null_from_lines(extend: VelocityLine, retract: VelocityLine, area_ratio: float) -> Estimate:
    """The valve's null (V, relative to the ramps' start) from the two directions' command
    intercepts: seal friction costs the same flow Kc·Fc/Ap... each way, so its command is in
    the ratio of the areas, f⁺ = ρ·f⁻ with ρ = Ap_rod/Ap_cap: n = (i⁺ + ρ·i⁻)/(1 + ρ)."""
    i_ext = extend.friction_v.value
    i_ret = -retract.friction_v.value
    rho = area_ratio
    n = (i_ext + rho * i_ret) / (1.0 + rho)
    sigma = math.hypot(extend.friction_v.sigma, rho * retract.friction_v.sigma) / (1.0 + rho)
    return Estimate(n, sigma)


def response(
    t_s: np.ndarray,
    out: np.ndarray,
    inp: np.ndarray,
    freqs_hz: Sequence[float],
    period_s: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(out/in at each frequency, its relative one-σ error) from samples that span whole
    periods of every frequency; a straight line is removed from both first.

    The error is the residual after every excited sine taken as white noise, spread evenly
    over the bins; or, given the excitation's ``period_s`` (every frequency a multiple of
    its inverse) and samples spanning at least two periods, the noise measured at each
    frequency's neighbouring bins that are no multiple of 1/``period_s`` (:func:`_local_noise`):
    what a periodic excitation makes of a nonlinear loop (its harmonics and intermodulation)
    lies on those multiples and repeats in every period, so these bins see only the noise."""
    t = t_s - t_s[0]
    basis = np.vstack([np.ones_like(t), t]).T

    def detrended(x: np.ndarray) -> np.ndarray:
        coef, *_ = np.linalg.lstsq(basis, x, rcond=None)
        return x - basis @ coef

    o, i = detrended(out), detrended(inp)
    h, amp = [], []
    for f in freqs_hz:
        e = np.exp(-2j * math.pi * f * t)
        oc, ic = 2.0 * np.mean(o * e), 2.0 * np.mean(i * e)
        h.append(oc / ic)
        amp.append(abs(ic))
    h = np.array(h)
    fit = np.zeros_like(o)
    for f, hk in zip(freqs_hz, h, strict=True):
        e = np.exp(2j * math.pi * f * t)
        ic = 2.0 * np.mean(i * np.conj(e))
        fit += np.real(hk * ic * e)
    span = len(t) * float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    if period_s is not None and span >= 2.0 * period_s - 1e-9:
        noise = _local_noise(t, o, freqs_hz, span, period_s)
    else:
        # the residual after every excited sine, as white noise, into one bin
        noise = np.full(len(h), float(np.std(o - fit)) * math.sqrt(2.0 / len(t)))
    rel = np.array([nk / (abs(hk) * a) if a > 0 else math.inf
                    for nk, hk, a in zip(noise, h, amp, strict=True)])  # fmt: skip
    return h, rel


NOISE_BINS = 6
""":func:`_local_noise`'s bins each side of a frequency (those on the excitation's grid
skipped)."""


def _local_noise(
    t: np.ndarray, o: np.ndarray, freqs_hz: Sequence[float], span_s: float, period_s: float
) -> np.ndarray:
    """Per frequency, the one-σ error of a sine's amplitude projected out of ``o`` there (the
    real part's, as :func:`response` projects): from the :data:`NOISE_BINS` bins of the
    window (1/``span_s`` apart) each side that are no multiple of 1/``period_s``."""
    df, grid = 1.0 / span_s, 1.0 / period_s
    out = []
    for f in freqs_hz:
        power = []
        for k in (j * side for j in range(1, 4 * NOISE_BINS) for side in (1, -1)):  # nearest first
            fb = f + k * df
            cycles = fb / grid
            if fb <= 0.0 or abs(cycles - round(cycles)) < 1e-6:
                continue
            power.append(abs(2.0 * np.mean(o * np.exp(-2j * math.pi * fb * t))) ** 2)
            if len(power) >= 2 * NOISE_BINS:
                break
        out.append(math.sqrt(float(np.mean(power)) / 2.0) if power else math.nan)
    return np.array(out)


@dataclass(frozen=True)
class PlantFit:
    """The open loop, valve command to stroke: ``gain_m_v_s`` K, ``pole_rad_s`` p, the
    hydraulic resonance ``resonance_hz`` (its σ from the fit's cost profile) and its
    ``damping`` ζ, the lag ``lag_s`` τ, ``delay`` the I/O delay (τ − half a period, in
    periods), ``rms`` the fit's residual (relative)."""

    gain_m_v_s: float
    pole_rad_s: float
    lag_s: float
    delay: Estimate
    rms: float
    resonance_hz: Estimate = Estimate(math.nan, math.nan)
    damping: float = math.nan


def _spool(w: np.ndarray, bandwidth_hz: float, damping: float) -> np.ndarray:
    wv = 2.0 * math.pi * bandwidth_hz
    s = 1j * w
    return wv * wv / (s * s + 2.0 * damping * wv * s + wv * wv)


POLES_RAD_S = np.geomspace(3.0, 3000.0, 60)
RESONANCES_HZ = np.geomspace(15.0, 150.0, 90)
DAMPINGS = np.geomspace(0.03, 2.0, 40)


def plant_fit(
    freqs_hz: Sequence[float],
    h: np.ndarray,
    rel_err: np.ndarray,
    period_s: float,
    valve_bandwidth_hz: float,
    valve_damping: float,
    delay: Estimate | None = None,
) -> PlantFit:
    """Fit K·e^(−jωτ)·S(jω)/(jω·(1 + jω/p)·(1 + 2ζ·jω/ω_h − ω²/ω_h²)) to ``h``, S the
    valve's data-sheet second order: p, ω_h and ζ on a grid by weighted least squares on
    log |h| alone (the magnitude of a minimum-phase model fixes its phase), then τ from the
    phase left over (a delay changes the phase only: fitted together, the resonance's phase
    and the delay trade against each other). With ``delay`` (periods, measured otherwise:
    :func:`delay_from_force`) τ is fixed and the grid fits magnitude and phase together.
    σ of the delay from the phase residual, of ω_h from the cost's profile (Δχ² = 1 at
    the residual's own variance)."""
    w = 2.0 * math.pi * np.asarray(freqs_hz, dtype=float)
    weight2 = 1.0 / np.maximum(np.asarray(rel_err, dtype=float), 1e-3) ** 2
    base = _spool(w, valve_bandwidth_hz, valve_damping) / (1j * w)
    s = 1j * w[None, None, None, :]
    p = POLES_RAD_S[:, None, None, None]
    wh = 2.0 * math.pi * RESONANCES_HZ[None, :, None, None]
    z = DAMPINGS[None, None, :, None]
    model = base / ((1.0 + s / p) * (1.0 + 2.0 * z * s / wh + s * s / (wh * wh)))
    logr = np.log(np.abs(h)) - np.log(np.abs(model))
    logk = np.sum(logr * weight2, axis=-1, keepdims=True) / np.sum(weight2)
    cost = np.sum(weight2 * (logr - logk) ** 2, axis=-1)
    if delay is not None:
        tau = (delay.value + 0.5) * period_s
        ph = np.angle(h * np.exp(1j * w * tau) / model)  # wrapped: the model's own branch
        cost = cost + np.sum(weight2 * ph**2, axis=-1)
    i = np.unravel_index(int(np.argmin(cost)), cost.shape)
    ratio = h / model[i]
    phase = np.unwrap(np.angle(ratio))
    phase -= 2.0 * math.pi * round(float(phase[0]) / (2.0 * math.pi))
    if delay is None:
        tau = -float(np.sum(weight2 * w * phase) / np.sum(weight2 * w * w))
    ph_res = phase + w * tau
    mag_res = logr[i] - logk[i][0]
    n = len(w)
    dof = max(n - 5, 1)
    s2 = float(np.sum(weight2 * ph_res**2)) / dof
    tau_sigma = math.sqrt(s2 / float(np.sum(weight2 * w * w)))
    if delay is None:
        delay = Estimate((tau - 0.5 * period_s) / period_s, tau_sigma / period_s)
    # ω_h's σ: the span of the resonances whose best cost is within Δχ² = 1 of the least
    scale = max(float(cost[i]) / dof, 1e-12)
    profile = cost.min(axis=(0, 2)) / scale
    near = RESONANCES_HZ[profile <= profile.min() + 1.0]
    fh = float(RESONANCES_HZ[i[1]])
    sigma_fh = max(float(near.max() - near.min()) / 2.0, fh * (RESONANCES_HZ[1] / RESONANCES_HZ[0]
                                                               - 1.0) / 2.0)  # fmt: skip
    rms = float(np.sqrt(np.mean(mag_res**2 + ph_res**2)))
    return PlantFit(math.exp(float(logk[i][0])), float(POLES_RAD_S[i[0]]), tau, delay, rms,
                    Estimate(fh, sigma_fh), float(DAMPINGS[i[2]]))  # fmt: skip


def delay_from_force(
    freqs_hz: Sequence[float],
    h_feedback: np.ndarray,
    period_s: float,
    valve_bandwidth_hz: float,
    valve_damping: float,
    highpass_hz: float,
) -> Estimate:
    """The I/O delay (periods) from the pressure feedback's share of the valve command over
    the valve command, ``h_feedback`` at ``freqs_hz`` (far above the hydraulic resonance).

    There the leg hardly moves, so the chamber force is the valve's flow integrated by the
    oil spring: F/u = G·e^(−jω(d + ½)T)·S(jω)/(jω), S the data-sheet spool. The feedback is
    −K·HP(F) through the discrete high-pass α(1 − z⁻¹)/(1 − α·z⁻¹) of
    :mod:`controller.law.pressure_feedback`; what is left of the phase after those is the
    delay's (unwrapped up from the lowest frequency, taken in (−360°, 0°] there). What the
    platform's modes still add falls as 1/f²: d(f) = d + c/f² fitted, d the delay; σ from
    the fit's residual."""
    f = np.asarray(freqs_hz, dtype=float)
    w = 2.0 * math.pi * f
    z = np.exp(1j * w * period_s)
    alpha = 1.0 / (1.0 + 2.0 * math.pi * highpass_hz * period_s)
    hp = alpha * (1.0 - 1.0 / z) / (1.0 - alpha / z)
    rest = -np.asarray(h_feedback) / hp / (_spool(w, valve_bandwidth_hz, valve_damping) / (1j * w))
    phase = np.unwrap(np.angle(rest))
    phase -= 2.0 * math.pi * math.ceil(float(phase[0]) / (2.0 * math.pi))  # (−2π, 0]
    d = -phase / (w * period_s) - 0.5
    a = np.vstack([np.ones_like(f), (f[0] / f) ** 2]).T
    coef, *_ = np.linalg.lstsq(a, d, rcond=None)
    resid = d - a @ coef
    dof = max(len(f) - 2, 1)
    cov = np.linalg.pinv(a.T @ a) * float(np.dot(resid, resid)) / dof
    return Estimate(float(coef[0]), math.sqrt(max(float(cov[0, 0]), 0.0)))


def phase_margin_deg(
    freqs_hz: Sequence[float], loop: np.ndarray, rel_err: np.ndarray
) -> tuple[Estimate, Estimate]:
    """(the phase margin in degrees, the crossover in Hz) of the open loop ``loop`` (L at
    ``freqs_hz``, negative feedback: 1 + L = 0 at the stability limit): where |L| crosses 1
    for the last time going up in frequency (log-log between the two points around it),
    180° + ∠L there; σ from the two points' relative errors (the phase's σ is the relative
    error in radians). NaNs if |L| never crosses 1 in the band."""
    f = np.asarray(freqs_hz, dtype=float)
    mag = np.abs(loop)
    above = np.nonzero(mag >= 1.0)[0]
    nan = Estimate(math.nan, math.nan)
    if len(above) == 0 or above[-1] == len(f) - 1:
        return nan, nan
    k = int(above[-1])
    x0, x1 = math.log(f[k]), math.log(f[k + 1])
    y0, y1 = math.log(mag[k]), math.log(mag[k + 1])
    a = (0.0 - y0) / (y1 - y0)
    fc = math.exp(x0 + a * (x1 - x0))
    ph = np.unwrap(np.angle(loop))
    ph -= 2.0 * math.pi * round(float(ph[0]) / (2.0 * math.pi))
    phase = float(ph[k] + a * (ph[k + 1] - ph[k]))
    margin = math.degrees(phase) + 180.0
    margin -= 360.0 * round(margin / 360.0)
    r0, r1 = float(rel_err[k]), float(rel_err[k + 1])
    sigma = math.degrees(math.hypot((1.0 - a) * r0, a * r1))
    sf = fc * abs(x1 - x0) * math.hypot(r0, r1) / abs(y1 - y0) if y1 != y0 else math.nan
    return Estimate(margin, sigma), Estimate(fc, sf)


def stability_margins(
    freqs_hz: Sequence[float], loop: np.ndarray, rel_err: np.ndarray
) -> tuple[Estimate, Estimate, Estimate]:
    """(the gain margin in dB where ∠L first crosses −180° going up, the frequency of that
    crossing in Hz, the modulus margin min |1 + L| over the measured frequencies) with σ from
    the relative errors; NaNs where the phase never reaches −180° in the band. The modulus
    margin is the distance of the nearest point of L to −1: a phase margin read at the
    crossover misses a loop that comes near −1 elsewhere."""
    f = np.asarray(freqs_hz, dtype=float)
    rel = np.asarray(rel_err, dtype=float)
    dist = np.abs(1.0 + loop)
    k = int(np.argmin(dist))
    modulus = Estimate(float(dist[k]), float(abs(loop[k]) * rel[k]))
    ph = np.unwrap(np.angle(loop))
    ph -= 2.0 * math.pi * round(float(ph[0]) / (2.0 * math.pi))
    below = np.nonzero(ph <= -math.pi)[0]
    nan = Estimate(math.nan, math.nan)
    if len(below) == 0 or below[0] == 0:
        return nan, nan, modulus
    j = int(below[0])
    a = (-math.pi - ph[j - 1]) / (ph[j] - ph[j - 1])
    x0, x1 = math.log(f[j - 1]), math.log(f[j])
    fg = math.exp(x0 + a * (x1 - x0))
    m0, m1 = math.log(abs(loop[j - 1])), math.log(abs(loop[j]))
    gain_db = -20.0 / math.log(10.0) * (m0 + a * (m1 - m0))
    sg = 20.0 / math.log(10.0) * math.hypot((1.0 - a) * rel[j - 1], a * rel[j])
    sf = fg * abs(x1 - x0) * math.hypot(rel[j - 1], rel[j]) / abs(ph[j] - ph[j - 1])
    return Estimate(gain_db, sg), Estimate(fg, sf), modulus


BANDWIDTH_DRAWS = 200
""":func:`bandwidth`'s σ: the spread of the crossing over this many draws of the magnitudes."""


def bandwidth(freqs_hz: Sequence[float], h: np.ndarray, rel_err: np.ndarray) -> Estimate:
    """:func:`bandwidth_hz` with its σ: the spread of the crossing when each frequency's h is
    drawn with its error (complex, each part's σ the relative error times |h|;
    :data:`BANDWIDTH_DRAWS` draws, seeded), so a
    response that flattens through −3 dB, or one whose neighbouring frequency lies within
    its error of −3 dB on the other side (the crossing read between other frequencies),
    has a large one."""
    f = np.asarray(freqs_hz, dtype=float)
    bw = bandwidth_hz(f, h)
    if not math.isfinite(bw):
        return Estimate(bw, math.nan)
    h = np.asarray(h)
    scale = np.abs(h) * np.nan_to_num(np.asarray(rel_err, dtype=float), nan=1.0, posinf=1.0)
    rng = np.random.default_rng(0)
    draws = [bandwidth_hz(f, h + scale * (rng.normal(size=len(f)) + 1j * rng.normal(size=len(f))))
             for _ in range(BANDWIDTH_DRAWS)]  # fmt: skip
    ok = np.log([d for d in draws if math.isfinite(d)])
    sigma = bw * float(np.std(ok, ddof=1)) if len(ok) > 1 else math.nan
    return Estimate(bw, sigma)


BANDWIDTH_SPAN = 2.5
""":func:`bandwidth_hz` reads the crossing from a straight line (log-log, least squares)
through the lines about the last fall through 1/√2 whose magnitude is within this factor of
it (±8 dB; the two lines around the fall when no more are). Read between those two alone, a
closed loop whose |h| lies flat just above −3 dB jumped with the noise: rig seed 5's leg 1
at c7fe430, the true stroke 0.683 and 0.715 at 37 and 41 Hz, the sensor's 0.671 and 0.668,
read 36.7 Hz against 41.2 Hz (−10.9 %); now −4.0 %. On rig seeds 1-10, four noise seeds
each (136 legs, the sensor and bandwidth tests): worst −4.0 %, rms 0.8 % (was −10.9 %,
1.6 %); the truth, read so, within 2.7 % of the one without the loop's response to the
sensor noise (X/(R − N), N the noise as the loop saw it), and the errors against that
0.98 σ rms. 1.4 (±3 dB) and 2 gave −10.2 % on the same leg, 3 the same as 2.5."""


def bandwidth_hz(freqs_hz: Sequence[float], h: np.ndarray) -> float:
    """The frequency at which |h| falls through 1/√2 for the last time (a resonance below it
    does not end the band): where a straight line fitted to log |h| over log f through the
    lines about that fall (:data:`BANDWIDTH_SPAN`; the two around it, or more) crosses it;
    ``inf`` if |h| is above at the highest frequency, NaN if it is below at every one."""
    f = np.asarray(freqs_hz, dtype=float)
    mag = np.abs(h)
    level = 1.0 / math.sqrt(2.0)
    above = np.nonzero(mag >= level)[0]
    if len(above) == 0:
        return math.nan
    k = int(above[-1])
    if k == len(f) - 1:
        return math.inf
    band = (level / BANDWIDTH_SPAN, BANDWIDTH_SPAN * level)
    lo, hi = k, k + 1
    while lo > 0 and level <= mag[lo - 1] <= band[1]:
        lo -= 1
    while hi < len(f) - 1 and band[0] <= mag[hi + 1] < level:
        hi += 1
    if hi - lo >= 2 and mag[lo] > band[1]:
        lo += 1  # the last line above outside the band: the fit from the first one in it
    if hi - lo >= 2 and mag[hi] < band[0]:
        hi -= 1
    x, y = np.log(f[lo : hi + 1]), np.log(mag[lo : hi + 1])
    slope, icpt = np.polyfit(x, y, 1)
    if not slope < 0.0:  # a fit that does not fall: the two lines around the fall
        x0, x1 = math.log(f[k]), math.log(f[k + 1])
        y0, y1 = math.log(mag[k]), math.log(mag[k + 1])
        return math.exp(x0 + (math.log(level) - y0) * (x1 - x0) / (y1 - y0))
    return min(max(math.exp((math.log(level) - icpt) / slope), f[lo]), f[hi])


BREAKAWAY_DRAWS = 8
""":func:`breakaway`'s σ: the spread of this many refits of the fitted onset plus noise drawn
like the residual (a creeping onset is shallow, and the residual's profile alone read σ
half the spread over noise seeds)."""


def breakaway(t_s: np.ndarray, x_m: np.ndarray) -> Estimate:
    """When (s from the first sample) a leg at rest starts to move: ``x_m`` its displacement
    the way the command ramps, fitted with x = c + A·(t − t_b)₊² + B·(t − t_b)₊ (A, B ≥ 0),
    t_b on a 10 ms grid and then a 1 ms one about the best: a leg that creeps off as its
    command passes what holds it (A) or one that sticks and then jumps to a speed (B), or
    both. σ from :data:`BREAKAWAY_DRAWS` refits of the fit plus white noise of the
    residual's variance; NaNs if it never moved."""
    t = np.asarray(t_s, dtype=float) - float(t_s[0])
    x = np.asarray(x_m, dtype=float)
    if len(t) < 20 or t[-1] < 0.05:
        return Estimate(math.nan, math.nan)
    tb, fit = _onset(t, x)
    if not math.isfinite(tb):
        return Estimate(math.nan, math.nan)
    noise = float(np.std(x - fit))
    rng = np.random.default_rng(0)
    draws = [_onset(t, fit + rng.normal(0.0, noise, len(t)))[0] for _ in range(BREAKAWAY_DRAWS)]
    return Estimate(tb, max(float(np.nanstd(draws, ddof=1)), 0.0005))


def _onset(t: np.ndarray, x: np.ndarray) -> tuple[float, np.ndarray]:
    """(t_b, the fitted x) of :func:`breakaway`'s model; NaN at the grid's end."""
    ones = np.ones_like(t)

    def fit(tb: float) -> tuple[float, np.ndarray]:
        d = np.maximum(t - tb, 0.0)
        basis = (ones, d * d, d)
        best, model = math.inf, x
        for cols in ((0, 1, 2), (0, 1), (0, 2)):  # A and B not negative
            a = np.vstack([basis[c] for c in cols]).T
            coef, *_ = np.linalg.lstsq(a, x, rcond=None)
            if np.all(coef[1:] >= 0.0):
                m = a @ coef
                rss = float(np.sum((x - m) ** 2))
                if rss < best:
                    best, model = rss, m
        return best, model

    coarse = np.arange(0.0, t[-1] - 0.02, 0.01)
    k = int(np.argmin([fit(tb)[0] for tb in coarse]))
    if k == len(coarse) - 1:
        return math.nan, x
    fine = np.arange(max(coarse[k] - 0.03, 0.0), coarse[k] + 0.03, 0.001)
    j = int(np.argmin([fit(tb)[0] for tb in fine]))
    return float(fine[j]), fit(float(fine[j]))[1]


RAMP_SPEED_HALF = 50
""":func:`ramp_band`'s speeds: least-squares slopes over ±this many samples (±50 ms at 1 kHz:
~50 µm/s of the docking rig's 14 µm sensor noise; on a 0.2 V/s ramp the command moves
±10 mV over it, and a symmetric window's slope is exact on a parabola)."""
RAMP_DECIMATE = 10
RAMP_LAGS_TICKS = tuple(range(0, 61, 4))
"""The lag of the leg's speed behind its command fitted from this grid (ticks): the ramps
run out and back, so a lag moves the two halves apart; fitted, they fall on one curve."""
RAMP_DRAWS = 8
""":func:`ramp_band`'s σ: the spread of this many refits of the fitted curve plus the
sensor's noise (its σ from the stroke's second differences) through the same speed filter,
scaled up until its residual is the fit's."""


@dataclass(frozen=True)
class RampBand:
    """A leg's speed against its valve command on slow ramps through null: flat at
    ``band_m_s`` between ``edges_v`` (k⁻, k⁺; V relative to the ramps' centre command), a
    line of slope ``slopes_m_v_s`` (extending above k⁺, retracting below k⁻) beyond.
    ``deadband_v`` is (k⁺ − k⁻)/2; ``null_v`` (relative to the centre) the band's centre,
    the valve's own null (its spool's centre: what a valve test stand reads); ``unbanded_v``
    the command that would hold the leg with the band taken out: the band's centre plus the
    share of the nearer line that stops the leg's own speed in the band (its null leakage
    against the load it carries). ``lag_s`` is the speed's fitted lag; ``rms_m_s`` the
    residual."""

    deadband_v: Estimate
    null_v: Estimate
    unbanded_v: Estimate
    edges_v: tuple[float, float]
    band_m_s: float
    slopes_m_v_s: tuple[float, float]
    lag_s: float
    rms_m_s: float
    samples: tuple[np.ndarray, np.ndarray] | None = None
    """(command V from the centre, the lag taken off; speed m/s): the samples fitted."""


def _delayed(e: np.ndarray, lag: int) -> np.ndarray:
    """``e`` delayed by ``lag`` samples, its first value held before it."""
    return np.concatenate([np.full(lag, e[0]), e[: len(e) - lag]]) if lag else e


def _band_samples(sweeps, lag: int, speed=None):
    es, vs = [], []
    for k, (t, x, e, turn) in enumerate(sweeps):
        v = speeds(t, x, RAMP_SPEED_HALF) if speed is None else speed[k]
        el = _delayed(e, lag)
        keep = np.isfinite(v) & (np.abs(np.arange(len(e)) - turn) > RAMP_SPEED_HALF + 10)
        es.append(el[keep][::RAMP_DECIMATE])
        vs.append(v[keep][::RAMP_DECIMATE])
    return np.concatenate(es), np.concatenate(vs)


def _band_grid(e: np.ndarray, v: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """The least-squares v = c + a⁺·(e − k⁺)₊ + a⁻·(e − k⁻)₋ for every k⁻ in ``lo`` and
    k⁺ in ``hi`` (k⁻ ≤ k⁺; the two hinges never overlap, so the normal equations are 3×3
    with one zero pair): (rss, c, a⁺, a⁻) arrays of shape (len(lo), len(hi))."""
    p = np.maximum(e[None, :] - hi[:, None], 0.0)
    m = np.minimum(e[None, :] - lo[:, None], 0.0)
    n, sv, svv = float(len(e)), float(v.sum()), float(v @ v)
    sp, spp, spv = p.sum(1), (p * p).sum(1), p @ v
    sm, smm, smv = m.sum(1), (m * m).sum(1), m @ v
    a = np.zeros((len(lo), len(hi), 3, 3))
    a[..., 0, 0] = n
    a[..., 0, 1] = a[..., 1, 0] = sp[None, :]
    a[..., 0, 2] = a[..., 2, 0] = sm[:, None]
    a[..., 1, 1] = spp[None, :] + 1e-18
    a[..., 2, 2] = smm[:, None] + 1e-18
    b = np.stack(np.broadcast_arrays(sv, spv[None, :], smv[:, None]), axis=-1)
    coef = np.linalg.solve(a, b[..., None])[..., 0]
    rss = svv - np.sum(coef * b, axis=-1)
    rss = np.where(lo[:, None] <= hi[None, :], rss, np.inf)
    return rss, coef


def _band_fit(e: np.ndarray, v: np.ndarray):
    """(rss, k⁻, k⁺, c, a⁺, a⁻) of the best flat band between two lines: a 10 mV grid over
    the commands swept, then 1 mV about the best."""
    lo, hi = float(e.min()) + 0.005, float(e.max()) - 0.005
    grid = np.arange(lo, hi, 0.01)
    rss, coef = _band_grid(e, v, grid, grid)
    i, j = np.unravel_index(int(np.argmin(rss)), rss.shape)
    fl = np.arange(grid[i] - 0.012, grid[i] + 0.0125, 0.001)
    fh = np.arange(grid[j] - 0.012, grid[j] + 0.0125, 0.001)
    rss, coef = _band_grid(e, v, fl, fh)
    i, j = np.unravel_index(int(np.argmin(rss)), rss.shape)
    c, ap, am = (float(x) for x in coef[i, j])
    return float(rss[i, j]), float(fl[i]), float(fh[j]), c, ap, am


def _band_figures(
    kl: float, kh: float, c: float, ap: float, am: float
) -> tuple[float, float, float]:
    """(deadband, centre, unbanded hold) of a fitted band: the hold the band's centre plus
    the command on the line the band's own speed points away from that brings it to rest."""
    slope = ap if c < 0.0 else am
    shift = -c / slope if slope > 0.0 else 0.0
    return (kh - kl) / 2.0, (kh + kl) / 2.0, (kh + kl) / 2.0 + shift


def ramp_band(
    sweeps: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray, int]], period_s: float
) -> RampBand:
    """The valve's deadband and null from slow ramps of the command through null: each sweep
    (t s, the leg's stroke x m, its command e V relative to the ramps' centre, the index of
    its turn), out one way from the centre until the leg moves and back, one each way.

    The leg's speed (:data:`RAMP_SPEED_HALF`) against the command is fitted with a flat band
    between two lines (:class:`RampBand`), the command delayed by the lag of
    :data:`RAMP_LAGS_TICKS` that fits best (so the ramps out and back agree), the samples
    about each turn left out. Why a band between lines and not only the lines' zero-speed
    intercepts: a leg that carries load sinks through its valve's null leakage while its
    spool is closed (in the band), so its speed there is not zero; extended to zero speed,
    lines of different slopes each way (the areas differ) would read a band where there is
    none (27 mV on the docking rig). σ from :data:`RAMP_DRAWS` refits with the sensor's noise
    drawn again (scaled to the fit's residual), with half the command the ramp moves over the
    fitted lag (its edges are rounded over that much: the docking rig reads the band
    0.1-2.3 mV narrow)."""
    best = None
    for lag in RAMP_LAGS_TICKS:
        e, v = _band_samples(sweeps, lag)
        if len(e) < 30 or np.ptp(e) < 0.05:
            break
        fit = _band_fit(e, v)
        if best is None or fit[0] < best[1][0]:
            best = (lag, fit)
    nan = Estimate(math.nan, math.nan)
    if best is None:
        return RampBand(nan, nan, nan, (math.nan,) * 2, math.nan, (math.nan,) * 2, math.nan,
                        math.nan)  # fmt: skip
    lag, (rss, kl, kh, c, ap, am) = best
    db, null, unbanded = _band_figures(kl, kh, c, ap, am)
    rng = np.random.default_rng(0)
    clean, noisy = [], []
    for _t, x, e, _ in sweeps:
        el = _delayed(e, lag)
        model = c + ap * np.maximum(el - kh, 0.0) + am * np.minimum(el - kl, 0.0)
        clean.append(model)
        noise = float(np.std(np.diff(x, 2))) / math.sqrt(6.0)
        noisy.append(noise)
    fitted = _band_samples(sweeps, lag)
    n = len(fitted[0])
    rms = math.sqrt(max(rss, 0.0) / n)
    # the noise as the speeds see it, scaled so its residual is the fit's: the leg's own
    # motion (the held legs, the platform) adds to the sensor's (26 % more on the docking rig)
    zero = [0.0 * m for m in clean]
    probe = [speeds(t, rng.normal(0.0, s, len(t)), RAMP_SPEED_HALF)
             for s, (t, *_) in zip(noisy, sweeps, strict=True)]  # fmt: skip
    _, pv = _band_samples(sweeps, lag, [z + p for z, p in zip(zero, probe, strict=True)])
    scale = max(1.0, rms / float(np.sqrt(np.mean(pv**2)))) if len(pv) and np.any(pv) else 1.0
    draws = []
    for _ in range(RAMP_DRAWS):
        speed = [m + scale * speeds(t, rng.normal(0.0, s, len(t)), RAMP_SPEED_HALF)
                 for m, s, (t, *_) in zip(clean, noisy, sweeps, strict=True)]  # fmt: skip
        e, v = _band_samples(sweeps, lag, speed)
        draws.append(_band_figures(*_band_fit(e, v)[1:]))
    sd, sn, su = (max(float(np.std(col, ddof=1)), 0.0005) for col in zip(*draws, strict=True))
    # a lag, fitted as a delay, rounds the band's edges over rate × lag: half of it with them
    rate = float(np.median([abs(e[k] - e[0]) / (t[k] - t[0]) for t, _, e, k in sweeps if k]))
    edge = 0.5 * rate * lag * period_s
    sd, sn, su = math.hypot(sd, edge), math.hypot(sn, edge), math.hypot(su, edge)
    return RampBand(Estimate(db, sd), Estimate(null, sn), Estimate(unbanded, su), (kl, kh), c,
                    (ap, am), lag * period_s, rms, fitted)  # fmt: skip
