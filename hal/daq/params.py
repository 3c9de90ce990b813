"""``hal.daq``: the card(s), subdevices, channels and ranges of the DAQ backend.

Defaults: an Advantech PCI-1710 (12-bit A/D, 0–10 V unipolar range) reads the six sensors and
a PCI-1723 (16-bit D/A, ±10 V) drives the six valves, as two comedi devices, with the
hydraulic enable on the PCI-1723's DIO 0 and the watchdog heartbeat on its DIO 1. One device
with both subdevices is ``ao_device: null``. Resolution (maxdata) and the range table are read
from the card at open; the ranges here are the volts wanted, looked up in the card's table.

Refused at load, because the PCI-1710 family (comedi's adv_pci1710) cannot do it: ``aref:
common`` (the card has no such mode: the driver would read single-ended), and ``aref: diff``
on an odd channel (a differential pair is channels n and n+1 with n even, read as channel n).
A rig file without a heartbeat line is refused unless it says ``watchdog: none``: the D/A
holds its last value when the host dies or hangs, and only an external watchdog relay fed by
the heartbeat then cuts the valves.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from hal.schema import CrossFieldError, num

Channels = tuple[int, int, int, int, int, int]
PressureChannels = tuple[int, int, int, int, int, int, int, int, int, int, int, int]


@dataclass(frozen=True)
class DioLine:
    """One digital output line on the valve card (``ao_device``)."""

    subdevice: int = num(1, ge=0, le=31, doc="a DIO or DO subdevice (PCI-1723: 1)")
    channel: int = num(0, ge=0, le=31)


@dataclass(frozen=True)
class DaqParams:
    """Advantech cards through comedilib: sensors on an A/D, valves on a D/A."""

    library: str = "libcomedi.so.0"
    """comedilib to load: a name searched the system's way, or a path (the emulated card)."""
    device: str = "/dev/comedi0"
    """The sensor card (A/D): PCI-1710."""
    ao_device: str | None = "/dev/comedi1"
    """The valve card (D/A): PCI-1723; null: the same device as ``device``."""
    ai_subdevice: int = num(0, ge=0, le=31)
    ao_subdevice: int = num(0, ge=0, le=31)
    ai_channels: Channels = (0, 1, 2, 3, 4, 5)
    ao_channels: Channels = (0, 1, 2, 3, 4, 5)
    ai_range_v: tuple[float, float] = (0.0, 10.0)
    """A/D range wanted (V); the card must have exactly this one (PCI-1710: index 5)."""
    ao_range_v: tuple[float, float] = (-10.0, 10.0)
    """D/A range wanted (V)."""
    aref: Literal["ground", "common", "diff"] = "ground"
    """ground: single-ended against AIGND (fit a pull-down on every input: docs/operating.md);
    diff: differential pairs, even channels only (0, 2, ..., 10 for six legs)."""
    probe_channel: int | None = None
    """A spare A/D input tied to AIGND at the connector (PCI-1710: 15; with ``aref: diff`` an
    even channel, both lines grounded), for the open-wire check: every read converts it and
    then one leg's channel again, the legs in turn, two samples each. A sensor drives its
    input and reads the same after the ground as in the list; an open input holds what the
    multiplexer converted before it and reads the ground. Two such probes of a leg in a row
    mark its wire open (the read's ``SENSOR_FAULT``, its volts at the range's low end, an
    event naming the channel). Four more conversions a read (about 40 µs on the PCI-1710).
    null: no probe; an open input is then seen only where a pull-down makes it read 0 V
    (docs/operating.md)."""
    ai_samples: int = num(1, ge=1, le=2)
    """Conversions per channel and read, the last one kept: 2 lets the multiplexer settle
    after the switch from the previous channel (the driver has no settling delay), at the
    cost of one more conversion per channel (about 10 µs each on the PCI-1710)."""
    transfer: Literal["split", "combined"] = "split"
    """split: read() and write() one instruction list each; combined: one list per tick
    from write() (one device only; the reads then serve the next tick: one tick of latency)."""
    safety_output: DioLine | None = DioLine(1, 0)
    """Hydraulic enable line, high = pressure (the loop's set_safety_output); null: none."""
    heartbeat_output: DioLine | None = DioLine(1, 1)
    """Line toggled on every enabled write (500 Hz at 1 kHz) for an external watchdog relay
    that cuts the valves when it stops; null only with ``watchdog: none``."""
    watchdog: Literal["heartbeat", "none"] = "heartbeat"
    """none: this rig has no external watchdog relay, said on purpose (nothing then cuts the
    valves if the host dies or hangs with the D/A at its last value)."""
    pressure_channels: PressureChannels | None = None
    """The chamber pressure transducers' A/D channels (``pressure.transducers: true``): the cap
    sides of legs 1–6, then the rod sides; null: none. A PCI-1710 has 16 inputs, so the twelve
    go on a card of their own (``pressure_device``)."""
    pressure_device: str | None = None
    """The card the transducers are wired to (a second PCI-1710); null: ``device``."""
    pressure_subdevice: int = num(0, ge=0, le=31)
    pressure_range_v: tuple[float, float] = (0.0, 10.0)
    """A/D range wanted for the transducers (V)."""
    pressure_pa_per_v: float = num(
        1.5e6, gt=0.0, le=1e8, unit="Pa/V", doc="transducer scale (0–10 V = 0–150 bar)"
    )
    pressure_offset_pa: float = num(0.0, ge=-1e7, le=1e7, unit="Pa", doc="pressure at 0 V (gauge)")

    def __post_init__(self) -> None:
        problems = []
        for key in ("ai_channels", "ao_channels"):
            chans = getattr(self, key)
            if any(c < 0 or c > 0xFFFF for c in chans):
                problems.append((key, list(chans), "expected channel numbers 0–65535"))
            elif len(set(chans)) != len(chans):
                problems.append((key, list(chans), "expected six different channels"))
        for key in ("ai_range_v", "ao_range_v"):
            lo, hi = getattr(self, key)
            if not lo < hi:
                problems.append((key, [lo, hi], "expected [low, high] volts, low < high"))
        if self.transfer == "combined" and self.ao_device not in (None, self.device):
            allowed = "combined needs one device with both subdevices (ao_device: null)"
            problems.append(("transfer", self.transfer, allowed))
        lines = (self.safety_output, self.heartbeat_output)
        if None not in lines and lines[0] == lines[1]:
            allowed = "expected a different line from safety_output"
            problems.append(("heartbeat_output", vars(lines[1]), allowed))
        problems += self._reference_problems() + self._probe_problems()
        problems += self._watchdog_problems() + self._pressure_problems()
        if problems:
            raise CrossFieldError(*problems)

    def _reference_problems(self) -> list[tuple[str, object, str]]:
        """What the PCI-1710 family's A/D cannot do with ``aref``."""
        if self.aref == "common":
            why = (
                "the PCI-1710 has no common reference (its driver would read single-ended "
                "against AIGND); use ground (single-ended, with pull-downs) or diff"
            )
            return [("aref", "common", why)]
        odd = [c for c in self.ai_channels if c % 2]
        if self.aref == "diff" and odd:
            why = (
                f"channel {odd[0]} is odd: the PCI-1710 reads a differential pair on an even "
                "channel only (channel n is the pair n+/n+1-): e.g. [0, 2, 4, 6, 8, 10]"
            )
            return [("ai_channels", list(self.ai_channels), why)]
        return []

    def _probe_problems(self) -> list[tuple[str, object, str]]:
        probe = self.probe_channel
        if probe is None:
            return []
        if not 0 <= probe <= 0xFFFF:
            return [("probe_channel", probe, "expected a channel number 0–65535, or null")]
        if probe in self.ai_channels:
            why = f"channel {probe} reads a sensor (ai_channels): the probe is a spare input"
            return [("probe_channel", probe, why + " tied to AIGND")]
        if self.aref == "diff" and probe % 2:
            why = "odd: with aref diff the probe is an even channel (a pair n/n+1, both grounded)"
            return [("probe_channel", probe, why)]
        return []

    def _pressure_problems(self) -> list[tuple[str, object, str]]:
        chans = self.pressure_channels
        if chans is None:
            return []
        if any(c < 0 or c > 0xFFFF for c in chans) or len(set(chans)) != len(chans):
            return [("pressure_channels", list(chans), "expected twelve different channels")]
        lo, hi = self.pressure_range_v
        if not lo < hi:
            return [("pressure_range_v", [lo, hi], "expected [low, high] volts, low < high")]
        if self.pressure_card in (self.device,):
            taken = set(self.ai_channels) | {self.probe_channel}
            if taken & set(chans):
                why = f"channel {sorted(taken & set(chans))[0]} is a sensor's or the probe's"
                return [("pressure_channels", list(chans), why + " on the same card")]
        return []

    @property
    def pressure_card(self) -> str:
        """The path of the transducers' card."""
        return self.pressure_device if self.pressure_device is not None else self.device

    def _watchdog_problems(self) -> list[tuple[str, object, str]]:
        if self.watchdog == "heartbeat" and self.heartbeat_output is None:
            why = (
                "no heartbeat line: the D/A holds its last value when the host dies or hangs, "
                "and only an external watchdog relay fed by the heartbeat then cuts the "
                "valves (docs/operating.md). Name the line (PCI-1723: {subdevice: 1, "
                "channel: 1}) or say watchdog: none"
            )
            return [("heartbeat_output", None, why)]
        if self.watchdog == "none" and self.heartbeat_output is not None:
            why = "watchdog: none, yet a heartbeat line is set: say watchdog: heartbeat"
            return [("watchdog", "none", why)]
        return []

    @property
    def output_device(self) -> str:
        """The path of the valve card."""
        return self.ao_device if self.ao_device is not None else self.device
