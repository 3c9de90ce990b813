"""Operating states and the leg reference each one produces (ros2_control-style lifecycle).

    OFF → READY (sensors live, valves null) → ENGAGING (ramp from where the legs are to the
    home pose, until every leg has arrived) → ENGAGED (tracking: a built-in motion or the
    trajectory ring, else the setpoint slot's last target, home at first) → PARKING
    (ramp to ``stroke.park_m`` on every leg) → READY;  FAULT (latched) from anywhere.

The loop always starts in READY, so a restart never resumes motion. Ramps move all six legs
along a straight line in leg space with a raised-cosine profile whose peak leg speed is
``motion.ramp_speed_m_s``, so neither position nor speed steps. The setpoint slot is followed
through the reference shaper (:mod:`controller.loop.shaper`) at ``motion.extend_speed_max_m_s``
/ ``retract_speed_max_m_s`` and ``motion.accel_max_m_s2`` (lower ``stream.*`` limits where set),
whatever the setpoints ask: a new or far setpoint never steps the reference or its speed, and
a setpoint that stops being renewed (a halted stream) is reached without overshoot. A setpoint
counts once, when it is written, so a new one replaces the target and an old one never comes
back; one written while a motion plays is dropped. Motions are followed exactly (they are checked
for feasibility before they are shipped, and start and end at home with a fade).

Trajectory ring (``PLAY_BUFFER``, :mod:`controller.ipc.region`): in ENGAGED the loop takes one
sample a tick (a pose, through the inverse kinematics, or six leg outputs). It blends in from
the held reference r0: r = r0 + s·(p(t) − r0) with s a raised cosine over
max(:data:`BLEND_MIN_S`, π/2·|p(0) − r0|/ramp speed), so neither position nor speed steps even
when the trajectory starts away from r0 or already moving. The end of the trajectory and
a dry ring (starvation) end in the same smooth halt: from the last
reference x0 and its speed v0 each leg decelerates along its direction of travel,
v(τ) = v0·(1 − smoothstep(τ/T)), T = 1.5·max|v0| / ``motion.halt_decel_m_s2``, and comes to
rest at x0 + v0·T/2 (0.1 m/s at 1 m/s²: 7.5 mm beyond the last sample), then holds there.
Built-in motions do not use the ring: they are computed here, cannot starve, and start and
end at home.

With ``motion.preview_s`` set, the law gets the reference with its exact derivatives
(:attr:`Sequencer.known`, :attr:`Sequencer.ahead`; :mod:`controller.loop.preview`): a built-in
motion sampled ahead, with the preview's lead; the ring's next sample, read without taking
it (the blend's and the halt's next reference computed as this tick's is); not the setpoint
slot, whose future is not known.

STOP_MOTION (a built-in motion or the ring) and HOME (ENGAGED, from wherever the reference
rests) blend home through :attr:`Sequencer.homer`, a reference shaper started from the
reference and its speed at that tick: acceleration ≤ ``motion.halt_decel_m_s2``, cruise at
``motion.ramp_speed_m_s``, arriving on home without overshoot; MOTION_DONE (STOPPED, or END
for HOME) comes once every leg rests there. MOTION_DONE's b says why any motion ended
(:class:`~controller.ipc.protocol.BufferEnd`).

SHUTDOWN: park from wherever the legs are, then report ``finished``; the loop writes null
and exits. Real-time safe: plain floats, preallocated lists; events go out through the
``on_event(code, a, b, value)`` callback. Commands are checked here and answered with 0
(accepted) or a :class:`~controller.ipc.protocol.Reject` reason.
"""

from __future__ import annotations

import math
from collections.abc import Callable, MutableSequence, Sequence
from typing import TYPE_CHECKING

from controller.ipc.protocol import (
    BUFFER_MOTION,
    HOME_MOTION,
    BufferEnd,
    Command,
    EventCode,
    FaultCode,
    LoopState,
    Reject,
    SetpointMode,
)
from controller.loop.preview import Differences, MotionPreview
from controller.loop.shaper import ReferenceShaper
from hal.schema import N_CHANNELS

