"""Processes: one daemon per rig, shared memory that cannot fail mid-motion, truthful exits.

Daemons run as subprocesses of the CLI on the simulated rig (see test_daemon.py, whose
``Daemon`` helper is reused); rig locks live in the test session's own runtime directory.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from test_daemon import SIM, Daemon, fast_ramp_rig, no_spin_rig
from test_daemon import daemons as daemons  # the fixture

from controller.companion import daemon
from controller.companion.events import log_command
from controller.companion.lock import RigBusyError, RigLock
from controller.config.backend import rig_io
from controller.config.records import RigConfig
from controller.ipc.protocol import Command
from controller.ipc.region import RegionFullError, Shared, remove_stale, segment_path
from controller.loop import process
from hal.sim import SimBackend


def dead_pid() -> int:
    """The PID of a process that has exited (and been reaped)."""
    proc = subprocess.Popen(["true"])
    proc.wait()
    return proc.pid


# ---- one daemon per rig -------------------------------------------------------------------


def test_a_second_daemon_on_the_same_rig_exits_2_naming_the_holders_pid(
    daemons: Callable[..., Daemon],
) -> None:
    first = daemons("--config", SIM, "--service", "--lockstep")
    first.wait_for(lambda r: r["event"] == "ready")
    second = daemons("--config", SIM, "--motion", "none", "--lockstep")
    assert second.finish() == daemon.EXIT_CONFIG
    err = second.proc.stderr.read()
    assert f"already driven by a stewartd daemon (PID {first.proc.pid}" in err
    assert "nothing started" in err
    assert not second.events("loop_started")
    first.proc.send_signal(signal.SIGTERM)
    assert first.finish() == 0


def test_the_rig_lock_is_free_again_when_its_holder_ends(tmp_path: Path) -> None:
    with RigLock("rig one", tmp_path):
        with pytest.raises(RigBusyError, match=f"PID {os.getpid()}"):
            RigLock("rig one", tmp_path).acquire()
        RigLock("rig two", tmp_path).acquire().release()  # another rig is not excluded
    RigLock("rig one", tmp_path).acquire().release()


# ---- shared memory ------------------------------------------------------------------------


@pytest.fixture
def small_tmpfs(tmp_path: Path) -> Iterator[Path]:
    """A 1 MiB tmpfs standing in for a /dev/shm that a local user has filled."""
    mount = tmp_path / "shm"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mount)])
    if done.returncode != 0:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def test_a_full_shm_is_a_clean_error_at_creation_and_leaves_no_file(
    small_tmpfs: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("STEWARTD_SHM_DIR", str(small_tmpfs))
    with pytest.raises(RegionFullError, match="No space left on device"):
        Shared.create(key="full")  # 16 MiB of telemetry into 1 MiB
    assert list(small_tmpfs.iterdir()) == []


def test_a_region_that_fits_is_allocated_whole_at_creation(
    small_tmpfs: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("STEWARTD_SHM_DIR", str(small_tmpfs))
    with Shared.create(telemetry_rows=128, event_slots=64, key="fits") as shared:
        (path,) = small_tmpfs.iterdir()
        assert os.stat(path).st_blocks * 512 >= os.stat(path).st_size  # no hole to fault in
        assert path.name.startswith(f"stewartd.fits.{os.getpid()}.")
        assert shared.name == str(path)


def test_the_daemon_refuses_to_start_when_shm_is_full(
    small_tmpfs: Path, daemons: Callable[..., Daemon]
) -> None:
    d = daemons("--config", SIM, "--lockstep", env={"STEWARTD_SHM_DIR": str(small_tmpfs)})
    assert d.finish() == daemon.EXIT_FAULT
    err = d.proc.stderr.read()
    assert "cannot allocate" in err and "No space left on device" in err
    assert "Traceback" not in err
    assert not d.events("loop_started")


def test_at_start_the_segments_of_a_killed_daemon_of_the_same_rig_are_removed(
    tmp_path: Path,
) -> None:
    dead = dead_pid()
    stale = tmp_path / f"stewartd.rig-a.{dead}.0011aabb"
    mine = segment_path("rig a", tmp_path)  # a live owner: this process
    other_rig = tmp_path / f"stewartd.rig-b.{dead}.0011aabb"
    foreign = tmp_path / "psm_0011aabb"
    for path in (stale, mine, other_rig, foreign):
        path.write_bytes(b"\0" * 4096)
    removed, running = remove_stale("rig a", tmp_path)
    assert removed == [str(stale)] and running == []
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        p.name for p in (mine, other_rig, foreign)
    )


def test_a_segment_whose_loop_still_runs_is_kept_and_its_loop_named(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("STEWARTD_SHM_DIR", str(tmp_path))
    shared = Shared.create(telemetry_rows=64, event_slots=8, key="rig c")
    shared.mark_started(False, True)  # the "loop" is this live process
    path = Path(shared.name)
    orphan = path.with_name(f"stewartd.rig-c.{dead_pid()}.{path.name.rsplit('.', 1)[1]}")
    path.rename(orphan)
    try:
        assert remove_stale("rig c", tmp_path) == ([], [os.getpid()])
    finally:
        shared.close()
        orphan.unlink()


def test_a_segment_whose_loop_pid_was_reused_by_another_program_is_removed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("STEWARTD_SHM_DIR", str(tmp_path))
    shared = Shared.create(telemetry_rows=64, event_slots=8, key="rig d")
    shared.mark_started(False, True)
    path = Path(shared.name)
    orphan = path.with_name(f"stewartd.rig-d.{dead_pid()}.{path.name.rsplit('.', 1)[1]}")
    path.rename(orphan)
    shared.close()  # this process lives on, as a stranger with the dead loop's PID would
    assert remove_stale("rig d", tmp_path) == ([str(orphan)], [])
    assert not orphan.exists()


# ---- commands and exit codes --------------------------------------------------------------


def test_every_command_of_a_run_is_logged_with_its_source(
    daemons: Callable[..., Daemon], tmp_path: Path
) -> None:
    d = daemons("--config", fast_ramp_rig(tmp_path), "--motion", "step_10mm", "--lockstep")
    assert d.finish() == 0
    commands = [(r["command"], r["source"]) for r in d.events("command")]
    assert commands[:2] == [("ENGAGE", "run"), ("PLAY", "run")]
    assert ("SHUTDOWN", "run") in commands


def test_signals_are_logged_as_the_source_of_their_commands(
    daemons: Callable[..., Daemon], tmp_path: Path
) -> None:
    d = daemons("--config", no_spin_rig(tmp_path), "--motion", "none")
    d.wait_state("ENGAGED")
    d.proc.send_signal(signal.SIGINT)
    d.wait_state("PARKING")
    d.proc.send_signal(signal.SIGINT)
    d.finish()
    sources = {r["command"]: r["source"] for r in d.events("command")}
    assert sources["SHUTDOWN"] == "signal" and sources["ESTOP"] == "signal"


def test_a_command_source_must_be_one_of_the_known_ones() -> None:
    class Log:
        def info(self, event: str, **fields: object) -> None:
            self.record = (event, fields)

    log = Log()
    log_command(log, Command.ENGAGE, source="socket", peer="uid 0")
    assert log.record == (
        "command",
        {"command": "ENGAGE", "arg": 0.0, "source": "socket", "peer": "uid 0"},
    )
    with pytest.raises(ValueError, match="allowed: run, signal, socket"):
        log_command(log, Command.ENGAGE, source="cron")


def test_a_duration_longer_than_the_motion_repeats_it(
    daemons: Callable[..., Daemon], tmp_path: Path
) -> None:
    rig = fast_ramp_rig(tmp_path)
    d = daemons("--config", rig, "--motion", "step_10mm", "--duration", "5", "--lockstep")
    assert d.finish() == 0, "".join(d.text)
    started = d.events("motion_started")
    length_s = started[0]["duration_s"]
    assert len(started) == int(5 // length_s) + (5 % length_s > 1e-6) == 2  # 4 s, then 1 s
    assert "'step_10mm' (5 s)" in "".join(d.text)


def test_when_the_companion_dies_the_loop_e_stops_logs_its_exit_on_stderr_and_exits_with_it(
    daemons: Callable[..., Daemon],
) -> None:
    # Lockstep: the same parent check, without 9 s of parking in real time.
    d = daemons("--config", SIM, "--motion", "none", "--lockstep")
    d.wait_state("ENGAGED")
    loop_pid = d.loop_pid()
    d.proc.kill()
    d.proc.wait(10)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and os.path.exists(f"/proc/{loop_pid}"):
        with contextlib.suppress(OSError):
            if Path(f"/proc/{loop_pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z":
                break
        time.sleep(0.1)
    lines = [line for line in d.proc.stderr.read().splitlines() if line.startswith("{")]
    record = json.loads(lines[-1])
    assert record["event"] == "loop_exit"
    assert record["exit"] == "PARENT_DIED" and record["exitcode"] == 6
    assert f"PID {d.proc.pid}" in record["reason"]
    assert "e-stopped at once, valves null" in record["reason"]


def _ended(pid: int, timeout_s: float) -> bool:
    """Whether process ``pid`` has ended (gone, or a zombie) within ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z":
                return True
        except OSError:
            return True
        time.sleep(0.05)
    return False


