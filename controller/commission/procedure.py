"""The commissioning procedure: which tests run on each leg, in which order, and their fits.

:func:`commission` drives a session (:class:`~controller.commission.lockstep.LockstepSession`,
or any object with its ``hold``/``move``/``run``/``confirm`` methods) through, for every leg in
turn while the others hold at home:

1. ``sensor`` (each leg, first): the leg held at the two confirmation strokes, the
   operator's measured stroke at each: the sensor's scale and offset (and, from the hold
   commands, the load sensitivity); the leg then holds at its true mid-stroke;
2. ``null`` (all legs at once): holding still at true mid-stroke, the platform at its true
   home and so unloaded, the law adapting until it has converged: the mean command is the
   valve's null as the loop sees it;
3. ``gain`` (open loop, each way): a probe (the command stepped from the hold command until
   the leg moves: the breakaway), then two constant commands, each run from rest at the
   same end of the window for the same time, their speeds from the stroke's least-squares
   slope over the same late part of the run: velocity gain per direction (the null
   removed: the commands are relative to the hold command) and the Coulomb friction as
   the command intercept;
4. ``delay``: a multisine of valve command on top of a steady extension (open loop, so the
   leg never stops and its friction is constant): the open loop's response, fitted with the
   valve's data-sheet dynamics: the I/O delay, the flow lag's pole;
5. ``bandwidth``: a multisine of reference about mid-stroke (closed loop, the rig's law):
   the closed loop's response and its −3 dB bandwidth.

The velocities are measured through the rig file's sensor calibration and reported through
the identified one. Durations: ``quick`` is the short form (CI, and a check after a valve
change), the full form averages longer.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from controller.commission import identify as idf
from controller.commission.excite import CLOSED, OPEN, Test, multisine
from controller.config.records import RigConfig
from controller.ipc.protocol import COL_T, COL_TRUE_STROKE, COL_U, COL_Y
from hal.schema import N_CHANNELS

__all__ = ["TESTS", "LegResult", "Plan", "Result", "commission"]

TESTS = ("null", "gain", "delay", "sensor", "bandwidth")
NULL_SETTLED_V = 0.004  # the null hold ends when a second's mean command moved less than this
SETTLE_S = 0.3  # the hold before the tests when the null is not measured
MOVING_M_S = 0.003  # a leg moving faster than this is past its friction's smoothing


@dataclass(frozen=True)
class Plan:
    """How long and how hard each test runs (see the module doc)."""

    null_s: float
    ramp_v_s: float
    delay_window_s: float
    delay_freqs_hz: tuple[float, ...]
    sensor_hold_s: float
    bandwidth_window_s: float
    bandwidth_freqs_hz: tuple[float, ...]
    gain_extend_s: float = 10.0
    gain_retract_s: float = 16.0
    """The gain test's level runs, the same in the quick form: 4 s and 10 s read +4.5 % and
    +4.0 % on rig seed 3's leg 4, 6 s extending +2.8 % on rig seed 1's leg 5 (10 s: +0.5 %),
    the transients of the heavy platform not spent."""

    @staticmethod
    def of(quick: bool) -> Plan:
        if quick:
            return Plan(5.0, 20.0, 0.5, (4, 8, 14, 20, 28, 38, 50), 0.3, 1.0,
                        (1, 2, 3, 5, 8, 12, 18, 27, 40))  # fmt: skip
        return Plan(8.0, 8.0, 1.0, (3, 6, 10, 15, 21, 28, 36, 45, 55), 0.8, 2.0,
                    (0.5, 1, 1.5, 2.5, 4, 6, 9, 13, 19, 27, 40))  # fmt: skip


@dataclass
class LegResult:
    """Everything identified on one leg (0-5), SI units; ``None`` for a test not run."""

    leg: int
    hold_v: idf.Estimate | None = None
    null_v: idf.Estimate | None = None
    extend: idf.VelocityLine | None = None
    retract: idf.VelocityLine | None = None
    plant: idf.PlantFit | None = None
    sensor_gain_m_per_v: idf.Estimate | None = None
    sensor_offset_m: idf.Estimate | None = None
    load_sensitivity_v_per_m: float | None = None
    bandwidth_hz: idf.Estimate | None = None
    bandwidth_true_hz: float | None = None
    home_m: float = 0.0
    """The leg's true mid-stroke as its sensor reads it through the rig file (m): 0 until
    the sensor test, then through the identified calibration."""
    closed_loop: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    open_loop: tuple[np.ndarray, np.ndarray] | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def scale(self) -> float:
        """True stroke per measured stroke: identified sensor gain over the file's (1 before
        the sensor test)."""
        return self._scale

    _scale: float = 1.0


@dataclass
class Result:
    """One commissioning run: the rig file it ran on, the plan, per-leg results."""

    config: RigConfig
    quick: bool
    tests: tuple[str, ...]
    legs: list[LegResult]
    ticks: int = 0


def _leg_rows(rows: np.ndarray, leg: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return rows[:, COL_T], rows[:, COL_Y + leg], rows[:, COL_U + leg]


def commission(
    session, config: RigConfig, legs: Sequence[int], tests: Sequence[str], quick: bool
) -> Result:
    """Run ``tests`` (names of :data:`TESTS`) on ``legs`` (0-5) through ``session``."""
    plan = Plan.of(quick)
    c = config.commission
    results = [LegResult(n) for n in legs]
    gf, of = config.sensors.gain_m_per_v, config.sensors.offset_m
    session.hold(SETTLE_S)
    if "sensor" in tests:
        for res in results:
            n = res.leg
            _sensor(session, res, config, plan, gf[n], of[n])
            g, o = res.sensor_gain_m_per_v.value, res.sensor_offset_m.value
            res.home_m = gf[n] * (0.0 - o) / g + of[n]
            session.move(n, res.home_m, settle_s=0.05)
    hold = _null_hold(session, plan, [r.leg for r in results]) if "null" in tests else (
        session.hold(SETTLE_S))  # fmt: skip
    for res in results:
        n = res.leg
        res.hold_v = idf.hold_command(hold[:, COL_U + n])
        if "null" in tests:
            res.null_v = idf.Estimate(res.hold_v.value + config.valves.null_offset_v[n],
                                      res.hold_v.sigma)  # fmt: skip
    v_top = min(0.8 * c.speed_max_m_s, 0.04)
    for res in results:
        n, centre, home = res.leg, res.hold_v.value, res.home_m
        if "gain" in tests:
            res.extend, res.retract = (
                _gain(session, res, config, plan, centre, sign) for sign in (1.0, -1.0)
            )
            session.move(n, home, settle_s=0.1)
        if "delay" in tests and res.extend is not None and math.isfinite(res.extend.gain.value):
            _delay(session, res, config, plan, centre, v_top, home)
        if "bandwidth" in tests:
            _bandwidth(session, res, config, plan, gf[n], of[n])
    return Result(config, quick, tuple(tests), results, getattr(session, "ticks", 0))


def _null_hold(session, plan: Plan, legs: Sequence[int]) -> np.ndarray:
    """Hold every leg still, the law adapting, until the mean commands of the last two
    seconds agree within :data:`NULL_SETTLED_V` (at least ``plan.null_s``, at most four
    times); the rows of the last second."""
    session.channels.adapt = True
    rows = [session.hold(1.0) for _ in range(max(2, round(plan.null_s)))]
    cols = [COL_U + n for n in legs]
    while len(rows) < 4 * plan.null_s:
        a, b = rows[-2][:, cols].mean(axis=0), rows[-1][:, cols].mean(axis=0)
        if np.max(np.abs(a - b)) < NULL_SETTLED_V:
            break
        rows.append(session.hold(1.0))
    session.channels.adapt = False
    return rows[-1]


START_MARGIN_M = 0.013
"""Open-loop levels start this far inside the window: the supervisor's guard-zone taper
(limit_v over :data:`~excite.GUARD_M`, 400 V/m) cuts a few volts ~10 mm from its end."""
VELOCITY_SEED_M_V_S = (0.0107, 0.021)
PROBE_STEP_V, PROBE_DWELL_S, PROBE_SPEED_M_S = 0.1, 0.3, 0.003
PROBE_FROM = 0.25
"""The probe starts at this share of the law's friction seed (1.5 × the nominal friction's
command): below any leg's with friction ×0.5 and valve gain ×1.3."""
BREAKAWAY_M_S = 0.0005
LEVEL_SPEED_M_S = (0.0045, 0.009)
"""The levels' speeds: above the friction's smoothing (tanh(4) = 0.9993), within the window."""
LEVEL_RETRIES = 2
LEVEL_FIRST_M_S = (0.0065, 0.0099, 0.0085)
"""The first level is the fast one: accepted within these speeds, else run again aiming at
the third (the second level is at ``LEVEL_SPEED_M_S[0]``)."""
BRAKE_V, BRAKE_S = 2.0, 1.0
"""After a level the command is this much the other way (relative to the hold command)
until the leg stops: a leg handed to the law at 9 mm/s with a 3 s lag overshoots by
over the tracking limit."""
LEVEL_FROM = 0.6
"""Each level's speed is fitted over the last 40 % of its run (the same for every level)."""


