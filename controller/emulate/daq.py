"""``stewartd emulate daq``: the simulated rig behind an emulated PCI-1710 + PCI-1723, in real time.

:class:`EmulatedRig` creates the card files the rig file's ``hal.daq`` section names (``device``
a PCI-1710, ``ao_device`` a PCI-1723; one emulated card with both when they are the same) and
wires them to a :class:`~hal.sim.SimBackend` built from the rig's geometry and calibration:
:meth:`EmulatedRig.step` takes the card's output volts, advances the plant one period and puts
the new sensor volts on the card's inputs. The backend (``hal.daq`` loading the emulated
library) then runs its real code path against it. Tests call :meth:`step` between backend
calls (lockstep); :func:`run` calls it every period on the wall clock (real time).

The hydraulics follow the optional lines: with ``safety_output`` fitted the valves pass flow
only while it is high; with ``heartbeat_output`` fitted, only while it toggled within the last
``WATCHDOG_S`` (an external watchdog relay). Otherwise the valves see their null.

:meth:`EmulatedRig.break_wire` cuts a sensor's wire at the card: the input then reads 0 V
through its pull-down, or, ``floating``, the previous channel's conversion plus noise (no
pull-down fitted); ``--floating`` and ``--crosstalk F`` set the card's inputs so in real time,
and ``--break-wire LEG:SECONDS`` cuts leg LEG's (1–6) wire that long after the start. The
rig file's ``probe_channel`` is tied to AIGND (0 V); :meth:`EmulatedRig.break_probe` cuts that
tie.

In real time the plant is the realistic simulated rig of ``config/sim-upright.yaml`` (the
upright legs of config/daq-emulated.yaml; ``--sim-config`` names another) and steps
:data:`PLANT_SUBSTEPS` times a loop period. A card samples a continuous plant whenever the
loop reads it; a plant stepped once a period on a clock of its own is read 0 or 2 steps
apart when the two clocks' phases meet, so the loop saw its legs stop and jump by a tick's
motion at random. With the once-a-period plant the demo and the hold after it went into a
±10 V sway oscillation on the coupled platform and latched a tracking fault (lockstep, which
steps once a read, does not show it); four substeps a period leave a read at most a quarter
period stale, and the run stays quiet. The sim file's ``delay_ticks`` then counts substeps.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from controller.config.backend import rig_io
from controller.config.load import load
from controller.config.records import RigConfig
from controller.loop.clock import Clock, RealClock
from hal.base import HalError
from hal.daq import DaqParams
from hal.daq.emulator import BOARD_MULTI, BOARD_PCI1710, BOARD_PCI1723, CardFile, build_library
from hal.sim import SimBackend, SimParams

DEFAULT_CONFIG = "config/daq-emulated.yaml"
# config/daq-emulated.yaml is the upright rig: its plant is the upright rig's (the linear eq-6
# cylinders; config/sim.yaml is the docking rig, whose chambers the DAQ rig maps no transducers of)
DEFAULT_PLANT = Path(__file__).resolve().parents[2] / "config" / "sim-upright.yaml"
PLANT_SUBSTEPS = 4
WATCHDOG_S = 0.020
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
EXIT_USAGE = 2


class EmulatedRig:
    """The card file(s) of ``config`` with the simulated plant behind them; ``sim`` is public."""

    def __init__(
        self, config: RigConfig, sim_params: SimParams | None = None, substeps: int = 1
    ) -> None:
        """``substeps``: plant steps per loop period (:meth:`step` advances one of them)."""
        p = config.hal.params
        if not isinstance(p, DaqParams):
            raise ValueError(f"{config.source}: hal.backend is {config.hal.backend!r}, not 'daq'")
        self.params = p
        io = rig_io(config)
        self.period_s = io.period_s / substeps
        self.null_v = np.array(io.valve_null_v)
        self.sim = SimBackend(sim_params or SimParams(), replace(io, period_s=self.period_s))
        same = p.output_device == p.device
        self.ai_card = CardFile.create(p.device, BOARD_MULTI if same else BOARD_PCI1710)
        self.ao_card = self.ai_card if same else CardFile.create(p.output_device, BOARD_PCI1723)
        self.pressure_card: CardFile | None = None  # the transducers' (hal.daq.pressure_*)
        if p.pressure_channels is not None:
            self.pressure_card = (
                self.ai_card
                if p.pressure_card == p.device
                else CardFile.create(p.pressure_card, BOARD_PCI1710)
            )
        self._pressures = np.zeros(12)
        self._ai = list(p.ai_channels)
        self._ao = list(p.ao_channels)
        self._broken = [False] * 6
        self._probe = p.probe_channel
        self._probe_broken = False
        self._steps = 0
        self._break_at: tuple[int, int, bool] | None = None
        self.volts = np.zeros(6)
        self.valves = np.zeros(6)
        self._watchdog_ticks = max(1, round(WATCHDOG_S / self.period_s))
        self._since_beat = self._watchdog_ticks
        self._last_beat = False
        self.sim.open()
        self.sim.enable()
        self._publish()

    @property
    def hydraulics_on(self) -> bool:
        """Whether supply pressure reaches the valves (enable line high, watchdog fed)."""
        p = self.params
        if p.safety_output is not None:
            line = p.safety_output
            if not self.ao_card.dio(line.subdevice, line.channel):
                return False
        return p.heartbeat_output is None or self._since_beat < self._watchdog_ticks

    def step(self) -> None:
        """One plant period: output volts → plant (or null without hydraulics) → input volts."""
        self._steps += 1
        if self._break_at is not None and self._steps >= self._break_at[1]:
            leg, _, floating = self._break_at
            self._break_at = None
            self.break_wire(leg, floating)
        beat = self.params.heartbeat_output
        if beat is not None:
            level = self.ao_card.dio(beat.subdevice, beat.channel)
            self._since_beat = 0 if level != self._last_beat else self._since_beat + 1
            self._last_beat = level
        if self.hydraulics_on:
            out = self.ao_card.ao_v
            for n, ch in enumerate(self._ao):
                self.valves[n] = out[ch]
        else:
            self.valves[:] = self.null_v
        self.sim.write(self.valves)
        self._publish()

    def break_wire(self, leg: int, floating: bool = True, noise_v: float = 0.002) -> None:
        """Cut leg ``leg``'s (0–5) sensor wire at the card; ``floating``: no pull-down fitted."""
        self._broken[leg] = True
        if floating:
            self.ai_card.float_inputs(noise_v)
        self._publish()

    def break_wire_after(self, leg: int, seconds: float, floating: bool = True) -> None:
        """Cut leg ``leg``'s (0–5) wire ``seconds`` of plant time from now (:meth:`step`)."""
        self._break_at = (leg, self._steps + max(1, round(seconds / self.period_s)), floating)

    def break_probe(self, floating: bool = True) -> None:
        """Cut the probe channel's tie to AIGND; ``floating``: no pull-down on it either."""
        self._probe_broken = True
        if floating:
            self.ai_card.float_inputs()
        self._publish()

    def _publish(self) -> None:
        self.sim.read(self.volts)
        ai, broken = self.ai_card.ai_v, self._broken
        for n, ch in enumerate(self._ai):
            ai[ch] = np.nan if broken[n] else self.volts[n]
        if self._probe is not None:
            ai[self._probe] = np.nan if self._probe_broken else 0.0
        p, card = self.params, self.pressure_card
        if card is not None and p.pressure_channels is not None:
            self.sim.read_pressures(self._pressures)
            lo, hi = p.pressure_range_v
            volts = (self._pressures - p.pressure_offset_pa) / p.pressure_pa_per_v
            for n, ch in enumerate(p.pressure_channels):
                card.ai_v[ch] = min(max(float(volts[n]), lo), hi)

    def close(self) -> None:
        """Unplug and remove the card file(s)."""
        self.sim.close()
        if self.pressure_card not in (None, self.ai_card):
            self.pressure_card.close(remove=True)
        if self.ao_card is not self.ai_card:
            self.ao_card.close(remove=True)
        self.ai_card.close(remove=True)


