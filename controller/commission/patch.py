"""The rig-file patch commissioning proposes, and ``stewartd commission apply``.

A patch is YAML shaped like the rig file (only the keys it changes) plus ``patch_of``, the
rig file it was measured on; every line carries a comment saying where its value came from.
:func:`load_patched` validates the rig file with the patch merged (as
:func:`~controller.config.load.derive` merges: a list replaces the key), which is what
``stewartd check-config PATCH`` does. :func:`apply` writes the patched rig file as a new file
beside the old one and never over any file.
"""

from __future__ import annotations

import datetime as dt
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING

import yaml

from controller.config.load import config_data, derive, load
from controller.config.records import ConfigError, RigConfig
from controller.config.safe_yaml import UnsafeFileError, parse_yaml, read_text

if TYPE_CHECKING:  # a daemon start imports this module, and neither of these
    from controller.commission.identify import Estimate
    from controller.commission.procedure import LegResult

__all__ = ["apply", "is_patch", "load_patched", "patch_text", "proposed_null", "significant_band"]

PATCH_KEY = "patch_of"
DEADBAND_SIGNIFICANT_V = 0.02
"""A deadband larger than this and than 3σ is significant (:func:`significant_band`)."""


def significant_band(res: LegResult) -> bool:
    """Whether the ramps found a deadband larger than :data:`DEADBAND_SIGNIFICANT_V` and 3σ."""
    db = res.deadband_v
    return (db is not None and res.ramp is not None and math.isfinite(db.value)
            and db.value > max(DEADBAND_SIGNIFICANT_V, 3.0 * db.sigma))  # fmt: skip


def proposed_null(res: LegResult) -> Estimate | None:
    """The null the patch proposes: the null hold's (None if it did not run), unless the
    leg held still inside a significant deadband (an unloaded leg: its hold's command is then
    anywhere in the band), where it is the band's centre, the valve's own null from the
    ramps. A loaded leg sinks through the valve's null leakage in the band and holds at its
    edge: that edge is the loop's null, and on rigs with deadbands it tracked better than
    the band's centre (docs/commissioning.md, "Floors")."""
    if significant_band(res) and res.valve_null_v is not None:
        low, high = res.ramp.edges_v
        margin = res.deadband_v.sigma
        if low < -margin and high > margin:
            return res.valve_null_v
    return res.null_v


def patch_text(config: RigConfig, result, when: str) -> str:
    """The patch for ``result`` (a :class:`~controller.commission.procedure.Result`): per leg
    the sensor calibration and the valve null that were identified, each line commented."""
    legs = {r.leg: r for r in result.legs}
    lines = [
        f"# stewartd commission: proposed changes to {config.source} ({when})",
        "# check it: stewartd check-config THIS; apply it: stewartd commission apply THIS",
        f"{PATCH_KEY}: {config.source}   # the rig file these were measured on",
    ]
    gains = [r.sensor_gain_m_per_v for r in result.legs if r.sensor_gain_m_per_v]
    if gains:
        lines.append("sensors:   # the sensor test: two strokes held and measured at the leg")
        for key, attr, unit, old in (
            ("gain_m_per_v", "sensor_gain_m_per_v", "m/V", config.sensors.gain_m_per_v),
            ("offset_m", "sensor_offset_m", "m", config.sensors.offset_m),
        ):
            lines.append(f"  {key}:   # per leg 1-6, {unit}")
            for n in range(6):
                est = getattr(legs[n], attr) if n in legs else None
                if est is None:
                    lines.append(f"    - {old[n]:.7g}   # leg {n + 1}: not tested, the file's")
                else:
                    lines.append(f"    - {est.value:.7g}   # leg {n + 1}: ± {est.sigma:.2g} "
                                 f"(1σ); the file had {old[n]:.7g}")  # fmt: skip
    nulls = [proposed_null(r) for r in result.legs if proposed_null(r)]
    if nulls:
        lines.append("valves:   # the null test: every leg held still at home, the law adapting")
        lines.append("  null_offset_v:   # per leg 1-6, V")
        old = config.valves.null_offset_v
        for n in range(6):
            est = proposed_null(legs[n]) if n in legs else None
            if est is None:
                lines.append(f"    - {old[n]:.4f}   # leg {n + 1}: not tested, the file's")
            elif est is not legs[n].null_v:
                db = legs[n].deadband_v
                lines.append(f"    - {est.value:.4f}   # leg {n + 1}: the band's centre from the "
                             f"ramps through null ± {est.sigma:.2g} V (1σ; the leg held inside "
                             f"its deadband {db.value:.3f} ± {db.sigma:.2g} V); the file had "
                             f"{old[n]:.4f}")  # fmt: skip
            else:
                lines.append(f"    - {est.value:.4f}   # leg {n + 1}: mean hold command ± "
                             f"{est.sigma:.2g} V (1σ); the file had {old[n]:.4f}")  # fmt: skip
    lines += _law_lines(config, result)
    return "\n".join(lines) + "\n"