def _probe_stop(sign: float):
    """Stop a probe once the leg moved ``PROBE_SPEED_M_S`` over a whole dwell."""
    state = [0.0, -1.0]

    def stop(t_s: float, y_m: float, speed_m_s: float) -> bool:
        k = float(int(t_s / PROBE_DWELL_S))
        if k == state[1]:
            return False
        moved = sign * (y_m - state[0])
        state[0], state[1] = y_m, k
        return k >= 2.0 and moved >= PROBE_SPEED_M_S * PROBE_DWELL_S

    return stop


def _gain(session, res: LegResult, config: RigConfig, plan: Plan, centre: float, sign: float):
    """One direction's velocity line from two constant commands, each run from rest at the
    same end of the window for the same time (see :func:`~identify.velocity_levels`): a
    probe first (the command stepped until the leg moves), then the levels chosen from it
    and the law's velocity seed."""
    n, c, h = res.leg, config.commission, config.loop.period_s
    reach = c.stroke_window_m - START_MARGIN_M
    start = -sign * reach
    limit = c.valve_limit_v - abs(centre) - 0.3
    direction = "extend" if sign > 0 else "retract"
    _travel(session, n, start, centre, limit, c.speed_max_m_s)
    first = PROBE_FROM * _friction_seed(config, n, sign)
    probe = Test("gain probe", n, OPEN, (limit - first) / PROBE_STEP_V * PROBE_DWELL_S + 1.0,
                 lambda t: sign * min(first + PROBE_STEP_V * (1.0 + int(t / PROBE_DWELL_S)),
                                      limit),
                 stop=_probe_stop(sign), centre_v=centre)  # fmt: skip
    rows, why = session.run(probe)
    _, y, u = _leg_rows(rows, n)
    if why != "stop":
        res.notes.append(f"gain ({direction}): the leg did not move up to {limit:.2f} V")
        return None
    dwell = round(PROBE_DWELL_S / h)
    breakaway = math.nan
    for k in range(dwell, len(y), dwell):
        if sign * (y[k] - y[k - dwell]) >= BREAKAWAY_M_S * PROBE_DWELL_S:
            breakaway = float(abs(u[k - 1] - centre))
            break
    seed = _velocity_seed(config, n, sign)
    duration = plan.gain_extend_s if sign > 0 else plan.gain_retract_s
    lo = LEVEL_SPEED_M_S[0]

    def level(u_rel: float, from_m: float = start):
        _travel(session, n, from_m, centre, limit, c.speed_max_m_s)
        signal, stop, watch, braked = _level(sign * u_rel, duration, sign, reach)
        rows, _ = session.run(Test("gain", n, OPEN, duration + BRAKE_S, signal, stop=stop,
                                   centre_v=centre, turn=watch))  # fmt: skip
        t, y, _ = _leg_rows(rows, n)
        span = min(duration, braked[0] if braked[0] >= 0.0 else t[-1] - t[0])
        keep = t - t[0] <= span
        t, y = t[keep], y[keep] * res.scale
        return u_rel, (t, y, span), sign * idf.steady_speed(t, y, LEVEL_FROM * span).value

    u1, run1, v1 = level(min(abs(u[-1] - centre), limit))
    for _ in range(LEVEL_RETRIES):  # the probe sees the lagged speed: bring level 1 inside
        if LEVEL_FIRST_M_S[0] <= v1 <= LEVEL_FIRST_M_S[1] or not math.isfinite(v1):
            break
        u1, run1, v1 = level(min(max(u1 + (LEVEL_FIRST_M_S[2] - v1) / seed, 0.0), limit))
    # the slower level starts further in, so that both runs' fitted stretches (the same
    # elapsed time) are centred on the same stroke: the load the platform puts on the leg
    # changes along it (the weight's share, nonlinear hydraulics: +8 % retracting without)
    shift = sign * (0.5 * (1.0 + LEVEL_FROM)) * run1[2] * max(0.0, v1 - lo)
    start2 = max(-reach, min(reach, start + shift))
    u2, run2, _ = level(min(max(u1 + (lo - v1) / seed, 0.0), limit), start2)
    levels, runs = [u1, u2], [run1, run2]
    common = min(r[2] for r in runs)
    speeds = [idf.steady_speed(t[t - t[0] <= common], y[t - t[0] <= common],
                               LEVEL_FROM * common) for t, y, _ in runs]  # fmt: skip
    if common < 0.95 * duration:
        res.notes.append(f"gain ({direction}): a level reached the window after {common:.1f} s"
                         f" of {duration:g}")  # fmt: skip
    line = idf.velocity_levels([sign * x for x in levels], speeds, sign)
    return idf.VelocityLine(line.gain, line.friction_v, breakaway, line.nonlinearity,
                            line.samples, line.u_v, line.v_m_s, line.lag_s)  # fmt: skip


