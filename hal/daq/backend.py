"""The DAQ backend ("daq"): six sensors on an A/D card, six valves on a D/A card, via comedilib.

Per tick, with ``transfer: split`` (the default), :meth:`DaqBackend.read` runs one
``comedi_do_insnlist`` of six ``INSN_READ`` on the sensor card and :meth:`DaqBackend.write` one
of six ``INSN_WRITE`` (plus the heartbeat's ``INSN_BITS``) on the valve card: the samples are
taken at the start of the tick that uses them. With ``transfer: combined`` (one device with
both subdevices) :meth:`write` runs the single list of the tick, writes then reads, and the
next :meth:`read` is served from those reads: one call per tick, one tick of input latency
(as the CAN backend's SYNC cycle). A read with no write since the last one (after open, a
fault or ``write_null``) runs its own list, so a sample is never older than the last write.

Scaling (per channel, from the card's range and maxdata read at open):
``volts = lo + counts · (hi − lo)/maxdata``; ``counts = round((volts − lo) · maxdata/(hi − lo))``
clipped to 0…maxdata. A raw input of 0 or maxdata is a wire break or saturation: the read
returns ``Status.SENSOR_FAULT`` (volts still filled in). With ``ai_samples: 2`` each channel
is converted twice and the second sample kept (the mux settles after the switch).

Who drives the lines: the loop drives the hydraulic enable (``set_safety_output``, high only in
ENGAGING, ENGAGED and PARKING); this backend toggles the heartbeat inside :meth:`write`'s own
instruction list, so it beats only while valve commands flow (500 Hz at a 1 kHz loop) and
stops with the loop, whatever stopped it. Both lines are low from :meth:`open` on, and at
:meth:`disable` and :meth:`close`, the enable first. On the PCI-1723 a DIO group of eight
lines switches direction at once: :meth:`open` writes the whole group's latch low, then makes
the group outputs once, so no line ever drives high before it is told to.

Open wires: with ``probe_channel`` (a spare input tied to AIGND), each read's list ends with
two samples of that channel and then two of one leg's channel, leg 0 to 5 in turn (the second
sample of each kept: settled, whatever an unsettled mux left in the first). A sensor drives
its input, so right after the ground it reads what it reads in the list; an open input holds
the charge of the multiplexer's previous conversion, so right after the ground it reads the
ground. A leg that reads within :data:`PROBE_GROUND_V` of the probe there, while its list
reading is :data:`PROBE_SEPARATION_V` or more away from it, on :data:`PROBE_VOTES` probes in a
row is open: the read returns ``SENSOR_FAULT`` with that leg's volts at the range's low end
(what a pulled-down open input reads, so the loop's range check latches it by number) until as
many probes read a sensor again, and one event names the leg and the card's channel. This
holds at the home pose too, where a wire that follows its neighbour reads the right volts. The
probe itself reading more than :data:`PROBE_GROUND_V` off 0 V (its tie open: it follows the
mux too) is refused at open and a ``SENSOR_FAULT`` after: without it no open wire is seen.

A failed instruction list is one event (:meth:`take_events`) naming comedi's errno for the
call (ENODATA: A/D data dropout, ETIMEDOUT: no end of conversion, EACCES: locked by another
process...), once per change of call or code, beside the loop's HAL_READ / HAL_WRITE fault.

:meth:`null_outputs` (``stewartd safe-outputs``, the companion after a loop death) opens only
the valve card, so the valves go safe whatever state the sensor card is in.

``read``, ``write``, ``write_null`` and ``set_safety_output`` are real-time safe: ctypes calls
on instruction lists and ``lsampl_t`` buffers built in :meth:`open`, six-float loops, no
allocation kept, no logging, never raise.
"""

from __future__ import annotations

import ctypes
import errno
import os
from collections.abc import MutableSequence

import numpy as np

from hal.base import Backend, EventText, HalInitializationError, Note, RigIO, Status
from hal.daq.comedi import (
    AREF,
    INSN_BITS,
    INSN_READ,
    INSN_WRITE,
    SUBD_AI,
    SUBD_AO,
    SUBD_DIO,
    SUBD_DO,
    ComediInsn,
    ComediInsnList,
    Comedilib,
    cr_pack,
    lsampl_t,
)
from hal.daq.device import AnalogChannel, Device
from hal.daq.params import DaqParams, DioLine

