"""Rules that span sections of a rig file: what would fault at once, or could not work at all.

Each check returns :class:`~hal.schema.Problem` s naming the key to change:

- every leg at mid-stroke at the home pose;
- the sensor band: ``safety.sensor_valid_v`` strictly inside ``sensors.full_scale_v`` (a
  wire break reads the converter's end, which must fall outside the band), and every leg's
  soft stroke mapping into the band (a negative gain with the default offset puts a leg at
  rest "out of range");
- the thresholds inside the stroke (``max_jump_m``, ``tracking_error_max_m``), and the follow
  check's travel beyond what a crossing reads alike, its separation under the tracking limit;
- the law's filters below half the loop rate;
- the Jacobian's condition number at home and over the workspace the soft stroke allows
  (sampled: rays from home in 64 directions, out to where the first leg reaches the soft
  limit), within ``motion.condition_max`` (a singular geometry would crash the IK and the
  simulated platform);
- the simulated rig: legs at open() inside the soft stroke, a physical (positive definite,
  triangle-inequality) inertia;
- a CAN rig: a silent companion seen (``loop.companion_timeout_ms`` and one 5 ms check) inside
  the output nodes' heartbeat consumer time, the guard time a host's death is judged by.

Not real-time (numpy, allocation); used by :mod:`controller.config.load`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from controller.config.records import RigConfig
from controller.ipc.protocol import PARENT_CHECK_S
from controller.rig.workspace import workspace_poses
from hal.kinematics import Kinematics
from hal.schema import ABSENT, N_CHANNELS, Problem

__all__ = ["rig_problems", "workspace_condition"]


def rig_problems(config: RigConfig) -> list[Problem]:
    """Every cross-section problem of a parsed rig (empty when it can run)."""
    kin = Kinematics(config.geometry)
    problems = _mid_stroke(config, kin)
    problems += _sensor_band(config)
    problems += _thresholds(config)
    problems += _filters(config)
    if not problems:  # the condition number needs a consistent home pose
        problems += _singularity(config, kin)
    problems += _sim(config)
    problems += _companion_guard(config)
    problems += _transducer_map(config)
    problems += _commission(config)
    return problems


def _mid_stroke(config: RigConfig, kin: Kinematics) -> list[Problem]:
    out = []
    p = kin.leg_outputs(config.geometry.home.as_tuple())
    tol = config.geometry.mid_stroke_tolerance_m
    for n in range(N_CHANNELS):
        if not abs(p[n]) <= tol:
            allowed = (
                f"leg {n + 1} is {p[n] * 1e3:+.3f} mm from mid-stroke at the home pose "
                f"(allowed ±{tol * 1e3:g} mm); set mid_stroke_length_m[{n}] to "
                f"{config.geometry.mid_stroke_length_m[n] + p[n]:.6f} or fix the joints"
            )
            value = config.geometry.mid_stroke_length_m[n]
            out.append(Problem(f"geometry.mid_stroke_length_m[{n}]", value, allowed))
    return out


def _sensor_band(config: RigConfig) -> list[Problem]:
    lo, hi = config.safety.sensor_valid_v
    fs_lo, fs_hi = config.sensors.full_scale_v
    if not lo < hi:
        return [Problem("safety.sensor_valid_v", [lo, hi], "expected [low, high], low < high")]
    if not fs_lo < lo < hi < fs_hi:
        allowed = (
            f"must lie strictly inside sensors.full_scale_v [{fs_lo:g}, {fs_hi:g}] V: a wire "
            "break reads the converter's end, which must fall outside the valid band"
        )
        return [Problem("safety.sensor_valid_v", [lo, hi], allowed)]
    out = []
    soft = config.stroke.soft_limit_m
    gains, offsets = config.sensors.gain_m_per_v, config.sensors.offset_m
    for n in range(N_CHANNELS):
        volts = [(y - offsets[n]) / gains[n] for y in (-soft, 0.0, soft)]
        if not all(lo <= v <= hi for v in volts):
            allowed = (
                f"with offset_m[{n}] = {offsets[n]:g} m, leg {n + 1} at -soft, mid-stroke and "
                f"+soft reads {', '.join(f'{v:.3g}' for v in volts)} V; every stroke inside "
                f"±{soft:g} m must read inside safety.sensor_valid_v [{lo:g}, {hi:g}] V, or a "
                "leg at rest faults SENSOR_RANGE"
            )
            out.append(Problem(f"sensors.gain_m_per_v[{n}]", gains[n], allowed))
    return out


def _thresholds(config: RigConfig) -> list[Problem]:
    out, hard = [], config.stroke.hard_limit_m
    for key in ("max_jump_m", "tracking_error_max_m"):
        value = getattr(config.safety, key)
        if not value < hard:
            allowed = f"must be < stroke.hard_limit_m ({hard:g} m), or the check never acts"
            out.append(Problem(f"safety.{key}", value, allowed))
    return out + _follow(config) + _drift(config)


def _drift(config: RigConfig) -> list[Problem]:
    """LEG_DRIFT's speed over the two speeds it reports (controller/loop/safety.py)."""
    s = config.safety
    report = max(s.drift_speed_m_s, s.drift_sink_speed_m_s)
    if s.drift_fault_speed_m_s > report:
        return []
    allowed = (
        f"must be > safety.drift_speed_m_s and safety.drift_sink_speed_m_s ({report:g} m/s): "
        "a leg is reported drifting before LEG_DRIFT latches"
    )
    return [Problem("safety.drift_fault_speed_m_s", s.drift_fault_speed_m_s, allowed)]


