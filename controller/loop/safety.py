"""The safety supervisor: latched faults and the soft-stroke clamp (a LinuxCNC-style latch).

Inputs each tick: the HAL status, six sensor voltages, six leg outputs y (m), and after the
law what it tracks (y_m, or r for ``pid``) and the valve commands u (V, + extends). Outputs: the
latched :class:`~controller.ipc.protocol.FaultCode` (first cause wins; later faults do not overwrite
it), its channel (1–6, 0 = not one leg) and offending value (SI), and the clamped commands.

On a latched fault every command is zero (valve null) from the tick that found it until an
operator acknowledges; :meth:`Supervisor.acknowledge` clears only when the cause is gone.

Soft-stroke clamp: the leg reference is limited to ±``stroke.soft_limit_m``, and the command
is limited to u ∈ [−K·(soft + y), K·(soft − y)] with K = limit_v / (hard − soft) (V/m): full
command until the leg is within (hard − soft) of the soft limit, then proportionally less,
zero at the soft limit and reversing beyond it, so the hard limit is never commanded. A leg the
law starts beyond the soft limit (on its stop) has the zone about its own reading instead, an
edge that moves in at the engage ramp's speed (:meth:`Supervisor.drive`): it lifts off
gently, not at the full inward command K·(|y| − soft) (10 V at the stop).

Oscillation watch (:meth:`Supervisor.check_oscillation`): each leg's final valve command
through a second-order high-pass at ``safety.oscillation_band_hz`` (the motions are slower;
valve and delay limit cycles are 8–15 Hz). A leg oscillates while either, for
``safety.oscillation_s``:

- its band RMS (exponential mean of the square over 0.1 s) is above ``oscillation_rms_v``;
- or it keeps changing sign at amplitude: a swing past +``oscillation_amplitude_v`` after one
  past −amplitude (or the reverse), each within 0.75/band s (a cycle at 2/3 of the band
  corner or faster) of the last. Noise dither at rest changes sign hundreds of times a second
  but a fraction of a volt from zero (0.2 V RMS on config/sim.yaml, 0.5 V with noise ×5), so
  it never counts; a step's transient is one or two swings, under 0.3 s.

Drift watch (:meth:`Supervisor.check_drift`): with the valves null (READY, FAULT: the law
does not drive) each leg's speed is estimated from its reading (a low-pass at
``DRIFT_POSITION_S``, differentiated and low-passed at ``DRIFT_SPEED_S``: ~0.15 mm/s of noise
at rest, 14 µm sensors). A leg over ``safety.drift_speed_m_s`` away from its bottom stop (the
side ``stroke.park_m`` is on), or over ``drift_sink_speed_m_s`` towards it, for
``drift_time_s``, is reported (``EventCode.LEG_DRIFT``: the leg, where it is, its speed), and
again once it has been under half that speed as long (``LEG_DRIFT_ENDED``: stopped, on its
stop, or the law drives it). A rig sinking onto its bottom stops through the cylinders'
leakage (0.65–0.84 mm/s on config/sim.yaml) is under the sink speed and its motion ends at the
stop: it is not reported. A leg over ``drift_fault_speed_m_s`` either way for ``drift_time_s``
heads for a stop at speed: ``LEG_DRIFT`` latches (the valves are null already; the fault
keeps the rig from being engaged until the operator acknowledges, which needs every leg at
rest: under its reporting speed).

Follow check (:meth:`Supervisor.check_follow`, :mod:`controller.loop.follow`): a reading that
follows the channel converted before it while the two legs are commanded apart latches
``SENSOR_FOLLOWS`` on it (a broken wire read through the multiplexer).

Every method on the cyclic path is real-time safe: plain floats, no allocation, no raise.
The input, leg-force, tracking, clamp, oscillation, drift and reference checks and
:class:`HoldBias` run checks.c when gcc can build it (:mod:`hal.native`): the same
statements in C on the same lists, bit-identical (tests/unit/test_checks_kernel.py); the
methods here stay the reference and the fallback.
"""

from __future__ import annotations

import array
import functools
import math
import struct
from collections.abc import MutableSequence, Sequence
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

from controller.ipc.protocol import FaultCode, fault_message
from controller.loop.follow import FollowCheck
from hal import native
from hal.base import NEVER_HELD, Status
from hal.schema import N_CHANNELS

if TYPE_CHECKING:
    from controller.config.records import RigConfig

_CHANNELS = range(N_CHANNELS)
NO_FAULT = 0  # FaultCode.NONE as a plain int (IntEnum member lookup costs ~100 ns)
SOURCE = Path(__file__).with_name("checks.c")
_KERNEL_FAULTS = (0, FaultCode.SENSOR_RANGE, FaultCode.HAL_READ, FaultCode.SENSOR_JUMP,
                  FaultCode.HARD_LIMIT)  # fmt: skip
"""The fault of each kind checks.c's ``inputs`` returns (0: none)."""


@functools.cache
def load_kernel(cc: str = "gcc") -> ModuleType | None:
    """checks.c built on first use (:func:`hal.native.build_module`); None without gcc."""
    return native.build_module(SOURCE, "checks_kernel", cc)