def _level(value_v: float, duration_s: float, sign: float, reach_m: float):
    """A constant command for ``duration_s`` or until the leg is ``reach_m`` out, then the
    brake (:data:`BRAKE_V` the other way) until the leg stops (the law then holds it);
    returns (the test's signal, stop and turn, and a list whose item is when it braked)."""
    brake = -sign * BRAKE_V
    braked = [-1.0]

    def watch(t_s: float, y_m: float, speed_m_s: float) -> bool:
        if braked[0] < 0.0 and (t_s >= duration_s or sign * y_m >= reach_m):
            braked[0] = t_s
        return False

    def signal(t_s: float) -> float:
        return value_v if braked[0] < 0.0 else brake

    def stop(t_s: float, y_m: float, speed_m_s: float) -> bool:
        return braked[0] >= 0.0 and sign * speed_m_s <= 0.0

    return signal, stop, watch, braked


TRAVEL_V, TRAVEL_MIN_M, BRAKE_LEAD_S, BRAKE_MARGIN_M = 3.5, 0.015, 0.5, 0.005
"""Between the gain test's runs the leg travels back open loop at :data:`TRAVEL_V` from the
hold command and brakes (:data:`BRAKE_V`) when the distance left is what ``BRAKE_LEAD_S`` at
its speed and ``BRAKE_MARGIN_M`` cover; the law then moves it the last millimetres. A move
under the law at the commissioning speed takes 13 s for the 130 mm."""


