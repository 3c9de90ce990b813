"""The 1 ms loop: one tick and its deadline schedule (clocks: .clock; the process: .process).

Each tick, in this order (ros2_control's read → update → write, with the supervisor around
it): read sensors → volts to metres → safety checks → current setpoint (commands, setpoint
slot, state machine) → inverse kinematics (and the setpoint rate limit, the soft-stroke
limit of the reference) → six channel updates (or, valves null, the drift watch) → safety
clamp (tracking check, soft-stroke command clamp, null when faulted) → write valves →
telemetry (row, heartbeat, state). The backend's raw events (an EMCY, a silent node) are
copied into the region's HAL ring right after each HAL call, so they precede the fault they
cause; what ``open()`` found (``Backend.notes``) goes to the message area once. A tick
logs nothing, allocates nothing that outlives it, never blocks and never raises by design;
an unexpected exception nulls the valves and ends the loop.

Schedule: absolute deadlines, next = previous + period. :class:`RealClock` sleeps until
``loop.spin_s`` before the deadline (``clock_nanosleep`` TIMER_ABSTIME) and spins the rest.
A tick that ends after the next deadline is an overrun: the deadlines already passed are
skipped (counted as misses, no burst of catch-up ticks). Once the loop has been behind
schedule for ``loop.overrun_fault_ms`` without a tick on time (from the first deadline it
missed to the end of the latest late tick), the OVERRUN fault latches: a time, so it means the
same at every rate (one 12 ms stall and a run of late ticks spanning 12 ms count the same).
:class:`SimClock` is the lockstep form: the
same code, a simulated clock that jumps to each deadline (deterministic, as fast as the CPU
allows).

Plain floats in preallocated lists throughout; the backend's numpy buffers are the only
arrays (the HAL interface wants them).
"""

from __future__ import annotations

import array
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from controller.ipc.protocol import (
    COL_ADAPT,
    COL_TRUE_STROKE,
    Command,
    EventCode,
    FaultCode,
    LoopExit,
    Reject,
    hal_note_line,
)
from controller.ipc.region import Shared, row_kernel
from controller.ipc.stats import N_STAGES, Stats
from controller.law.channels import make_channels
from controller.law.pressure_feedback import make_pressure_feedback
from controller.loop.clock import Clock, SimClock
from controller.loop.parent import CompanionWatch
from controller.loop.safety import HoldBias, Supervisor
from controller.loop.sequencer import ENGAGED as S_ENGAGED
from controller.loop.sequencer import FAULT as S_FAULT
from controller.loop.sequencer import OFF as S_OFF
from controller.loop.sequencer import POSE, RATE_LIMITED, Sequencer, slot_shaper
from controller.rig.calibration import SensorCalibrator, ValveCalibrator
from controller.rig.motions import all_motions
from hal.base import EVENT_WORDS, NEVER_HELD
from hal.kinematics import Kinematics
from hal.schema import N_CHANNELS

if TYPE_CHECKING:
    from controller.config.records import RigConfig
    from controller.law.channels import Channels
    from controller.rig.motions import Motion
    from hal.base import Backend

COMMANDS_PER_TICK = 4
HAL_EVENTS_PER_CALL = 16  # more wait for the next HAL call (the backend keeps them)
ADAPT_EVERY = 8  # ticks between two copies of the adaptive parameters into telemetry (ENGAGED)


_NAN6 = (float("nan"),) * N_CHANNELS
_ZERO6 = (0.0,) * N_CHANNELS
"""The truth columns of a backend without a plant (:meth:`hal.base.Backend.truth`)."""