class Supervisor:
    """Latched fault state and the checks that set it; all thresholds come from config."""

    OSCILLATION_POWER_S = 0.1
    """Time constant of the band power's exponential mean (s): a few cycles of a limit cycle."""
    DRIFT_POSITION_S = 0.02
    """The drift watch's low-pass on each reading (s), before it is differentiated."""
    DRIFT_SPEED_S = 0.05
    """The drift watch's low-pass on the speed (s): 2 mm/s stands out of 14 µm of noise."""

    def __init__(self, config: RigConfig, *, compiled: bool = True) -> None:
        self.volts_lo, self.volts_hi = (float(v) for v in config.safety.sensor_valid_v)
        self.max_jump_m = float(config.safety.max_jump_m)
        self.tracking_max_m = float(config.safety.tracking_error_max_m)
        self.hard_m = float(config.stroke.hard_limit_m)
        self.soft_m = float(config.stroke.soft_limit_m)
        self.release_m = 0.5 * (self.hard_m + self.soft_m)
        """A leg beyond this when the law starts driving is exempt from ``HARD_LIMIT`` until it
        reads inside it (:meth:`drive`): midway between the soft and the hard limit."""
        self.driving = False
        """The law drives the valves (:meth:`drive`); ``HARD_LIMIT`` latches only then."""
        self._exempt = [0] * N_CHANNELS
        """Per leg, 1 while it is exempt from ``HARD_LIMIT`` (:meth:`drive`)."""
        self._edge = [self.soft_m] * N_CHANNELS
        """Per leg, the stroke (m, either side) where the clamp's zone puts the soft limit:
        ``soft_m``, or while a leg the law started beyond it lifts off, where it is
        (:meth:`drive`)."""
        self._lifting = False
        """Some leg's edge is beyond the soft limit (:meth:`drive` moves it in each tick)."""
        self.lift_step_m = float(config.motion.ramp_speed_m_s) * config.loop.period_s
        """How far an edge moves in a tick: a leg leaves its stop at the engage ramp's speed."""
        self.limit_v = tuple(float(v) for v in config.valves.limit_v)
        self.zone_gain_v_per_m = tuple(lim / (self.hard_m - self.soft_m) for lim in self.limit_v)
        self._zone = tuple(zip(self.zone_gain_v_per_m, self.limit_v, strict=True))
        self._prev_y = [0.0] * N_CHANNELS
        self._have_prev = False
        self._span = [0] * N_CHANNELS
        """Per channel, the periods since its last new sample, up to the previous read."""
        self._sample_periods = [1] * N_CHANNELS
        """Per channel, ``periods_since_read`` of the read that brought its last sample."""
        self._grace = [0] * N_CHANNELS
        """Per leg, ticks its tracking stays unjudged after a held reading (check_tracking)."""
        s = config.safety
        period = config.loop.period_s
        self._hp = math.exp(-2.0 * math.pi * s.oscillation_band_hz * period)
        self._power_alpha = 1.0 - math.exp(-period / self.OSCILLATION_POWER_S)
        self._osc_amp = float(s.oscillation_amplitude_v)
        self._osc_power = float(s.oscillation_rms_v) ** 2
        self._osc_gap = 0.75 / s.oscillation_band_hz / period
        self._osc_need = s.oscillation_s / period
        self._o_state = array.array("d", bytes(8 * 8 * N_CHANNELS))
        """The watch's eight per-leg vectors below, one buffer (checks.c copies it whole)."""
        view = memoryview(self._o_state)
        self._o_prev, self._o_h1, self._o_h2, self._o_power, self._o_sign = (
            view[k * N_CHANNELS : (k + 1) * N_CHANNELS] for k in range(5)
        )
        """Per leg: the last u, the high-pass's two stages, the band power, the sign of the
        last swing at amplitude."""
        self._o_last, self._o_start, self._o_quiet = (
            view[k * N_CHANNELS : (k + 1) * N_CHANNELS] for k in range(5, 8)
        )
        """Per leg, in ticks of the watch: the last swing at amplitude, the first swing of the
        chain it ends, the last tick the band power was under its limit."""
        self._o_tick = 0.0
        self.reset_oscillation()
        self._init_drift(config)
        self.leg_force_max_n = float(config.safety.leg_force_max_n)
        self.cap_area_m2 = float(config.pressure.cap_area_m2)
        self.rod_area_m2 = float(config.pressure.rod_area_m2)
        self.leg_force_n = [0.0] * N_CHANNELS
        """Each leg's A1·P1 − A2·P2 (N) from the last :meth:`check_leg_force`."""
        self.follow = FollowCheck(config)
        self._volts: Sequence[float] = [0.0] * N_CHANNELS
        """The latest sensor volts :meth:`check_inputs` saw (the caller's buffer, not a copy)."""
        self.fault = FaultCode.NONE
        self.channel = 0
        self.value = 0.0
        self.read_ok = True
        self.write_ok = True
        self.sensors_ok = True
        self.legs_inside = True
        self.overrunning = False
        self.companion_silent = False  # the loop sets it (controller/loop/parent.py)
        self.periods_since_read = 1
        """Loop periods since the previous read (the loop sets it: more than 1 after an
        overrun). The legs move on while the loop stalls, and while a fieldbus holds a
        channel whose frame was lost, so the jump allowed at a channel's new sample is
        ``max_jump_m`` for every period since its last one (:meth:`check_inputs`), in that
        read and the next: a fieldbus reading can be a period old (CAN's TPDOs are sampled
        at the previous SYNC), so a stall's motion shows a tick late."""
        kernel = load_kernel() if compiled else None
        self.compiled = kernel is not None
        """The cyclic checks run checks.c (False: the Python methods of this class)."""
        if kernel is not None:
            self._bind_kernel(kernel)

    def _bind_kernel(self, kernel: ModuleType) -> None:
        """Shadow the cyclic checks with their checks.c forms (constants packed once)."""
        self._k = kernel
        self._k_inputs = struct.pack("5d", self.volts_lo, self.volts_hi, self.max_jump_m,
                                     self.hard_m, self.release_m)  # fmt: skip
        self._k_zone = struct.pack("12d", *(x for row in self._zone for x in row))
        self._k_osc = struct.pack("6d", self._hp, self._power_alpha, self._osc_amp,
                                  self._osc_power, self._osc_gap, self._osc_need)  # fmt: skip
        self.check_inputs = self._check_inputs_c  # type: ignore[method-assign]
        self.check_tracking = self._check_tracking_c  # type: ignore[method-assign]
        self.clamp_command = self._clamp_command_c  # type: ignore[method-assign]
        self.check_oscillation = self._check_oscillation_c  # type: ignore[method-assign]
        self.limit_reference = self._limit_reference_c  # type: ignore[method-assign]
        self.check_reference = self._check_reference_c  # type: ignore[method-assign]
        self._k_force = struct.pack("3d", self.cap_area_m2, self.rod_area_m2,
                                    self.leg_force_max_n)  # fmt: skip
        self.check_leg_force = self._check_leg_force_c  # type: ignore[method-assign]
        self._k_drift = struct.pack("8d", *self._drift_consts)
        self._drift_kernel = self._drift_c  # type: ignore[method-assign]

    # ---- latch ---------------------------------------------------------------------------

    @property
    def faulted(self) -> bool:
        return self.fault != NO_FAULT

    def trip(self, code: int, channel: int = 0, value: float = 0.0) -> bool:
        """Latch ``code`` unless a fault is already latched; True if newly latched."""
        if self.fault != NO_FAULT:
            return False
        self.fault, self.channel, self.value = code, channel, value
        return True

    def cause_present(self) -> bool:
        """Whether the latched fault's condition still holds on the latest tick."""
        code = self.fault
        if code in (FaultCode.SENSOR_RANGE, FaultCode.SENSOR_JUMP, FaultCode.HARD_LIMIT):
            return not self.sensors_ok  # HARD_LIMIT: judged with the valves null (drive)
        if code == FaultCode.HAL_READ:
            return not self.read_ok
        if code == FaultCode.HAL_WRITE:
            return not self.write_ok
        if code == FaultCode.OVERRUN:
            return self.overrunning
        if code == FaultCode.COMPANION_SILENT:
            return self.companion_silent
        if code == FaultCode.LEG_FORCE:
            return any(not abs(f) <= self.leg_force_max_n for f in self.leg_force_n)
        if code == FaultCode.SENSOR_FOLLOWS:
            return not self.sensors_ok or self.follow.follows(self._volts)
        if code == FaultCode.LEG_DRIFT:
            return not self.sensors_ok or any(over > 0.0 for over in self._d_over)
        return False

    def acknowledge(self) -> bool:
        """Clear the latch if the cause is gone; True if cleared (or nothing latched)."""
        if self.fault == NO_FAULT:
            return True
        if self.cause_present():
            return False
        self.fault, self.channel, self.value = FaultCode.NONE, 0, 0.0
        return True

    def describe(self) -> str:
        """The latched fault as text (not real-time)."""
        text = fault_message(self.fault)
        where = f" on channel {self.channel}" if self.channel else ""
        return f"{FaultCode(self.fault).name}{where}: {text} (value {self.value:.6g})"

    # ---- checks --------------------------------------------------------------------------

    def check_inputs(
        self,
        status: int,
        volts: Sequence[float],
        y_m: Sequence[float],
        held: Sequence[int] = NEVER_HELD,
    ) -> bool:
        """HAL read status, sensor range / wire break, jump, hard limit. True if a new latch.

        A read that came back ``SENSOR_FAULT`` (a channel at the converter's end, or an open
        wire the backend found) latches ``SENSOR_RANGE`` on the first channel outside
        ``sensor_valid_v``, so the fault names the leg; ``HAL_READ`` if none is.

        ``held``: the backend's ``held_reads`` (per channel, reads in a row that repeated
        its value for want of a new sample; 0: sampled). A channel's new sample may differ
        from its last by ``max_jump_m`` for every period between them: the periods of the
        reads since, or, where a sample is a period old (CAN), of the reads since the one
        before, whichever is more (a stall's motion shows a read late).
        Runs every tick, latched or not, so :meth:`cause_present` stays current.
        """
        self._volts = volts
        self.read_ok = status == 0 or status == Status.SENSOR_FAULT
        if not self.read_ok:
            self.sensors_ok = False
            self._forget()
            return self.trip(FaultCode.HAL_READ, 0, float(status))
        lo, hi = self.volts_lo, self.volts_hi
        for n in range(N_CHANNELS):
            v = volts[n]
            if not lo <= v <= hi:  # NaN fails too
                self.sensors_ok = False
                self._forget()
                return self.trip(FaultCode.SENSOR_RANGE, n + 1, float(v))
        if status:  # a reading the backend calls faulty, inside sensor_valid_v
            self.read_ok = self.sensors_ok = False
            self._forget()
            return self.trip(FaultCode.HAL_READ, 0, float(status))
        self.sensors_ok = True
        tripped = False
        prev, have_prev = self._prev_y, self._have_prev
        periods, max_jump = self.periods_since_read, self.max_jump_m
        spans, sample_periods = self._span, self._sample_periods
        hard, release, exempt, driving = self.hard_m, self.release_m, self._exempt, self.driving
        inside = True
        for n in range(N_CHANNELS):
            y = y_m[n]
            span, late = spans[n] + periods, sample_periods[n] - periods
            allowed = max_jump * (span + late if late > 0 else span)
            if have_prev and abs(y - prev[n]) > allowed and not tripped:
                self.sensors_ok = False
                tripped = self.trip(FaultCode.SENSOR_JUMP, n + 1, y - prev[n])
            if held[n]:
                spans[n] = span
            else:
                spans[n], sample_periods[n] = 0, periods
            a = abs(y)
            if a > hard:
                inside = False
                if driving and not exempt[n] and not tripped:
                    tripped = self.trip(FaultCode.HARD_LIMIT, n + 1, y)
            if exempt[n] and a <= release:
                exempt[n] = 0
            prev[n] = y
        self.legs_inside = inside
        self._have_prev = True
        return tripped

    def drive(self, active: bool, y_m: Sequence[float]) -> None:
        """Whether the law drives the valves from the next tick on (the loop calls it every
        tick: ENGAGING, ENGAGED or PARKING, nothing latched). RT safe.

        ``HARD_LIMIT`` latches only while the law drives: with the valves null a leg may rest
        on its stop (the cylinders' leakage lets a docking rig sink onto its bottom stops,
        0.65 mm/s on config/sim.yaml), and it reads there a hair beyond the hard limit. At
        the tick the law starts driving, each leg beyond :attr:`release_m` is exempt until it
        reads inside that: the clamp's zone allows it only inward commands meanwhile
        (:meth:`clamp_command`), and the tracking check still judges it. Each leg beyond the
        soft limit then has the zone about an edge where it reads, moved in a tick at a time
        (:meth:`_lift`) until it is the soft limit again.
        """
        if active and not self.driving:
            release, soft, edge = self.release_m, self.soft_m, self._edge
            self._lifting = False
            for n in range(N_CHANNELS):
                a = abs(y_m[n])
                self._exempt[n] = 1 if a > release else 0
                edge[n] = a if a > soft else soft
                if a > soft:
                    self._lifting = True
        elif active and self._lifting:
            self._lift(y_m)
        self.driving = active

    def _lift(self, y_m: Sequence[float]) -> None:
        """One tick of the lift-off from beyond the soft limit (:meth:`drive`). RT safe.

        Each such leg's edge moves inward by :attr:`lift_step_m` (the engage ramp's speed),
        and follows the leg at once where the leg is further in, down to ``soft_m``: the zone
        then pushes the leg off its stop in proportion to how far the edge has passed it
        (K·(|y| − edge), ~1.9 V at 20 mm/s on config/sim.yaml), never outward, instead of the
        full K·(|y| − soft) at once (10 V at the stop: a lift-off at full valve).
        """
        soft, step, edge, lifting = self.soft_m, self.lift_step_m, self._edge, False
        for n in range(N_CHANNELS):
            e = edge[n]
            if e > soft:
                e -= step
                a = abs(y_m[n])
                if a < e:
                    e = a
                if e > soft:
                    lifting = True
                else:
                    e = soft
                edge[n] = e
        self._lifting = lifting

    def _forget(self) -> None:
        """No trusted previous reading: the next one starts the jump check afresh."""
        self._have_prev = False
        for n in range(N_CHANNELS):
            self._span[n], self._sample_periods[n] = 0, 1

    def check_follow(self, volts: Sequence[float], tracked_m: Sequence[float]) -> bool:
        """A reading that follows another channel (:mod:`controller.loop.follow`) latches
        ``SENSOR_FOLLOWS`` on the follower, value the leg it follows (1–6). True if a new
        latch. While the law drives; RT."""
        f = self.follow
        if not f.update(volts, tracked_m):
            return False
        return self.trip(FaultCode.SENSOR_FOLLOWS, f.leg + 1, float(f.followed + 1))

    def check_tracking(
        self, tracked_m: Sequence[float], y_m: Sequence[float], held: Sequence[int] = NEVER_HELD
    ) -> bool:
        """|tracked − y| over ``safety.tracking_error_max_m`` on any leg; True if a new latch.

        ``tracked_m`` is what the law tracks (``Channels.tracked_m``): the model output y_m for the
        model-following laws, r for ``pid``; either way the same allowance.

        ``held``: the backend's ``held_reads``. A leg whose reading is held (no new sample this
        tick: a late or lost TPDO, a starved peer) is not judged: its y is the leg of some
        ticks ago, and the reference went on; nor for as many ticks again once samples are
        back, while the law recovers from acting on the old reading (a 40 ms hold at 78 mm/s
        leaves 2.4 mm at the first new sample, under 1 mm 0.3 s later); a shorter hold
        meanwhile (a TPDO of the backlog a starved peer sends, one tick late) does not cut
        that grace short. Held past the
        backend's ``stale_ticks`` it is a sensor fault (``HAL_READ``, the TPDO named), never
        this leg's tracking error; so a leg goes unjudged at most 2 × ``stale_ticks``.

        The leg reported is the one whose own error crossed the limit first: the check runs
        every tick, so that is the leg over the limit in the tick it trips, and if several
        cross in the same tick, the one with the largest error (not the lowest-numbered). A
        NaN error is reported on its own leg at once.

        A leg exempt from ``HARD_LIMIT`` (:meth:`drive`: the law started it beyond midway to
        the hard limit, on its stop) is allowed, on top, how far it reads beyond the soft
        limit: the reference stops there (``pid`` tracks it) while the clamp drives the leg
        inward. A leg that does not come off its stop is caught once the reference has moved
        the allowance away from the soft limit.
        """
        limit, over, worst = self.tracking_max_m, -1, 0.0
        grace, exempt, soft = self._grace, self._exempt, self.soft_m
        for n in range(N_CHANNELS):
            h = held[n]
            if h:
                if h > grace[n]:  # a short hold in a long one's grace does not cut it
                    grace[n] = h
                continue
            if grace[n]:
                grace[n] -= 1
                continue
            y = y_m[n]
            a = abs(tracked_m[n] - y)
            if exempt[n]:
                a -= abs(y) - soft
            if a != a:
                over = n
                break
            if a > limit and a > worst:
                over, worst = n, a
        if over < 0:
            return False
        return self.trip(FaultCode.TRACKING_ERROR, over + 1, tracked_m[over] - y_m[over])

    # ---- drift watch (valves null) --------------------------------------------------------

    def _init_drift(self, config: RigConfig) -> None:
        """The drift watch's constants and state (module doc: the criteria). Not RT."""
        s, period = config.safety, config.loop.period_s
        self._drift_consts = (
            1.0 - math.exp(-period / self.DRIFT_POSITION_S),
            1.0 - math.exp(-period / self.DRIFT_SPEED_S),
            1.0 / period,
            -1.0 if config.stroke.park_m <= 0.0 else 1.0,  # the bottom stop's side
            float(s.drift_speed_m_s),
            float(s.drift_sink_speed_m_s),
            float(s.drift_fault_speed_m_s),
            float(round(s.drift_time_s / period)),
        )
        self._d_state = array.array("d", bytes(8 * 7 * N_CHANNELS))
        """The watch's seven per-leg vectors below, one buffer (checks.c copies it whole)."""
        view = memoryview(self._d_state)
        (self._d_y, self._d_v, self._d_over, self._d_fast, self._d_quiet, self._d_raised,
         self._d_at) = (view[k * N_CHANNELS : (k + 1) * N_CHANNELS] for k in range(7))  # fmt: skip
        """Per leg: the low-passed reading (m), the speed (m/s, + extends), ticks in a row over
        its reporting speed, over the fault speed, under half the reporting speed, 1 while
        reported, the low-passed reading when it was reported (m)."""
        self._d_primed = False
        """The watch ran on the previous tick (else it starts afresh from the reading)."""
        self.drifting = 0
        """How many legs are reported drifting (LEG_DRIFT raised, not yet ended)."""

    def drift_at(self, leg: int) -> tuple[float, float, float]:
        """Leg ``leg`` (1–6) as the drift watch sees it: where (m), speed (m/s), travel since
        it was reported (m). RT safe."""
        n = leg - 1
        return self._d_y[n], self._d_v[n], self._d_y[n] - self._d_at[n]

    def check_drift(self, watching: bool, y_m: Sequence[float]) -> int:
        """One tick of the drift watch (module doc); ``watching``: the valves are null (the
        loop calls it every tick). Returns 0, or 4·leg + what changed: 1 reported, 2 ended,
        3 ``LEG_DRIFT`` newly latched. One change a tick (the next leg's in the next tick).

        Not watching (the law drives) or without trusted readings, the watch starts afresh
        from the next reading, and each leg still reported ends, one a tick. RT safe.
        """
        if not watching or not self.sensors_ok:
            self._d_primed = False
            if not self.drifting:
                return 0
            raised = self._d_raised
            for n in range(N_CHANNELS):
                if raised[n]:
                    raised[n] = 0
                    self.drifting -= 1
                    return 4 * (n + 1) + 2
            return 0
        primed, self._d_primed = self._d_primed, True
        code = self._drift_kernel(primed, y_m, self.fault != NO_FAULT)
        kind, leg = code & 3, code >> 2
        if kind == 1:
            self.drifting += 1
        elif kind == 2:
            self.drifting -= 1
        elif kind == 3 and not self.trip(FaultCode.LEG_DRIFT, leg, self._d_v[leg - 1]):
            return 0
        return code

    def _drift_kernel(self, primed: bool, y_m: Sequence[float], faulted: bool) -> int:
        """The watch's per-leg filters and counts (checks.c ``drift``); its change or 0."""
        af, av, rate, bottom, rise_lim, sink_lim, fault_lim, need = self._drift_consts
        ys, vs, over, fast, quiet = self._d_y, self._d_v, self._d_over, self._d_fast, self._d_quiet
        raised, at = self._d_raised, self._d_at
        if not primed:
            for n in range(N_CHANNELS):
                ys[n] = y_m[n]
                vs[n] = over[n] = fast[n] = quiet[n] = 0.0
            return 0
        code = 0
        for n in range(N_CHANNELS):
            d = af * (y_m[n] - ys[n])
            ys[n] += d
            v = vs[n] + av * (d * rate - vs[n])
            vs[n] = v
            limit = sink_lim if v * bottom > 0.0 else rise_lim
            a = abs(v)
            over[n] = over[n] + 1.0 if a > limit else 0.0
            fast[n] = fast[n] + 1.0 if a > fault_lim else 0.0
            quiet[n] = quiet[n] + 1.0 if a < 0.5 * limit else 0.0
            if code:
                continue
            if not raised[n]:
                if over[n] >= need:
                    raised[n], at[n] = 1.0, ys[n]
                    code = 4 * (n + 1) + 1
            elif quiet[n] >= need:
                raised[n] = 0.0
                code = 4 * (n + 1) + 2
            if not code and fast[n] >= need and not faulted:
                code = 4 * (n + 1) + 3
        return code

    def _drift_c(self, primed: bool, y_m: Sequence[float], faulted: bool) -> int:
        """:meth:`_drift_kernel` by checks.c. RT safe."""
        return self._k.drift(self._k_drift, primed, y_m, self._d_state, faulted)

    def reset_oscillation(self) -> None:
        """Forget the oscillation watch's history (the law restarts: engage). Not per tick."""
        self._o_tick = 0.0
        for n in range(N_CHANNELS):
            self._o_prev[n] = self._o_h1[n] = self._o_h2[n] = self._o_power[n] = 0.0
            self._o_sign[n] = self._o_start[n] = self._o_quiet[n] = 0.0
            self._o_last[n] = -1e9

    def check_oscillation(self, u_v: Sequence[float]) -> bool:
        """One tick of the oscillation watch on the final commands; True if a new latch
        (``OSCILLATION`` on the leg, value its band RMS, V). Module doc: the criteria."""
        a, alpha, amp, power_max = self._hp, self._power_alpha, self._osc_amp, self._osc_power
        gap, need = self._osc_gap, self._osc_need
        prev, s1, s2, power, sign = (
            self._o_prev,
            self._o_h1,
            self._o_h2,
            self._o_power,
            self._o_sign,
        )
        last, start, quiet = self._o_last, self._o_start, self._o_quiet
        tick = self._o_tick = self._o_tick + 1.0
        for n in _CHANNELS:
            v = u_v[n]
            h1 = a * (s1[n] + v - prev[n])
            h = a * (s2[n] + h1 - s1[n])
            prev[n] = v
            s1[n] = h1
            s2[n] = h
            p = power[n]
            p += alpha * (h * h - p)
            power[n] = p
            if p <= power_max:
                quiet[n] = tick
            elif tick - quiet[n] >= need:
                return self.trip(FaultCode.OSCILLATION, n + 1, math.sqrt(p))
            if (h > amp and sign[n] <= 0.0) or (h < -amp and sign[n] >= 0.0):
                sign[n] = 1.0 if h > 0.0 else -1.0
                if tick - last[n] > gap:
                    start[n] = tick
                elif tick - start[n] >= need:
                    return self.trip(FaultCode.OSCILLATION, n + 1, math.sqrt(p))
                last[n] = tick
        return False

    def check_leg_force(self, status: int, pressures_pa: Sequence[float]) -> bool:
        """Leg forces from the chamber pressures (cap sides, then rod sides, Pa); latch
        ``LEG_FORCE`` on the first leg over ``safety.leg_force_max_n`` (value: its force, N),
        ``HAL_READ`` if the transducers cannot be read. True if newly latched. RT safe."""
        if status != 0:
            self.read_ok = False
            return self.trip(FaultCode.HAL_READ, 0, float(status))
        a1, a2, limit, force = (
            self.cap_area_m2,
            self.rod_area_m2,
            self.leg_force_max_n,
            self.leg_force_n,
        )
        tripped = False
        for n in _CHANNELS:
            f = a1 * pressures_pa[n] - a2 * pressures_pa[6 + n]
            force[n] = f
            if not abs(f) <= limit and not tripped:
                tripped = self.trip(FaultCode.LEG_FORCE, n + 1, f)
        return tripped

    def check_write(self, status: int) -> bool:
        self.write_ok = status == 0
        return False if self.write_ok else self.trip(FaultCode.HAL_WRITE, 0, float(status))

    def check_reference(self, r_m: Sequence[float]) -> bool:
        """A reference that is not finite or beyond the hard stroke is a kinematics fault."""
        hard = self.hard_m
        for n in range(N_CHANNELS):
            r = r_m[n]
            if not abs(r) <= hard:
                return self.trip(FaultCode.KINEMATICS, n + 1, r if math.isfinite(r) else 0.0)
        return False

    # ---- clamps --------------------------------------------------------------------------

    def limit_reference(self, r_m: MutableSequence[float]) -> bool:
        """:meth:`check_reference` then :meth:`clamp_reference` in one pass; True if a new latch."""
        soft, hard, tripped = self.soft_m, self.hard_m, False
        for n in range(N_CHANNELS):
            r = r_m[n]
            if not abs(r) <= hard and not tripped:
                tripped = self.trip(FaultCode.KINEMATICS, n + 1, r if math.isfinite(r) else 0.0)
            r_m[n] = soft if r > soft else (-soft if r < -soft else (r if r == r else 0.0))
        return tripped

    def clamp_reference(self, r_m: MutableSequence[float]) -> None:
        """Limit each leg reference to ±soft limit, in place."""
        soft = self.soft_m
        for n in range(N_CHANNELS):
            r = r_m[n]
            r_m[n] = soft if r > soft else (-soft if r < -soft else r)

    def clamp_command(self, y_m: Sequence[float], u_v: MutableSequence[float]) -> None:
        """Soft-stroke and voltage limit of the commands in place; all zero when faulted."""
        if self.fault != NO_FAULT:
            for n in range(N_CHANNELS):
                u_v[n] = 0.0
            return
        edge = self._edge
        for n, (k, lim) in enumerate(self._zone):
            y, soft = y_m[n], edge[n]
            hi = k * (soft - y)
            hi = lim if hi > lim else (-lim if hi < -lim else hi)
            lo = -k * (soft + y)
            lo = lim if lo > lim else (-lim if lo < -lim else lo)
            u = u_v[n]
            u_v[n] = hi if u > hi else (lo if u < lo else u)

    # ---- the same checks by checks.c (bound in place of the methods above) -----------------

    def _check_inputs_c(
        self,
        status: int,
        volts: Sequence[float],
        y_m: Sequence[float],
        held: Sequence[int] = NEVER_HELD,
    ) -> bool:
        """:meth:`check_inputs` by checks.c. RT safe."""
        self._volts = volts
        self.read_ok = status == 0 or status == Status.SENSOR_FAULT
        if not self.read_ok:
            self.sensors_ok = False
            self._forget()
            return self.trip(FaultCode.HAL_READ, 0, float(status))
        out = self._k.inputs(self._k_inputs, status, volts, y_m, held, self._prev_y,
                             self._span, self._sample_periods, self.periods_since_read,
                             self._have_prev, self.fault != NO_FAULT, self.driving,
                             self._exempt)  # fmt: skip
        if out.__class__ is int:
            self.sensors_ok = not out & 1
            self.legs_inside = not out & 2
            self._have_prev = True
            return False
        kind, channel, value, flags = out
        if kind <= 2:  # SENSOR_RANGE, HAL_READ: no state changed
            self.read_ok = kind == 1
            self.sensors_ok = False
            self._forget()
            return self.trip(_KERNEL_FAULTS[kind], channel, value)
        self.sensors_ok = not flags & 1
        self.legs_inside = not flags & 2
        self._have_prev = True
        return self.trip(_KERNEL_FAULTS[kind], channel, value)

    def _check_tracking_c(
        self, tracked_m: Sequence[float], y_m: Sequence[float], held: Sequence[int] = NEVER_HELD
    ) -> bool:
        """:meth:`check_tracking` by checks.c. RT safe."""
        over = self._k.tracking(self.tracking_max_m, tracked_m, y_m, held, self._grace,
                                self.soft_m, self._exempt)  # fmt: skip
        if over < 0:
            return False
        return self.trip(FaultCode.TRACKING_ERROR, over + 1, tracked_m[over] - y_m[over])

    def _clamp_command_c(self, y_m: Sequence[float], u_v: MutableSequence[float]) -> None:
        """:meth:`clamp_command` by checks.c. RT safe."""
        if self.fault != NO_FAULT:
            for n in range(N_CHANNELS):
                u_v[n] = 0.0
            return
        self._k.clamp(self._k_zone, self._edge, y_m, u_v)

    def _check_oscillation_c(self, u_v: Sequence[float]) -> bool:
        """:meth:`check_oscillation` by checks.c. RT safe."""
        tick = self._o_tick = self._o_tick + 1.0
        n = self._k.oscillation(self._k_osc, tick, u_v, self._o_state)
        if n < 0:
            return False
        return self.trip(FaultCode.OSCILLATION, n + 1, math.sqrt(self._o_power[n]))

    def _check_leg_force_c(self, status: int, pressures_pa: Sequence[float]) -> bool:
        """:meth:`check_leg_force` by checks.c. RT safe."""
        if status != 0:
            self.read_ok = False
            return self.trip(FaultCode.HAL_READ, 0, float(status))
        n = self._k.leg_force(self._k_force, pressures_pa, self.leg_force_n)
        if n < 0:
            return False
        return self.trip(FaultCode.LEG_FORCE, n + 1, self.leg_force_n[n])

    def _check_reference_c(self, r_m: Sequence[float]) -> bool:
        """:meth:`check_reference` by checks.c. RT safe."""
        n = self._k.reference(self.hard_m, r_m)
        if n < 0:
            return False
        r = r_m[n]
        return self.trip(FaultCode.KINEMATICS, n + 1, r if math.isfinite(r) else 0.0)

    def _limit_reference_c(self, r_m: MutableSequence[float]) -> bool:
        """:meth:`limit_reference` by checks.c. RT safe."""
        bad = self._k.limit_reference(self.soft_m, self.hard_m, r_m)
        return False if bad is None else self.trip(FaultCode.KINEMATICS, bad[0] + 1, bad[1])