def _travel(
    session, leg: int, target_m: float, centre: float, limit_v: float, speed_max_m_s: float
) -> None:
    """Take ``leg`` to ``target_m`` quickly (see :data:`TRAVEL_V`); it brakes early rather than
    pass ``speed_max_m_s``."""
    y0 = float(session.loop.y[leg])
    window = session.channels.window_m
    if abs(y0) > window - BRAKE_MARGIN_M:  # at the window's end (a test stopped there)
        session.move(leg, math.copysign(window - 2.0 * BRAKE_MARGIN_M, y0), settle_s=0.0)
    d = target_m - float(session.loop.y[leg])
    if abs(d) > TRAVEL_MIN_M:
        sign = 1.0 if d > 0 else -1.0
        drive, brake = sign * min(TRAVEL_V, limit_v), -sign * BRAKE_V
        state = [0.0]

        def watch(t_s: float, y_m: float, speed_m_s: float) -> bool:
            left = sign * (target_m - y_m)
            v = sign * speed_m_s
            if state[0] == 0.0 and (left <= v * BRAKE_LEAD_S + BRAKE_MARGIN_M
                                    or v > speed_max_m_s):  # fmt: skip
                state[0] = 1.0
            return False

        def signal(t_s: float) -> float:
            return brake if state[0] else drive

        def stop(t_s: float, y_m: float, speed_m_s: float) -> bool:
            stuck = t_s > 3.0 and abs(speed_m_s) < 0.001 and not state[0]
            return stuck or (state[0] == 1.0 and sign * speed_m_s <= 0.0)

        session.run(Test("travel", leg, OPEN, 30.0, signal, stop=stop, centre_v=centre,
                         turn=watch))  # fmt: skip
    session.move(leg, target_m, settle_s=0.2)