FRICTION_SEED_RATIO = 1.5
"""The law's friction seeds are this multiple of the friction's command (config/sim.yaml's
convention, ``controller.fuzzy_mrac.friction_*_v``)."""
SPEED_LIMITED_ACCEL_M_S2 = 10.0
"""``prefilter_accel_max_m_s2`` for a leg whose valve cannot reach the speed the rig file lets
a motion ask (:func:`_speed_limited`): its reference may gain speed this fast, so a motion
that starts at speed takes the leg's full valve from its first tick instead of ramping the
command over ~25 ticks (the file's 2 m/s²). A leg at full valve from rest gains speed at up
to ~8 m/s² on the simulated rig (rig seed 9, leg 5: 5.6 → 45 mm/s in 5 ms). Swept on rig 9's
leg 5 (the bench's sine; the least any command gives is 3.124 mm): 2 m/s² 3.714 mm, 5 3.240,
10 and 20 3.165, 50 3.183, 100 3.909 (the speed then arrives in one tick and the
acceleration's lead with it is lost)."""


def _law_lines(config: RigConfig, result) -> list[str]:
    """Per tested leg with both velocity lines: the law's feedforward seeds k± = 1/gain and
    friction seeds, as ``controller.channel_overrides`` (only for a law that has them)."""
    law = config.controller.law
    gains = config.controller.channel_gains.get(law)
    if not gains or not hasattr(gains[0], "kff_extend_v_s_per_m"):
        return []
    out = []
    for r in result.legs:
        ext, ret = r.extend, r.retract
        if ext is None or ret is None:
            continue
        ge, gr = ext.gain.value, ret.gain.value
        if not (math.isfinite(ge) and math.isfinite(gr) and ge > 0.0 and gr > 0.0):
            continue
        old = gains[r.leg]
        out += [f"    {r.leg + 1}:   # leg {r.leg + 1}: the gain test's two levels each way",
                f"      {law}:   # controller.law"]  # fmt: skip
        out.append(f"        kff_extend_v_s_per_m: {1.0 / ge:.4g}   # 1/gain ⁺ "
                   f"({ge * 1e3:.4g} ± {ext.gain.sigma * 1e3:.2g} mm/(V·s)); "
                   f"the file had {old.kff_extend_v_s_per_m:.4g}")  # fmt: skip
        out.append(f"        kff_retract_v_s_per_m: {1.0 / gr:.4g}   # 1/gain ⁻ "
                   f"({gr * 1e3:.4g} ± {ret.gain.sigma * 1e3:.2g} mm/(V·s)); "
                   f"the file had {old.kff_retract_v_s_per_m:.4g}")  # fmt: skip
        slow = _speed_limited(config, r.leg, ge, gr)
        if slow and hasattr(old, "prefilter_accel_max_m_s2"):
            accel = SPEED_LIMITED_ACCEL_M_S2
            out.append(f"        prefilter_accel_max_m_s2: {accel:g}   # {slow}; the file had "
                       f"{old.prefilter_accel_max_m_s2:g}")  # fmt: skip
        null, held = proposed_null(r), r.hold_v
        moved = band = 0.0
        if null is not None and held is not None and null is not r.null_v:
            # a leg that held inside the band: the lines' intercepts are from its hold,
            # anywhere in the band; from the band's edges instead, the Coulomb friction alone
            # (seeds that carry the band spread the legs' step settling 4 % on rigs with
            # deadbands, docs/commissioning.md)
            moved = null.value - held.value - config.valves.null_offset_v[r.leg]
            band = r.deadband_v.value
        for key, line, sign in (("friction_extend_v", ext, 1.0), ("friction_retract_v", ret, -1.0)):
            f = line.friction_v.value - sign * moved - band
            if band and math.isfinite(f):
                f = max(f, 0.0)
            if hasattr(old, key) and math.isfinite(f) and (f > 0.0 or band):
                top = float(getattr(old, "friction_limit_v", math.inf))
                seed = min(FRICTION_SEED_RATIO * f, top)
                capped = ", at the law's friction_limit_v" if seed < FRICTION_SEED_RATIO * f else ""
                where = " past the deadband" if band else ""
                out.append(f"        {key}: {seed:.4g}   # "
                           f"{FRICTION_SEED_RATIO:g} × the Coulomb friction's command{where} "
                           f"{f:.3g} ± {line.friction_v.sigma:.2g} V{capped}; the file had "
                           f"{getattr(old, key):.4g}")  # fmt: skip
    if not out:
        return []
    head = ["controller:   # the law's seeds per leg from the gain test",
            "  channel_overrides:   # per leg 1-6; a leg not listed keeps the file's"]  # fmt: skip
    return head + out