class Loop:
    """The whole cyclic controller of one rig, usable in-process (tests) or in the loop process.

    Takes ownership of ``backend``: opens and enables it here, disables and closes it in
    :meth:`close`. Without ``shared`` a private region is created (``request``/``events``/
    ``telemetry`` then talk to it). ``channels`` defaults to ``law.make_channels(config)``,
    ``motions`` to every motion of ``controller.rig.motions`` (index = MOTION_NAMES order).
    ``compiled=False``: the pressure feedback, the supervisor's checks, the kinematics, the
    reference shapers and the telemetry run their Python forms even where gcc builds their C
    (``channels`` chooses the law's).
    Everything is allocated here; :meth:`tick` is real-time safe.
    """

    def __init__(
        self,
        config: RigConfig,
        backend: Backend,
        clock: Clock | None = None,
        *,
        shared: Shared | None = None,
        channels: Channels | None = None,
        motions: Sequence[Motion] | None = None,
        telemetry_rows: int = 65536,
        compiled: bool = True,
    ) -> None:
        self.config = config
        self.backend = backend
        self.clock = clock if clock is not None else SimClock()
        self._own_shared = shared is None
        self.shared = shared if shared is not None else Shared.create(telemetry_rows)
        self.stats: Stats = self.shared.stats_block
        if not compiled:
            self.shared.set_compiled(False)
            self.stats.set_compiled(False)
        self.kin = Kinematics(config.geometry, compiled=compiled)
        self.channels = channels if channels is not None else make_channels(config)
        self._known_reference = getattr(self.channels, "known_reference", None)
        """The law's hook for a reference with exact derivatives (``fuzzy_mrac``), or None."""
        self.supervisor = Supervisor(config, compiled=compiled)
        self.hold_bias = HoldBias(config, compiled=compiled)
        self.sensors = SensorCalibrator(config)
        self.valves = ValveCalibrator(config)
        self.motions = tuple(motions) if motions is not None else all_motions(config)
        self.seq = Sequencer(
            config, self.kin, self.supervisor, self.motions, self._event, ring=self.shared
        )
        if not compiled:
            self.seq.shaper.set_compiled(False)
            self.seq.homer.set_compiled(False)
        self.period_ns = round(config.loop.period_s * 1e9)
        self.overrun_fault_ns = round(config.loop.overrun_fault_ms * 1e6)
        self._behind_since_ns = 0
        self.park_timeout_s = config.safety.park_timeout_s
        truth = backend.truth()
        self.simulated = truth is not None
        """The backend runs a plant inside read() and write(): their time is not the loop's."""
        # array('d') for the loop's own float access, numpy views of the same memory for the
        # backend (numpy scalars would make every later operation ~10x slower).
        self.volts_f = array.array("d", bytes(8 * N_CHANNELS))
        self.valve_f = array.array("d", bytes(8 * N_CHANNELS))
        self.volts = np.frombuffer(self.volts_f, dtype=np.float64)
        self.pressures_f = array.array("d", bytes(16 * N_CHANNELS))
        self.pressures_pa = (
            np.frombuffer(self.pressures_f, dtype=np.float64) if config.pressure.transducers
            else None
        )  # fmt: skip
        """Chamber pressures (Pa; cap sides, then rod sides) when the rig has transducers."""
        self.pressure_feedback = make_pressure_feedback(config)
        if self.pressure_feedback is not None and not compiled:
            self.pressure_feedback.set_compiled(False)
        self.valve_v = np.frombuffer(self.valve_f, dtype=np.float64)
        self.y = [0.0] * N_CHANNELS
        self.u = [0.0] * N_CHANNELS
        self._u_fresh = [0.0] * N_CHANNELS
        """Each leg's command at its last new sample, kept while its reading is held."""
        self._may_hold = backend.held_reads is not NEVER_HELD
        self.setpoint = [0.0] * N_CHANNELS
        self.setpoint_mode = -1
        self._adapt = array.array("d", bytes(8 * (COL_TRUE_STROKE - COL_ADAPT)))
        """The law's adaptive parameters as the telemetry carries them (see _telemetry)."""
        self._truth = (_NAN6, _NAN6) if truth is None else truth
        self.stamps = [0] * (N_STAGES + 1)
        self.ticks = 0
        self.t_s = 0.0
        self.wake_ns = 0
        self.exit_code = LoopExit.OK
        self._was_active = False
        self._pressure = False  # hydraulic enable asserted (backend.set_safety_output)
        self._beat = False
        self._t0_ns = None
        self._next_ns = 0
        self._watch: CompanionWatch | None = None
        self._hal_buf = array.array("q", bytes(8 * EVENT_WORDS * HAL_EVENTS_PER_CALL))
        self._notes_posted = 0
        backend.open()
        try:
            backend.enable()
        except Exception:
            backend.close()
            raise
        self.supervisor.follow.use_order(backend.mux_predecessors())
        self._post_notes()
        self.shared.set_state(S_OFF, FaultCode.NONE)

    def kernel_forms(self) -> dict[str, str]:
        """Which form each kernel of the tick runs: ``compiled`` (its C, from the private
        cache) or ``python`` (the reference: no gcc, no private cache, or asked for). The
        law is named only if it has a C form (``fuzzy_mrac``), the pressure feedback only
        where the rig has it."""
        seq, feedback = self.seq, self.pressure_feedback
        return forms(getattr(self.channels, "compiled", None),
                     None if feedback is None else feedback.compiled,
                     self.supervisor.compiled and self.hold_bias.compiled, self.kin.compiled,
                     seq.shaper.compiled and seq.homer.compiled,
                     self.shared.compiled and self.stats.compiled)  # fmt: skip

    # ---- in-process conveniences (not real-time) ---------------------------------------

    @property
    def state(self) -> int:
        return self.seq.state

    @property
    def fault(self) -> int:
        return self.supervisor.fault

    @property
    def finished(self) -> bool:
        return self.seq.finished

    def request(self, cmd: int, arg: float = 0.0) -> None:
        """Queue an operator command, exactly as the companion does."""
        self.shared.send_command(cmd, arg)

    def set_setpoint(self, mode: int, values: Sequence[float]) -> None:
        self.shared.write_setpoint(mode, values)

    def events(self) -> list[tuple[int, int, int, int, float]]:
        return self.shared.drain_events()

    def telemetry(self) -> np.ndarray:
        return self.shared.drain_telemetry()

    def close(self) -> None:
        """Null the valves, release the backend and (if private) the shared region."""
        try:
            self.backend.set_safety_output(False)
            self._pressure = False
            self.backend.write_null()
            self.backend.disable()
        finally:
            self.backend.close()
            self._hal_events()
            self._post_notes()
            if self._own_shared:
                self.shared.close()
                self.shared.unlink()

    # ---- schedule ----------------------------------------------------------------------

    def run_for(self, seconds: float) -> int:
        """Run ``seconds`` worth of deadlines (or until finished); returns ticks run."""
        return self.run(max_ticks=round(seconds * 1e9 / self.period_ns))

    def run_until(self, done: Callable[[], bool], timeout_s: float) -> bool:
        """Tick until ``done()`` (checked after each tick) or ``timeout_s`` of loop time."""
        limit = round(timeout_s * 1e9 / self.period_ns)
        for _ in range(limit):
            self.run(max_ticks=1)
            if done():
                return True
        return False

    def run(self, max_ticks: int | None = None, parent_pid: int = 0) -> int:
        """The cyclic schedule until SHUTDOWN finishes (or ``max_ticks``); returns ticks run.

        ``parent_pid`` (process mode: the companion's PID) starts the watch on the companion
        (:mod:`.parent`): its pulse silent for ``loop.companion_timeout_ms`` latches
        COMPANION_SILENT; a parent that is not ``parent_pid`` any more e-stops at once (valves
        null, enable low in that tick) and finishes: with the companion gone nobody can
        e-stop, acknowledge or watch, so it does not park under control (issue 29).
        """
        clock, stats, period = self.clock, self.stats, self.period_ns
        if self._t0_ns is None:
            self._t0_ns = self._next_ns = clock.now_ns() + period
        if parent_pid and (self._watch is None or self._watch.companion_pid != parent_pid):
            loop = self.config.loop
            self._watch = CompanionWatch(
                self.shared, parent_pid, loop.period_s, loop.companion_timeout_ms * 1e-3,
                judge_pulse=not clock.lockstep,
            )  # fmt: skip
        count = 0
        try:
            while not self.seq.finished and (max_ticks is None or count < max_ticks):
                deadline = self._next_ns
                clock.wait_until(deadline)
                self.wake_ns = clock.now_ns() - deadline
                if not clock.lockstep:
                    stats.record_wake(self.wake_ns)
                self.t_s = (deadline - self._t0_ns) * 1e-9
                self.tick()
                count += 1
                self._schedule(deadline + period, clock.now_ns())
        except BaseException:
            self._pressure = False
            self.backend.set_safety_output(False)
            self.backend.write_null()
            raise
        return count

    def _schedule(self, next_ns: int, end_ns: int) -> None:
        """Set the next deadline; count an overrun and skip ahead if it already passed."""
        stats, sup = self.stats, self.supervisor
        if end_ns < next_ns:
            stats.record_on_time()
            sup.overrunning = False
            sup.periods_since_read = 1
            self._next_ns = next_ns
            return
        skipped = (end_ns - next_ns) // self.period_ns + 1
        self._next_ns = next_ns + skipped * self.period_ns
        sup.periods_since_read = skipped + 1
        consecutive = stats.record_overrun(skipped)
        if consecutive == 1:
            self._behind_since_ns = next_ns
        sup.overrunning = True
        self._event(EventCode.OVERRUN, consecutive, skipped, (end_ns - next_ns) * 1e-9)
        behind_ns = end_ns - self._behind_since_ns
        if behind_ns >= self.overrun_fault_ns and sup.trip(FaultCode.OVERRUN, 0, behind_ns * 1e-9):
            self._on_fault()

    # ---- the tick ----------------------------------------------------------------------

    def tick(self) -> None:
        """One cycle at loop time ``self.t_s``. Real-time safe."""
        now, st, sup, seq = time.perf_counter_ns, self.stamps, self.supervisor, self.seq
        y, u = self.y, self.u
        st[0] = now()
        status = self.backend.read(self.volts)
        self._hal_events()
        st[1] = now()
        self.sensors.to_metres_into(self.volts_f, y)
        st[2] = now()
        tripped = sup.check_inputs(status, self.volts_f, y, self.backend.held_reads)
        if self.pressures_pa is not None:
            status = self.backend.read_pressures(self.pressures_pa)
            tripped = sup.check_leg_force(status, self.pressures_f) or tripped
        if tripped or (sup.faulted and seq.state != S_FAULT):
            self._on_fault()
        elif seq.state == S_OFF:
            seq.start()
        st[3] = now()
        self._setpoint()
        st[4] = now()
        self._kinematics()
        st[5] = now()
        active = seq.active and not sup.faulted
        if active:
            if not self._was_active:
                self.channels.reset(y)
                self._u_fresh[:] = _ZERO6
                if self.pressure_feedback is not None:
                    self.pressure_feedback.reset()
                sup.reset_oscillation()
                sup.follow.reset()
            held = self._held()
            self.channels.freeze(seq.state != S_ENGAGED or held)
            if seq.known and self._known_reference is not None:
                ahead = seq.ahead
                self._known_reference(ahead.r, ahead.v, ahead.a)
            self.channels.update(seq.r, y, u)
            if held:
                self._hold_commands(u)
            elif self._may_hold:
                self._u_fresh[:] = u
            if self.pressure_feedback is not None:
                self.pressure_feedback.apply(self.pressures_f, u, y)
        self._was_active = active
        sup.drive(active, y)  # HARD_LIMIT from the next tick's reading on (Supervisor.drive)
        drift = sup.check_drift(not active, y)  # a leg moving with the valves null
        if drift:
            self._drift(drift)
        st[6] = now()
        if active:
            tracked = self.channels.tracked_m
            held = self.backend.held_reads
            if sup.check_follow(self.volts_f, tracked) or sup.check_tracking(tracked, y, held):
                self._on_fault()
            sup.clamp_command(y, u)
            if sup.check_oscillation(u):
                self._on_fault()
                sup.clamp_command(y, u)
            bias = self.hold_bias.update(seq.state == S_ENGAGED and seq.motion < 0, seq.r, u)
            if bias:
                self._event(
                    EventCode.VALVE_BIAS,
                    bias >> 1,
                    bias & 1,
                    self.hold_bias.mean_v[(bias >> 1) - 1],
                )
        else:
            for n in range(N_CHANNELS):
                u[n] = 0.0
        st[7] = now()
        self._hydraulics(active and not sup.faulted)
        self.valves.to_volts_into(u, self.valve_f)
        write = self.backend.write(self.valve_v)
        self._hal_events()
        if sup.check_write(write):
            self.backend.write_null()
            self._on_fault()
        self._beat = not self._beat
        self.backend.set_heartbeat_output(self._beat)
        st[8] = now()
        self._telemetry()
        st[9] = now()
        self.stats.record_tick(st, st[1] - st[0] + st[8] - st[7] if self.simulated else 0)
        self.ticks += 1

    def _setpoint(self) -> None:
        """Commands, the setpoint slot, the state machine's reference (pose or legs)."""
        shared, seq, t = self.shared, self.seq, self.t_s
        if shared.take_estop():
            self._command(Command.ESTOP, 0.0)
        for _ in range(COMMANDS_PER_TICK):
            cmd = shared.poll_command()
            if cmd is None:
                break
            self._command(cmd[0], cmd[1])
        mode = shared.read_new_setpoint(self.setpoint)
        if mode >= 0:
            self.setpoint_mode = mode
            stamp = shared.setpoint_stamp_s
            if stamp == stamp and not self.clock.lockstep:  # a datagram's arrival (monotonic)
                self.stats.record_setpoint_age(time.monotonic_ns() - int(stamp * 1e9))
        if seq.shutdown and not seq.finished and t - seq.shutdown_t > self.park_timeout_s:
            self._event(EventCode.SHUTDOWN_TIMEOUT, 0, 0, t - seq.shutdown_t)
            self.exit_code = LoopExit.PARK_TIMEOUT
            self.supervisor.trip(FaultCode.SHUTDOWN_TIMEOUT, 0, t - seq.shutdown_t)
            self._on_fault()
        watch = self._watch
        if watch is not None and self.ticks % watch.every == 0 and watch.check():
            self._companion_changed(watch)
        self.demand = seq.reference_into(t, self.y, mode, self.setpoint)

    def _companion_changed(self, watch: CompanionWatch) -> None:
        """The companion fell silent, spoke again, or is gone (:mod:`.parent`). RT safe."""
        sup, seq = self.supervisor, self.seq
        sup.companion_silent = watch.silent
        if watch.gone:
            self._watch = None
            self.exit_code = LoopExit.PARENT_DIED
            seq.request_shutdown(self.t_s, self.y)
            if sup.trip(FaultCode.ESTOP, 0, 0.0) or seq.state != S_FAULT:
                self._on_fault()
        elif watch.silent and sup.trip(FaultCode.COMPANION_SILENT, 0, watch.silent_s):
            self._on_fault()

    def _drift(self, change: int) -> None:
        """What the drift watch found (:meth:`Supervisor.check_drift`): an event, or the
        LEG_DRIFT fault it latched. RT safe."""
        leg, kind = change >> 2, change & 3
        if kind == 3:
            self._on_fault()
            return
        at_m, speed, travel = self.supervisor.drift_at(leg)
        if kind == 1:
            self._event(EventCode.LEG_DRIFT, leg, round(at_m * 1e6), speed)
        else:
            self._event(EventCode.LEG_DRIFT_ENDED, leg, round(at_m * 1e6), travel)

    def _held(self) -> bool:
        """Whether any leg's reading is held this tick (no new sample: a late TPDO). RT."""
        return self._may_hold and any(self.backend.held_reads)

    def _hold_commands(self, u: list[float]) -> None:
        """A held leg keeps the command of its last new sample: its reading is the leg of
        some ticks ago, and a valve-driven leg moves on at the commanded speed, so acting
        on the old reading would wind the command up (2.4 mm at the first new sample after
        40 held ticks at 78 mm/s). The adaptation is frozen meanwhile. RT safe."""
        held, fresh = self.backend.held_reads, self._u_fresh
        for n in range(N_CHANNELS):
            if held[n]:
                u[n] = fresh[n]
            else:
                fresh[n] = u[n]

    def _kinematics(self) -> None:
        """Pose → leg outputs, setpoint rate limit, reference checks and soft limit."""
        seq, sup, demand = self.seq, self.supervisor, self.demand
        if demand & RATE_LIMITED:
            if demand & POSE:
                self.kin.leg_outputs_into(seq.pose, seq.target)
            seq.finish_reference(RATE_LIMITED)
        elif demand & POSE:
            self.kin.leg_outputs_into(seq.pose, seq.r)
        if sup.limit_reference(seq.r) or (sup.faulted and seq.state != S_FAULT):
            self._on_fault()

    def _command(self, cmd: int, arg: float) -> None:
        sup, seq = self.supervisor, self.seq
        if cmd == Command.ESTOP:
            if sup.trip(FaultCode.ESTOP, 0, 0.0):
                self._on_fault()
            return
        if cmd == Command.ACK:
            if seq.state != S_FAULT:
                self._event(EventCode.REJECTED, cmd, Reject.WRONG_STATE, arg)
            else:
                code = sup.fault
                if code != FaultCode.SHUTDOWN_TIMEOUT and sup.acknowledge():
                    self._event(EventCode.FAULT_CLEARED, code, 0, 0.0)
                    seq.acknowledged()
                    return
                self._event(EventCode.REJECTED, cmd, Reject.CAUSE_PRESENT, arg)
            return
        reason = seq.command(cmd, arg, self.t_s, self.y)
        if reason:
            self._event(EventCode.REJECTED, cmd, reason, arg)

    def _hydraulics(self, on: bool) -> None:
        """Assert the hydraulic enable only while the law drives (ENGAGING, ENGAGED,
        PARKING) and nothing is latched; a refused assert is a HAL_WRITE fault."""
        if on == self._pressure:
            return
        status = self.backend.set_safety_output(on)
        self._pressure = on and status == 0
        if on and status and self.supervisor.trip(FaultCode.HAL_WRITE, 0, float(status)):
            self._on_fault()

    def _on_fault(self) -> None:
        sup = self.supervisor
        if self._pressure:  # the same tick: no pressure behind a latched fault
            self._pressure = False
            self.backend.set_safety_output(False)
        if self.seq.state != S_FAULT:
            self._event(EventCode.FAULT, sup.fault, sup.channel, sup.value)
            self.seq.enter_fault()

    def _event(self, code: int, a: int, b: int, value: float) -> None:
        self.shared.push_event(self.ticks, code, a, b, value)

    def _hal_events(self) -> None:
        """The backend's raw events since its last call, into the region's HAL ring. RT."""
        buf = self._hal_buf
        n = self.backend.take_events(buf)
        if n:
            push, tick = self.shared.push_hal_event, self.ticks
            for k in range(0, n * EVENT_WORDS, EVENT_WORDS):
                push(tick, buf[k], buf[k + 1], buf[k + 2], buf[k + 3])

    def _post_notes(self) -> None:
        """What the backend found at open (or could not do at close), to the message area:
        one ``hal <level>: <text>`` line each, once. Not RT."""
        notes = self.backend.notes()
        for level, text in notes[self._notes_posted :]:
            self.shared.post_message(hal_note_line(level, text))
        self._notes_posted = len(notes)

    def _telemetry(self) -> None:
        """The tick's telemetry row, packed into the region's ring in one call. The adaptive
        parameters are copied every :data:`ADAPT_EVERY` ticks while ENGAGED (they move by
        the adaptation rates, slowly), and every tick in any other state, so the row holds
        them exactly once the law is frozen."""
        seq, sup, st = self.seq, self.supervisor, self.stamps
        state, ticks = seq.state, self.ticks
        if state != S_ENGAGED or ticks % ADAPT_EVERY == 0:
            self.channels.adaptation_into(self._adapt, 0)
        plant = st[1] - st[0] + st[8] - st[7] if self.simulated else 0
        stroke, force = self._truth
        self.shared.publish_tick(
            state, sup.fault, ticks, self._adapt, self.t_s, seq.playing, self.wake_ns * 1e-9,
            (st[8] - st[0] - plant) * 1e-9, seq.r, self.y,
            self.channels.ym_m if self._was_active else seq.r, self.u, stroke, force,
        )  # fmt: skip