def _friction_seed(config: RigConfig, leg: int, sign: float) -> float:
    """The law's friction seed k_c± (V) where it has one, else 0."""
    gains = config.controller.channel_gains.get(config.controller.law)
    key = "friction_extend_v" if sign > 0 else "friction_retract_v"
    return float(getattr(gains[leg], key, 0.0) or 0.0) if gains else 0.0


def _velocity_seed(config: RigConfig, leg: int, sign: float) -> float:
    """The rig file's idea of the leg's velocity gain (m/(V·s)): the inverse of the law's
    feedforward seed k± where the law has one, else :data:`VELOCITY_SEED_M_V_S`."""
    gains = config.controller.channel_gains.get(config.controller.law)
    key = "kff_extend_v_s_per_m" if sign > 0 else "kff_retract_v_s_per_m"
    k = getattr(gains[leg], key, None) if gains else None
    return 1.0 / k if k else VELOCITY_SEED_M_V_S[0 if sign > 0 else 1]


def _sensor(session, res: LegResult, config: RigConfig, plan: Plan, gf: float, of: float) -> None:
    """Hold at the two confirmation strokes; the leg then holds where it was."""
    n, c = res.leg, config.commission
    volts, truth, holds = [], [], []
    for x in c.confirm_positions_m:
        session.move(n, x, settle_s=0.15)
        rows = session.hold(plan.sensor_hold_s)
        volts.append(idf._blocks_mean((rows[:, COL_Y + n] - of) / gf))
        holds.append(float(np.mean(rows[:, COL_U + n])))
        truth.append(session.confirm(n, rows))
    (v0, v1), (x0, x1) = volts, truth
    gain = (x1 - x0) / (v1.value - v0.value)
    offset = x0 - gain * v0.value
    res_m = c.gauge_resolution_m / math.sqrt(12.0)
    dv = math.hypot(v0.sigma, v1.sigma)
    sg = abs(gain) * math.hypot(math.sqrt(2.0) * res_m / (x1 - x0), dv / (v1.value - v0.value))
    so = math.hypot(res_m, abs(v0.value) * sg, abs(gain) * v0.sigma)
    res.sensor_gain_m_per_v = idf.Estimate(gain, sg)
    res.sensor_offset_m = idf.Estimate(offset, so)
    res.load_sensitivity_v_per_m = (holds[1] - holds[0]) / (x1 - x0)
    res._scale = gain / gf