if TYPE_CHECKING:
    from controller.config.records import RigConfig
    from controller.ipc.region import Shared
    from controller.loop.safety import Supervisor
    from controller.rig.motions import Motion
    from hal.kinematics import Kinematics

# Plain-int aliases of LoopState / SetpointMode: an IntEnum member lookup costs ~100 ns in
# Python 3.11, and the cyclic path compares states many times a tick.
OFF, READY, ENGAGING, ENGAGED, PARKING, FAULT = (
    int(s)
    for s in (
        LoopState.OFF,
        LoopState.READY,
        LoopState.ENGAGING,
        LoopState.ENGAGED,
        LoopState.PARKING,
        LoopState.FAULT,
    )
)
SP_POSE, SP_LEGS = int(SetpointMode.POSE), int(SetpointMode.LEGS)
PARK_SETTLE_M = 0.002  # every leg this close to park ends PARKING …
ENGAGE_SETTLE_M = 0.0005  # … this close to home ends ENGAGING (a motion starts from rest) …
SETTLE_S = 2.0  # … or this long after the ramp ended, whichever comes first
HOME_TOLERANCE_M = 0.0005  # PLAY needs the reference this close to home (motions start there)
ACTIVE = (ENGAGING, ENGAGED, PARKING)
POSE = 1  # demand flag: self.pose holds a pose whose leg outputs go to self.target
RATE_LIMITED = 2  # demand flag: self.r follows self.target at the setpoint speed limits
BLEND_MIN_S = 0.5  # shortest blend from the held reference into a ring trajectory
IDLE, BLEND, PLAY, HALT = 0, 1, 2, 3  # ring playback phases
B_END, B_STOPPED, B_STARVED, B_ABORTED, B_FAULT = (int(b) for b in BufferEnd)

EventSink = Callable[[int, int, int, float], None]