def prepare_library(params: DaqParams) -> Path:
    """Build the emulated card at ``params.library`` (a path) if missing or stale."""
    if "/" not in params.library:
        raise ValueError(
            f"hal.daq.library is {params.library!r}, the system's comedilib; point it at the "
            "emulated card (e.g. build/libcomedi_emu.so) so the backend talks to this emulator"
        )
    return build_library(params.library)


def run_realtime(
    rig: EmulatedRig,
    period_s: float,
    seconds: float | None = None,
    catch_up: int = 0,
    clock: Clock | None = None,
) -> tuple[int, int]:
    """Step ``rig`` once per ``period_s`` of wall-clock time; (steps, periods skipped).

    After a stall the plant makes up at most ``catch_up`` missed periods at once and skips
    the rest rather than bursting through them (a burst would move the sensors by many ticks'
    worth at once, which the loop's jump check rightly calls implausible); the sensors then
    look frozen for the stall instead. With substeps, making up a loop period's worth
    (``PLANT_SUBSTEPS - 1``) keeps a late wake-up of the emulator from losing plant time.
    ``clock``: the wall clock by default (an absolute sleep to each deadline, no spin), or a
    test's :class:`~controller.loop.clock.SimClock`.
    """
    clock = RealClock(spin_s=0.0) if clock is None else clock
    period_ns = round(period_s * 1e9)
    now = clock.now_ns
    end = None if seconds is None else now() + round(seconds * 1e9)
    steps = skipped = 0
    deadline = now() + period_ns
    stop: list[bool] = []
    previous = {sig: signal.signal(sig, lambda *_: stop.append(True)) for sig in STOP_SIGNALS}
    try:
        while not stop and (end is None or deadline < end):
            clock.wait_until(deadline)
            rig.step()
            steps += 1
            deadline += period_ns
            late = now() - deadline
            if late >= 0:
                missed = late // period_ns + 1 - catch_up
                if missed > 0:
                    skipped += missed
                    deadline += missed * period_ns
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return steps, skipped