N_LEGS = 6
EVENT_COMEDI_FAILED = 1
"""Event kind: an instruction list failed; a = the call (:data:`CALLS`), b = errno, c = 0.
One event when a failure starts or changes its call or code; a success of the tick's read or
write ends it."""
EVENT_WIRE_OPEN = 2
"""Event kind: leg a's (0–5) input read b mV right after the grounded probe and c mV in the
list: it follows the multiplexer, not a sensor."""
EVENT_WIRE_CLOSED = 3
"""Event kind: leg a's input reads a sensor again (b, c: as :data:`EVENT_WIRE_OPEN`)."""
EVENT_PROBE_OFF_GROUND = 4
"""Event kind: the probe channel read b mV, not the ground: the open-wire check is blind."""
EVENT_PROBE_GROUNDED = 5
"""Event kind: the probe channel reads the ground again (b mV)."""
PROBE_SEPARATION_V = 0.2
"""A leg's list reading must be this far from the ground for its probe to judge it (V)."""
PROBE_GROUND_V = 0.1
"""Within this of the ground (V): the probe channel, and an open input read right after it."""
PROBE_VOTES = 2
"""Probes of a leg in a row (one every six reads) that change its verdict: a wire that opens
is latched 6–12 reads later; one disturbed conversion changes nothing."""
QUEUE_EVENTS = 8
CALL_READ, CALL_WRITE, CALL_NULL, CALL_LINE = range(4)
CALLS = ("read (sensor card)", "write (valve card)", "null (valve card)", "digital line")
ERRNO_MEANING = {
    errno.ENODATA: "A/D data dropout: the sample came tagged with another channel",
    errno.ETIMEDOUT: "timed out: the A/D gave no end of conversion",
    errno.EACCES: "the subdevice is locked by another process (another stewartd?)",
    errno.EBUSY: "the subdevice is busy with an asynchronous command",
    errno.ENODEV: "the card is gone (driver detached, or the emulator stopped)",
    errno.EINVAL: "refused by the driver: a channel, range, reference or data value the card lacks",
    errno.EIO: "I/O error on the card",
}


class _Line:
    """One digital output driven by a preallocated ``INSN_BITS`` (data: mask, bits)."""

    def __init__(self, device: Device, line: DioLine, role: str) -> None:
        self.kind = device.require_subdevice(line.subdevice, (SUBD_DO, SUBD_DIO), role)
        device.require_channels(line.subdevice, (line.channel,), role)
        device.lock(line.subdevice)
        self.subdevice, self.channel = line.subdevice, line.channel
        self.mask = 1 << line.channel
        self.data = (lsampl_t * 2)(self.mask, 0)
        self.insn = ComediInsn(INSN_BITS, 2, self.data, line.subdevice, 0)


def _configure_lines(device: Device, lines: list[_Line]) -> None:
    """Every line of each group the lines are in driven low, then each group made outputs
    once: a line never drives high before it is told to, and the group's other lines sit low."""
    groups = {(x.subdevice, device.dio_group(x.channel)): x for x in lines}
    for sub in dict.fromkeys(x.subdevice for x in lines):
        mask = sum(1 << c for (s, group) in groups for c in group if s == sub)
        low = ComediInsn(INSN_BITS, 2, (lsampl_t * 2)(mask, 0), sub, 0)
        if device.lib.do_insn(device.handle, ctypes.byref(low)) < 0:
            _, text = device.lib.error()
            raise HalInitializationError(f"{device}: cannot drive subdevice {sub} low: {text}")
    for (sub, _), line in groups.items():
        device.configure_output(sub, line.kind, line.channel)


def _at(raw: ctypes.Array, n: int) -> ctypes._Pointer:
    """A pointer to element ``n`` of an ``lsampl_t`` array (an instruction's data)."""
    return ctypes.pointer(lsampl_t.from_buffer(raw, ctypes.sizeof(lsampl_t) * n))


def _counts_view(raw: ctypes.Array) -> memoryview:
    """An ``lsampl_t`` array as unsigned ints (item access without ctypes' machinery)."""
    return memoryview(raw).cast("B").cast("I")