def test_a_companion_killed_while_its_loop_starts_leaves_no_loop_running(
    daemons: Callable[..., Daemon],
) -> None:
    """Issue 29: SIGKILLed before its loop process ticked, the companion left that loop running
    in READY, holding the rig (the next daemon was refused), because the loop took whoever was
    its parent when it began ticking for the companion. Killed here as soon as the loop process
    exists, while it is still importing (about a second before its first tick)."""
    d = daemons("--config", SIM, "--motion", "none")
    loop_pid = d.loop_pid()
    d.proc.kill()
    d.proc.wait(10)
    try:
        assert _ended(loop_pid, 60.0), "the loop of the killed companion still runs"
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(loop_pid, signal.SIGKILL)
    records = [json.loads(x) for x in d.proc.stderr.read().splitlines() if x.startswith("{")]
    assert records and records[-1]["exit"] == "PARENT_DIED", records


ORPHAN = """
import multiprocessing, os, sys
from controller.config.load import load
from controller.loop.process import loop_process_main
proc = multiprocessing.get_context("spawn").Process(
    target=loop_process_main, args=(load(sys.argv[1]), sys.argv[2], False))
proc.start()
os._exit(0)
"""


def test_a_loop_whose_companion_died_and_whose_region_is_gone_tells_the_journal_and_ends(
    tmp_path: Path,
) -> None:
    """The companion killed while its loop imports, and the next daemon on the rig removes its
    region as stale before the loop attaches it (remove_stale): the loop ends with its one-line
    PARENT_DIED record, not a traceback. Seen as the test above failing in parallel runs."""
    gone = str(tmp_path / "stewartd.gone")
    done = subprocess.run([sys.executable, "-c", ORPHAN, SIM, gone], capture_output=True,
                          text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0
    records = [json.loads(x) for x in done.stderr.splitlines() if x.startswith("{")]
    assert [r["exit"] for r in records] == ["PARENT_DIED"], done.stderr


class CrashingSim(SimBackend):
    """The simulated rig, whose plant raises at tick 93 (as a zero inertia did)."""

    def write(self, valve_v):
        if self.ticks == 93:
            raise ValueError("math domain error")
        return super().write(valve_v)


def crashing_loop(config: RigConfig, shared_name: str, lockstep: bool) -> int:
    """The real loop process (run in the spawned child) on a plant that crashes at tick 93."""
    process.make_backend = lambda c: CrashingSim(c.hal.params, rig_io(c))
    return process.loop_process_main(config, shared_name, lockstep)


def test_an_exception_in_the_running_loop_is_reported_as_what_it_is(capsys) -> None:
    code = daemon.run(SIM, service=True, lockstep=True, loop_main=f"{__name__}:crashing_loop")
    records = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert code == daemon.EXIT_LOOP_DIED
    assert "loop_start_failed" not in [r["event"] for r in records]
    (fault,) = [r for r in records if r["event"] == "fault"]
    assert fault["code"] == "LOOP_DIED"
    assert "after tick 92" in fault["detail"] and "ValueError: math domain error" in fault["detail"]