class Sequencer:
    """The state machine and the reference generator of one loop."""

    def __init__(
        self,
        config: RigConfig,
        kinematics: Kinematics,
        supervisor: Supervisor,
        motions: Sequence[Motion] = (),
        on_event: EventSink | None = None,
        ring: Shared | None = None,
    ) -> None:
        self.kin = kinematics
        self.ring = ring
        self.supervisor = supervisor
        self.motions = tuple(motions)
        self.on_event = on_event or _ignore
        self.dt = config.loop.period_s
        self.ramp_speed = config.motion.ramp_speed_m_s
        self.park_m = config.stroke.park_m
        self.soft_m = config.stroke.soft_limit_m
        self.shaper = slot_shaper(config)
        self._shaping = False
        self.home_legs = kinematics.leg_outputs(config.geometry.home.as_tuple())
        self.state = OFF
        self.motion = -1
        self.shutdown = False
        self.finished = False
        self.shutdown_t = 0.0
        self.r = [0.0] * N_CHANNELS  # the current leg reference (m)
        self._from = [0.0] * N_CHANNELS
        self._to = [0.0] * N_CHANNELS
        self._ramp_t0 = self._ramp_len = self._motion_t0 = 0.0
        self._sample = [0.0] * N_CHANNELS
        self.pose = list(config.geometry.home.as_tuple())
        self._target = list(self.home_legs)
        self.halt_decel = config.motion.halt_decel_m_s2
        self.phase = IDLE
        self.played = 0
        self._halt_reason = B_END
        self._ring_pose = False
        self._raw = [0.0] * N_CHANNELS  # the ring's sample as written (pose or legs)
        self._p = [0.0] * N_CHANNELS  # the sample's leg outputs
        self._r0 = [0.0] * N_CHANNELS
        self._rprev = [0.0] * N_CHANNELS
        self._v0 = [0.0] * N_CHANNELS
        self._blend_t0 = self._blend_len = self._halt_t0 = self._halt_len = 0.0
        self.homer = home_shaper(config)
        self.homing = -1  # the motion index whose blend home runs (HOME_MOTION: HOME), or -1
        self._home_reason = B_END
        window = config.motion.preview_s
        self.preview = None if window is None else MotionPreview(
            self.dt, window,
            (config.motion.extend_speed_max_m_s, config.motion.retract_speed_max_m_s),
            config.motion.preview_speed_ratio, self.soft_m, kinematics,
        )  # fmt: skip
        """A built-in motion seen ahead (``motion.preview_s``; None: not set)."""
        self.known = False
        """This tick's reference came with its derivatives: :attr:`ahead` holds the law's r,
        ṙ, r̈ (a built-in motion's r*, :mod:`controller.loop.preview`; the ring's next sample
        read ahead, or its halt's)."""
        self._ring_ahead = None if window is None else Differences(self.dt)
        self.ahead: MotionPreview | Differences | None = self.preview
        self._inv_dt = 1.0 / self.dt

    @property
    def active(self) -> bool:
        """The control law drives the valves (ENGAGING, ENGAGED or PARKING)."""
        return self.state in ACTIVE

    @property
    def playing(self) -> int:
        """The motion index playing (BUFFER_MOTION for the ring), or -1."""
        if self.homing >= 0:
            return self.homing
        return BUFFER_MOTION if self.phase != IDLE else self.motion

    def _set(self, state: int) -> None:
        if state != self.state:
            old, self.state = self.state, state
            self.on_event(EventCode.STATE, state, old, 0.0)

    # ---- commands ------------------------------------------------------------------------

    def start(self) -> None:
        """OFF → READY once the sensors are live (the first tick)."""
        if self.state == OFF:
            self._set(READY)

    def command(self, cmd: int, arg: float, t_s: float, y_m: Sequence[float]) -> int:
        """Apply one operator command; 0 if accepted, else a Reject reason. RT safe."""
        state = self.state
        if cmd == Command.ENGAGE:
            if state != READY or self.shutdown:
                return Reject.WRONG_STATE
            self._ramp(t_s, y_m, self.home_legs)
            self._set(ENGAGING)
            return 0
        if cmd == Command.PARK:
            return self._park(t_s, y_m)
        if cmd == Command.PLAY:
            return self._play(int(arg), t_s)
        if cmd == Command.PLAY_BUFFER:
            return self._play_buffer(int(arg), t_s)
        if cmd == Command.STOP_MOTION or cmd == Command.HOME:
            return self._stop(cmd == Command.HOME)
        if cmd == Command.SHUTDOWN:
            self.request_shutdown(t_s, y_m)
            return 0
        return Reject.BAD_ARG

    def _stop(self, home: bool) -> int:
        """STOP_MOTION (a motion plays) or HOME (ENGAGED): blend to home from the reference
        and its speed through :attr:`homer`; MOTION_DONE once there. RT safe."""
        if self.state != ENGAGED or self.shutdown:
            return Reject.WRONG_STATE
        if self.homing >= 0:
            return 0
        r, prev, v, inv_dt = self.r, self._rprev, self._v0, 1.0 / self.dt
        if self.motion >= 0 or self.phase != IDLE:
            index = self.motion if self.motion >= 0 else BUFFER_MOTION
            for n in range(N_CHANNELS):
                v[n] = (r[n] - prev[n]) * inv_dt
            if self.phase != IDLE:
                self.phase = IDLE
                self.ring.trajectory_drop()
            self._home_reason = B_STOPPED
        elif home:
            index = HOME_MOTION
            for n in range(N_CHANNELS):
                v[n] = self.shaper.v[n] if self._shaping else 0.0
            self._home_reason = B_END
            self.on_event(EventCode.MOTION_STARTED, HOME_MOTION, 0, 0.0)
        else:
            return Reject.WRONG_STATE
        self.homer.reset(r, v)
        self.homer.aim(self.home_legs)
        self.homing = index
        return 0

    def _home_into(self, r: MutableSequence[float]) -> int:
        """One tick of the blend home; its MOTION_DONE when every leg rests there."""
        self.homer.step(r)
        if self.homer.at_rest:
            index, self.homing = self.homing, -1
            self.motion = -1
            self._target[:] = self.home_legs
            self.on_event(EventCode.MOTION_DONE, index, self._home_reason, 0.0)
        return 0

    def _abort_homing(self, reason: int) -> None:
        if self.homing >= 0:
            index, self.homing = self.homing, -1
            self.motion = -1
            self.on_event(EventCode.MOTION_DONE, index, reason, 0.0)

    def _park(self, t_s: float, y_m: Sequence[float]) -> int:
        state = self.state
        if state == PARKING:
            return 0
        if state not in (READY, ENGAGING, ENGAGED):
            return Reject.WRONG_STATE
        start = self.r if state != READY else y_m
        self._abort_homing(B_ABORTED)
        if self.motion >= 0:
            self._end_motion(B_ABORTED)
        if self.phase != IDLE:
            self._end_buffer(B_ABORTED)
        for n in range(N_CHANNELS):
            self._sample[n] = self.park_m
        self._ramp(t_s, start, self._sample)
        self._set(PARKING)
        return 0

    def _play(self, index: int, t_s: float) -> int:
        if not 0 <= index < len(self.motions):
            return Reject.BAD_ARG
        if self.state != ENGAGED or self.motion >= 0 or self.phase != IDLE or self.shutdown:
            return Reject.WRONG_STATE
        if self.homing >= 0:
            return Reject.WRONG_STATE
        for n in range(N_CHANNELS):
            if abs(self.r[n] - self.home_legs[n]) > HOME_TOLERANCE_M:
                return Reject.WRONG_STATE
        self.motion, self._motion_t0 = index, t_s
        if self.preview is not None:
            self.preview.start(self.motions[index])
        self.on_event(EventCode.MOTION_STARTED, index, 0, self.motions[index].duration_s)
        return 0

    def _play_buffer(self, start: int, t_s: float) -> int:
        """Start ring playback at index ``start``: blend in from the held reference."""
        ring = self.ring
        if ring is None:
            return Reject.BAD_ARG
        if self.phase != IDLE:
            return Reject.WRONG_STATE  # the ring plays: what it holds is not this request's
        if self.state != ENGAGED or self.motion >= 0 or self.shutdown:
            ring.trajectory_drop()  # refused: the prefill must not take the next one's room
            return Reject.WRONG_STATE
        if self.homing >= 0:
            return Reject.WRONG_STATE
        mode = ring.trajectory_begin(start, self._raw)
        if (mode != SP_POSE and mode != SP_LEGS) or not self._sample_legs(mode == SP_POSE):
            ring.trajectory_drop()
            return Reject.BAD_ARG
        r, p, far = self.r, self._p, 0.0
        for n in range(N_CHANNELS):
            self._r0[n] = self._rprev[n] = r[n]
            far = max(far, abs(p[n] - r[n]))
        self._ring_pose = mode == SP_POSE
        self._blend_t0, self.played = t_s, 0
        self._blend_len = max(BLEND_MIN_S, 0.5 * math.pi * far / self.ramp_speed)
        self.phase = BLEND
        self.on_event(EventCode.MOTION_STARTED, BUFFER_MOTION, 0, self._blend_len)
        return 0

    def _sample_legs(self, pose: bool) -> bool:
        """The ring sample in ``_raw`` as leg outputs in ``_p``; False if not finite."""
        raw = self._raw
        for n in range(N_CHANNELS):
            if not math.isfinite(raw[n]):
                return False
        if pose:
            self.kin.leg_outputs_into(raw, self._p)
        else:
            self._p[:] = raw
        return True

    def _buffer_into(self, t_s: float, r: MutableSequence[float]) -> int:
        """This tick's reference from the ring: blend in, play, or halt. RT safe."""
        if self.phase != HALT:
            got = self.ring.trajectory_next(self._raw)
            if got == 1:
                if not self._sample_legs(self._ring_pose):
                    self.supervisor.trip(FaultCode.KINEMATICS, 0, 0.0)
                    self._end_buffer(B_ABORTED)
                    return 0
                self.played += 1
                s = 1.0
                if self.phase == BLEND:
                    x = (t_s - self._blend_t0) / self._blend_len
                    if x >= 1.0:
                        self.phase = PLAY
                    else:
                        s = 0.5 - 0.5 * math.cos(math.pi * x)
                p, r0, prev = self._p, self._r0, self._rprev
                for n in range(N_CHANNELS):
                    prev[n] = r[n]
                    r[n] = r0[n] + s * (p[n] - r0[n])
                if self._ring_ahead is not None:
                    self._ring_next(t_s, r)
                return 0
            self._halt(t_s, B_END if got < 0 else B_STARVED)
        x = (t_s - self._halt_t0) / self._halt_len
        done = x >= 1.0
        g = 0.5 if done else x - x * x * x + 0.5 * x * x * x * x
        x0, v0, span, prev = self._r0, self._v0, self._halt_len * g, self._rprev
        for n in range(N_CHANNELS):
            prev[n] = r[n]
            r[n] = x0[n] + v0[n] * span
        ahead = self._ring_ahead
        if ahead is not None:  # the halt's next reference, and the law's ṙ, r̈ from it
            x = x + self.dt / self._halt_len
            g = 0.5 if x >= 1.0 else x - x * x * x + 0.5 * x * x * x * x
            span, after = self._halt_len * g, ahead.next
            for n in range(N_CHANNELS):
                after[n] = x0[n] + v0[n] * span
            ahead.take(prev, r)
            self.known, self.ahead = True, ahead
        if done:
            self._target[:] = r
            self._end_buffer(self._halt_reason)
        return 0

    def _ring_next(self, t_s: float, r: Sequence[float]) -> None:
        """The ring's next sample, read without taking it, as the next tick's reference (the
        blend's at t + T), and the law's ṙ, r̈ from it (:class:`Differences`); nothing when it
        is not written yet (the law's filters then). RT safe."""
        ahead = self._ring_ahead
        raw, after = ahead.raw, ahead.next
        if self.ring.trajectory_peek(raw) != 1:
            return
        for n in range(N_CHANNELS):
            if not math.isfinite(raw[n]):
                return
        if self._ring_pose:
            self.kin.leg_outputs_into(raw, after)
        else:
            after[:] = raw
        s = 1.0
        if self.phase == BLEND:
            x = (t_s + self.dt - self._blend_t0) / self._blend_len
            if x < 1.0:
                s = 0.5 - 0.5 * math.cos(math.pi * x)
        r0 = self._r0
        for n in range(N_CHANNELS):
            after[n] = r0[n] + s * (after[n] - r0[n])
        ahead.take(self._rprev, r)
        self.known, self.ahead = True, ahead

    def _halt(self, t_s: float, reason: int) -> None:
        """Decelerate from the last reference and its speed to rest (see the module doc)."""
        r, prev, v0, x0 = self.r, self._rprev, self._v0, self._r0
        fastest, inv_dt = 0.0, 1.0 / self.dt
        for n in range(N_CHANNELS):
            x0[n] = r[n]
            v0[n] = (r[n] - prev[n]) * inv_dt
            fastest = max(fastest, abs(v0[n]))
        self._halt_len = max(self.dt, 1.5 * fastest / self.halt_decel)
        self._halt_t0 = t_s - self.dt  # the last reference was one tick ago
        self._halt_reason = reason
        self.phase = HALT
        self.on_event(EventCode.BUFFER_HALT, reason, self.played, self._halt_len)

    def _end_buffer(self, reason: int) -> None:
        self.phase = IDLE
        self.ring.trajectory_drop()
        self.on_event(EventCode.MOTION_DONE, BUFFER_MOTION, reason, 0.0)

    def _end_motion(self, reason: int) -> None:
        index, self.motion = self.motion, -1
        self._target[:] = self.home_legs
        self.on_event(EventCode.MOTION_DONE, index, reason, 0.0)

    def request_shutdown(self, t_s: float, y_m: Sequence[float]) -> None:
        """Park (if the law is driving) and then finish; idempotent."""
        if self.shutdown:
            return
        self.shutdown, self.shutdown_t = True, t_s
        if self.state in (ENGAGING, ENGAGED):
            self._park(t_s, y_m)
        elif self.state != PARKING:
            self.finished = True

    def enter_fault(self) -> None:
        """Any state → FAULT (the latch itself lives in the supervisor)."""
        self._abort_homing(B_FAULT)
        if self.motion >= 0:
            self._end_motion(B_FAULT)
        if self.phase != IDLE:
            self._end_buffer(B_FAULT)
        self._set(FAULT)
        if self.shutdown:
            self.finished = True

    def acknowledged(self) -> None:
        """FAULT → READY after the supervisor cleared its latch."""
        if self.state == FAULT:
            self._set(READY)

    # ---- reference -----------------------------------------------------------------------

    def _ramp(self, t_s: float, start: Sequence[float], end: Sequence[float]) -> None:
        """Raised-cosine ramp from ``start`` (within ±soft limit: a leg on its stop reads
        beyond it) to ``end``; peak leg speed = ramp speed."""
        longest, soft = 0.0, self.soft_m
        for n in range(N_CHANNELS):
            a = start[n]
            self._from[n], self._to[n] = soft if a > soft else (-soft if a < -soft else a), end[n]
            longest = max(longest, abs(end[n] - self._from[n]))
            self.r[n] = self._from[n]
        self._ramp_t0 = t_s
        self._ramp_len = 0.5 * math.pi * longest / self.ramp_speed

    def _ramp_into(self, t_s: float, out: MutableSequence[float]) -> bool:
        """Write the ramp at ``t_s``; True once it has arrived."""
        elapsed = t_s - self._ramp_t0
        done = elapsed >= self._ramp_len
        s = 1.0 if done else 0.5 - 0.5 * math.cos(math.pi * elapsed / self._ramp_len)
        for n in range(N_CHANNELS):
            a = self._from[n]
            out[n] = a + (self._to[n] - a) * s
        return done

    def reference_into(
        self, t_s: float, y_m: Sequence[float], mode: int, setpoint: Sequence[float]
    ) -> int:
        """Advance the state at ``t_s`` and produce this tick's demand. RT safe.

        ``mode``/``setpoint`` are the setpoint slot (SetpointMode; -1 = none). Returns 0 when
        ``self.r`` is already written, else flags: :data:`POSE` (``self.pose`` holds a pose;
        the caller writes its leg outputs into ``self.target``) and :data:`RATE_LIMITED`;
        then the caller finishes with :meth:`finish_reference`.
        """
        state, r = self.state, self.r
        self.known = False
        self._shaping = self._shaping and state == ENGAGED and self.phase == IDLE
        self._shaping = self._shaping and self.motion < 0 and self.homing < 0
        if state == ENGAGING:
            if self._ramp_into(t_s, r) and self._settled(t_s, y_m, ENGAGE_SETTLE_M):
                self._target[:] = self.home_legs
                self._set(ENGAGED)
            return 0
        if state == PARKING:
            if self._ramp_into(t_s, r) and self._settled(t_s, y_m, PARK_SETTLE_M):
                self._set(READY)
                if self.shutdown:
                    self.finished = True
            return 0
        if state == ENGAGED:
            if self.homing >= 0:
                return self._home_into(r)
            if self.phase != IDLE:
                return self._buffer_into(t_s, r)
            if self.motion >= 0:
                return self._motion_into(t_s, r)
            return self._follow(mode, setpoint)
        soft = self.soft_m
        for n in range(N_CHANNELS):  # the legs where they are, within ±soft (a leg on its
            y = y_m[n]  # stop reads beyond the hard limit, a KINEMATICS fault as a reference)
            r[n] = soft if y > soft else (-soft if y < -soft else y)
        return 0

    def finish_reference(self, rate_limited: int) -> None:
        """Move ``self.r`` to ``self.target``: at once, or through the reference shaper
        (speed and acceleration limits, :func:`slot_shaper`). RT safe.

        The shaper starts from the held reference at rest when following begins (every way
        into it, the end of ENGAGING, of a motion or of a ring halt, is at rest). A target
        beyond the hard stroke latches KINEMATICS and is not aimed at.
        """
        target, r = self._target, self.r
        if not rate_limited:
            for n in range(N_CHANNELS):
                r[n] = target[n]
            return
        shaper = self.shaper
        if not self._shaping:
            shaper.reset(r)
        self._shaping = True
        if not self.supervisor.check_reference(target):
            shaper.aim(target)
        shaper.step(r)

    @property
    def target(self) -> list[float]:
        return self._target

    def _settled(self, t_s: float, y_m: Sequence[float], tolerance_m: float) -> bool:
        """Whether every leg is within ``tolerance_m`` of where the ramp went, or the ramp
        ended :data:`SETTLE_S` ago (a leg that cannot get there is the tracking check's)."""
        if t_s - self._ramp_t0 - self._ramp_len >= SETTLE_S:
            return True
        goal = self._to
        return all(abs(y_m[n] - goal[n]) <= tolerance_m for n in range(N_CHANNELS))

    def _motion_into(self, t_s: float, r: MutableSequence[float]) -> int:
        motion = self.motions[self.motion]
        t = t_s - self._motion_t0
        if t >= motion.duration_s:
            self._end_motion(B_END)
            r[:] = self.home_legs
            return 0
        self._rprev[:] = r  # the speed a STOP blends home from
        if self.preview is not None:  # r_k (a pose motion through the IK) and the law's r*
            self.preview.step(round(t * self._inv_dt), r)
            self.known, self.ahead = True, self.preview
            return 0
        if motion.space == "pose":
            motion.sample_into(t, self.pose)
            return POSE
        motion.sample_into(t, r)
        return 0

    def _follow(self, mode: int, setpoint: Sequence[float]) -> int:
        """Rate-limited tracking of the setpoint slot (or of the last target, home at first)."""
        if mode != SP_POSE and mode != SP_LEGS:
            return RATE_LIMITED
        for n in range(N_CHANNELS):
            if not math.isfinite(setpoint[n]):  # math.cos(inf) would raise in the IK
                self.supervisor.trip(FaultCode.KINEMATICS, n + 1, 0.0)
                return 0
        if mode == SP_POSE:
            pose = self.pose
            for n in range(N_CHANNELS):
                pose[n] = setpoint[n]
            return POSE | RATE_LIMITED
        target = self._target
        for n in range(N_CHANNELS):
            target[n] = setpoint[n]
        return RATE_LIMITED