def _doubles(array: np.ndarray) -> object:
    """A float64 memoryview of ``array`` if it is contiguous float64, else ``array`` itself."""
    ok = array.dtype == np.float64 and array.ndim == 1 and array.flags.c_contiguous
    return memoryview(array) if ok else array


def _insns(
    kind: int,
    raw: ctypes.Array,
    subdevice: int,
    chans: list[AnalogChannel],
    aref: int,
    samples: int = 1,
) -> list[ComediInsn]:
    """One instruction of ``samples`` a channel, channel n's data at ``raw[n · samples]``."""
    return [
        ComediInsn(
            kind, samples, _at(raw, n * samples), subdevice, cr_pack(c.channel, c.range_index, aref)
        )
        for n, c in enumerate(chans)
    ]


def _read_two(
    raw: ctypes.Array, at: int, subdevice: int, chan: AnalogChannel, aref: int
) -> ComediInsn:
    """Two samples of ``chan`` into ``raw[at]`` and ``raw[at + 1]`` (the second settled)."""
    spec = cr_pack(chan.channel, chan.range_index, aref)
    return ComediInsn(INSN_READ, 2, _at(raw, at), subdevice, spec)


def _found(role: str, dev: Device, subdevice: int, chans: list[AnalogChannel]) -> str:
    """``sensors: DAQ device /dev/comedi0 (pci-1710), subdevice 0, channels 0–5, ...``."""
    ranges = sorted({(c.lo_v, c.hi_v, c.maxdata) for c in chans})
    found = "; ".join(f"{lo:g}…{hi:g} V, maxdata {top}" for lo, hi, top in ranges)
    numbers = ", ".join(str(c.channel) for c in chans)
    return f"{role}: {dev}, subdevice {subdevice}, channels {numbers}: {found}"


def _why(lib: Comedilib) -> str:
    """comedi's errno of the last failed call, named and explained."""
    code, text = lib.error()
    name = errno.errorcode.get(code, f"errno {code}")
    return f"{name}, {ERRNO_MEANING.get(code, text)}"


def _list(insns: list[ComediInsn]) -> tuple[ctypes._Pointer, int]:
    """A ``comedi_insnlist`` of ``insns`` (the pointer keeps the array alive) and its length."""
    array = (ComediInsn * len(insns))(*insns)
    return ctypes.pointer(ComediInsnList(len(insns), array)), len(insns)


