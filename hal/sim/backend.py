"""The simulated rig: the default backend ("sim"), six cylinders, platform, sensors, faults.

Each :meth:`SimBackend.write` advances the plant by exactly one loop period with the valve
voltages held (zero-order hold); :meth:`SimBackend.read` returns the sensor voltages at the
current simulated time. The plant never looks at a wall clock, so lockstep (a test calling
read/write as fast as it can) and real time (the loop sleeping between ticks) are the same
code path, and a run is reproducible from ``seed``.

Signal chain, per channel n (0–5):

- valve: volts → saturate ±``input_limit_v`` → effective command
  ``u = polarity_true·volts − null_true`` (the inverse of ``ValveCalibration``; the "true"
  values default to the configured calibration, so a wrong calibration can be simulated)
  → valve faults → the spool's overlap ``valve_deadband_v`` (about the true null, a
  ``valve_offset`` fault's shift included: no flow within ±db, beyond it (|u| − db)·sign(u))
  → transport delay of ``delay_ticks`` whole periods (a command written at
  tick k acts over tick k + d: a synchronous fieldbus cycle, D/A update at the next SYNC)
  → spool dynamics and cylinder (:mod:`hal.sim.cylinder`, eq 6; with ``fidelity:
  nonlinear`` the two-chamber legs of :mod:`hal.sim.hydraulics`, which carry the platform's
  weight in their chamber pressures), its flow gain Ku times the leg's ``valve_gain`` (and
  a ``valve_gain`` fault's factor);
- load: F_l = external forces (:mod:`hal.sim.faults`) plus the leg's Coulomb friction
  Fc·tanh(v/v_c), Fc = ``friction_n`` or the cylinder's (viscous friction B·v is in the
  cylinder model) plus, with ``coupling``, the platform's leg forces about the static load
  at home (:mod:`hal.sim.platform`);
- sensor: volts = (y − offset_true)/gain_true + seeded Gaussian noise, quantised to
  ``adc_bits`` over ``full_scale_v`` and clipped to it → sensor faults; the true gain and
  offset are ``sensor_gain_m_per_v`` / ``sensor_offset_m``, by default the rig file's
  ``sensors`` (so a calibration error is these keys differing from the rig file's).

The per-leg keys (``valve_gain``, ``valve_null_offset_v``, ``friction_n``, the sensor's true
calibration) are how the rig differs from its file and from leg to leg, fixed for the run;
:mod:`hal.sim.faults` are events in simulated time.

``read``/``write`` are real-time safe: plain floats in preallocated lists, no allocation,
no logging, never raise (``tests/unit/test_sim_realtime.py`` checks it under tracemalloc).

For tests and tools (not real-time): ``reset(stroke_m)`` puts the rig at rest anywhere;
``faults`` schedules disturbances and faults in simulated time (``external_force``,
``sensor_break``, ``sensor_stuck``, ``valve_stuck``, ``valve_offset``, ``leg_jam``,
``clear``; see :mod:`hal.sim.faults`); ``plant`` (legs), ``platform`` (pose, twist, leg
forces), ``stroke_m``, ``valve_command_v``, ``time_s`` and ``ticks`` expose the truth
behind the readings; ``run(valve_v, seconds)`` holds a command.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from hal.base import Backend, HalInitializationError, RigIO, Status, Truth
from hal.schema import N_CHANNELS, CrossFieldError, Six, num, per_channel
from hal.sim.cylinder import CylinderParams, Cylinders
from hal.sim.faults import Faults, FaultSpec
from hal.sim.hydraulics import HydraulicParams, Hydraulics
from hal.sim.platform import Platform, PlatformParams


@dataclass(frozen=True)
class SimParams:
    """``hal.sim``: the simulated plant (defaults: PAPER Table 1 and the 1000 kg payload)."""

    seed: int = num(0, ge=0, doc="seed of the sensor noise")
    coupling: bool = True
    fidelity: Literal["linear", "nonlinear"] = "linear"
    initial_stroke_m: Six = per_channel(0.0, ge=-1.0, le=1.0, unit="m", doc="legs at open()")
    cylinder: CylinderParams = field(default_factory=CylinderParams)
    hydraulics: HydraulicParams = field(default_factory=HydraulicParams)
    platform: PlatformParams = field(default_factory=PlatformParams)
    sensor_noise_v: Six = per_channel(0.0, ge=0.0, le=1.0, unit="V", doc="noise σ")
    adc_bits: int = num(16, ge=8, le=24, doc="A/D resolution over sensors.full_scale_v")
    delay_ticks: int = num(0, ge=0, le=20, doc="whole periods between write and effect")
    valve_polarity: tuple[int, int, int, int, int, int] | None = field(
        default=None, metadata={"broadcast": True}
    )
    valve_null_offset_v: Six | None = field(
        default=None, metadata={"broadcast": True, "ge": -2.0, "le": 2.0, "unit": "V"}
    )
    valve_gain: Six = per_channel(
        1.0, gt=0.0, le=5.0, doc="each leg's valve flow gain as a factor on cylinder.ku"
    )
    valve_deadband_v: Six = per_channel(
        0.0, ge=0.0, le=1.0, unit="V",
        doc="each valve's deadband (spool overlap) about its true null: no flow within ±this",
    )  # fmt: skip
    friction_n: Six | None = field(
        default=None,
        metadata={"broadcast": True, "ge": 0.0, "le": 1e5, "unit": "N",
                  "doc": "each leg's seal friction Fc (default cylinder.coulomb_friction_n)"},
    )  # fmt: skip
    sensor_gain_m_per_v: Six | None = field(
        default=None,
        metadata={"broadcast": True, "unit": "m/V",
                  "doc": "the sensors' true gain (default the rig file's sensors.gain_m_per_v)"},
    )  # fmt: skip
    sensor_offset_m: Six | None = field(
        default=None,
        metadata={"broadcast": True, "ge": -1.0, "le": 1.0, "unit": "m",
                  "doc": "the sensors' true offset (default the rig file's sensors.offset_m)"},
    )  # fmt: skip
    faults: tuple[FaultSpec, ...] = ()
    safety_output: bool = False  # the rig has a hydraulic enable (see SimBackend.set_safety_output)

    def __post_init__(self) -> None:
        problems = []
        if self.valve_polarity is not None:
            problems += [
                (f"valve_polarity[{i}]", p, "expected 1 or -1")
                for i, p in enumerate(self.valve_polarity)
                if p not in (1, -1)
            ]
        if self.sensor_gain_m_per_v is not None:
            problems += [
                (f"sensor_gain_m_per_v[{i}]", g, "expected a gain of 1e-4 to 1 m/V, either sign")
                for i, g in enumerate(self.sensor_gain_m_per_v)
                if not 1e-4 <= abs(g) <= 1.0
            ]
        if self.platform.leg_mass_kg >= self.cylinder.mt_kg:
            allowed = f"must be < cylinder.mt_kg ({self.cylinder.mt_kg:g} kg)"
            problems.append(("platform.leg_mass_kg", self.platform.leg_mass_kg, allowed))
        if problems:
            raise CrossFieldError(*problems)


class SimBackend(Backend):
    """The simulated rig. ``plant`` (:class:`Cylinders`), ``platform`` (:class:`Platform` or
    None without coupling) and ``faults`` (:class:`Faults`) are public for tests and tools.
    """

    Params = SimParams

    def __init__(self, params: SimParams | None, rig: RigIO) -> None:
        super().__init__(params, rig)
        p: SimParams = self.params
        self.period_s = rig.period_s
        nonlinear = p.fidelity == "nonlinear"
        if nonlinear:
            self.plant = Hydraulics(p.cylinder, p.hydraulics, self.period_s, rig.hard_limit_m)
        else:
            self.plant = Cylinders(p.cylinder, self.period_s, rig.hard_limit_m)
        if p.coupling and rig.geometry is None:
            raise HalInitializationError("sim backend: coupling needs the rig geometry")
        self.platform = (
            Platform(rig.geometry, self.period_s, p, carries_weight=nonlinear)
            if p.coupling
            else None
        )
        self.faults = Faults(p.faults)
        gain = rig.sensor_gain_m_per_v if p.sensor_gain_m_per_v is None else p.sensor_gain_m_per_v
        offset = rig.sensor_offset_m if p.sensor_offset_m is None else p.sensor_offset_m
        self._gain = tuple(float(g) for g in gain)
        self._offset = tuple(float(o) for o in offset)
        self._lo, self._hi = (float(v) for v in rig.sensor_full_scale_v)
        self._lsb = (self._hi - self._lo) / (2**p.adc_bits - 1)
        self._noise = tuple(float(s) for s in p.sensor_noise_v)
        pol = p.valve_polarity if p.valve_polarity is not None else rig.valve_polarity
        null = (
            p.valve_null_offset_v if p.valve_null_offset_v is not None else rig.valve_null_offset_v
        )
        self._polarity = tuple(float(x) for x in pol)
        self._null_true = tuple(float(x) for x in null)
        self._limit = p.cylinder.input_limit_v
        self._rng = random.Random(p.seed)
        self._u = [0.0] * N_CHANNELS
        self._force = [0.0] * N_CHANNELS
        self._last_v = [0.0] * N_CHANNELS
        self._load = [0.0] * N_CHANNELS
        fc = (p.cylinder.coulomb_friction_n,) * N_CHANNELS if p.friction_n is None else p.friction_n
        self._fc = tuple(float(f) for f in fc)
        self._ku = tuple(float(k) for k in p.valve_gain)
        self._deadband = tuple(float(d) for d in p.valve_deadband_v)
        self._inv_vc = 1.0 / p.cylinder.coulomb_velocity_m_s
        self._delay = p.delay_ticks
        self._queue = [[0.0] * N_CHANNELS for _ in range(max(1, p.delay_ticks))]
        self._head = 0
        self.ticks = 0
        self._opened = False
        self._pressure_views: tuple | None = None
        """(out, cap, out's cap side, its rod side, cap's, rod's) of the last read_pressures."""
        self._enabled = False
        self._pressure = not p.safety_output  # without an enable, hydraulics are always on

    # ---- lifecycle (not real-time) -------------------------------------------------------

    def open(self) -> None:
        """Reset the plant to rest at ``initial_stroke_m``, time 0, noise seed, fault schedule."""
        if self._opened:
            raise HalInitializationError("sim backend is already open")
        self._null_v = np.array(self.rig.valve_null_v, dtype=np.float64)
        self.reset()
        self._pressure = not self.params.safety_output
        self._opened = True

    def reset(self, stroke_m: tuple[float, ...] | None = None) -> None:
        """Put the plant at rest at ``stroke_m`` (default ``initial_stroke_m``) at time 0."""
        start = self.params.initial_stroke_m if stroke_m is None else stroke_m
        self.plant.reset(start)
        if self.platform is not None:
            self.platform.reset(self.plant.y_m)
            if self.params.fidelity == "nonlinear":
                self.plant.reset(start, self.platform.holding_force_n)
        self.faults.reset()
        self._rng.seed(self.params.seed)
        self.ticks = 0
        self._head = 0
        for n in range(N_CHANNELS):
            self._u[n] = self._force[n] = self._load[n] = 0.0
            self._last_v[n] = self._sensor_volts(n)
            for slot in self._queue:
                slot[n] = 0.0

    def enable(self) -> None:
        if not self._opened:
            raise HalInitializationError("sim backend: enable() before open()")
        self._enabled = True

    def disable(self) -> None:
        self._enabled = False

    def close(self) -> None:
        self._enabled = False
        self._pressure = not self.params.safety_output
        self._opened = False

    def set_safety_output(self, on: bool) -> Status:
        """The hydraulic enable (``safety_output: true``; else a no-op, always pressurised).

        It switches supply pressure and the pilot oil of the legs' load-holding valves.
        Dropped: the valves get no supply, so no command moves a leg, and the load-holding
        valves block both chambers, so a load or a stuck spool cannot drive the leg either;
        the legs hold where they are (as a jammed leg; the cylinders' internal leakage,
        orders of magnitude below the valve's Kc, is neglected). Real-time safe.
        """
        if self.params.safety_output:
            self._pressure = bool(on)
        return Status.OK

    @property
    def pressurised(self) -> bool:
        """True while the hydraulic enable is asserted (or the rig has none)."""
        return self._pressure

    # ---- real time -----------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        """Simulated time since ``open()`` (s)."""
        return self.ticks * self.period_s

    def read(self, out_v: np.ndarray) -> Status:
        """Sensor voltages now (V). Real-time safe."""
        if not self._opened:
            return Status.READ_FAILED
        faults, rng, noise, lo, hi, lsb = (
            self.faults, self._rng, self._noise, self._lo, self._hi, self._lsb
        )  # fmt: skip
        broken, stuck, held, last = (
            faults.sensor_broken, faults.sensor_is_stuck, faults.sensor_hold_v, self._last_v
        )  # fmt: skip
        strokes, offset, gain = self.plant.y_m, self._offset, self._gain
        for n in range(N_CHANNELS):
            if broken[n]:
                volts = 0.0
            elif stuck[n]:
                volts = held[n]
                if volts != volts:
                    volts = held[n] = last[n]
            else:
                volts = (strokes[n] - offset[n]) / gain[n]
                if noise[n] > 0.0:
                    volts += rng.gauss(0.0, noise[n])
                volts = lo + round((volts - lo) / lsb) * lsb
                volts = hi if volts > hi else (lo if volts < lo else volts)
            last[n] = volts
            out_v[n] = volts
        return Status.OK

    def read_pressures(self, out_pa: np.ndarray) -> Status:
        """The chambers' pressures now (Pa): cap side of legs 1–6, then rod side. With
        ``fidelity: linear`` the cylinder has only the load pressure P_L, reported as the cap
        side's with the rod side at 0. ``READ_FAILED`` unless the rig file names pressure
        transducers. Real-time safe."""
        if not (self._opened and self.rig.pressure_transducers):
            return Status.READ_FAILED
        plant = self.plant
        cap = getattr(plant, "p1_pa", plant.p_pa)
        rod = getattr(plant, "p2_pa", None)
        views = self._pressure_views
        if views is None or views[0] is not out_pa or views[1] is not cap:
            views = self._pressure_views = _pressure_views(out_pa, cap, rod)
        if views[2] is not None:  # one copy a side (numpy would write 12 elements at 80 ns)
            views[2][:] = views[4]
            views[3][:] = views[5]
            return Status.OK
        for n in range(N_CHANNELS):
            out_pa[n] = cap[n]
            out_pa[6 + n] = 0.0 if rod is None else rod[n]
        return Status.OK

    def write(self, valve_v: np.ndarray) -> Status:
        """Hold the six valve voltages (V) for one period and advance the plant. RT safe.

        Before ``enable()`` the valves get the calibrated null instead and the result has
        ``NOT_ENABLED`` set (the plant still advances: time runs while the rig is opened).

        The deadband (``valve_deadband_v``, db) is an overlapped spool's: the command about
        the valve's true null (a ``valve_offset`` fault's shift included) passes no flow
        within ±db and beyond it (|u| − db)·sign(u): the textbook model of an overlapped
        spool (e.g. Merritt, *Hydraulic Control Systems*, on overlapped valves; not
        re-checked in this session), whose metering edges open db past null, each then
        with the zero-lapped edge's gain, so the flow gain outside the band is unchanged.
        It acts on the command, before the transport delay and the spool's dynamics: the
        spool's travel through the overlap is then part of its own lag, and the band is
        where the valve's electronics put it; the null leakage is the zero-lapped valve's,
        inside the band as at null.
        """
        if not self._opened:
            return Status.WRITE_FAILED
        status = Status.OK
        if not self._enabled:
            valve_v = self._null_v
            status = Status.NOT_ENABLED
        faults = self.faults
        faults.apply(self.time_s)
        u, limit, pol, null = self._u, self._limit, self._polarity, self._null_true
        offset, stuck, hold = faults.valve_offset_v, faults.valve_is_stuck, faults.valve_hold_v
        blocked, deadband = not self._pressure, self._deadband
        for n in range(N_CHANNELS):
            volts = float(valve_v[n])
            if volts != volts:
                volts = 0.0
            volts = limit if volts > limit else (-limit if volts < -limit else volts)
            cmd = pol[n] * volts - null[n] + offset[n]
            db = deadband[n]
            if db:
                cmd = cmd - db if cmd > db else (cmd + db if cmd < -db else 0.0)
            if stuck[n]:
                held = hold[n]
                if held != held:
                    held = hold[n] = u[n]
                cmd = held
            u[n] = 0.0 if blocked else cmd
        plant = self.plant
        jammed, jam = plant.jammed, faults.jammed
        for n in range(N_CHANNELS):
            jammed[n] = blocked or jam[n]
        scale, ku, fault_gain = plant.ku_scale, self._ku, faults.valve_gain
        for n in range(N_CHANNELS):
            scale[n] = ku[n] * fault_gain[n]
        if self._delay:
            slot = self._queue[self._head]
            for n in range(N_CHANNELS):
                slot[n], u[n] = u[n], slot[n]
            self._head = (self._head + 1) % self._delay
        load, force, fc, inv_vc, speed = (
            self._load, faults.force_n, self._fc, self._inv_vc, plant.v_m_s
        )  # fmt: skip
        for n in range(N_CHANNELS):
            f = fc[n]
            load[n] = force[n] + f * math.tanh(speed[n] * inv_vc) if f else force[n]
        if self.platform is None:
            plant.step(u, load)
        else:
            self.platform.step(plant, u, load)
        self.ticks += 1
        return status

    def write_null(self) -> Status:
        """Hold every valve at its null for one period (advances the plant). RT safe."""
        if not self._opened:
            return Status.WRITE_FAILED
        return self.write(self._null_v)

    def _sensor_volts(self, n: int) -> float:
        return (self.plant.y_m[n] - self._offset[n]) / self._gain[n]

    def truth(self) -> Truth:
        """The plant's strokes and the load forces (the platform's leg forces with coupling,
        else the external forces of :mod:`hal.sim.faults`), live lists. Not RT."""
        force = self.faults.force_n if self.platform is None else self.platform.load_force_n
        return Truth(self.plant.y_m, force)

    # ---- helpers for tests and tools (not real-time) -------------------------------------

    @property
    def stroke_m(self) -> tuple[float, ...]:
        """True leg strokes y (m), without sensor effects."""
        return tuple(self.plant.y_m)

    @property
    def valve_command_v(self) -> tuple[float, ...]:
        """The effective valve commands u (V) the cylinders saw on the last tick (after the
        transport delay)."""
        return tuple(self._u)

    def run(self, valve_v: np.ndarray, seconds: float) -> None:
        """Hold ``valve_v`` for ``seconds`` (whole ticks). Convenience for tests."""
        for _ in range(max(0, math.ceil(seconds / self.period_s - 1e-9))):
            self.write(valve_v)


def _doubles(obj: object) -> memoryview | None:
    """``obj`` as a flat memoryview of doubles (a ctypes array, a numpy array), or None."""
    try:
        view = memoryview(obj)  # type: ignore[arg-type]
    except TypeError:
        return None
    if view.format not in ("d", "<d", "=d") or not view.c_contiguous:
        return None
    return view.cast("B").cast("d")


def _pressure_views(out_pa: object, cap: object, rod: object) -> tuple:
    """What :meth:`SimBackend.read_pressures` copies with: views of ``out_pa``'s two halves
    and of the plant's chambers, where all three are buffers of six (twelve) doubles; else
    (out_pa, cap, None, ...) and it copies element by element. Not RT (once per array)."""
    out, c, r = _doubles(out_pa), _doubles(cap), None if rod is None else _doubles(rod)
    if out is None or c is None or r is None or len(out) < 12 or len(c) < 6 or len(r) < 6:
        return (out_pa, cap, None, None, None, None)
    return (out_pa, cap, out[:6], out[6:12], c[:6], r[:6])
