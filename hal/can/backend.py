"""The CANopen backend ("can"): six sensor channels from TPDOs, six valves in RPDOs, SYNC.

The synchronous cycle (CiA 301): at the end of tick k, :meth:`CanBackend.write` sends the
RPDOs, then SYNC. The output devices actuate the RPDO data at that SYNC; the input devices
sample at it and send their TPDOs, which tick k + 1's :meth:`CanBackend.read` takes with
non-blocking receives (``bus.recv(0.0)``) in the loop thread: no waiting in the tick and no
Notifier thread. The sensor values a tick reads are therefore one period old: **one tick of
I/O latency** on top of the plant's, which the simulated rig does not have.

Lifecycle: ``open()`` connects the bus, puts every node pre-operational, reads each node's
identity (0x1000, 0x1018; checked against the rig file where it says), writes the
configuration by SDO (``configure_pdos``; :func:`hal.can.setup.sdo_plan`), starts the input
nodes (NMT start), sends one SYNC and waits for every TPDO. Everything in ``open()``,
``enable()``, ``disable()`` and ``close()`` goes through the ``canopen`` library
(:mod:`.configure`: SDO client, NMT master, EMCY consumer) with no Notifier thread; the
cyclic path below is hand-written. ``enable()`` starts the output nodes (NMT start with the
first tick's RPDOs); ``disable()``
nulls the valves and stops them (NMT stop); ``close()`` also stops the input nodes.

**The devices guard the host.** The backend is a heartbeat producer (node
``host_node_id``), its heartbeat sent by :class:`~hal.can.pdo.Cycle` from the loop's tick;
every output node consumes it (0x1016), takes an RPDO deadline (event timer) and goes
stopped with its outputs at their error values (valves at null, enable low) when either
runs out (0x1029, CiA 401 0x6443/0x6444, 0x6206/0x6207). A host that dies, hangs or loses
the bus nulls the valves within the consumer time, whatever it was doing.

The parts: :mod:`.pdo` (the frames and a tick's traffic), :mod:`.watch` (heartbeats, NMT
states, EMCY, error frames, stale TPDOs → Status bits), :mod:`.setup` (bus, NMT, SDO at
open), :mod:`.events` (what happened, as ints on the real-time path and in words off it).

Faults, each reported by a :class:`~hal.base.Status` bit (the loop latches HAL_READ or
HAL_WRITE) and recorded as an event (:meth:`take_events` for the loop, which copies it to
the companion's log; :meth:`last_error` / :meth:`errors` in this process):
``TIMEOUT`` and ``READ_FAILED`` from :class:`~hal.can.watch.Watch`, a short PDO or a
receive that raised (``READ_FAILED``); ``WRITE_FAILED``: a send that raised, or the valves
stopped after a fault.

On any of them the valves get their null in this tick's RPDOs, the safety output drops, and
the output nodes are sent NMT stop after that SYNC. They stay stopped when the cause is gone,
until the loop drives again after the operator's acknowledgment (``set_safety_output(True)``
sends NMT start), so an acknowledged fault resumes from the same state as ``enable()``.

Real-time calls never raise or log and keep no memory: the frames sent are
:class:`can.Message` objects built in ``open()`` and packed in place; python-can allocates
a :class:`can.Message` for each frame received (every interface does) and the backend drops
it within the call.
"""

from __future__ import annotations

import time
from collections.abc import MutableSequence
from typing import Any

import can
import numpy as np

from hal.base import Backend, EventText, HalInitializationError, Note, RigIO, Status
from hal.can import protocol as co
from hal.can import setup
from hal.can.configure import Session
from hal.can.events import (
    ERRNO_INTERFACES,
    K_OUTPUTS_STARTED,
    K_OUTPUTS_STOPPED,
    K_RECV,
    K_SEND,
    EventRing,
    describe,
    exception_code,
    pdo_name,
)
from hal.can.params import CanParams
from hal.can.params import describe as describe_params
from hal.can.pdo import N_LEGS, Cycle, input_cobs, output_cobs, pdo_length
from hal.can.watch import Watch