class DaqBackend(Backend):
    """Advantech (or any comedi) cards; ``board`` names what was found at open."""

    Params = DaqParams

    def __init__(self, params: DaqParams | None, rig: RigIO) -> None:
        super().__init__(params, rig)
        self._opened = False
        self._enabled = False
        self._devices: list[Device] = []
        self.board = ""
        self._notes: list[Note] = []
        self._failure = [0, 0, 0]  # call, errno, 1 while failing
        self._failure_new = False
        self._errno = None
        self._queue = [0] * (4 * QUEUE_EVENTS)
        self._queued = 0
        self._probe = False
        self._p_list: tuple[ctypes._Pointer, int] | None = None

    # ---- lifecycle (not real-time) -------------------------------------------------------

    def open(self) -> None:
        """Open the card(s), check and read their ranges, lock the outputs, null the valves."""
        if self._opened:
            raise HalInitializationError("DAQ backend is already open")
        p: DaqParams = self.params
        lib = Comedilib(p.library)
        try:
            ai_dev = Device(lib, p.device)
            self._devices.append(ai_dev)
            ao_dev = ai_dev
            if p.output_device != p.device:
                ao_dev = Device(lib, p.output_device)
                self._devices.append(ao_dev)
            self._build(lib, ai_dev, ao_dev)
            self._build_pressures(lib, ai_dev)
            self._opened = True
            self._lines_low()
            if self.write_null():
                raise HalInitializationError(f"{ao_dev}: the first null write failed: {_why(lib)}")
            if self.read(np.zeros(N_LEGS)) & Status.READ_FAILED:
                raise HalInitializationError(f"{ai_dev}: the first read failed: {_why(lib)}")
            self._check_probe(ai_dev)
            self._failure_new = False
        except BaseException:
            self._opened = False
            self._release()
            raise
        self.board = " + ".join(dict.fromkeys(d.board for d in self._devices))

    def _check_probe(self, ai_dev: Device) -> None:
        """Refuse a probe channel that does not read the ground (not wired, or its wire open)."""
        if not self._probe:
            return
        ref = self._ai_counts[self._ref_i]
        if abs(ref - self._ground) > self._ground_counts:
            p: DaqParams = self.params
            volts = self._ref_lo + ref * self._ref_lsb
            raise HalInitializationError(
                f"{ai_dev}: the open-wire probe, channel {p.probe_channel}, reads {volts:.2f} V, "
                f"not 0 V: tie it to AIGND at the connector (docs/operating.md), or set "
                "hal.daq.probe_channel: null (then fit a pull-down on every input)"
            )
        self._streak = [0] * N_LEGS
        self._ground_streak = 0
        self._queued = 0

    def _build(self, lib: Comedilib, ai_dev: Device, ao_dev: Device) -> None:
        """Check the card(s) against the parameters, lock the outputs, build every buffer."""
        p: DaqParams = self.params
        ai = self._analog(ai_dev, p.ai_subdevice, SUBD_AI, p.ai_channels, p.ai_range_v, "sensors")
        ai_dev.require_reference(p.ai_subdevice, p.aref, p.ai_channels)
        ao = self._build_outputs(lib, ao_dev)
        self._notes = [
            Note("info", _found("sensors", ai_dev, p.ai_subdevice, ai)),
            Note("info", _found("valves", ao_dev, p.ao_subdevice, ao)),
        ]  # the probe's notes follow (_build_probe)
        self._ai_lo = [c.lo_v for c in ai]
        self._ai_lsb = [(c.hi_v - c.lo_v) / c.maxdata for c in ai]
        self._ai_top = [c.maxdata for c in ai]
        k = p.ai_samples
        self._ai_raw = (lsampl_t * (N_LEGS * k + 4))()
        self._ai_counts = _counts_view(self._ai_raw)
        self._ai_kept = [n * k + k - 1 for n in range(N_LEGS)]
        reads = _insns(INSN_READ, self._ai_raw, p.ai_subdevice, ai, AREF[p.aref], k)
        probes = self._build_probe(ai_dev, ai, N_LEGS * k)
        beat = [self._heartbeat.insn] if self._heartbeat else []
        self._combined = p.transfer == "combined"
        self._read_lists = [_list(reads + extra) for extra in probes]
        self._write_lists = [
            _list(self._writes + beat + (reads + extra if self._combined else []))
            for extra in probes
        ]
        self._ai_h = ai_dev.handle
        self._out_array = self._out_view = self._in_array = self._in_view = None
        self._pending = False

    def _build_pressures(self, lib: Comedilib, ai_dev: Device) -> None:
        """The transducers' instruction list (``pressure_channels``), or none; refuses a rig
        file that says it has transducers (``pressure.transducers``) but names no channels."""
        p: DaqParams = self.params
        self._p_list = None
        if p.pressure_channels is None:
            if self.rig.pressure_transducers:
                raise HalInitializationError(
                    "pressure.transducers is true but hal.daq.pressure_channels names none: "
                    "name the twelve A/D channels (cap sides of legs 1-6, then rod sides) and "
                    "hal.daq.pressure_device, or set pressure.transducers: false"
                )
            return
        dev = ai_dev
        if p.pressure_card != p.device:
            dev = Device(lib, p.pressure_card)
            self._devices.append(dev)
        role = "pressure transducers"
        chans = self._analog(dev, p.pressure_subdevice, SUBD_AI, p.pressure_channels,
                             p.pressure_range_v, role)  # fmt: skip
        dev.require_reference(p.pressure_subdevice, p.aref, p.pressure_channels)
        self._p_raw = (lsampl_t * len(chans))()
        self._p_counts = _counts_view(self._p_raw)
        scale, offset = p.pressure_pa_per_v, p.pressure_offset_pa
        self._p_lo = [offset + c.lo_v * scale for c in chans]
        self._p_lsb = [(c.hi_v - c.lo_v) / c.maxdata * scale for c in chans]
        insns = _insns(INSN_READ, self._p_raw, p.pressure_subdevice, chans, AREF[p.aref])
        self._p_list, self._p_h = _list(insns), dev.handle
        self._notes.append(Note("info", _found(role, dev, p.pressure_subdevice, chans)))

    def _build_probe(self, dev: Device, ai: list[AnalogChannel], at: int) -> list[list[ComediInsn]]:
        """Per leg, the probe's two instructions (the ground, then the leg, two samples each)
        to end the list with, into ``raw[at]`` to ``raw[at + 3]``; one empty tail without a
        probe."""
        p: DaqParams = self.params
        self._probe = p.probe_channel is not None
        self._probe_leg = 0
        self._open = [False] * N_LEGS
        self._n_open = 0
        self._streak = [0] * N_LEGS
        self._off_ground = False
        self._ground_streak = 0
        self._ref_i, self._probe_i = at + 1, at + 3  # the settled samples
        if not self._probe:
            if p.aref == "ground":
                why = (
                    "no probe_channel: an open sensor wire is seen only where a pull-down "
                    "makes it read 0 V (docs/operating.md)"
                )
                self._notes.append(Note("warning", why))
            return [[]]
        dev.require_channels(p.ai_subdevice, (p.probe_channel,), "probe")
        ref = dev.analog_channel(p.ai_subdevice, p.probe_channel, *p.ai_range_v)
        lsb = (ref.hi_v - ref.lo_v) / ref.maxdata
        ground = round(-ref.lo_v / lsb)
        self._ground = 0 if ground < 0 else min(ground, ref.maxdata)
        self._ref_lo, self._ref_lsb = ref.lo_v, lsb
        self._ground_counts = PROBE_GROUND_V / lsb
        self._separation = [PROBE_SEPARATION_V / ((c.hi_v - c.lo_v) / c.maxdata) for c in ai]
        aref, sub = AREF[p.aref], p.ai_subdevice
        raw = self._ai_raw
        first = _read_two(raw, at, sub, ref, aref)
        self._notes.append(
            Note("info", f"open-wire probe: channel {ref.channel} (tied to AIGND), one leg a read")
        )
        return [[first, _read_two(raw, at + 2, sub, c, aref)] for c in ai]

    def _build_outputs(self, lib: Comedilib, ao_dev: Device) -> list[AnalogChannel]:
        """The valve card alone: channels, lock, lines (low, then outputs), null buffers."""
        p: DaqParams = self.params
        ao = self._analog(ao_dev, p.ao_subdevice, SUBD_AO, p.ao_channels, p.ao_range_v, "valves")
        ao_dev.lock(p.ao_subdevice)
        self._safety = _Line(ao_dev, p.safety_output, "safety output") if p.safety_output else None
        beat = p.heartbeat_output
        self._heartbeat = _Line(ao_dev, beat, "heartbeat output") if beat else None
        lines = [x for x in (self._safety, self._heartbeat) if x is not None]
        _configure_lines(ao_dev, lines)
        self._ao_lo = [c.lo_v for c in ao]
        self._ao_k = [c.maxdata / (c.hi_v - c.lo_v) for c in ao]
        self._ao_top = [c.maxdata for c in ao]
        self._null = [self._counts(n, v) for n, v in enumerate(self.rig.valve_null_v)]
        self._ao_raw = (lsampl_t * N_LEGS)()
        self._null_raw = (lsampl_t * N_LEGS)(*self._null)
        self._ao_counts = _counts_view(self._ao_raw)
        ground = AREF["ground"]
        self._writes = _insns(INSN_WRITE, self._ao_raw, p.ao_subdevice, ao, ground)
        nulls = _insns(INSN_WRITE, self._null_raw, p.ao_subdevice, ao, ground)
        self._null_list, self._n_null = _list(nulls)
        self._low = [(x, ctypes.pointer(x.insn)) for x in lines]
        self._safety_ptr = ctypes.pointer(self._safety.insn) if self._safety else None
        self._do_list, self._do_insn, self._errno = lib.do_insnlist, lib.do_insn, lib.errno
        self._ao_h = ao_dev.handle
        return ao

    @staticmethod
    def _analog(
        dev: Device,
        subdevice: int,
        kind: int,
        chans: tuple[int, ...],
        range_v: tuple[float, float],
        role: str,
    ) -> list[AnalogChannel]:
        dev.require_subdevice(subdevice, (kind,), role)
        dev.require_channels(subdevice, chans, role)
        return [dev.analog_channel(subdevice, c, *range_v) for c in chans]

    def _counts(self, n: int, volts: float) -> int:
        x = (volts - self._ao_lo[n]) * self._ao_k[n] + 0.5
        top = self._ao_top[n]
        return 0 if x <= 0.0 else (top if x >= top else int(x))

    def notes(self) -> list[Note]:
        """The card(s), subdevices, maxdata and ranges found at open."""
        return list(self._notes)

    def mux_predecessors(self) -> tuple[int, ...] | None:
        """The read list's order: leg n follows leg n − 1; leg 0 the last leg of the
        previous list, or nothing with the probe (its tail ends on a different leg each
        read). Whatever the transfer: a combined list's writes convert nothing."""
        first = -1 if self._probe else N_LEGS - 1
        return (first, *range(N_LEGS - 1))

    @classmethod
    def sensor_label(cls, params: DaqParams, n: int) -> str:
        """``AI2 of /dev/comedi0`` (the card's channel of sensor ``n``, 0–5)."""
        return f"AI{params.ai_channels[n]} of {params.device}"

    def enable(self) -> None:
        if not self._opened:
            raise HalInitializationError("DAQ backend: enable() before open()")
        self._enabled = True

    def disable(self) -> None:
        """Hydraulic enable and heartbeat low, then the valves to null (the companion's order:
        the pressure goes first). Never raises."""
        self._enabled = False
        if self._opened:
            self._lines_low()
            self.write_null()

    def null_outputs(self) -> Status:
        """Open only the valve card, drop the enable and the heartbeat, null the valves, close.

        Not real-time. For ``stewartd safe-outputs`` and the companion after a loop death: the
        sensor card is not opened, so it may be missing, failing or locked. Raises
        :class:`HalInitializationError` when the valve card itself cannot be opened or locked.
        """
        if self._opened:
            raise HalInitializationError("DAQ backend: null_outputs() on an open backend")
        p: DaqParams = self.params
        lib = Comedilib(p.library)
        try:
            dev = Device(lib, p.output_device)
            self._devices.append(dev)
            self._build_outputs(lib, dev)
            status = self._lines_low()
            if self._do_list(self._ao_h, self._null_list) != self._n_null:
                status |= Status.WRITE_FAILED
                self._failed(CALL_NULL)
        finally:
            self._release()
        return status

    def close(self) -> None:
        """Null the valves, drop the lines, unlock and close the card(s). Idempotent."""
        self.disable()
        self._opened = False
        self._release()

    def _release(self) -> None:
        for dev in reversed(self._devices):
            dev.close()
        self._devices.clear()

    def _lines_low(self) -> Status:
        status = Status.OK
        for line, ptr in self._low:
            line.data[1] = 0
            if self._do_insn(self._ao_h, ptr) < 0:
                status |= Status.WRITE_FAILED
                self._failed(CALL_LINE)
        return status

    def _failed(self, call: int) -> None:
        """Note comedi's errno for a failed call: a new event when the call or code changed.
        RT (one ctypes call, small ints only)."""
        code = self._errno()
        f = self._failure
        if f[2] and f[0] == call and f[1] == code:
            return
        f[0], f[1], f[2] = call, code, 1
        self._failure_new = True

    def take_events(self, out: MutableSequence[int]) -> int:
        """The last failure's event if not yet taken, then the probe's (each kind, a, b, c).
        RT safe."""
        room, done = len(out) // 4, 0
        if self._failure_new and room:
            self._failure_new = False
            f = self._failure
            out[0], out[1], out[2], out[3] = EVENT_COMEDI_FAILED, f[0], f[1], 0
            done = 1
        k = self._queued
        if k and done < room:
            take = min(k, room - done)
            q = self._queue
            for i in range(4 * take):
                out[4 * done + i] = q[i]
            for i in range(4 * (k - take)):
                q[i] = q[4 * take + i]
            self._queued = k - take
            done += take
        return done

    @classmethod
    def event_text(cls, params: DaqParams, kind: int, a: int, b: int, c: int) -> EventText:
        """``DAQ read (sensor card) failed: ENODATA, A/D data dropout: ...``, or the probe's."""
        if kind in (EVENT_WIRE_OPEN, EVENT_WIRE_CLOSED) and 0 <= a < N_LEGS:
            where = f"DAQ sensor {a + 1} ({params.device} channel {params.ai_channels[a]})"
            probe = params.probe_channel
            if kind == EVENT_WIRE_CLOSED:
                text = f"{where} reads a sensor again ({b / 1000:.2f} V after the probe)"
                return EventText("info", "sensor_wire_closed", text)
            text = (
                f"{where}: open wire: it reads {b / 1000:.2f} V right after the grounded probe "
                f"(channel {probe}) but {c / 1000:.2f} V in the list, so it follows the "
                "multiplexer's previous channel, not a sensor (a broken wire or connector, no "
                "pull-down); its reading is held at the range's low end until it reads a sensor"
            )
            return EventText("error", "sensor_open_wire", text)
        if kind in (EVENT_PROBE_OFF_GROUND, EVENT_PROBE_GROUNDED):
            where = f"DAQ open-wire probe ({params.device} channel {a})"
            if kind == EVENT_PROBE_GROUNDED:
                return EventText("info", "probe_grounded", f"{where} reads the ground again")
            text = (
                f"{where} reads {b / 1000:.2f} V, not 0 V: its tie to AIGND is open, so no "
                "open sensor wire can be seen; the reads fail until it is mended"
            )
            return EventText("error", "probe_off_ground", text)
        if kind != EVENT_COMEDI_FAILED:
            return super().event_text(params, kind, a, b, c)
        call = CALLS[a] if 0 <= a < len(CALLS) else f"call {a}"
        name = errno.errorcode.get(b, f"errno {b}")
        meaning = ERRNO_MEANING.get(b) or os.strerror(b)
        device = params.device if a == CALL_READ else params.output_device
        return EventText("error", "comedi_failed", f"DAQ {call} {device} failed: {name}, {meaning}")

    # ---- real time -----------------------------------------------------------------------

    def read(self, out_v: np.ndarray) -> Status:
        """The six sensor voltages (V); ``SENSOR_FAULT`` if a raw value is 0 or maxdata, or
        a leg's wire is open (its volts then the range's low end). RT."""
        if not self._opened:
            return Status.READ_FAILED
        if self._pending:
            self._pending = False
        else:
            chain, count = self._read_lists[self._probe_leg]
            if self._do_list(self._ai_h, chain) != count:
                self._failed(CALL_READ)
                return Status.READ_FAILED
            if self._failure[2]:
                self._failure[2] = 0
        out = self._out_view if out_v is self._out_array else self._bind_out(out_v)
        raw, lo, lsb, top = self._ai_counts, self._ai_lo, self._ai_lsb, self._ai_top
        kept = self._ai_kept
        status = Status.OK
        for n in range(N_LEGS):
            r = raw[kept[n]]
            if r == 0 or r >= top[n]:
                status = Status.SENSOR_FAULT
            out[n] = lo[n] + r * lsb[n]
        if self._probe and self._judge_probe(raw, out):
            status = Status.SENSOR_FAULT
        return status

    def read_pressures(self, out_pa: np.ndarray) -> Status:
        """The twelve chamber pressures (Pa, gauge; cap sides, then rod sides) from the
        transducers of ``pressure_channels``, converted now (one instruction list). RT."""
        if not self._opened or self._p_list is None:
            return Status.READ_FAILED
        chain, count = self._p_list
        if self._do_list(self._p_h, chain) != count:
            return Status.READ_FAILED
        raw, lo, lsb = self._p_counts, self._p_lo, self._p_lsb
        for n in range(12):
            out_pa[n] = lo[n] + raw[n] * lsb[n]
        return Status.OK

    def _judge_probe(self, raw: memoryview, out: object) -> bool:
        """This read's probe of one leg, then the next leg's turn; True while a wire is open
        or the probe is off the ground (each open leg's ``out`` at its range's low end). RT."""
        n = self._probe_leg
        self._probe_leg = n + 1 if n < N_LEGS - 1 else 0
        ref, probe, seen = raw[self._ref_i], raw[self._probe_i], raw[self._ai_kept[n]]
        off = abs(ref - self._ground) > self._ground_counts
        if off != self._off_ground:
            self._ground_streak += 1
            if self._ground_streak >= PROBE_VOTES:
                self._off_ground, self._ground_streak = off, 0
                kind = EVENT_PROBE_OFF_GROUND if off else EVENT_PROBE_GROUNDED
                self._push(kind, self.params.probe_channel, self._mv_ref(ref), 0)
        else:
            self._ground_streak = 0
        if not off and abs(seen - ref) >= self._separation[n]:
            is_open = abs(probe - ref) <= self._ground_counts
            if is_open != self._open[n]:
                self._streak[n] += 1
                if self._streak[n] >= PROBE_VOTES:
                    self._open[n], self._streak[n] = is_open, 0
                    self._n_open += 1 if is_open else -1
                    kind = EVENT_WIRE_OPEN if is_open else EVENT_WIRE_CLOSED
                    self._push(kind, n, self._mv(n, probe), self._mv(n, seen))
            else:
                self._streak[n] = 0
        if not self._n_open:
            return self._off_ground
        opened, lo = self._open, self._ai_lo
        for m in range(N_LEGS):
            if opened[m]:
                out[m] = lo[m]
        return True

    def _mv(self, n: int, counts: int) -> int:
        return round((self._ai_lo[n] + counts * self._ai_lsb[n]) * 1000.0)

    def _mv_ref(self, counts: int) -> int:
        return round((self._ref_lo + counts * self._ref_lsb) * 1000.0)

    def _push(self, kind: int, a: int, b: int, c: int) -> None:
        """Queue an event for :meth:`take_events`; dropped when the queue is full. RT."""
        k = self._queued
        if k >= QUEUE_EVENTS:
            return
        q, i = self._queue, 4 * k
        q[i], q[i + 1], q[i + 2], q[i + 3] = kind, a, b, c
        self._queued = k + 1

    def write(self, valve_v: np.ndarray) -> Status:
        """Output six valve voltages (V), toggle the heartbeat. Null and ``NOT_ENABLED``
        before ``enable()``. RT."""
        if not self._opened:
            return Status.WRITE_FAILED
        if not self._enabled:
            return self.write_null() | Status.NOT_ENABLED
        volts = self._in_view if valve_v is self._in_array else self._bind_in(valve_v)
        raw, lo, k, top, null = self._ao_counts, self._ao_lo, self._ao_k, self._ao_top, self._null
        for n in range(N_LEGS):
            v = volts[n]
            if v != v:
                raw[n] = null[n]
                continue
            x = (v - lo[n]) * k[n] + 0.5
            raw[n] = 0 if x <= 0.0 else (top[n] if x >= top[n] else int(x))
        beat = self._heartbeat
        if beat is not None:
            beat.data[1] ^= beat.mask
        chain, count = self._write_lists[self._probe_leg]
        if self._do_list(self._ao_h, chain) != count:
            self._pending = False
            self._failed(CALL_WRITE)
            return Status.WRITE_FAILED
        if self._failure[2]:
            self._failure[2] = 0
        self._pending = self._combined
        return Status.OK

    def _bind_out(self, out_v: np.ndarray) -> object:
        """Element access to the caller's array: a memoryview when it is contiguous float64
        (far cheaper than numpy's item access). Built on the first call with a new array."""
        self._out_array, self._out_view = out_v, _doubles(out_v)
        return self._out_view

    def _bind_in(self, valve_v: np.ndarray) -> object:
        self._in_array, self._in_view = valve_v, _doubles(valve_v)
        return self._in_view

    def write_null(self) -> Status:
        """Every valve at its null (``rig.valve_null_v``), from the buffer built at open. RT."""
        if not self._opened:
            return Status.WRITE_FAILED
        self._pending = False
        if self._do_list(self._ao_h, self._null_list) != self._n_null:
            self._failed(CALL_NULL)
            return Status.WRITE_FAILED
        return Status.OK

    def set_safety_output(self, on: bool) -> Status:
        """Drive the hydraulic enable line; OK and nothing done if none is fitted. RT."""
        line = self._safety if self._opened else None
        if line is None:
            return Status.OK if self._opened else Status.WRITE_FAILED
        line.data[1] = line.mask if on else 0
        if self._do_insn(self._ao_h, self._safety_ptr) < 0:
            self._failed(CALL_LINE)
            return Status.WRITE_FAILED
        return Status.OK
