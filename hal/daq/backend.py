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
returns ``Status.SENSOR_FAULT`` (volts still filled in).

``read``, ``write``, ``write_null`` and ``set_safety_output`` are real-time safe: ctypes calls
on instruction lists and ``lsampl_t`` buffers built in :meth:`open`, six-float loops, no
allocation kept, no logging, never raise.
"""

from __future__ import annotations

import ctypes

import numpy as np

from hal.base import Backend, HalInitializationError, Note, RigIO, Status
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


class _Line:
    """One digital output driven by a preallocated ``INSN_BITS`` (data: mask, bits)."""

    def __init__(self, device: Device, line: DioLine, role: str) -> None:
        kind = device.require_subdevice(line.subdevice, (SUBD_DO, SUBD_DIO), role)
        device.require_channels(line.subdevice, (line.channel,), role)
        device.lock(line.subdevice)
        device.configure_output(line.subdevice, kind, line.channel)
        self.mask = 1 << line.channel
        self.data = (lsampl_t * 2)(self.mask, 0)
        self.insn = ComediInsn(INSN_BITS, 2, self.data, line.subdevice, 0)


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
    kind: int, raw: ctypes.Array, subdevice: int, chans: list[AnalogChannel], aref: int
) -> list[ComediInsn]:
    """One single-sample instruction a channel, channel n's data at ``raw[n]``."""
    return [
        ComediInsn(kind, 1, _at(raw, n), subdevice, cr_pack(c.channel, c.range_index, aref))
        for n, c in enumerate(chans)
    ]


def _found(role: str, dev: Device, subdevice: int, chans: list[AnalogChannel]) -> str:
    """``sensors: DAQ device /dev/comedi0 (pci-1710), subdevice 0, channels 0–5, ...``."""
    ranges = sorted({(c.lo_v, c.hi_v, c.maxdata) for c in chans})
    found = "; ".join(f"{lo:g}…{hi:g} V, maxdata {top}" for lo, hi, top in ranges)
    numbers = ", ".join(str(c.channel) for c in chans)
    return f"{role}: {dev}, subdevice {subdevice}, channels {numbers}: {found}"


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
            self._opened = True
            self._lines_low()
            if self.write_null() or self.read(np.zeros(N_LEGS)) & Status.READ_FAILED:
                raise HalInitializationError(f"{ai_dev}: the first read or write failed")
        except BaseException:
            self._opened = False
            self._release()
            raise
        self.board = " + ".join(dict.fromkeys(d.board for d in self._devices))

    def _build(self, lib: Comedilib, ai_dev: Device, ao_dev: Device) -> None:
        """Check the card(s) against the parameters, lock the outputs, build every buffer."""
        p: DaqParams = self.params
        ai = self._analog(ai_dev, p.ai_subdevice, SUBD_AI, p.ai_channels, p.ai_range_v, "sensors")
        ao = self._analog(ao_dev, p.ao_subdevice, SUBD_AO, p.ao_channels, p.ao_range_v, "valves")
        self._notes = [
            Note("info", _found("sensors", ai_dev, p.ai_subdevice, ai)),
            Note("info", _found("valves", ao_dev, p.ao_subdevice, ao)),
        ]
        ao_dev.lock(p.ao_subdevice)
        self._safety = _Line(ao_dev, p.safety_output, "safety output") if p.safety_output else None
        beat = p.heartbeat_output
        self._heartbeat = _Line(ao_dev, beat, "heartbeat output") if beat else None
        self._ai_lo = [c.lo_v for c in ai]
        self._ai_lsb = [(c.hi_v - c.lo_v) / c.maxdata for c in ai]
        self._ai_top = [c.maxdata for c in ai]
        self._ao_lo = [c.lo_v for c in ao]
        self._ao_k = [c.maxdata / (c.hi_v - c.lo_v) for c in ao]
        self._ao_top = [c.maxdata for c in ao]
        self._null = [self._counts(n, v) for n, v in enumerate(self.rig.valve_null_v)]
        self._build_lists(ai, ao)
        self._do_list, self._do_insn = lib.do_insnlist, lib.do_insn
        self._ai_h, self._ao_h = ai_dev.handle, ao_dev.handle
        self._out_array = self._out_view = self._in_array = self._in_view = None
        self._pending = False

    def _build_lists(self, ai: list[AnalogChannel], ao: list[AnalogChannel]) -> None:
        """The instruction lists of read, write and write_null, on ``lsampl_t`` buffers."""
        p: DaqParams = self.params
        aref = AREF[p.aref]
        self._ai_raw = (lsampl_t * N_LEGS)()
        self._ao_raw = (lsampl_t * N_LEGS)()
        self._null_raw = (lsampl_t * N_LEGS)(*self._null)
        self._ai_counts = _counts_view(self._ai_raw)
        self._ao_counts = _counts_view(self._ao_raw)
        reads = _insns(INSN_READ, self._ai_raw, p.ai_subdevice, ai, aref)
        writes = _insns(INSN_WRITE, self._ao_raw, p.ao_subdevice, ao, aref)
        nulls = _insns(INSN_WRITE, self._null_raw, p.ao_subdevice, ao, aref)
        beat = [self._heartbeat.insn] if self._heartbeat else []
        self._combined = p.transfer == "combined"
        self._read_list, self._n_read = _list(reads)
        self._write_list, self._n_write = _list(writes + beat + (reads if self._combined else []))
        self._null_list, self._n_null = _list(nulls)
        lines = [x for x in (self._safety, self._heartbeat) if x is not None]
        self._low = [(x, ctypes.pointer(x.insn)) for x in lines]
        self._safety_ptr = ctypes.pointer(self._safety.insn) if self._safety else None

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

    def enable(self) -> None:
        if not self._opened:
            raise HalInitializationError("DAQ backend: enable() before open()")
        self._enabled = True

    def disable(self) -> None:
        """Valves to null, hydraulic enable and heartbeat low. Never raises."""
        self._enabled = False
        if self._opened:
            self.write_null()
            self._lines_low()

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
        return status

    # ---- real time -----------------------------------------------------------------------

    def read(self, out_v: np.ndarray) -> Status:
        """The six sensor voltages (V); ``SENSOR_FAULT`` if a raw value is 0 or maxdata. RT."""
        if not self._opened:
            return Status.READ_FAILED
        if self._pending:
            self._pending = False
        elif self._do_list(self._ai_h, self._read_list) != self._n_read:
            return Status.READ_FAILED
        out = self._out_view if out_v is self._out_array else self._bind_out(out_v)
        raw, lo, lsb, top = self._ai_counts, self._ai_lo, self._ai_lsb, self._ai_top
        status = Status.OK
        for n in range(N_LEGS):
            r = raw[n]
            if r == 0 or r >= top[n]:
                status = Status.SENSOR_FAULT
            out[n] = lo[n] + r * lsb[n]
        return status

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
        if self._do_list(self._ao_h, self._write_list) != self._n_write:
            self._pending = False
            return Status.WRITE_FAILED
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
            return Status.WRITE_FAILED
        return Status.OK

    def set_safety_output(self, on: bool) -> Status:
        """Drive the hydraulic enable line; OK and nothing done if none is fitted. RT."""
        line = self._safety if self._opened else None
        if line is None:
            return Status.OK if self._opened else Status.WRITE_FAILED
        line.data[1] = line.mask if on else 0
        if self._do_insn(self._ao_h, self._safety_ptr) < 0:
            return Status.WRITE_FAILED
        return Status.OK