def forms(
    law: bool | None, feedback: bool | None, checks: bool, kinematics: bool, shaper: bool,
    telemetry: bool,
) -> dict[str, str]:  # fmt: skip
    """Each kernel's form by name (None: not in this loop, or no C form; not listed)."""
    named = {"law": law, "feedback": feedback, "checks": checks, "kinematics": kinematics,
             "shaper": shaper, "telemetry": telemetry}  # fmt: skip
    return {n: "compiled" if c else "python" for n, c in named.items() if c is not None}


def kernel_forms(config: RigConfig) -> dict[str, str]:
    """The forms a loop of ``config`` will run (:meth:`Loop.kernel_forms`), each kernel built
    into the private cache now if it can be (``stewartd check-config``: the daemon's start
    then finds them there). Not RT."""
    channels = make_channels(config)
    law, feedback = getattr(channels, "compiled", None), make_pressure_feedback(config)
    checks = Supervisor(config).compiled and HoldBias(config).compiled
    telemetry = row_kernel() is not None and Stats().compiled
    shaper = slot_shaper(config).compiled
    return forms(law, None if feedback is None else feedback.compiled, checks,
                 Kinematics(config.geometry).compiled, shaper, telemetry)  # fmt: skip


__all__ = ["COMMANDS_PER_TICK", "Loop", "kernel_forms"]
