"""Commissioning's PNGs (the optional ``plot`` extra, matplotlib): per leg the closed loop's
Bode plot (identified and, in lockstep, the true stroke's), the open loop's (the margin
test's L and the delay test's plant) and the gain test's speed against the command with its
fitted lines, and the ramps through null with their fitted band. Without matplotlib nothing
is drawn and the caller says so."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from controller.commission.procedure import Result

__all__ = ["write_plots"]


def write_plots(out: Path, result: Result) -> list[str]:
    """Write ``bode_legN.png``, ``gain_legN.png`` and ``ramps_legN.png`` where the tests
    ran; the names written (empty without matplotlib: ``pip install 'stewartd[plot]'``)."""
    try:
        import matplotlib  # optional extra: only here

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return []
    written = []
    for r in result.legs:
        if r.closed_loop is not None:
            f, hc, ht = r.closed_loop
            fig, (mag, ph) = plt.subplots(2, 1, sharex=True, figsize=(6, 5))
            for h, label, style in ((hc, "identified", "o-"), (ht, "true stroke", "x--")):
                mag.semilogx(f, 20 * np.log10(np.abs(h)), style, label=label)
                ph.semilogx(f, np.degrees(np.unwrap(np.angle(h))), style)
            mag.axhline(-3.0, color="grey", lw=0.8)
            if r.bandwidth_hz is not None and math.isfinite(r.bandwidth_hz.value):
                mag.axvline(r.bandwidth_hz.value, color="grey", lw=0.8, ls=":")
            mag.set_ylabel("|y/r| (dB)")
            ph.set_ylabel("phase (°)")
            ph.set_xlabel("frequency (Hz)")
            mag.legend()
            mag.set_title(f"leg {r.leg + 1}: closed loop")
            name = f"bode_leg{r.leg + 1}.png"
            fig.tight_layout()
            fig.savefig(out / name, dpi=100)
            plt.close(fig)
            written.append(name)
        if r.loop_gain is not None or r.open_loop is not None:
            written.append(_open_loop(plt, out, r))
        lines = [(d, v) for d, v in (("extend", r.extend), ("retract", r.retract)) if v]
        if lines and any(v.samples for _, v in lines):
            fig, ax = plt.subplots(figsize=(6, 4))
            for label, v in lines:
                if not v.samples:
                    continue
                lag = f" (lag {v.lag_s:.3f} s)" if math.isfinite(v.lag_s) else ""
                few = v.samples < 10  # the levels, not a ramp's samples
                ax.plot(v.u_v, v.v_m_s * 1e3, "o" if few else ".", ms=5 if few else 2,
                        label=f"{label}{lag}")  # fmt: skip
                u = np.linspace(float(v.u_v.min()), float(v.u_v.max()), 2)
                sign = 1.0 if label == "extend" else -1.0
                fit = v.gain.value * (u - sign * v.friction_v.value) * 1e3
                ax.plot(u, fit, "-", lw=1)
            ax.set_xlabel("valve command (V from the hold command)")
            ax.set_ylabel("speed (mm/s)")
            ax.set_title(f"leg {r.leg + 1}: gain test")
            ax.legend()
            name = f"gain_leg{r.leg + 1}.png"
            fig.tight_layout()
            fig.savefig(out / name, dpi=100)
            plt.close(fig)
            written.append(name)
        if r.ramp is not None and r.ramp.samples is not None and len(r.ramp.samples[0]):
            written.append(_ramps(plt, out, r))
    return written


def _ramps(plt, out: Path, r) -> str:
    """``ramps_legN.png``: the leg's speed against the command on the ramps through null
    (the lag taken off) and the fitted band between two lines, its edges marked."""
    band = r.ramp
    e, v = band.samples
    (kl, kh), c, (ap, am) = band.edges_v, band.band_m_s, band.slopes_m_v_s
    u = np.linspace(float(e.min()), float(e.max()), 400)
    fit = c + ap * np.maximum(u - kh, 0.0) + am * np.minimum(u - kl, 0.0)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(e, v * 1e3, ".", ms=2, label=f"ramps (lag {band.lag_s * 1e3:.0f} ms taken off)")
    ax.plot(u, fit * 1e3, "-", lw=1, label="band between two lines")
    for k in (kl, kh):
        ax.axvline(k, color="grey", lw=0.8, ls=":")
    db = band.deadband_v
    ax.set_title(f"leg {r.leg + 1}: ramps through null, deadband {db.value * 1e3:.1f} ± "
                 f"{db.sigma * 1e3:.1g} mV")  # fmt: skip
    ax.set_xlabel("valve command (V from the hold command)")
    ax.set_ylabel("speed (mm/s)")
    ax.legend()
    name = f"ramps_leg{r.leg + 1}.png"
    fig.tight_layout()
    fig.savefig(out / name, dpi=100)
    plt.close(fig)
    return name


def _open_loop(plt, out: Path, r) -> str:
    """``open_legN.png``: the loop gain L broken at the valve (margin test) with the phase
    margin marked, and the plant's stroke per volt (delay test)."""
    fig, (mag, ph) = plt.subplots(2, 1, sharex=True, figsize=(6, 5))
    curves = []
    if r.loop_gain is not None:
        curves.append((*r.loop_gain, "L (margin test)", "o-"))
    if r.open_loop is not None:
        f, h = r.open_loop
        curves.append((f, h / np.abs(h[0]), "plant y/u, relative (delay test)", "x--"))
    for f, h, label, style in curves:
        mag.semilogx(f, 20 * np.log10(np.abs(h)), style, label=label)
        ph.semilogx(f, np.degrees(np.unwrap(np.angle(h))), style)
    mag.axhline(0.0, color="grey", lw=0.8)
    ph.axhline(-180.0, color="grey", lw=0.8)
    pm, fc = r.phase_margin_deg, r.crossover_hz
    if pm is not None and math.isfinite(pm.value):
        mag.axvline(fc.value, color="grey", lw=0.8, ls=":")
        ph.set_title(f"phase margin {pm.value:.0f} ± {pm.sigma:.1g}° at {fc.value:.3g} Hz")
    mag.set_ylabel("dB")
    ph.set_ylabel("phase (°)")
    ph.set_xlabel("frequency (Hz)")
    mag.legend()
    mag.set_title(f"leg {r.leg + 1}: open loop")
    name = f"open_leg{r.leg + 1}.png"
    fig.tight_layout()
    fig.savefig(out / name, dpi=100)
    plt.close(fig)
    return name