def _follow(config: RigConfig) -> list[Problem]:
    """The follow check's travel beyond a crossing's, its separation under the tracking
    limit (controller/loop/follow.py)."""
    s, out = config.safety, []
    crossing_m = 2.0 * s.follow_tolerance_v * max(abs(g) for g in config.sensors.gain_m_per_v)
    if not s.follow_travel_m > crossing_m:
        allowed = (
            f"must be > {crossing_m:.6g} m (twice safety.follow_tolerance_v "
            f"{s.follow_tolerance_v:g} V through the largest sensor gain): a leg crossing a "
            "jammed one reads alike that far, and would latch SENSOR_FOLLOWS"
        )
        out.append(Problem("safety.follow_travel_m", s.follow_travel_m, allowed))
    if not s.follow_separation_m < s.tracking_error_max_m:
        allowed = (
            f"must be < safety.tracking_error_max_m ({s.tracking_error_max_m:g} m), or a "
            "broken wire latches TRACKING_ERROR before the follow check can name it"
        )
        out.append(Problem("safety.follow_separation_m", s.follow_separation_m, allowed))
    return out


def _filters(config: RigConfig) -> list[Problem]:
    """Every law's filter corners (its gains' fields in Hz) below half the loop rate."""
    out, nyquist = [], 0.5 * config.loop.rate_hz
    g = config.controller
    allowed = f"must be < half of loop.rate_hz ({nyquist:g} Hz): above it, no filtering"
    for law, channels in g.channel_gains.items():
        keys = [f.name for f in dataclasses.fields(channels[0]) if f.metadata.get("unit") == "Hz"]
        for key in keys:
            for ch, gains in enumerate(channels, start=1):
                value = getattr(gains, key)
                if value < nyquist:  # 0 (error_filter_hz: no filter) passes too
                    continue
                overridden = key in g.channel_overrides.get(ch, {}).get(law, {})
                path = f"controller.channel_overrides.{ch}.{law}.{key}" if overridden else None
                out.append(Problem(path or f"controller.{law}.{key}", value, allowed))
                if not overridden:
                    break
    return out


_CONDITIONS: dict[tuple[Any, float], tuple[float, Any]] = {}
"""workspace_condition's results by (geometry, soft limit), what they depend on alone: a rig
derived with other gains (``derive``: every bench variant, ``set-gains``) is not searched
again (7 ms a load, ~40 % of it; 530 loads in the in-process tests)."""
_CONDITIONS_KEPT = 64


def workspace_condition(config: RigConfig, kin: Kinematics | None = None) -> tuple[float, Any]:
    """(worst scaled cond(J), its pose) over home and the sampled soft-stroke workspace
    (:func:`controller.rig.workspace.workspace_poses`: 64 rays from home, each sampled half
    way and where the first leg reaches ``stroke.soft_limit_m``). A pure function of the
    geometry and the soft limit: kept for the last :data:`_CONDITIONS_KEPT` of them."""
    key = (config.geometry, config.stroke.soft_limit_m)
    found = _CONDITIONS.get(key)
    if found is None:
        found = _workspace_condition(config, kin)
        if len(_CONDITIONS) >= _CONDITIONS_KEPT:
            _CONDITIONS.clear()
        _CONDITIONS[key] = found
    return found


def _workspace_condition(config: RigConfig, kin: Kinematics | None) -> tuple[float, Any]:
    kin = kin or Kinematics(config.geometry)
    worst, where = -1.0, tuple(config.geometry.home.as_tuple())
    for pose in workspace_poses(config, kin):
        cond = kin.condition_number(tuple(pose))
        if not cond <= worst:
            worst, where = cond, tuple(float(x) for x in pose)
            if not math.isfinite(cond):
                return worst, where
    return worst, where


