"""The whole loop on the DAQ backend against the emulated cards: lockstep and real time."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
import tracemalloc
from collections import Counter
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controller.cli import main
from controller.config.load import load
from controller.emulate.daq import EmulatedRig, run_realtime
from controller.ipc.protocol import COL_Y, COL_YM, Command, EventCode, FaultCode, LoopState
from controller.loop.clock import SimClock
from controller.loop.cycle import Loop
from controller.rig.calibration import ValveCalibrator
from controller.rig.motions import MOTION_NAMES
from hal.base import Status
from hal.daq import DaqBackend, DioLine
from hal.daq.emulator import BOARD_PCI1710, BOARD_PCI1723, CardFile

from daqrig import DAQ_EMULATED_YAML, ROOT, SteppedDaq, daq_config, emulator_library

CLI = [sys.executable, "-m", "controller.cli"]
SOAK = os.environ.get("STEWARTD_SOAK") == "1"

DEMO = MOTION_NAMES.index("demo")
AO_LSB_V = 20.0 / 65535


@pytest.fixture
def lockstep(tmp_path) -> Iterator:
    """Make a Loop on the DAQ backend with the emulated rig stepped after every write, with
    the fastest engage/park ramp allowed (1.2 s of loop time each way, not 6: no test here is
    about the ramp, and every one engages)."""
    made: list[tuple[Loop, EmulatedRig]] = []

    def make(**params) -> tuple[Loop, EmulatedRig]:
        config = daq_config(tmp_path, **params)
        config = replace(config, motion=replace(config.motion, ramp_speed_m_s=0.1))
        rig = EmulatedRig(config)
        loop = Loop(config, SteppedDaq(config, rig), SimClock(), telemetry_rows=16384)
        made.append((loop, rig))
        return loop, rig

    yield make
    for loop, rig in made:
        loop.close()
        rig.close()


def _engage(loop: Loop) -> None:
    loop.request(Command.ENGAGE)
    assert loop.run_until(lambda: loop.state == LoopState.ENGAGED, 20.0)


def _null_v(loop: Loop) -> np.ndarray:
    null = [0.0] * 6
    ValveCalibrator(loop.config).null_into(null)
    return np.array(null)


def test_the_loop_engages_plays_the_demo_and_parks_on_the_daq_path(lockstep):
    loop, rig = lockstep()
    rig.ai_card.float_inputs(crosstalk=0.02)  # no pull-downs, an unsettled mux: the probe is quiet
    _engage(loop)
    loop.request(Command.PLAY, DEMO)
    loop.run_for(6.0)
    rows = loop.telemetry()
    assert loop.state == LoopState.ENGAGED and loop.fault == FaultCode.NONE
    error = np.abs(rows[:, COL_YM : COL_YM + 6] - rows[:, COL_Y : COL_Y + 6])
    assert error.max() < 0.5 * loop.config.safety.tracking_error_max_m
    loop.request(Command.PARK)
    assert loop.run_until(lambda: loop.state == LoopState.READY, 30.0)
    assert np.allclose(rig.sim.stroke_m, loop.config.stroke.park_m, atol=2e-3)
    assert np.all(np.abs(rig.ao_card.ao_v[:6] - _null_v(loop)) <= AO_LSB_V)
    assert _hal_texts(loop) == []


def test_the_sensors_the_loop_sees_are_the_plants_strokes_through_the_twelve_bit_card(lockstep):
    loop, rig = lockstep()
    _engage(loop)
    loop.run_for(0.5)
    lsb_m = 10.0 / 4095 * max(loop.config.sensors.gain_m_per_v)
    assert np.allclose(loop.y, rig.sim.stroke_m, atol=lsb_m)


def test_with_combined_transfer_the_loop_engages_and_tracks_with_one_tick_of_latency(
    lockstep, tmp_path
):
    loop, _ = lockstep(
        device=str(tmp_path / "card"),
        ao_device=None,
        ao_subdevice=1,
        transfer="combined",
        safety_output=DioLine(subdevice=2, channel=0),
        heartbeat_output=DioLine(subdevice=2, channel=1),
    )
    _engage(loop)
    loop.request(Command.PLAY, DEMO)
    loop.run_for(6.0)
    rows = loop.telemetry()
    assert loop.fault == FaultCode.NONE
    error = np.abs(rows[:, COL_YM : COL_YM + 6] - rows[:, COL_Y : COL_Y + 6])
    assert error.max() < 0.5 * loop.config.safety.tracking_error_max_m


def test_a_wire_break_at_the_card_faults_the_loop_and_nulls_the_valves(lockstep):
    loop, rig = lockstep()
    _engage(loop)
    rig.sim.faults.sensor_break(2)  # leg 2: its sensor reads 0 V
    assert loop.run_until(lambda: loop.fault != FaultCode.NONE, 1.0)
    assert (loop.fault, loop.supervisor.channel) == (FaultCode.SENSOR_RANGE, 2)
    loop.run_for(0.1)
    assert np.all(np.abs(rig.ao_card.ao_v[:6] - _null_v(loop)) <= AO_LSB_V)
    assert any(code == EventCode.FAULT for _, code, *_ in loop.events())


def _hal_texts(loop: Loop) -> list[str]:
    params = loop.config.hal.params
    return [DaqBackend.event_text(params, *e[1:]).text for e in loop.shared.drain_hal_events()]


def test_a_floating_wire_broken_at_home_latches_that_leg_and_nulls_the_valves(lockstep):
    loop, rig = lockstep()
    rig.ai_card.float_inputs()  # no pull-downs
    _engage(loop)
    rig.break_wire(2)  # leg 3 now reads leg 2's conversion: within 0.2 mm at home
    assert loop.run_until(lambda: loop.fault != FaultCode.NONE, 0.02)  # 18 reads at most
    assert (loop.fault, loop.supervisor.channel) == (FaultCode.SENSOR_RANGE, 3)
    loop.run_for(0.05)
    assert loop.state == LoopState.FAULT
    assert not rig.ao_card.dio(1, 0)  # the enable dropped
    assert np.all(np.abs(rig.ao_card.ao_v[:6] - _null_v(loop)) <= AO_LSB_V)
    texts = _hal_texts(loop)
    assert any(t.startswith("DAQ sensor 3 (") and "channel 2): open wire" in t for t in texts)
    loop.request(Command.ACK)
    loop.run_for(0.05)
    assert loop.fault == FaultCode.SENSOR_RANGE  # refused while the wire is open


def test_a_floating_wire_broken_in_motion_latches_that_leg(lockstep):
    loop, rig = lockstep()
    rig.ai_card.float_inputs()
    _engage(loop)
    loop.request(Command.PLAY, DEMO)
    loop.run_for(2.0)
    rig.break_wire(2)
    assert loop.run_until(lambda: loop.fault != FaultCode.NONE, 0.02)
    # the step to leg 2's volts is a jump when they differ by more than 2 mm; else the probe
    assert loop.fault in (FaultCode.SENSOR_JUMP, FaultCode.SENSOR_RANGE)
    assert loop.supervisor.channel == 3


def test_without_the_probe_a_floating_wire_broken_at_home_goes_unseen(lockstep):
    loop, rig = lockstep(probe_channel=None)
    rig.ai_card.float_inputs()
    _engage(loop)
    rig.break_wire(2)
    loop.run_for(1.0)
    assert loop.fault == FaultCode.NONE and loop.state == LoopState.ENGAGED


# ---- without the probe: the loop's follow check (controller/loop/follow.py) ----------------


@pytest.mark.parametrize(("leg", "follows"), [(3, 2), (4, 3), (1, 6)])
def test_without_the_probe_a_floating_wire_latches_sensor_follows_on_its_leg_in_the_demo(
    lockstep, leg, follows
):
    """Legs 3 and 4 move alike in the demo (the case the withdrawn checks got wrong); leg 1
    follows leg 6, the last conversion of the previous read."""
    loop, rig = lockstep(probe_channel=None)
    rig.ai_card.float_inputs()
    _engage(loop)
    rig.break_wire(leg - 1)  # at home: its reading is its predecessor's, within 0.2 mm
    loop.request(Command.PLAY, DEMO)
    assert loop.run_until(lambda: loop.fault != FaultCode.NONE, 4.0)
    sup = loop.supervisor
    assert (loop.fault, sup.channel, sup.value) == (FaultCode.SENSOR_FOLLOWS, leg, follows)
    loop.run_for(0.05)
    assert not rig.ao_card.dio(1, 0)  # the enable dropped
    assert np.all(np.abs(rig.ao_card.ao_v[:6] - _null_v(loop)) <= AO_LSB_V)
    loop.request(Command.ACK)
    loop.run_for(0.05)
    assert loop.fault == FaultCode.SENSOR_FOLLOWS  # refused: it still reads that channel


def _follow_run(loop: Loop, motion: str, seconds: float) -> None:
    loop.request(Command.PLAY, MOTION_NAMES.index(motion))
    loop.run_until(lambda: loop.fault != FaultCode.NONE or loop.seq.motion < 0, seconds)


@pytest.mark.parametrize(
    ("motion", "seconds"),
    [
        ("demo", 2.5),  # heave, roll and yaw: legs 3 and 4 move alike under different loads
        ("sine_50mm_0.25hz", 1.5),  # heave: every leg commanded alike, reading alike
        ("step_10mm", 2.2),  # all legs up 10 mm and back
        ("leg1_square_10mm", 2.2),  # leg 1 steps past the others' readings
        ("yaw_20deg_0.25hz", 2.5),  # pairs of legs cross each other
        ("yaw_20deg_0.5hz", 2.0),  # the paper's sines (these three latch TRACKING_ERROR
        ("leg1_sine_30mm_0.5hz", 2.0),  # under 1 s on this rig's law: the check's
        ("leg1_sine_10mm_2hz", 2.0),  # verdict is on the time before)
    ],
)
def test_floating_inputs_on_working_sensors_latch_no_sensor_follows(lockstep, motion, seconds):
    loop, rig = lockstep(probe_channel=None)
    rig.ai_card.float_inputs()
    _engage(loop)
    _follow_run(loop, motion, seconds)
    assert loop.fault != FaultCode.SENSOR_FOLLOWS
    assert loop.supervisor.follow.closest < 0.5  # no run came half-way to a latch


def test_the_tick_with_the_follow_check_judging_allocates_nothing_that_outlives_it(lockstep):
    loop, rig = lockstep(probe_channel=None)
    rig.ai_card.float_inputs()
    _engage(loop)
    loop.request(Command.PLAY, DEMO)
    loop.run_for(0.5)
    assert loop.supervisor.follow.judged == (0, 1, 2, 3, 4, 5)  # leg 1 after leg 6
    tracemalloc.start()
    try:
        loop.run_for(0.2)
        before = tracemalloc.take_snapshot()
        loop.run_for(1.0)
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    ignore = [tracemalloc.Filter(False, tracemalloc.__file__)]
    diff = after.filter_traces(ignore).compare_to(before.filter_traces(ignore), "lineno")
    grown = [d for d in diff if d.size_diff > 0]
    assert loop.fault == FaultCode.NONE
    assert sum(d.size_diff for d in grown) < 1024, grown[:5]


@pytest.mark.parametrize("leg", [2, 4])
def test_a_jammed_leg_latches_tracking_error_on_its_leg_not_sensor_follows(lockstep, leg):
    loop, rig = lockstep(probe_channel=None)
    rig.ai_card.float_inputs()
    _engage(loop)
    rig.sim.faults.leg_jam(leg)
    # 50 mm on every leg: the jammed leg is 10 mm off r within 0.7 s (the demo, heave 20 mm +
    # roll 2° + yaw 6° since issue 27, gives leg 2 under 10 mm in 3 s: SENSOR_FOLLOWS on leg 5)
    _follow_run(loop, "sine_50mm_0.25hz", 3.0)
    assert (loop.fault, loop.supervisor.channel) == (FaultCode.TRACKING_ERROR, leg)
    assert loop.supervisor.follow.closest < 0.5


def test_a_broken_wire_with_its_pull_down_reads_zero_and_latches_that_leg(lockstep):
    loop, rig = lockstep()
    _engage(loop)
    rig.break_wire(2, floating=False)
    assert loop.run_until(lambda: loop.fault != FaultCode.NONE, 0.1)
    assert (loop.fault, loop.supervisor.channel) == (FaultCode.SENSOR_RANGE, 3)
    assert loop.supervisor.value == 0.0


def test_the_probes_tie_broken_faults_the_reads(lockstep):
    loop, rig = lockstep()
    _engage(loop)
    rig.break_probe()
    assert loop.run_until(lambda: loop.fault != FaultCode.NONE, 0.01)
    assert loop.fault == FaultCode.HAL_READ and loop.supervisor.value == Status.SENSOR_FAULT
    assert any("open-wire probe" in t and "not 0 V" in t for t in _hal_texts(loop))


def test_the_emulated_watchdog_cuts_the_hydraulics_when_the_heartbeat_stops(lockstep):
    loop, rig = lockstep(safety_output=None)  # the watchdog alone
    loop.run_for(0.1)
    assert rig.hydraulics_on
    loop.backend.disable()
    for _ in range(30):
        rig.step()
    assert not rig.hydraulics_on


def test_the_loop_raises_the_enable_line_to_engage_and_it_is_low_while_ready(lockstep):
    loop, rig = lockstep()
    loop.run_for(0.1)
    assert loop.state == LoopState.READY and not rig.hydraulics_on
    _engage(loop)
    assert rig.hydraulics_on and rig.ao_card.dio(1, 0)
    loop.request(Command.PARK)
    assert loop.run_until(lambda: loop.state == LoopState.READY, 30.0)
    assert not rig.ao_card.dio(1, 0)


# ---- the processes: `stewartd emulate daq` and `stewartd run` ----------------------------


def _rig_file(tmp_path) -> str:
    """config/daq-emulated.yaml with its cards in ``tmp_path`` and the library built; the
    fastest engage/park ramp allowed (parking in real time takes 2 s, not 9)."""
    text = DAQ_EMULATED_YAML.read_text()
    text = text.replace("build/libcomedi_emu.so", str(emulator_library()))
    text = text.replace("/dev/shm/stewartd-daq-", f"{tmp_path}/card-")
    text, ramps = re.subn(r"^(\s*ramp_speed_m_s:)[^#\n]*", r"\g<1> 0.1 ", text, flags=re.M)
    assert ramps == 1
    path = tmp_path / "daq-emulated.yaml"
    path.write_text(text)
    return str(path)


def _wait_for(paths, timeout_s: float = 20.0) -> None:
    end = time.monotonic() + timeout_s
    while not all(os.path.exists(p) for p in paths):
        assert time.monotonic() < end, "the emulator did not create its cards"
        time.sleep(0.05)


def _run_beside_the_emulator(
    tmp_path, emulate: tuple[str, ...], duration_s: float, motion: str = "demo"
) -> tuple[subprocess.CompletedProcess, int, str]:
    """``stewartd run --motion --duration`` against ``stewartd emulate daq`` (with
    ``emulate``'s options) in real time: the run, the emulator's exit code and its output.
    The loop without its spin before each deadline (``loop.spin_s: 0``): these judge what the
    run does on the cards, not its timing, and the spin held ~30 % of a core for nothing.
    The park position 20 mm below home (``stroke.park_m: -0.02``), not 120 mm: the plant
    starts at home, and the park then takes 0.2 s of ramp, not 1.2 s (the same sequence:
    ramp, settle, READY, valves at null)."""
    rig_file = _rig_file(tmp_path)
    text, count = re.subn(r"^loop:\n", "loop:\n  spin_s: 0.0\n", Path(rig_file).read_text(),
                          count=1, flags=re.M)  # fmt: skip
    assert count == 1
    text, count = re.subn(r"^(\s*park_m:)[^#\n]*", r"\g<1> -0.020 ", text, flags=re.M)
    assert count == 1
    Path(rig_file).write_text(text)
    stewartd = [sys.executable, "-m", "controller.cli"]
    emulator = subprocess.Popen(
        [*stewartd, "emulate", "daq", "--config", rig_file, *emulate],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        _wait_for([tmp_path / "card-pci1710", tmp_path / "card-pci1723"])
        run = subprocess.run(
            [
                *stewartd,
                "run",
                "--config",
                rig_file,
                "--motion",
                motion,
                "--duration",
                str(duration_s),
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        emulator.terminate()
        out, _ = emulator.communicate(timeout=10)
    return run, emulator.returncode, out


def test_stewartd_run_drives_the_daemon_on_the_emulated_cards_in_real_time(tmp_path):
    run, code, out = _run_beside_the_emulator(tmp_path, (), 0.5, "sine_50mm_0.25hz")
    assert run.returncode == 0, run.stdout + run.stderr
    assert "backend daq" in run.stdout and "result: parked; valves null, exit 0" in run.stdout
    assert code == 0 and "emulator stopped after" in out
    assert not (tmp_path / "card-pci1710").exists(), "the emulator removes its cards"


@pytest.mark.slow
@pytest.mark.skipif(
    not SOAK,
    reason="records issue 27 (an xfail, non-strict: it passes either way, so it guards "
    "nothing in the default run, where it cost ~3 s of real time): STEWARTD_SOAK=1",
)
@pytest.mark.xfail(
    strict=False,
    reason="issue 27 left open: the demo of heave 20 mm + roll 2° + "
    "yaw 6° (sized for the docking rig) on these upright legs in real time latches "
    "SENSOR_FOLLOWS on leg 4 (follows leg 3) 1.3 s in; lockstep does not",
)
def test_the_demo_on_the_emulated_upright_cards_in_real_time_latches_no_sensor_follows(tmp_path):
    run, _, _ = _run_beside_the_emulator(tmp_path, (), 1)
    assert "SENSOR_FOLLOWS" not in run.stdout and run.returncode == 0, run.stdout


def test_a_wire_the_emulator_breaks_stops_stewartd_run_naming_the_leg_and_channel(tmp_path):
    run, _, _ = _run_beside_the_emulator(tmp_path, ("--floating", "--break-wire", "3:0"), 5)
    assert run.returncode == 1, run.stdout + run.stderr
    assert "result: FAULT SENSOR_RANGE (leg 3)" in run.stdout, run.stdout
    assert '"kind": "sensor_open_wire"' in run.stdout
    assert "DAQ sensor 3 (" in run.stdout and "card-pci1710 channel 2): open wire" in run.stdout


def test_emulate_daq_runs_for_the_given_time_and_removes_its_cards(tmp_path, capsys):
    rig_file = _rig_file(tmp_path)
    assert main(["emulate", "daq", "--config", rig_file, "--seconds", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "PCI-1710 at" in out and "emulator stopped after" in out
    assert not (tmp_path / "card-pci1723").exists()


def test_emulate_daq_refuses_a_rig_file_for_the_system_comedilib(capsys):
    assert main(["emulate", "daq", "--config", str(ROOT / "config" / "daq.yaml")]) == 2
    assert "the system's comedilib" in capsys.readouterr().err


def test_emulate_daq_refuses_a_crosstalk_outside_zero_to_one(capsys):
    assert main(["emulate", "daq", "--crosstalk", "1.5", "--seconds", "0"]) == 2
    assert "--crosstalk 1.5: expected 0 to 1" in capsys.readouterr().err


def test_emulate_daq_floats_the_open_inputs_when_asked(tmp_path, capsys, monkeypatch):
    modes = []
    float_inputs = CardFile.float_inputs

    def record(card, noise_v=0.002, crosstalk=0.0):
        modes.append((card.board, card.header["input_mode"].item(), crosstalk))
        float_inputs(card, noise_v, crosstalk)
        modes[-1] = (card.board, card.header["input_mode"].item(), crosstalk)

    monkeypatch.setattr(CardFile, "float_inputs", record)
    args = ["emulate", "daq", "--config", _rig_file(tmp_path), "--seconds", "0.05", "--floating"]
    assert main([*args, "--crosstalk", "0.1"]) == 0
    assert modes == [(BOARD_PCI1710, 1, 0.1)]
    assert "emulator stopped" in capsys.readouterr().out


@pytest.mark.parametrize("arg", ["7:1", "0:1", "3", "3:-1", "x:y"])
def test_emulate_daq_refuses_a_malformed_break_wire(capsys, arg):
    assert main(["emulate", "daq", "--break-wire", arg, "--seconds", "0"]) == 2
    assert f"--break-wire {arg}: expected LEG:SECONDS" in capsys.readouterr().err


def test_the_emulated_rig_cuts_a_wire_after_the_given_plant_time(lockstep):
    _, rig = lockstep()
    rig.break_wire_after(4, 0.005)
    for _ in range(4):
        rig.step()
    assert not np.isnan(rig.ai_card.ai_v[4])
    rig.step()
    assert np.isnan(rig.ai_card.ai_v[4])


def test_emulate_daq_refuses_a_rig_file_of_another_backend(capsys):
    assert main(["emulate", "daq", "--config", str(ROOT / "config" / "sim.yaml")]) == 2
    assert "expected 'daq'" in capsys.readouterr().err


class StallingRig:
    """Steps instantly, except the 10th, which takes 25 ms."""

    def __init__(self) -> None:
        self.steps = 0

    def step(self) -> None:
        self.steps += 1
        if self.steps == 10:
            time.sleep(0.025)


def test_after_a_stall_the_real_time_emulator_skips_the_missed_periods_instead_of_bursting():
    start = time.monotonic()
    steps, skipped = run_realtime(StallingRig(), 0.001, seconds=0.1)
    periods = (time.monotonic() - start) / 0.001  # 100 on a quiet machine; more when late
    assert skipped >= 24
    assert steps + skipped <= periods + 1  # each period stepped or skipped once, none twice


class StallOnTenth:
    """Steps in no time on a lockstep clock, except the 10th, which takes 25 ms; counts the
    steps taken at each instant."""

    def __init__(self, clock: SimClock) -> None:
        self.clock = clock
        self.steps = 0
        self.at: Counter[int] = Counter()

    def step(self) -> None:
        self.steps += 1
        self.at[self.clock.t_ns] += 1
        if self.steps == 10:
            self.clock.advance(25_000_000)


def test_after_a_stall_the_emulator_makes_up_only_catch_up_periods_at_once():
    rig = StallOnTenth(SimClock())
    steps, skipped = run_realtime(rig, 0.001, 0.1, catch_up=3, clock=rig.clock)
    assert max(rig.at.values()) == 3  # at the instant the stall ends
    assert skipped == 22  # the rest of the 25 ms
    assert steps + skipped == 99  # every period before the end, stepped or skipped


def test_without_catch_up_the_emulator_steps_once_after_a_stall():
    rig = StallOnTenth(SimClock())
    steps, skipped = run_realtime(rig, 0.001, 0.1, clock=rig.clock)
    assert max(rig.at.values()) == 1
    assert skipped == 25
    assert steps + skipped == 99


def test_bench_backends_device_times_the_rig_files_own_cards_with_the_valves_at_null(tmp_path):
    """--device through a library found by name (as the system comedilib is), here the
    emulated card on LD_LIBRARY_PATH: read and null write timed for ai_samples 1 and 2."""
    lib = emulator_library()
    text = Path(_rig_file(tmp_path)).read_text().replace(str(lib), lib.name)
    rig = tmp_path / "rig.yaml"
    rig.write_text(text)
    config = load(str(rig))
    ai = CardFile.create(config.hal.params.device, BOARD_PCI1710)
    ai.ai_v[config.hal.params.probe_channel] = 0.0  # tied to AIGND
    ao = CardFile.create(config.hal.params.ao_device, BOARD_PCI1723)
    env = {**os.environ, "LD_LIBRARY_PATH": str(lib.parent)}
    cmd = [*CLI, "bench", "backends", "--only", "daq", "--device", "--daq-config", str(rig)]
    try:
        done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
        assert not ao.dio(1, 0) and np.all(np.abs(ao.ao_v[:6] - _null_v_of(config)) <= AO_LSB_V)
    finally:
        ai.close(remove=True)
        ao.close(remove=True)
    assert "ai_samples 1:" in done.stdout and "ai_samples 2:" in done.stdout, done.stdout
    assert "µs a conversion (median, 10 a read)" in done.stdout
    assert done.returncode in (0, 1)  # the budget's verdict depends on this machine's load


def test_bench_backends_device_refuses_the_emulated_library_by_path(tmp_path, capsys):
    args = ["bench", "backends", "--only", "daq", "--device", "--daq-config", _rig_file(tmp_path)]
    assert main(args) == 1
    assert "must name real cards" in capsys.readouterr().out


def _null_v_of(config) -> np.ndarray:
    null = [0.0] * 6
    ValveCalibrator(config).null_into(null)
    return np.array(null)