def _realtime_priority(loop_priority: int) -> str:
    """SCHED_FIFO just below the loop's priority, when allowed; what was done, for the log."""
    priority = max(1, loop_priority - 10)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        return f"normal scheduling ({exc.__class__.__name__}: SCHED_FIFO refused)"
    return f"SCHED_FIFO priority {priority}"


def _break_wire_arg(text: str | None) -> tuple[int, float] | str | None:
    """``LEG:SECONDS`` as (leg 1–6, seconds ≥ 0); the complaint as a string if malformed."""
    if text is None:
        return None
    leg, _, after = text.partition(":")
    try:
        n, seconds = int(leg), float(after)
    except ValueError:
        n, seconds = 0, -1.0
    if not 1 <= n <= 6 or not seconds >= 0.0:
        return f"--break-wire {text}: expected LEG:SECONDS, LEG 1-6 and SECONDS >= 0 (e.g. 3:5)"
    return n, seconds


def run(config_path: str, argv: Sequence[str]) -> int:
    """``stewartd emulate daq [--config FILE] [--seconds S] [--sim-config FILE]``."""
    parser = argparse.ArgumentParser(
        prog="stewartd emulate daq", description=__doc__.split("\n")[0]
    )
    parser.add_argument(
        "--seconds", type=float, default=None, help="stop after S (default: run until Ctrl-C)"
    )
    parser.add_argument(
        "--sim-config",
        default=None,
        metavar="FILE",
        help="take the plant (hal.sim) from this rig file (default: config/sim-upright.yaml, "
        "the upright rig of config/daq-emulated.yaml)",
    )
    parser.add_argument("--floating", action="store_true",
                        help="open inputs float (read the previous channel plus noise), as on a "
                        "card without pull-downs; default: pulled down to 0 V")  # fmt: skip
    parser.add_argument("--crosstalk", type=float, default=0.0, metavar="F",
                        help="the first sample after a mux switch carries F of the previous "
                        "channel (0-1; default 0)")  # fmt: skip
    parser.add_argument("--break-wire", default=None, metavar="LEG:SECONDS",
                        help="cut leg LEG's (1-6) sensor wire SECONDS after the start (with "
                        "--floating: the input then floats; else it reads 0 V)")  # fmt: skip
    args = parser.parse_args(argv)
    if not 0.0 <= args.crosstalk <= 1.0:
        print(f"--crosstalk {args.crosstalk}: expected 0 to 1", file=sys.stderr)
        return EXIT_USAGE
    cut = _break_wire_arg(args.break_wire)
    if isinstance(cut, str):
        print(cut, file=sys.stderr)
        return EXIT_USAGE
    config = load(config_path)
    if config.hal.backend != "daq":
        print(
            f"{config_path}: hal.backend is {config.hal.backend!r}; expected 'daq'", file=sys.stderr
        )
        return EXIT_USAGE
    sim_config = args.sim_config or DEFAULT_PLANT
    sim_params = load(sim_config).hal.params
    if not isinstance(sim_params, SimParams):
        print(f"{sim_config}: hal.backend must be 'sim'", file=sys.stderr)
        return EXIT_USAGE
    try:
        library = prepare_library(config.hal.params)
    except (ValueError, HalError) as exc:
        print(f"{config_path}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    rig = EmulatedRig(config, sim_params, PLANT_SUBSTEPS)
    if args.floating:
        rig.ai_card.float_inputs(crosstalk=args.crosstalk)
    else:
        rig.ai_card.pull_down_inputs(crosstalk=args.crosstalk)
    if cut is not None:
        rig.break_wire_after(cut[0] - 1, cut[1], args.floating)
    p = config.hal.params
    if rig.ao_card is rig.ai_card:
        cards = f"one card with A/D and D/A at {p.device}"
    else:
        cards = f"PCI-1710 at {p.device}, PCI-1723 at {p.output_device}"
    rate = 1 / rig.period_s
    sched = _realtime_priority(config.loop.rt_priority)
    print(f"emulating {cards} (library {library}); plant {sim_config} at {rate:g} Hz "
          f"({PLANT_SUBSTEPS} steps a loop period), {sched}; Ctrl-C stops", flush=True)  # fmt: skip
    try:
        steps, skipped = run_realtime(rig, rig.period_s, args.seconds, PLANT_SUBSTEPS - 1)
    finally:
        rig.close()
    plant_s = steps * rig.period_s
    print(f"emulator stopped after {steps} plant steps ({plant_s:.3f} s of plant time; "
          f"{skipped} periods skipped after stalls)")  # fmt: skip
    return 0