def _singularity(config: RigConfig, kin: Kinematics) -> list[Problem]:
    limit = config.motion.condition_max
    home = config.geometry.home.as_tuple()
    at_home = kin.condition_number(home)
    if not at_home <= limit:
        allowed = (
            f"cond(J) at the home pose is {at_home:.4g}, over motion.condition_max ({limit:g}): "
            "the geometry is singular or nearly (e.g. all legs parallel); fix the joints"
        )
        return [Problem("geometry", ABSENT, allowed)]
    worst, pose = workspace_condition(config, kin)
    if worst <= limit:
        return []
    shown = ", ".join(f"{x:.4g}" for x in pose)
    allowed = (
        f"cond(J) reaches {worst:.4g} at pose ({shown}) inside the soft stroke, over "
        f"motion.condition_max ({limit:g}): a motion within the stroke could reach a singular "
        "pose; fix the joints or reduce stroke.soft_limit_m"
    )
    return [Problem("geometry", ABSENT, allowed)]


def _commission(config: RigConfig) -> list[Problem]:
    """The commissioning limits reduce the rig's: never above them."""
    c, out = config.commission, []
    limit = min(config.valves.limit_v)
    if c.valve_limit_v > limit:
        allowed = f"must be ≤ valves.limit_v ({limit:g} V): commissioning reduces the limits"
        out.append(Problem("commission.valve_limit_v", c.valve_limit_v, allowed))
    soft = config.stroke.soft_limit_m
    if c.stroke_window_m > soft:
        allowed = f"must be ≤ stroke.soft_limit_m ({soft:g} m): commissioning reduces the limits"
        out.append(Problem("commission.stroke_window_m", c.stroke_window_m, allowed))
    speed = min(config.motion.extend_speed_max_m_s, config.motion.retract_speed_max_m_s)
    if c.speed_max_m_s > speed:
        allowed = f"must be ≤ the rig's slower leg speed limit ({speed:g} m/s, motion)"
        out.append(Problem("commission.speed_max_m_s", c.speed_max_m_s, allowed))
    return out


def _sim(config: RigConfig) -> list[Problem]:
    params = config.hal.params
    if config.hal.backend != "sim" or params is None:
        return []
    out, soft = [], config.stroke.soft_limit_m
    for n, y in enumerate(params.initial_stroke_m):
        if not abs(y) <= soft:
            allowed = f"must be within ±stroke.soft_limit_m ({soft:g} m), the commanded stroke"
            out.append(Problem(f"hal.sim.initial_stroke_m[{n}]", y, allowed))
    inertia = params.platform.inertia_kg_m2
    i0, i1, i2 = inertia
    key = "hal.sim.platform.inertia_kg_m2"
    if not min(inertia) > 0.0:
        allowed = "principal moments must all be > 0 kg·m² (a positive definite inertia)"
        out.append(Problem(key, list(inertia), allowed))
    elif not (i0 <= i1 + i2 and i1 <= i0 + i2 and i2 <= i0 + i1):
        allowed = "each principal moment must be ≤ the sum of the other two (a physical body)"
        out.append(Problem(key, list(inertia), allowed))
    return out


TRANSDUCER_KEYS = {"can": "pressures", "daq": "pressure_channels"}
"""Per backend, the key of its section that maps the chamber pressure transducers."""


def _transducer_map(config: RigConfig) -> list[Problem]:
    """A rig file with ``pressure.transducers`` maps them in its backend's section (the
    simulated rig reports its own): refused here, by check-config, not only at open."""
    key = TRANSDUCER_KEYS.get(config.hal.backend)
    params = config.hal.params
    if not config.pressure.transducers or key is None or params is None:
        return []
    if getattr(params, key) is not None:
        return []
    allowed = (
        "pressure.transducers is true: name the twelve chamber pressures (cap sides of legs "
        f"1-6, then rod sides; docs/{config.hal.backend}.md), or set pressure.transducers: false"
    )
    return [Problem(f"hal.{config.hal.backend}.{key}", ABSENT, allowed)]


def _companion_guard(config: RigConfig) -> list[Problem]:
    """The consumer time as :func:`hal.can.setup.consumer_time_ms` sets it (the rig file's,
    else 3 heartbeats of whole ticks), read off the parameters so python-can is not imported."""
    params, loop = config.hal.params, config.loop
    if config.hal.backend != "can" or params is None:
        return []
    consumer_s = params.host_heartbeat_timeout_s
    if consumer_s is None:
        consumer_s = (
            3 * max(1, round(params.host_heartbeat_period_s / loop.period_s)) * loop.period_s
        )
    seen_ms = loop.companion_timeout_ms + 1e3 * PARENT_CHECK_S
    if seen_ms <= 1e3 * consumer_s + 1e-9:
        return []
    allowed = (
        f"a silent companion is seen after this and one {1e3 * PARENT_CHECK_S:g} ms check "
        f"({seen_ms:g} ms): must fit the output nodes' heartbeat consumer time "
        f"({1e3 * consumer_s:g} ms, hal.can.host_heartbeat_timeout_s), the guard time a "
        "host's death is judged by"
    )
    return [Problem("loop.companion_timeout_ms", loop.companion_timeout_ms, allowed)]