def _delay(
    session,
    res: LegResult,
    config: RigConfig,
    plan: Plan,
    centre: float,
    v_top: float,
    home: float,
) -> None:
    n, c, h = res.leg, config.commission, config.loop.period_s
    line = res.extend
    speed = 0.4 * v_top
    u0 = line.friction_v.value + speed / line.gain.value
    freqs = plan.delay_freqs_hz
    amps = [f / freqs[0] for f in freqs]
    probe = multisine(amps, freqs, 1e-9)
    peak = max(abs(probe(k * h)) for k in range(round(1.0 / h)))
    room = min(2.0, c.valve_limit_v - abs(centre) - u0 - 0.3, 0.8 * u0)
    if room <= 0.1:
        res.notes.append(f"delay: not run, no valve command left above {u0:.2f} V")
        return
    fade = 0.1
    amps = [a * room / peak for a in amps]
    excite = multisine(amps, freqs, fade)
    session.move(n, -0.4 * c.stroke_window_m, settle_s=0.1)
    test = Test("delay", n, OPEN, fade + 0.05 + plan.delay_window_s,
                lambda t: u0 + excite(t), centre_v=centre)  # fmt: skip
    rows, why = session.run(test)
    session.move(n, home, settle_s=0.1)
    first = round((fade + 0.05) / h)
    last = first + round(plan.delay_window_s / h)
    if why == "window" or len(rows) < last:
        res.notes.append(f"delay: the test ended early ({why})")
        return
    t, y, u = _leg_rows(rows[first:last], n)
    hf, rel = idf.response(t, y * res.scale, u, freqs)
    res.open_loop = (np.asarray(freqs, dtype=float), hf)
    res.plant = idf.plant_fit(freqs, hf, rel, h, c.valve_bandwidth_hz, c.valve_damping)


def _bandwidth(session, res: LegResult, config: RigConfig, plan: Plan, gf: float, of: float):
    n, h = res.leg, config.loop.period_s
    freqs = plan.bandwidth_freqs_hz
    amps = [min(0.3e-3 / math.sqrt(f), 0.5e-3) for f in freqs]
    fade = 0.2
    excite = multisine(amps, freqs, fade)
    home = res.home_m
    test = Test("bandwidth", n, CLOSED, fade + 0.1 + plan.bandwidth_window_s,
                lambda t: home + excite(t))  # fmt: skip
    session.channels.adapt = True  # the closed loop as the rig runs it
    rows, _ = session.run(test)
    session.channels.adapt = False
    session.move(n, home, settle_s=0.05)
    first = round((fade + 0.1) / h)
    last = first + round(plan.bandwidth_window_s / h)
    rows = rows[first:last]
    t = rows[:, COL_T]
    # the telemetry's r is the sequencer's (home); the test's own, tick by tick from its start
    r = np.array([home + excite(k * h) for k in range(first, last)])
    gain = res.sensor_gain_m_per_v.value if res.sensor_gain_m_per_v else gf
    y = gain * (rows[:, COL_Y + n] - of) / gf
    hc, rel = idf.response(t, y, r, freqs)
    ht, _ = idf.response(t, rows[:, COL_TRUE_STROKE + n], r, freqs)
    bw = idf.bandwidth_hz(freqs, hc)
    lo = idf.bandwidth_hz(freqs, hc * (1.0 + rel))
    hi = idf.bandwidth_hz(freqs, hc * (1.0 - rel))
    res.bandwidth_hz = idf.Estimate(bw, abs(lo - hi) / 2.0 if math.isfinite(lo - hi) else math.nan)
    res.bandwidth_true_hz = idf.bandwidth_hz(freqs, ht)
    res.closed_loop = (np.asarray(freqs, dtype=float), hc, ht)


def all_legs() -> tuple[int, ...]:
    return tuple(range(N_CHANNELS))