def _speed_limited(config: RigConfig, leg: int, extend: float, retract: float) -> str:
    """Why leg ``leg`` (0-5) is speed-limited, "" if it is not: its identified gain times the
    valve's limit is below what the rig file lets a motion ask of a leg
    (``motion.*_speed_max_m_s`` × ``preview_speed_ratio``, the speed the preview takes a leg to
    reach at full valve)."""
    m, limit = config.motion, config.valves.limit_v[leg]
    for way, gain, key in (("extending", extend, "extend"), ("retracting", retract, "retract")):
        asked = getattr(m, f"{key}_speed_max_m_s") * m.preview_speed_ratio
        if gain * limit < asked:
            return (f"speed-limited: {gain * limit * 1e3:.1f} mm/s {way} at {limit:g} V "
                    f"(gain × valves.limit_v) < {asked * 1e3:.0f} (motion.{key}_speed_max_m_s "
                    f"× preview_speed_ratio): its reference gains speed at "
                    f"{SPEED_LIMITED_ACCEL_M_S2:g} m/s², the full valve from a motion's "
                    f"first tick")  # fmt: skip
    return ""


def _read(path: Path) -> dict:
    try:
        data = parse_yaml(read_text(path))
    except (UnsafeFileError, yaml.YAMLError, OSError) as exc:
        raise ConfigError([f"{path}: {exc}"]) from None
    if not isinstance(data, dict):
        raise ConfigError([f"{path}: expected a mapping (a rig file or a commissioning patch)"])
    return data


def is_patch(path: str | Path) -> bool:
    """True if ``path`` reads as a commissioning patch (has ``patch_of``)."""
    try:
        return PATCH_KEY in _read(Path(path))
    except ConfigError:
        return False


def load_patched(patch: str | Path, base: str | Path | None = None) -> tuple[RigConfig, Path]:
    """The rig file ``patch`` names (or ``base``) with the patch merged, validated; and that
    rig file's path. Raises :class:`ConfigError` naming the patch for any problem."""
    patch = Path(patch)
    data = _read(patch)
    named = data.pop(PATCH_KEY, None)
    if base is None:
        if not isinstance(named, str) or not named:
            raise ConfigError([f"{patch}: {PATCH_KEY}: expected the path of the rig file"])
        base = Path(named)
        if not base.is_absolute() and not base.exists():
            base = patch.parent / base
    base = Path(base)
    config = load(base)
    try:
        patched = derive(config, data)
    except ConfigError as exc:
        raise ConfigError([f"{patch} (on {base}): {line}" for line in exc.lines]) from None
    return patched, base


def apply(patch: str | Path, base: str | Path | None = None) -> Path:
    """Write the patched rig file beside the old one (``NAME.commissioned.yaml``, then
    ``NAME.commissioned-2.yaml``... never over a file); return its path."""
    config, base = load_patched(patch, base)
    stamp = dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")
    header = (
        f"# {base.name} with the commissioning patch {Path(patch).name} applied ({stamp}).\n"
        f"# Written by stewartd commission apply; the original is unchanged beside it.\n"
    )
    text = header + yaml.safe_dump(config_data(config), sort_keys=False, allow_unicode=True)
    for k in range(1, 1000):
        name = f"{base.stem}.commissioned{'' if k == 1 else f'-{k}'}{base.suffix or '.yaml'}"
        out = base.with_name(name)
        try:
            fd = os.open(out, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            continue
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        load(out)  # what was written loads back
        return out
    raise ConfigError([f"{base.parent}: no free name for the commissioned rig file"])