class CanBackend(Backend):
    """CANopen I/O modules or devices through any python-can interface (``hal.can``)."""

    Params = CanParams

    def __init__(self, params: CanParams | None, rig: RigIO) -> None:
        super().__init__(params, rig)
        p: CanParams = self.params
        self.bus: can.BusABC | None = None
        self._opened = self._enabled = False
        self._outputs = [i for i, n in enumerate(p.nodes) if n.role == "output"]
        self._inputs = [i for i, n in enumerate(p.nodes) if n.role == "input"]
        self._ticks_per_s = 1.0 / rig.period_s
        self._events = EventRing()
        self._errno_codes = p.interface in ERRNO_INTERFACES
        self._null_v = tuple(float(v) for v in rig.valve_null_v)
        self._cycle: Cycle | None = None
        self._watch: Watch | None = None
        self._trouble = self._stopped = self._safety_on = False
        self._recv_failed = False
        self._last_exc: BaseException | None = None
        self._valves = [0.0] * N_LEGS
        self.held_reads = [0] * N_LEGS
        self._leg_slots: tuple[tuple[int, int], ...] = ()
        """(channel, its TPDO's slot) for ``held_reads``."""
        self._pressure_slots: tuple[int, ...] = ()
        """The TPDO slots that carry pressures (``read_pressures``' staleness)."""
        self._p_array: Any = None
        self._p_view: Any = None
        self._in_array: Any = None
        self._in_view: Any = None
        self._out_array: Any = None
        self._out_view: Any = None
        self._notes: list[Note] = []
        self._session: Session | None = None
        self._start_due = False

    # ---- lifecycle (not real-time) -------------------------------------------------------

    def open(self) -> None:
        """Connect, configure the nodes, start the inputs, wait for the first TPDOs."""
        if self._opened:
            raise HalInitializationError("can backend is already open")
        p: CanParams = self.params
        if self.rig.pressure_transducers and p.pressures is None:
            raise HalInitializationError(
                "pressure.transducers is true but hal.can.pressures names none: map the twelve "
                "chamber pressures (cap sides of legs 1-6, then rod sides) in TPDOs of input "
                "nodes (docs/can.md), or set pressure.transducers: false"
            )
        load = self.bus_load()
        self._notes = [Note("info", describe_params(p)), Note("info", load.text())]
        if p.pressures is not None and not self.rig.pressure_transducers:
            self._notes.append(Note("warning", "hal.can.pressures is mapped but "
                                    "pressure.transducers is false: the loop does not read "
                                    "them"))  # fmt: skip
        if load.worst > 1.0:
            self._notes.append(
                Note("warning", "worst-case bus load over 100 %: frames may be late")
            )
        if load.nominal >= 1.0:
            raise HalInitializationError(
                f"can backend: the cyclic traffic needs {100 * load.nominal:.0f} % of "
                f"{p.bitrate} bit/s at {self._ticks_per_s:g} Hz; lower loop.rate_hz or "
                "split the nodes"
            )
        self.bus = setup.connect(p)
        try:
            self._build()
            self._cycle.cork = setup.cork(self.bus, p)
            self._session = Session(self.bus, p, self._dispatch)
            for slot in range(len(p.nodes)):
                self._nmt(co.NMT_PRE_OPERATIONAL, slot)
            self._notes += [Note("info", line) for line in self._session.check_identities()]
            self._configure()
            for slot in self._inputs:
                self._nmt(co.NMT_START, slot)
            self._opened = True
            waited_s = self._first_cycle()
            self._notes.append(
                Note("info", f"first TPDOs of every input node in {1000 * waited_s:.1f} ms")
            )
            emcy = self._session.active_emcy()
            self._notes += [Note("warning", f"EMCY at open: {text}") for text in emcy]
        except can.CanError as exc:
            self._opened = False
            self._shutdown_bus()
            raise HalInitializationError(f"can backend: open failed on the bus: {exc}") from exc
        except BaseException:
            self._opened = False
            self._shutdown_bus()
            raise

    def _configure(self) -> None:
        """The SDO configuration of :meth:`sdo_plan` (or ``sdo_writes`` alone), through
        canopen: each used PDO by ``PdoMap.save``, the unused ones disabled through their
        map's communication record (one a node does not have is not an error), the rest by
        its SDO client."""
        p: CanParams = self.params
        session, absent = self._session, 0
        if p.configure_pdos:
            writes = self.sdo_plan()
            for pdo in setup.pdo_settings(p, self.rig.period_s):
                session.save_pdo(pdo)
            for node, comm in setup.unused_pdos(p):
                absent += not session.disable_pdo(node, comm)
            rest = setup.device_writes(p, self.rig.period_s, self._null_v)
        else:
            writes = rest = [(w.node_id, w.index, w.subindex, w.size, w.value)
                             for w in p.sdo_writes]  # fmt: skip
        for write in rest:
            session.download(write)
        self._notes.append(Note("info", self._sdo_note(writes, absent)))

    def enable(self) -> None:
        """Let valve commands through: the output nodes get NMT start with the next tick's
        RPDOs (:meth:`write`), so their RPDO deadline and heartbeat consumer start with the
        loop's ticks, however long the loop's own start takes after this call."""
        if not self._opened:
            raise HalInitializationError("can backend: enable() before open()")
        self._stopped = False
        self._start_due = True
        self._enabled = True

    def disable(self) -> None:
        """Null the valves (RPDOs + SYNC), drop the safety output, stop the output nodes."""
        if not self._opened:
            return
        self._enabled = self._start_due = False
        self._safety_on = False
        try:
            self._cycle.send(self.bus, self._null_v, False)
            for slot in self._outputs:
                self._nmt(co.NMT_STOP, slot)
        except Exception as exc:  # must not raise; the devices' own timeouts take over
            self._notes.append(Note("warning", f"disable could not reach the outputs: {exc}"))

    def close(self) -> None:
        """Disable, stop the input nodes, release the bus. Idempotent."""
        if not self._opened:
            self._shutdown_bus()
            return
        self.disable()
        try:
            for slot in self._inputs:
                self._nmt(co.NMT_STOP, slot)
        except Exception as exc:
            self._notes.append(Note("warning", f"NMT stop of the input nodes failed: {exc}"))
        self._opened = False
        self._shutdown_bus()

    # ---- real time -----------------------------------------------------------------------

    def read(self, out_v: np.ndarray) -> Status:
        """The six sensor volts of the TPDOs sampled at the last SYNC (a lost or late
        TPDO's channels keep their values, counted in ``held_reads``). Real-time safe."""
        if not self._opened:
            return Status.READ_FAILED
        cycle = self._cycle
        self._recv_failed = False
        try:
            cycle.receive(self.bus, self._watch, self.params.max_frames_per_read)
            status = self._watch.check(cycle.syncs)
            held, misses = self.held_reads, self._watch.misses
            for n, slot in self._leg_slots:
                held[n] = misses[slot]
        except Exception as exc:
            self._failed(K_RECV, 0, exc)
            self._recv_failed = True
            status = Status.READ_FAILED
        volts = cycle.volts
        out = self._out_view if out_v is self._out_array else self._bind_out(out_v)
        for n in range(N_LEGS):
            out[n] = volts[n]
        self._trouble = status != 0
        return status

    def read_pressures(self, out_pa: np.ndarray) -> Status:
        """The twelve chamber pressures (Pa, gauge; cap sides, then rod sides) of the TPDOs
        the last :meth:`read` took (``pressures``). ``TIMEOUT`` while a pressure TPDO is
        stale (its values held meanwhile, as the sensors'); ``READ_FAILED`` without a map or
        after a receive that raised. Real-time safe."""
        if not self._opened or self._cycle is None or not self._pressure_slots:
            return Status.READ_FAILED
        pa = self._cycle.pressures
        out = self._p_view if out_pa is self._p_array else self._bind_pressures(out_pa)
        for n in range(12):
            out[n] = pa[n]
        misses, stale = self._watch.misses, self.params.stale_ticks
        for slot in self._pressure_slots:
            if misses[slot] >= stale:
                return Status.TIMEOUT
        return Status.READ_FAILED if self._recv_failed else Status.OK

    def write(self, valve_v: Any) -> Status:
        """RPDOs of six valve volts, then SYNC (null when not enabled or faulted). RT safe."""
        if not self._opened:
            return Status.WRITE_FAILED
        enabled = self._enabled
        try:
            if not enabled:
                self._cycle.send(self.bus, self._null_v, False)
                return Status.NOT_ENABLED
            if self._start_due:
                self._start_outputs_now()
            volts = self._in_view if valve_v is self._in_array else self._bind(valve_v)
            if self._trouble or self._stopped:
                self._cycle.send(self.bus, self._null_v, False)
                return self._outputs_after_cycle(volts)
            self._cycle.send(self.bus, volts, self._safety_on)
        except Exception as exc:
            self._failed(K_SEND, self._cycle.failed_cob, exc)
            self._trouble = True
            return Status.WRITE_FAILED if enabled else Status.NOT_ENABLED | Status.WRITE_FAILED
        return Status.OK

    def write_null(self) -> Status:
        """Every valve to its null (RPDOs + SYNC). Real-time safe."""
        if not self._opened:
            return Status.WRITE_FAILED
        status = Status.OK if self._enabled else Status.NOT_ENABLED
        on = self._safety_on and self._enabled and not (self._trouble or self._stopped)
        try:
            if self._enabled and self._start_due:
                self._start_outputs_now()
            self._cycle.send(self.bus, self._null_v, on)
        except Exception as exc:
            self._failed(K_SEND, self._cycle.failed_cob, exc)
            status |= Status.WRITE_FAILED
        return status

    def set_safety_output(self, on: bool) -> Status:
        """The configured digital output bit, sent with the next RPDOs. Real-time safe.

        It stays low before ``enable()`` and while a fault is present (``NOT_ENABLED`` /
        ``WRITE_FAILED`` say why). The loop asserts it when the law starts to drive (after
        the operator acknowledged a fault and engaged): output nodes stopped by a fault are
        started again (NMT start) here and nowhere else, with or without ``safety_output``.
        """
        if on and not self._enabled:
            self._safety_on = False
            return Status.NOT_ENABLED
        if on and self._trouble:
            self._safety_on = False
            return Status.WRITE_FAILED
        if on and self._stopped and not self._restart_outputs():
            self._safety_on = False
            return Status.WRITE_FAILED
        self._safety_on = bool(on) and self.params.safety_output is not None
        return Status.OK

    def take_events(self, out: MutableSequence[int]) -> int:
        """The events recorded since the last call (kind, a, b, c; :mod:`.events`). RT safe."""
        return self._events.take_into(out)

    # ---- information (not real-time) -----------------------------------------------------

    @classmethod
    def event_text(cls, params: CanParams, kind: int, a: int, b: int, c: int) -> EventText:
        return describe(params, kind, a, b, c)

    def notes(self) -> list[Note]:
        """The map, the bus load at the configured bitrate, the SDO configuration, the
        first TPDOs' delay (what open found), and what disable/close could not do."""
        return list(self._notes)

    def bus_load(self) -> co.BusLoad:
        """Load of the cyclic frames and heartbeats at the configured bitrate and loop rate."""
        p: CanParams = self.params
        lengths = [pdo_length(p, cob, inputs=True) for cob in input_cobs(p)]
        lengths += [pdo_length(p, cob, inputs=False) for cob in output_cobs(p)]
        ticks = setup.host_heartbeat_ticks(p, self.rig.period_s)
        return co.bus_load(
            p.bitrate,
            self._ticks_per_s,
            lengths,
            len(p.nodes),
            p.heartbeat_period_s,
            ticks * self.rig.period_s,
        )

    def last_error(self) -> str:
        """The most recent fault in words ('' if none since open). Not real-time."""
        for level, text in reversed(self._texts()):
            if level == "error":
                return text
        return ""

    def errors(self) -> list[str]:
        """Every recorded event since open (faults and recoveries), oldest first, ≤ 64."""
        return [text for _, text in self._texts()]

    @property
    def syncs_sent(self) -> int:
        """SYNC frames sent since open (emulators in lockstep wait for this many)."""
        return 0 if self._cycle is None else self._cycle.syncs

    def sdo_plan(self) -> list[tuple[int, int, int, int, int]]:
        """(node, index, subindex, size, value) written at open, in order."""
        return setup.sdo_plan(self.params, self.rig.period_s, self._null_v)

    # ---- internals -----------------------------------------------------------------------

    def _shutdown_bus(self) -> None:
        if self._session is not None:
            self._session.close()
            self._session = None
        if self.bus is not None:
            try:
                self.bus.shutdown()
            except Exception as exc:
                self._notes.append(Note("warning", f"bus shutdown failed: {exc}"))
            self.bus = None

    def _build(self) -> None:
        """Every frame and counter the real-time calls touch, fresh for this open."""
        p: CanParams = self.params
        self._events.clear()
        beat = setup.host_heartbeat_ticks(p, self.rig.period_s)
        self._cycle = cycle = Cycle(p, self._null_v, self._events, beat)
        self._watch = Watch(p, self.rig.period_s, cycle.in_cobs, cycle.fresh, self._events)
        self._leg_slots = tuple(enumerate(cycle.in_cobs.index(ch.cob_id) for ch in p.inputs))
        self._pressure_slots = tuple(sorted({cycle.in_cobs.index(ch.cob_id)
                                             for ch in p.pressures or ()}))  # fmt: skip
        self._p_array = self._p_view = None
        self._recv_failed = False
        self._nmt_msgs = setup.nmt_frames(p)
        self._stop_outputs = tuple(self._nmt_msgs[(co.NMT_STOP, s)] for s in self._outputs)
        self._start_outputs = tuple(self._nmt_msgs[(co.NMT_START, s)] for s in self._outputs)
        self._in_array = self._in_view = self._out_array = self._out_view = None
        self.held_reads[:] = [0] * N_LEGS
        self._trouble = self._stopped = self._safety_on = self._enabled = False
        self._start_due = False

    def _nmt(self, cs: int, slot: int) -> None:
        """Send an NMT command to one node (canopen's NMT master; not real-time) and expect
        its state from now on."""
        self._session.send_nmt(self.params.nodes[slot].node_id, cs)
        state = setup.NMT_STATE.get(cs, co.PRE_OPERATIONAL)
        self._watch.expect(slot, state, self._cycle.syncs)

    def _dispatch(self, msg: can.Message) -> None:
        self._cycle.dispatch_one(msg, self._watch)

    def _first_cycle(self) -> float:
        """Null RPDOs + SYNC, then wait (blocking) for one TPDO of every input COB-ID; the
        seconds it took."""
        p: CanParams = self.params
        cycle = self._cycle
        cycle.send(self.bus, self._null_v, False)
        start = time.monotonic()
        deadline = start + p.open_timeout_s
        while not all(cycle.fresh) and (left := deadline - time.monotonic()) > 0:
            msg = self.bus.recv(left)
            if msg is not None:
                self._dispatch(msg)
        waited_s = time.monotonic() - start
        missing = [cob for slot, cob in enumerate(cycle.in_cobs) if not cycle.fresh[slot]]
        if missing:
            names = ", ".join(pdo_name(p, cob) for cob in missing)
            raise HalInitializationError(
                f"can backend: no {names} within {p.open_timeout_s:g} s of SYNC "
                f"{p.sync_cob_id:#05x} (node powered and operational? bitrate "
                f"{p.bitrate}? PDO mapping and transmission type?)"
            )
        self._watch.restart_stale(cycle.syncs)
        return waited_s

    def _sdo_note(self, writes: list[tuple[int, int, int, int, int]], absent: int = 0) -> str:
        p: CanParams = self.params
        nodes = sorted({w[0] for w in writes})
        what = ""
        if p.configure_pdos:
            what = "PDO mapping, synchronous transmission, unused PDOs disabled, heartbeat"
            if p.guard_outputs:
                period = self.rig.period_s
                what += (
                    f"; the output nodes consume the backend's heartbeat (node "
                    f"{p.host_node_id}, every {setup.host_heartbeat_ticks(p, period)} ticks, "
                    f"timeout {setup.consumer_time_ms(p, period)} ms), RPDO deadline "
                    f"{setup.rpdo_deadline_ms(p, period)} ms, stopped with outputs at their "
                    "error values on either"
                )
        if not writes:
            return "SDO configuration: none (configure_pdos: false, no sdo_writes)"
        scope = f" ({what})" if what else " (sdo_writes only; configure_pdos: false)"
        skipped = f"; {absent} PDOs to disable do not exist on their node" if absent else ""
        return (
            f"SDO configuration done: {len(writes) - absent} writes acknowledged by node "
            f"{', '.join(map(str, nodes))}{scope}{skipped}"
        )

    def _outputs_after_cycle(self, volts: Any) -> Status:
        """NMT stop of the outputs after a fault's null SYNC. Once the fault is gone they stay
        stopped, the valves at null, until the loop drives again (:meth:`set_safety_output`):
        commanding them off null meanwhile is a failed write."""
        if self._trouble and not self._stopped:
            syncs = self._cycle.syncs
            self._send_nmt(self._stop_outputs)
            for slot in self._outputs:
                self._watch.expect(slot, co.STOPPED, syncs)
            self._stopped = True
            self._safety_on = False
            self._events.record(K_OUTPUTS_STOPPED, 0, 0, 0, syncs)
        if self._trouble or not self._at_null(volts):
            return Status.WRITE_FAILED
        return Status.OK

    def _start_outputs_now(self) -> None:
        """The NMT start of :meth:`enable`, in the first tick after it. RT safe."""
        self._start_due = False
        self._send_nmt(self._start_outputs)
        for slot in self._outputs:
            self._watch.expect(slot, co.OPERATIONAL, self._cycle.syncs)
        self._cycle.beat_next()

    def _restart_outputs(self) -> bool:
        """NMT start of the output nodes stopped by a fault that is gone. RT safe."""
        syncs = self._cycle.syncs
        try:
            self._send_nmt(self._start_outputs)
        except Exception as exc:
            self._failed(K_SEND, 0x000, exc)
            return False
        for slot in self._outputs:
            self._watch.expect(slot, co.OPERATIONAL, syncs)
        self._stopped = False
        self._cycle.beat_next()
        self._events.record(K_OUTPUTS_STARTED, 0, 0, 0, syncs)
        return True

    def _send_nmt(self, msgs: tuple[can.Message, ...]) -> None:
        send = self.bus.send
        try:
            for msg in msgs:
                send(msg, timeout=0.0)
        except BaseException:
            self._cycle.failed_cob = 0x000  # NMT
            raise

    def _at_null(self, volts: Any) -> bool:
        null = self._null_v
        return all(abs(volts[n] - null[n]) <= 1e-09 for n in range(N_LEGS))

    def _bind(self, valve_v: Any) -> Any:
        """Item access to the caller's six volts as Python floats: a memoryview of a
        contiguous float64 array (far cheaper than numpy's item access), else a copy into
        a preallocated list. Rebound when the caller passes another array."""
        if _doubles(valve_v):
            self._in_array, self._in_view = valve_v, memoryview(valve_v)
            return self._in_view
        self._in_array = self._in_view = None
        for n in range(N_LEGS):
            self._valves[n] = float(valve_v[n])
        return self._valves

    def _bind_out(self, out_v: Any) -> Any:
        """The caller's sensor buffer as a memoryview when it is contiguous float64."""
        self._out_array, self._out_view = out_v, memoryview(out_v) if _doubles(out_v) else out_v
        return self._out_view

    def _bind_pressures(self, out_pa: Any) -> Any:
        """The caller's pressure buffer as a memoryview when it is contiguous float64."""
        self._p_array = out_pa
        self._p_view = memoryview(out_pa) if _doubles(out_pa) else out_pa
        return self._p_view

    def _failed(self, kind: int, cob: int, exc: BaseException) -> None:
        self._last_exc = exc
        cls, number = exception_code(exc, self._errno_codes)
        self._events.record(kind, cob, cls, number, self.syncs_sent)

    def _texts(self) -> list[tuple[str, str]]:
        """(level, 'tick N: words') of every kept event; the interface's own words for a
        send or receive that raised."""
        out = []
        for sync, kind, a, b, c in self._events.recent():
            level, _, text = describe(self.params, kind, a, b, c)
            if kind in (K_SEND, K_RECV) and self._last_exc is not None:
                text += f": {self._last_exc}"
            out.append((level, f"tick {sync}: {text}"))
        return out


def _doubles(values: Any) -> bool:
    return (
        isinstance(values, np.ndarray)
        and values.dtype == np.float64
        and values.ndim == 1
        and values.flags.c_contiguous
        and values.flags.writeable
    )


__all__ = ["CanBackend"]