def home_shaper(config: RigConfig) -> ReferenceShaper:
    """The blend home of STOP_MOTION and HOME: from the reference's speed, at most
    ``motion.halt_decel_m_s2`` of acceleration and ``motion.ramp_speed_m_s`` of cruise (the
    engage ramp's peak speed), arriving on home without overshoot."""
    motion = config.motion
    speed = motion.ramp_speed_m_s
    return ReferenceShaper(config.loop.period_s, speed, speed, motion.halt_decel_m_s2)


def slot_shaper(config: RigConfig) -> ReferenceShaper:
    """The shaper of the setpoint slot: the stream's speed and acceleration limits where the
    rig file sets them, never above ``motion.*`` (the loop enforces them whatever comes)."""
    motion, stream = config.motion, config.stream

    def lower(own: float | None, limit: float) -> float:
        return limit if own is None else min(own, limit)

    return ReferenceShaper(
        config.loop.period_s,
        lower(stream.extend_speed_max_m_s, motion.extend_speed_max_m_s),
        lower(stream.retract_speed_max_m_s, motion.retract_speed_max_m_s),
        lower(stream.accel_max_m_s2, motion.accel_max_m_s2),
        approach_s=motion.approach_time_s,
    )


def _ignore(code: int, a: int, b: int, value: float) -> None:
    pass