class HoldBias:
    """Diagnostics (not a fault): the mean valve command while holding still, per leg.

    A leg held at rest needs no flow, so its mean command is ~0 V (0.1 V on the default rig).
    A mean beyond ``safety.hold_bias_max_v`` while ENGAGED and holding (no motion, the
    reference still) means a drifting valve null or a leaking seal that the law is hiding.
    Each leg keeps an exponential mean over ``safety.hold_bias_time_s`` (m += (u − m)·h/τ);
    after 3 τ of holding, crossing the limit raises a warning, and falling below half of it
    clears it (:data:`EventCode.VALVE_BIAS`). Real-time safe: plain floats, no allocation.
    """

    SETTLE_TAUS = 3.0
    STILL_M = 1e-7  # a reference moving less than this per tick is holding

    def __init__(self, config: RigConfig, *, compiled: bool = True) -> None:
        self.limit_v = float(config.safety.hold_bias_max_v)
        tau_s = float(config.safety.hold_bias_time_s)
        self.alpha = config.loop.period_s / tau_s
        self.settle_ticks = round(self.SETTLE_TAUS * tau_s / config.loop.period_s)
        self.mean_v = [0.0] * N_CHANNELS
        self.warned = [False] * N_CHANNELS
        self._prev_r = [0.0] * N_CHANNELS
        self._held_ticks = 0
        kernel = load_kernel() if compiled else None
        self.compiled = kernel is not None
        """:meth:`update` runs checks.c (False: the Python method of this class)."""
        if kernel is not None:
            self._k = kernel.hold_bias
            self._k_consts = struct.pack("4d", self.STILL_M, self.alpha, self.limit_v,
                                         float(self.settle_ticks))  # fmt: skip
            self.update = self._update_c  # type: ignore[method-assign]

    def _update_c(self, engaged: bool, r_m: Sequence[float], u_v: Sequence[float]) -> int:
        """:meth:`update` by checks.c. RT safe."""
        out = self._k(self._k_consts, engaged, self._held_ticks + 1, r_m, u_v, self._prev_r,
                      self.mean_v, self.warned)  # fmt: skip
        if out < 0:
            self._held_ticks = 0
            return 0
        self._held_ticks += 1
        return out

    def update(self, engaged: bool, r_m: Sequence[float], u_v: Sequence[float]) -> int:
        """One tick; returns 0, or leg·2 + raised (1) / cleared (0) of one change (+2)."""
        prev, still = self._prev_r, engaged
        for n in range(N_CHANNELS):
            if still and abs(r_m[n] - prev[n]) > self.STILL_M:
                still = False
            prev[n] = r_m[n]
        if not still:
            self._held_ticks = 0
            return 0
        mean, alpha = self.mean_v, self.alpha
        self._held_ticks += 1
        if self._held_ticks == 1:
            for n in range(N_CHANNELS):
                mean[n] = u_v[n]
            return 0
        for n in range(N_CHANNELS):
            mean[n] += (u_v[n] - mean[n]) * alpha
        if self._held_ticks < self.settle_ticks:
            return 0
        limit = self.limit_v
        for n in range(N_CHANNELS):
            a = abs(mean[n])
            if not self.warned[n] and a > limit:
                self.warned[n] = True
                return 2 * (n + 1) + 1
            if self.warned[n] and a < 0.5 * limit:
                self.warned[n] = False
                return 2 * (n + 1)
        return 0
