"""The commissioning procedure: which tests run on each leg, in which order, and their fits.

:func:`commission` drives a session (:class:`~controller.commission.lockstep.LockstepSession`,
or any object with its ``hold``/``move``/``run``/``confirm`` methods) through, for every leg in
turn while the others hold at home:

1. ``sensor`` (each leg, first): the leg held at the two confirmation strokes, the
   operator's measured stroke at each: the sensor's scale and offset (and, from the hold
   commands, the load sensitivity); the leg then holds at its true mid-stroke;
2. ``null`` (all legs at once): holding still at true mid-stroke, the platform at its true
   home and so unloaded, the law frozen until every leg's command has settled, then
   adapting for :data:`NULL_ADAPT_S`: the mean command is the valve's null as the loop sees
   it;
3. ``gain`` (open loop, each way): four passes through home, each a constant command from
   35 mm on one side to as far on the other (extending fast, retracting fast, extending
   slow, retracting slow, at about :data:`GAIN_SPEEDS_M_S`), each measured over the 10 mm
   either side of home (its speed, and the valve's mean command there, the pressure
   feedback included): velocity gain per direction (the null removed: the commands are
   relative to the hold command) and the Coulomb friction as the command intercept;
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
from controller.commission.args import TESTS
from controller.commission.excite import CLOSED, OPEN, Test, multisine
from controller.commission.patch import significant_band
from controller.config.records import RigConfig
from controller.ipc.protocol import COL_T, COL_TRUE_STROKE, COL_U, COL_Y
from controller.rig.dynamics import LoadModel, leg_forces
from hal.kinematics import Kinematics
from hal.schema import N_CHANNELS

__all__ = ["TESTS", "LegResult", "Plan", "Result", "commission"]

NULL_SETTLED_V = 0.004
"""The null hold ends when two consecutive :data:`NULL_WINDOW_S` means of every leg's command
agree within this (V), and the last one's standard error (from its block means) is below it:
two means of a ring can agree by chance (0.179 ± 0.053 V against 0.23 V did, on CAN)."""
NULL_WINDOW_S = 2.0
"""The null hold's window (s): longer than one period of the slowest ring seen while holding,
the platform's sway on the leaky plant behind the emulated CAN nodes (1.5 s), so a ring
that is still decaying does not pass for a settled hold between two 1 s means."""
NULL_MAX_S = 60.0
"""The null hold's frozen part ends here if the commands never settle (s); the report then
says so."""
NULL_ADAPT_S = 4.0
"""The null hold's last part (s), the law adapting; the null is its last :data:`NULL_WINDOW_S`
mean. Frozen, a leg at rest on a leaky plant with seal friction and a 12-bit sensor sat with
its command where the reading's count put it: the emulated DAQ card's leg 1 read 0.207-0.210 V
against 0.23 V (the law's bias, hunting through the friction and the counts, 0.214-0.221)."""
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
            return Plan(5.0, 20.0, 0.5, (4, 8, 14, 20, 28, 38, 50, 64, 80), 0.3, 2.0,
                        BANDWIDTH_FREQS_HZ)  # fmt: skip
        return Plan(8.0, 8.0, 1.0, (3, 6, 10, 15, 21, 28, 36, 45, 55, 64, 75, 90), 0.8, 8.0,
                    BANDWIDTH_FREQS_HZ)  # fmt: skip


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
    load_sensitivity: idf.Estimate | None = None
    """The hold command's change per newton of the leg's static load (V/N), from the null
    hold at home and the hold at the second pose (``load`` test)."""
    breakaway_v: tuple[idf.Estimate, idf.Estimate] | None = None
    """(extending, retracting): the command past the null hold's (V, each ≥ 0 when the leg
    needs a push that way) at which the leg at rest at home starts to move on a slow ramp
    (``gain`` test, :func:`_ramps`)."""
    deadband_v: idf.Estimate | None = None
    """The valve's deadband (V, half the band's width) from the ramps through null
    (``gain`` test, :func:`_ramps`)."""
    valve_null_v: idf.Estimate | None = None
    """The valve's own null (V, in the rig file's terms) from the same ramps: the band's
    centre (:func:`~identify.ramp_band`). The loop's null, the command that holds the leg
    (``null_v``), is at the band's edge where the leg carries load."""
    ramp: idf.RampBand | None = None
    bandwidth_hz: idf.Estimate | None = None
    bandwidth_true_hz: float | None = None
    home_m: float = 0.0
    """The leg's true mid-stroke as its sensor reads it through the rig file (m): 0 until
    the sensor test, then through the identified calibration."""
    phase_margin_deg: idf.Estimate | None = None
    crossover_hz: idf.Estimate | None = None
    gain_margin_db: idf.Estimate | None = None
    phase_crossover_hz: idf.Estimate | None = None
    modulus_margin: idf.Estimate | None = None
    """min |1 + L| over the margin test's frequencies (1/the sensitivity's peak)."""
    loop_gain: tuple[np.ndarray, np.ndarray] | None = None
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
    hold, apart = (_null_hold(session, plan, [r.leg for r in results]) if "null" in tests
                   else (session.hold(SETTLE_S), 0.0))  # fmt: skip
    for res in results:
        n = res.leg
        res.hold_v = idf.hold_command(hold[:, COL_U + n])
        if "null" in tests:
            res.null_v = idf.Estimate(res.hold_v.value + config.valves.null_offset_v[n],
                                      res.hold_v.sigma)  # fmt: skip
            if apart >= NULL_SETTLED_V:
                res.notes.append(
                    f"null: the hold's command had not settled in {NULL_MAX_S:g} s "
                    f"({apart:.3f} V between its last two {NULL_WINDOW_S:g} s "
                    "means, or the last one's σ): the rig rings; the null is "
                    "uncertain"
                )
    if "load" in tests and "null" in tests:
        _load(session, results, config)
    v_top = min(0.8 * c.speed_max_m_s, 0.04)
    for res in results:
        n, centre, home = res.leg, res.hold_v.value, res.home_m
        if "gain" in tests:
            _ramps(session, res, config, centre)
            res.extend, res.retract = _gain(session, res, config, centre)
        if "delay" in tests and res.extend is not None and math.isfinite(res.extend.gain.value):
            _delay(session, res, config, plan, centre, v_top, home)
        if "bandwidth" in tests:
            _bandwidth(session, res, config, plan, gf[n], of[n])
        if "margin" in tests:
            _margin(session, res, config, quick)
    return Result(config, quick, tuple(tests), results, getattr(session, "ticks", 0))


def _null_hold(session, plan: Plan, legs: Sequence[int]) -> tuple[np.ndarray, float]:
    """Hold every leg still, **the law frozen**, until the means of the last two
    :data:`NULL_WINDOW_S` windows of every leg's command agree within
    :data:`NULL_SETTLED_V` and the last one's standard error is below it (at least
    ``plan.null_s``, at most :data:`NULL_MAX_S`), then :data:`NULL_ADAPT_S` more with the
    law adapting; the rows of the last window, and the larger of the two (V) on the worst
    leg when the frozen part ended: under :data:`NULL_SETTLED_V` when it had settled.

    The command that holds a leg still is its valve's null as the loop sees it. The frozen
    part lets a ring die first; the short adapting part lets the law's bias hunt through
    seal friction and the sensor's counts (:data:`NULL_ADAPT_S`), too briefly for it to
    grow a ring again.
    On the leaky plant behind the emulated CAN nodes (the docking geometry on PAPER Table 1's
    cylinder), the platform's sway is a 0.7 Hz mode with ζ ≈ 0.04 under the law's feedback;
    with a leg's null 0.2 V off, the legs engage from where that leg crept in READY, the
    engage rings the mode, and the adapting bias (its per-leg share at
    ``bias_differential_ratio`` 0.1) turned the ring into a growing limit cycle (±0.5 mm,
    ±5 V) whose mean command was -3.2 ± 1.8 V. Frozen, the ring decays (in ~25 s there)."""
    session.channels.adapt = False
    rows = [session.hold(1.0) for _ in range(max(2 * round(NULL_WINDOW_S), round(plan.null_s)))]
    cols = [COL_U + n for n in legs]
    w = round(NULL_WINDOW_S)
    while True:
        a = np.concatenate(rows[-2 * w : -w])[:, cols].mean(axis=0)
        last = np.concatenate(rows[-w:])
        b = last[:, cols].mean(axis=0)
        sigma = max(idf.hold_command(last[:, c]).sigma for c in cols)
        apart = max(float(np.max(np.abs(a - b))), sigma)
        if apart < NULL_SETTLED_V or len(rows) >= NULL_MAX_S:
            break
        rows.append(session.hold(1.0))
    session.channels.adapt = True
    tail = [session.hold(1.0) for _ in range(round(NULL_ADAPT_S))]
    session.channels.adapt = False
    return np.concatenate(tail[-w:]), apart


LOAD_POSES = ((0.04, 0.0, 0.0, 0.0, 0.0, 0.0), (0.0, 0.04, 0.0, 0.0, 0.0, 0.0))
"""The load test's poses, offsets from home (m, rad): 40 mm of surge, then of sway, which
move each leg's share of the platform's weight by 56-250 N (of 2354 N on config/sim.yaml)."""
LOAD_SETTLE_S, LOAD_HOLD_S = 2.0, 3.0


def _load(session, results: list[LegResult], config: RigConfig) -> None:
    """Every leg held still at each of :data:`LOAD_POSES` (moved there one at a time, at
    the move speed), the law frozen: the mean command of the last :data:`LOAD_HOLD_S`
    against each leg's static load there, from the rig file's platform model (its weight,
    centre of mass and the kinematics), the null hold at home the first point; per leg the
    least-squares slope through home (V/N) with σ from the holds'."""
    kin = Kinematics(config.geometry)
    model = LoadModel.of(config)
    home = np.array(kin.home, dtype=float)
    poses = np.array([home] + [home + np.array(p) for p in LOAD_POSES])
    _, f0, _ = leg_forces(kin, model, np.arange(len(poses), dtype=float), poses)
    if not np.all(np.isfinite(f0)) or np.ptp(f0[:, 0]) <= 0.0:
        for res in results:
            res.notes.append("load: the rig file has no platform model to load the legs with")
        return
    stroke = kin.leg_outputs_batch(poses)
    homes = {r.leg: r.home_m for r in results}
    scales = {r.leg: r.scale for r in results}
    holds = []
    for q in stroke[1:]:
        for n in range(N_CHANNELS):  # one leg at a time (the session's protocol)
            session.move(n, homes.get(n, 0.0) + float(q[n] - stroke[0][n]) / scales.get(n, 1.0),
                         settle_s=0.0)  # fmt: skip
        session.hold(LOAD_SETTLE_S)
        rows = session.hold(LOAD_HOLD_S)
        holds.append([idf.hold_command(rows[:, COL_U + r.leg]) for r in results])
    for n in range(N_CHANNELS):
        session.move(n, homes.get(n, 0.0), settle_s=0.0)
    session.hold(0.5)
    for k, res in enumerate(results):
        df = f0[1:, res.leg] - f0[0, res.leg]
        du = np.array([h[k].value - res.hold_v.value for h in holds])
        su = np.array([math.hypot(h[k].sigma, res.hold_v.sigma) for h in holds])
        slope = float(np.dot(df, du) / np.dot(df, df))
        res.load_sensitivity = idf.Estimate(slope, float(np.sqrt(np.dot(df**2, su**2)))
                                            / float(np.dot(df, df)))  # fmt: skip


GAIN_SPEEDS_M_S = (0.009, 0.005)
"""The gain test's two speeds each way, fast first (the truth's, truth.TRUTH_SPEEDS_M_S)."""
GAIN_LEAD_M, GAIN_FIT_M = 0.035, 0.010
"""Each pass runs from ``GAIN_LEAD_M`` on one side of home to as far on the other; its speed
and command are measured over the ``GAIN_FIT_M`` either side of home (the load the platform
puts on the leg changes along the stroke: the truth's is at home)."""
VELOCITY_SEED_M_V_S = (0.0107, 0.021)
BRAKE_V, BRAKE_MARGIN_M = 2.0, 0.003
"""After an open-loop pass the command is this much the other way (relative to the hold
command) until the leg stops; the law then holds it."""


def _gain(session, res: LegResult, config: RigConfig, centre: float):
    """Both directions' velocity lines from open-loop passes through home at about the two
    :data:`GAIN_SPEEDS_M_S`: a constant command each (the first from the rig file's seed,
    the retracting from the extending gain and the file's ratio of the seeds, each second
    corrected from its first), its speed and the valve's mean command (the pressure
    feedback included) over the stretch about home; past the valve's deadband where the
    ramps found one (:func:`~controller.commission.patch.significant_band`). In closed loop at
    these speeds a leg retracting rode a ~36 Hz oscillation of the pressure feedback (its
    mean command 2-8 % off), and a leg extending drove a held leg into an OSCILLATION fault
    (rig seed 1)."""
    n, home = res.leg, res.home_m
    lo, hi = home - GAIN_LEAD_M, home + GAIN_LEAD_M
    limit = config.commission.valve_limit_v - abs(centre) - 0.3
    points: dict[float, list] = {1.0: [], -1.0: []}
    ratio = _velocity_seed(config, n, -1.0) / _velocity_seed(config, n, 1.0)
    g = {1.0: _velocity_seed(config, n, 1.0), -1.0: _velocity_seed(config, n, -1.0)}
    band = {1.0: 0.0, -1.0: 0.0}
    if significant_band(res):
        # past the band's edges: the hold's command is at one of them on a loaded leg
        db, null = res.ramp.deadband_v.value, res.ramp.unbanded_v.value
        band = {1.0: max(null + db, 0.0), -1.0: min(null - db, 0.0)}
        limit -= 2.0 * db
    session.move(n, lo, settle_s=0.1)
    for v in GAIN_SPEEDS_M_S:
        for sign, start, end in ((1.0, lo, hi), (-1.0, hi, lo)):
            if abs(float(session.loop.y[n]) - start) > BRAKE_MARGIN_M:
                session.move(n, start, settle_s=0.1)
            u_rel = min(v / g[sign], limit)
            rows, _ = session.run(_open_pass(n, sign * u_rel + band[sign], end, centre,
                                             4.0 * GAIN_LEAD_M / v))  # fmt: skip
            point = _pass(rows, n, res, home, centre)
            points[sign].append(point)
            if _slope_guess(point):
                g[sign] = _slope_guess(point)
                if sign > 0 and len(points[-1.0]) == 0:
                    g[-1.0] = g[1.0] * ratio
    session.move(n, home, settle_s=0.1)
    lines = []
    for sign, name in ((1.0, "extend"), (-1.0, "retract")):
        fast, slow = points[sign]
        if fast is None or slow is None:
            res.notes.append(f"gain ({name}): a pass did not reach home")
            lines.append(None)
            continue
        lines.append(idf.two_levels([slow[0], fast[0]], [slow[1], fast[1]], sign))
    return lines[0], lines[1]


RAMP_V_S, RAMP_TURN_M_S, RAMP_MAX_V, RAMP_MAX_M = 0.2, 0.002, 1.2, 0.008
"""The ramps through null: the command rises this fast (V/s) from the hold command, one way
and then the other, until the leg's speed over :data:`RAMP_SPEED_S` reaches this (m/s), or
this much command (V) did not, or the leg has moved this far (m); then it runs back to the
hold command. 0.2 V/s: the leg's lag behind it (10-20 ms) is fitted, and at 0.1 V/s the
ramps would add ~30 s to a six-leg commissioning (the floor is 10 min)."""
RAMP_SPEED_S = 0.1
BREAK_STOP_M = 0.0003
"""The breakaway is read on each ramp's way out until the leg has moved this far (m)."""
BREAK_SETTLE_S = 0.3


def _ramp_turn(sign: float, y0: float, period_s: float):
    """The ramp's turn: the leg's speed that way over :data:`RAMP_SPEED_S` (the measured
    stroke) at :data:`RAMP_TURN_M_S`, or :data:`RAMP_MAX_M` moved. Preallocated: it runs
    a tick at a time."""
    size = round(RAMP_SPEED_S / period_s)
    ring, count = [y0] * size, [0]

    def turn(t_s: float, y_m: float, speed_m_s: float) -> bool:
        k = count[0]
        old = ring[k % size]
        ring[k % size] = y_m
        count[0] = k + 1
        fast = k >= size and sign * (y_m - old) > RAMP_TURN_M_S * RAMP_SPEED_S
        return fast or sign * (y_m - y0) > RAMP_MAX_M

    return turn


def _ramps(session, res: LegResult, config: RigConfig, centre: float) -> None:
    """Open loop from rest at home, each way: the command ramps from the null hold's
    (``centre``) at :data:`RAMP_V_S` until the leg moves (:func:`_ramp_turn`), then back to
    ``centre``; the two ramps pass through the valve's null. From them:

    - the breakaway each way: when the leg started to move on the way out
      (:func:`~identify.breakaway` on the stroke until it has moved :data:`BREAK_STOP_M`,
      through the identified calibration) times the ramp, less the lag the band's fit
      found; σ with the hold command's;
    - the valve's deadband and null (:func:`~identify.ramp_band`): the leg's speed against
      the command, a flat band between two lines."""
    n, home = res.leg, res.home_m
    h = config.loop.period_s
    sweeps, onsets = [], []
    for sign in (1.0, -1.0):
        rows = session.move(n, home, settle_s=BREAK_SETTLE_S)
        y0 = float(np.mean(rows[-100:, COL_Y + n])) if len(rows) else float(session.loop.y[n])
        test = Test("ramp", n, OPEN, RAMP_MAX_V / RAMP_V_S,
                    lambda t, s=sign: s * RAMP_V_S * t, turn=_ramp_turn(sign, y0, h),
                    centre_v=centre)  # fmt: skip
        rows, why = session.run(test)
        if why != "turned":
            word = "extend" if sign > 0 else "retract"
            res.notes.append(f"ramp ({word}): the leg did not reach {RAMP_TURN_M_S * 1e3:g} "
                             f"mm/s within {RAMP_MAX_V:g} V ({why})")  # fmt: skip
        if len(rows) < 200:
            onsets.append(None)
            continue
        t, y, u = _leg_rows(rows, n)
        x = sign * (y - y0) * res.scale
        e = u - centre
        turn = int(np.argmax(sign * e))
        if why == "turned":
            sweeps.append((t, y * res.scale, e, turn))
        moved = np.nonzero(x[: turn + 1] > BREAK_STOP_M)[0]
        onsets.append(idf.breakaway(t[: moved[0] + 1], x[: moved[0] + 1]) if len(moved) else None)
    session.move(n, home, settle_s=0.1)
    lag = 0.0
    if len(sweeps) == 2:
        res.ramp = idf.ramp_band(sweeps, h)
        lag = res.ramp.lag_s
        file_null = centre + config.valves.null_offset_v[n]
        res.deadband_v = res.ramp.deadband_v
        sigma = math.hypot(res.ramp.null_v.sigma, res.hold_v.sigma if res.hold_v else 0.0)
        res.valve_null_v = idf.Estimate(file_null + res.ramp.null_v.value, sigma)
    sigma_hold = res.hold_v.sigma if res.hold_v is not None else 0.0
    out = []
    for onset in onsets:
        if onset is None or not math.isfinite(onset.value):
            out.append(idf.Estimate(math.nan, math.nan))
            continue
        out.append(idf.Estimate(RAMP_V_S * (onset.value - lag),
                                math.hypot(RAMP_V_S * onset.sigma, sigma_hold)))  # fmt: skip
    res.breakaway_v = (out[0], out[1])


def _slope_guess(point) -> float:
    """|v / u| of one pass (0 if it has none): the friction costs ~no command."""
    if point is None or not point[0].value:
        return 0.0
    return abs(point[1].value / point[0].value)


def _pass(rows: np.ndarray, leg: int, res: LegResult, home: float, centre: float):
    t, y, u = _leg_rows(rows, leg)
    return idf.at_home(t, y * res.scale, u - centre, home * res.scale, GAIN_FIT_M * res.scale)


def _open_pass(leg: int, u_rel: float, end_m: float, centre: float, duration_s: float) -> Test:
    """A constant command ``u_rel`` (relative to the hold command) until the leg is past
    ``end_m``, then :data:`BRAKE_V` the other way until it stops."""
    sign = 1.0 if u_rel > 0 else -1.0
    braked = [False]

    def watch(t_s: float, y_m: float, speed_m_s: float) -> bool:
        if sign * (y_m - end_m) >= 0.0:
            braked[0] = True
        return False

    def signal(t_s: float) -> float:
        return -sign * BRAKE_V if braked[0] else u_rel

    def stop(t_s: float, y_m: float, speed_m_s: float) -> bool:
        return braked[0] and sign * speed_m_s <= 0.0

    return Test("gain", leg, OPEN, duration_s, signal, stop=stop, centre_v=centre, turn=watch)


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


DELAY_FORCE_HZ = (110, 140, 180, 230, 290)
"""The delay test's frequencies for the delay itself (whole periods of the quick form's
0.5 s): far above the hydraulic resonance, where the chamber force is the valve's flow
integrated (:func:`~identify.delay_from_force`); one tick is 40-104° there."""


def _delay(
    session,
    res: LegResult,
    config: RigConfig,
    plan: Plan,
    centre: float,
    v_top: float,
    home: float,
) -> None:
    """Open loop, a multisine on top of a steady extension: the plant's response (position
    over valve command) at ``plan.delay_freqs_hz`` for its fit and the resonance, and, where
    the rig has the pressure feedback, the delay from its share of the command at
    :data:`DELAY_FORCE_HZ` (else from the fit: the platform's modes bias it by a tick)."""
    n, c, h = res.leg, config.commission, config.loop.period_s
    line = res.extend
    speed = 0.4 * v_top
    u0 = line.friction_v.value + speed / line.gain.value
    feedback = config.pressure.transducers and config.pressure.feedback_v_per_n > 0.0
    low = tuple(plan.delay_freqs_hz)
    high = DELAY_FORCE_HZ if feedback else ()
    freqs = low + high
    amps = [f / low[0] for f in low] + [low[-1] / low[0]] * len(high)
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
    hf, rel = idf.response(t, y * res.scale, u, low)
    res.open_loop = (np.asarray(low, dtype=float), hf)
    delay = None
    if high:
        # the feedback's share: the valve's command less the one the test asked for
        asked = np.array([centre + u0 + excite(k * h) for k in range(first, last)])
        hfb, _ = idf.response(t, u - asked, u, high)
        delay = idf.delay_from_force(high, hfb, h, c.valve_bandwidth_hz, c.valve_damping,
                                     config.pressure.feedback_highpass_hz)  # fmt: skip
    res.plant = idf.plant_fit(low, hf, rel, h, c.valve_bandwidth_hz, c.valve_damping, delay)


MARGIN_FREQS_HZ = (1, 2, 3, 4, 5, 7, 10, 14, 18, 23, 28, 34, 41, 50, 61, 75)
MARGIN_AMP_V, MARGIN_WINDOW_S = 0.02, (2.0, 4.0)
"""The margin test: a multisine of this amplitude (V, each frequency) added to the law's
command for the window (quick, full) after a fade, the leg held at home: kept small for the
law's margin watch, as the bandwidth test's."""


def _margin(session, res: LegResult, config: RigConfig, quick: bool) -> None:
    """Closed loop at home, a multisine added to the law's command (the open loop broken at
    the valve): L = −(u − e)/u at each frequency, u the valve's command and e the
    injected signal; the phase margin at |L| = 1. Only on a session that can add the
    signal (``session.injects``, :attr:`Test.inject`); else a note."""
    n, h = res.leg, config.loop.period_s
    if not getattr(session, "injects", False):
        res.notes.append("margin: not run, this session cannot add a signal to the law's command")
        return
    freqs = MARGIN_FREQS_HZ
    window = MARGIN_WINDOW_S[0 if quick else 1]
    fade = 0.2
    excite = multisine([_watch_scale(config, n) * MARGIN_AMP_V] * len(freqs), freqs, fade)
    home = res.home_m
    test = Test("margin", n, CLOSED, fade + 0.1 + window, lambda t: home, inject=excite)
    rows, _ = session.run(test)
    session.move(n, home, settle_s=0.05)
    first = round((fade + 0.1) / h)
    last = first + round(window / h)
    if len(rows) < last:
        res.notes.append("margin: the test ended early")
        return
    t, _, u = _leg_rows(rows[first:last], n)
    e = np.array([excite(k * h) for k in range(first, last)])
    back, rel = idf.response(t, u - e, u, freqs)
    loop = -back
    res.loop_gain = (np.asarray(freqs, dtype=float), loop)
    res.phase_margin_deg, res.crossover_hz = idf.phase_margin_deg(freqs, loop, rel)
    res.gain_margin_db, res.phase_crossover_hz, res.modulus_margin = idf.stability_margins(
        freqs, loop, rel
    )


BANDWIDTH_AMP_M = 0.03e-3
"""The bandwidth test's multisine: this over √f (m) at each frequency f (Hz), times
:data:`BANDWIDTH_SHAPE`. The law's margin watch (``margin_amplitude_v``) must not see it as
a limit cycle: with the watch at 2 V, 0.3 mm/√f swung the command ±3.2-3.5 V and the
watch cut legs 1-3's feedback to 0.40-0.48 for good (rig seed 1), which later left held
legs ringing at ~36 Hz. With the rig file's watch at 1 V, 0.05 mm/√f flat tripped it on
legs 1 and 3-6 of rig seed 1 and 0.03 mm/√f flat did not. The amplitudes are for a watch at
1 V and scale down with a lower one (:func:`_watch_scale`)."""
BANDWIDTH_FREQS_HZ = (0.5, 1, 1.5, 2.5, 4, 6, 9, 13, 19, 27, 33, 37, 41, 46, 51, 57, 64, 72, 80)
"""The bandwidth test's frequencies: multiples of 0.5 Hz (one period of the multisine is
2 s: the quick form's window, a quarter of the full one's), ~11 % apart from 33 Hz up,
where the docking rig's legs cross −3 dB (34-48 Hz at these amplitudes)."""
BANDWIDTH_SHAPE = ((4.0, 1.0), (27.0, 0.5), (33.0, 0.6), (41.0, 1.3), (math.inf, 2.0))
"""(below this frequency, the factor on :data:`BANDWIDTH_AMP_M`/√f): the energy where the
bandwidth is read. What the watch sees is the law's command, and a micrometre of reference
costs it most at 6-27 Hz (~0.03-0.06 V/µm there, where the prefilter and the reference
model lift |T| to 4-7) and least above 40 Hz (~0.01-0.03 V/µm); so those frequencies get half,
the crossing ones twice. On rig seeds 1-10 (60 legs, the sensor and bandwidth tests alone,
6 s windows) against the flat 0.03 mm/√f at 0.5-80 Hz in 14 lines: the worst error against
the true stroke 5.8 % (was 8.3 %), rms 1.4 % (2.8 %), and the watch's longest chain of
swings past ±1 V 2 (was 5 of the 6 that back it off); with the full form's 8 s, 3.2 % and
0.9 %. Twice the flat amplitude above 27 Hz backed the feedback off on 13 of 60 legs; 2.5 or
3 times at 46 Hz up made the response jagged (worst 9.9 %, 7.3 %)."""


def _bandwidth_amplitude(f: float) -> float:
    """The multisine's amplitude (m) at ``f`` Hz for a watch at 1 V."""
    factor = next(k for below, k in BANDWIDTH_SHAPE if f < below)
    return min(factor * BANDWIDTH_AMP_M / math.sqrt(f), 0.5e-3)


BANDWIDTH_PERIOD_S = 2.0
"""The multisine's period (every one of :data:`BANDWIDTH_FREQS_HZ` a multiple of its
inverse): with two or more in the window, the noise is measured between its harmonics."""


def _watch_scale(config: RigConfig, leg: int) -> float:
    """The law's margin-watch amplitude over 1 V, at most 1 (1 for a law without one)."""
    gains = config.controller.channel_gains.get(config.controller.law)
    amp = float(getattr(gains[leg], "margin_amplitude_v", 0.0) or 0.0) if gains else 0.0
    return min(1.0, amp) if amp > 0.0 else 1.0


def _bandwidth(session, res: LegResult, config: RigConfig, plan: Plan, gf: float, of: float):
    n, h = res.leg, config.loop.period_s
    freqs = plan.bandwidth_freqs_hz
    scale = _watch_scale(config, n)
    amps = [scale * _bandwidth_amplitude(f) for f in freqs]
    fade = 0.2
    excite = multisine(amps, freqs, fade)
    home = res.home_m
    test = Test("bandwidth", n, CLOSED, fade + 0.1 + plan.bandwidth_window_s,
                lambda t: home + excite(t))  # fmt: skip
    # the law frozen, as in every test: adapting through the multisine moved rig seed 1's
    # law until later legs' open-loop retracting passes rode a ~36 Hz, 1.2 V ripple
    rows, _ = session.run(test)
    session.move(n, home, settle_s=0.05)
    first = round((fade + 0.1) / h)
    last = first + round(plan.bandwidth_window_s / h)
    rows = rows[first:last]
    t = rows[:, COL_T]
    # the telemetry's r is the sequencer's (home); the test's own, tick by tick from its start
    r = np.array([home + excite(k * h) for k in range(first, last)])
    gain = res.sensor_gain_m_per_v.value if res.sensor_gain_m_per_v else gf
    y = gain * (rows[:, COL_Y + n] - of) / gf
    hc, rel = idf.response(t, y, r, freqs, BANDWIDTH_PERIOD_S)
    ht, _ = idf.response(t, rows[:, COL_TRUE_STROKE + n], r, freqs)
    res.bandwidth_hz = idf.bandwidth(freqs, hc, rel)
    res.bandwidth_true_hz = idf.bandwidth_hz(freqs, ht)
    res.closed_loop = (np.asarray(freqs, dtype=float), hc, ht)


def all_legs() -> tuple[int, ...]:
    return tuple(range(N_CHANNELS))
