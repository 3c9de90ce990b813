"""The companion process (`stewartd run`): start-up, shutdown, loop death, watchdog.

The daemon runs as a real subprocess (the CLI) with the real loop process on the simulated
rig, in lockstep where pacing does not matter. Its JSON log lines on stdout are the
observations; a datagram socket in a temporary directory stands in for systemd.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pytest

from controller.companion import daemon, logs, safe_outputs, supervisor
from hal.base import Backend, Status

ROOT = Path(__file__).resolve().parents[2]
SIM = str(ROOT / "config" / "sim.yaml")
CLI = [sys.executable, "-c", "import sys; from controller.cli import main; sys.exit(main())"]


class Daemon:
    """`stewartd run ...` in a subprocess; its log records are collected as they come."""

    def __init__(self, *args: str, env: dict[str, str] | None = None) -> None:
        self.proc = subprocess.Popen(
            [*CLI, "run", *args],
            cwd=ROOT,
            env={**os.environ, **(env or {})},
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.records: list[dict[str, Any]] = []
        self.text: list[str] = []
        self._new: queue.Queue[dict[str, Any]] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout
        for line in self.proc.stdout:
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                self.text.append(line)
                continue
            self.records.append(record)
            self._new.put(record)

    def wait_for(self, match: Callable[[dict[str, Any]], bool], timeout_s: float = 30) -> dict:
        """The first record (seen so far or arriving within the timeout) that matches."""
        for record in list(self.records):
            if match(record):
                return record
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                record = self._new.get(timeout=0.1)
            except queue.Empty:
                continue
            if match(record):
                return record
        raise AssertionError(f"no matching log record within {timeout_s} s: {self.records}")

    def wait_state(self, state: str, timeout_s: float = 30) -> dict:
        return self.wait_for(lambda r: r["event"] == "state" and r["state"] == state, timeout_s)

    def loop_pid(self) -> int:
        return self.wait_for(lambda r: r["event"] == "loop_started")["pid"]

    def finish(self, timeout_s: float = 60) -> int:
        code = self.proc.wait(timeout_s)
        time.sleep(0.1)  # let the reader thread take the last lines
        return code

    def events(self, name: str) -> list[dict[str, Any]]:
        return [r for r in self.records if r["event"] == name]

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)


@pytest.fixture
def daemons() -> Iterator[Callable[..., Daemon]]:
    started: list[Daemon] = []

    def start(*args: str, env: dict[str, str] | None = None) -> Daemon:
        started.append(Daemon(*args, env=env))
        return started[-1]

    yield start
    for d in started:
        d.kill()


@pytest.fixture
def fake_systemd(tmp_path: Path) -> Iterator[tuple[str, socket.socket]]:
    path = str(tmp_path / "notify")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    yield path, sock
    sock.close()


def datagrams(sock: socket.socket, seconds: float) -> list[str]:
    """Every notification received during the next ``seconds``."""
    out, deadline = [], time.monotonic() + seconds
    while (left := deadline - time.monotonic()) > 0:
        sock.settimeout(left)
        try:
            out.append(sock.recv(4096).decode())
        except TimeoutError:
            break
    return out


def write_rig(tmp_path: Path, key: str, value: str) -> str:
    """config/sim.yaml with the value of its one ``key:`` line replaced (flow YAML)."""
    text, count = re.subn(
        rf"^(\s*{re.escape(key)}:)[^#\n]*", rf"\g<1> {value} ", Path(SIM).read_text(), flags=re.M
    )
    assert count == 1, f"{key}: appears {count} times in {SIM}"
    path = tmp_path / "rig.yaml"
    path.write_text(text)
    return str(path)


def no_spin_rig(tmp_path: Path) -> str:
    """config/sim.yaml without the loop's spin before each deadline (``loop.spin_s: 0``), for
    the real-time daemons of tests that judge what happens and not when: the spin held ~30 %
    of a core for as long as such a daemon lived."""
    return write_rig(tmp_path, "spin_s", "0.0")


def fast_ramp_rig(tmp_path: Path) -> str:
    """config/sim.yaml at the fastest engage/park ramp allowed (0.1 m/s: a lockstep park takes
    1.2 s of loop time, not 6), for runs judged on what they print and log, not on the ramp."""
    return write_rig(tmp_path, "ramp_speed_m_s", "0.1")


# ---- refusing to start --------------------------------------------------------------------


def test_bad_config_refuses_to_start_with_a_clear_message_and_exit_2(tmp_path: Path) -> None:
    rig = write_rig(tmp_path, "rate_hz", "1000000")
    result = subprocess.run(
        [*CLI, "run", "--config", rig], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 2
    assert "loop.rate_hz" in result.stderr
    assert "1000000" in result.stderr
    assert "nothing started" in result.stderr
    assert "Traceback" not in result.stderr
    assert "loop_started" not in result.stdout


def test_missing_config_file_refuses_to_start(tmp_path: Path, capsys: Any) -> None:
    assert daemon.run(str(tmp_path / "absent.yaml")) == daemon.EXIT_CONFIG
    err = capsys.readouterr().err
    assert "absent.yaml" in err
    assert "cannot read" in err


def test_unknown_motion_refuses_to_start(capsys: Any) -> None:
    assert daemon.run(SIM, motion="no_such_motion") == daemon.EXIT_CONFIG
    err = capsys.readouterr().err
    assert "no_such_motion" in err
    assert "demo" in err  # the known names are listed


def test_non_positive_duration_refuses_to_start(capsys: Any) -> None:
    assert daemon.run(SIM, duration_s=0.0) == daemon.EXIT_CONFIG
    assert "duration" in capsys.readouterr().err


# ---- the main command ---------------------------------------------------------------------


def test_run_engages_plays_parks_and_prints_the_summary(
    daemons: Callable[..., Daemon], tmp_path: Path
) -> None:
    d = daemons("--config", fast_ramp_rig(tmp_path), "--motion", "demo", "--duration", "1",
                "--lockstep")  # fmt: skip
    assert d.finish() == 0
    states = [r["state"] for r in d.events("state")]
    assert states[:3] == ["READY", "ENGAGING", "ENGAGED"]
    assert states[-2:] == ["PARKING", "READY"]
    assert [r["motion"] for r in d.events("motion_started")] == ["demo"]
    report = "".join(d.text)
    assert "tracking over" in report
    assert report.count("\n    ") >= 6  # one row per leg
    assert "ticks" in report
    assert "compute p50" in report
    assert "result: parked; valves null, exit 0" in report


def test_a_fault_during_the_run_is_reported_and_exits_1(
    daemons: Callable[..., Daemon], tmp_path: Path
) -> None:
    rig = write_rig(tmp_path, "faults", "[{kind: sensor_break, channel: 3, at_s: 2.0}]")
    d = daemons("--config", rig, "--motion", "demo", "--duration", "5", "--lockstep")
    assert d.finish() == daemon.EXIT_FAULT
    faults = d.events("fault")
    assert [(r["code"], r["leg"]) for r in faults] == [("SENSOR_RANGE", 3)]
    assert "PARKING" not in [r["state"] for r in d.events("state")]
    assert "result: FAULT SENSOR_RANGE (leg 3)" in "".join(d.text)


def test_no_motion_with_a_duration_holds_home_that_long_then_parks(
    daemons: Callable[..., Daemon], tmp_path: Path
) -> None:
    rig = fast_ramp_rig(tmp_path)
    d = daemons("--config", rig, "--motion", "none", "--duration", "2", "--lockstep")
    assert d.finish() == 0
    states = [r["state"] for r in d.events("state")]
    assert states[:3] == ["READY", "ENGAGING", "ENGAGED"]
    assert states[-2:] == ["PARKING", "READY"]
    assert "result: parked; valves null, exit 0" in "".join(d.text)


def steady_loop(
    config: object, shared_name: str, lockstep: bool, park_ticks: int = 0, hang: bool = False
) -> int:
    """A loop process that engages, plays, stops and parks at once and beats every millisecond;
    at SHUTDOWN it beats ``park_ticks`` more (parking), then exits, or stops beating and
    never exits (``hang``)."""
    from controller.ipc.protocol import BufferEnd, Command, EventCode, LoopState
    from controller.ipc.region import Shared

    shared, state, tick, motion = Shared.attach(shared_name), LoopState.READY, 0, 0
    shared.mark_started(False, lockstep)
    shutdown_at = None
    while True:
        tick += 1
        shared.set_state(state, 0)
        shared.beat()
        cmd, arg = shared.poll_command() or (Command.NONE, 0.0)
        if cmd == Command.ENGAGE:
            state = LoopState.ENGAGED
        elif cmd == Command.PLAY:
            motion = int(arg)
        elif cmd == Command.STOP_MOTION:
            shared.push_event(tick, EventCode.MOTION_DONE, motion, BufferEnd.STOPPED, 0.0)
        elif cmd == Command.PARK:
            state = LoopState.READY
        elif cmd == Command.SHUTDOWN:
            shutdown_at, state = tick, LoopState.PARKING
        while hang and shutdown_at is not None:
            time.sleep(1.0)
        if shutdown_at is not None and tick - shutdown_at >= park_ticks:
            shared.set_state(LoopState.READY, 0)
            shared.mark_exited(0)
            shared.close()
            return 0
        time.sleep(0.001)


def slow_park_loop(config: object, shared_name: str, lockstep: bool) -> int:
    """:func:`steady_loop` parking for 500 ticks (0.5-2 s of wall time)."""
    return steady_loop(config, shared_name, lockstep, park_ticks=500)


def hung_loop(config: object, shared_name: str, lockstep: bool) -> int:
    """:func:`steady_loop` hanging at SHUTDOWN: no beat, no exit."""
    return steady_loop(config, shared_name, lockstep, hang=True)


def fast_clock(monkeypatch: pytest.MonkeyPatch, speed: float, *, real_guards: bool) -> None:
    """The companion's wall clock ``speed`` times fast: loop time then runs that much slower
    than its wall time, as a lockstep run's at load. ``real_guards``: the wall-clock guards
    against a hung process (a beat missing, a process that does not end) stay real seconds,
    since a process's teardown on a loaded machine is real time, not loop time."""
    real = time.monotonic
    start = real()
    monkeypatch.setattr(daemon.time, "monotonic", lambda: start + speed * (real() - start))
    if real_guards:
        monkeypatch.setattr(supervisor, "NO_TICK_S", speed * supervisor.NO_TICK_S)
        monkeypatch.setattr(supervisor, "EXITING_GRACE_S", speed * supervisor.EXITING_GRACE_S)


def run_with_loop(
    capsys: Any, loop: str, motion: str | None, duration_s: float, start_timeout_s: float
) -> tuple[int, str]:
    """``stewartd run`` on config/sim.yaml in this process with the stand-in loop ``loop`` (a
    function of this module), the heartbeat watch off: its exit code and what it printed."""
    code = daemon.run(
        SIM, motion=motion, duration_s=duration_s, loop_main=f"{__name__}:{loop}",
        stall_timeout_s=None, start_timeout_s=start_timeout_s,
    )  # fmt: skip
    return code, capsys.readouterr().out


def test_a_run_is_judged_on_loop_time_not_on_a_slow_wall_clock(
    capsys: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    """One second of loop time that takes 20-40 s of wall time (a clock 20 times fast, as a
    lockstep run at load sees it) still plays and parks: the old 13 s wall limit failed it."""
    fast_clock(monkeypatch, 20, real_guards=True)
    code, out = run_with_loop(capsys, "steady_loop", "sine_50mm_0.25hz", 1.0, 3000.0)
    assert code == daemon.EXIT_OK, out
    assert "did not finish" not in out


def test_a_shutdown_is_judged_on_loop_time_a_park_slower_than_its_wall_limit_exits_0(
    capsys: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A park of 500 ticks that takes more wall time than park_timeout_s + 5 s (a clock 100
    times fast: 35 s of it is 0.35 s) ends in exit 0: the old wall limit killed the loop."""
    fast_clock(monkeypatch, 100, real_guards=True)
    code, out = run_with_loop(capsys, "slow_park_loop", None, 0.01, 30000.0)
    assert code == daemon.EXIT_OK, out
    assert "did not exit" not in out


def test_a_loop_hung_at_shutdown_is_killed_once_its_heartbeat_stood_still(
    capsys: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A loop that stops beating at SHUTDOWN and never ends is killed after NO_TICK_S (30 s of a
    clock 100 times fast: 0.3 s), valves nulled, exit 1: the wait is not for ever."""
    fast_clock(monkeypatch, 100, real_guards=False)
    code, out = run_with_loop(capsys, "hung_loop", None, 0.01, 30000.0)
    assert code == daemon.EXIT_FAULT, out
    assert "loop_exit_timeout" in out and "heartbeat stopped" in out


# ---- SIGTERM ------------------------------------------------------------------------------


def test_sigterm_parks_and_exits_0(daemons: Callable[..., Daemon], tmp_path: Path) -> None:
    d = daemons("--config", fast_ramp_rig(tmp_path), "--motion", "none", "--lockstep")
    d.wait_state("ENGAGED")
    d.proc.send_signal(signal.SIGTERM)
    assert d.finish() == 0
    states = [r["state"] for r in d.events("state")]
    assert states[-2:] == ["PARKING", "READY"]
    assert d.events("signal")[0]["signal"] == "SIGTERM"
    assert d.events("loop_exit")[-1]["exitcode"] == 0
    assert "result: interrupted by SIGTERM; parked; valves null, exit 0" in "".join(d.text)


def test_a_second_signal_while_parking_is_an_e_stop_and_exits_1(
    daemons: Callable[..., Daemon], tmp_path: Path
) -> None:
    d = daemons("--config", no_spin_rig(tmp_path), "--motion", "none")
    d.wait_state("ENGAGED")
    d.proc.send_signal(signal.SIGINT)
    d.wait_state("PARKING")
    d.proc.send_signal(signal.SIGINT)
    assert d.finish() == daemon.EXIT_FAULT  # a latched fault exits 1 (docs/operating.md)
    assert [r["code"] for r in d.events("fault")] == ["ESTOP"]
    assert [r["state"] for r in d.events("state")][-1] == "FAULT"
    assert "result: interrupted by SIGINT; FAULT ESTOP" in "".join(d.text)


class Notified(NamedTuple):
    daemon: Daemon
    code: int  # its exit code
    while_ready: list[str]  # the datagrams while it was READY
    sent: list[str]  # every datagram


@pytest.fixture(scope="module")
def notified(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Notified]:
    """One ``--service --lockstep`` daemon under a stand-in systemd without WATCHDOG_USEC, run
    to its end once for the two tests that read it (each started a daemon of its own): READY,
    0.5 s of what it notifies there, SIGTERM, its exit, and 0.5 s more of datagrams."""
    path = str(tmp_path_factory.mktemp("notify") / "notify")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    d = Daemon("--config", SIM, "--service", "--lockstep", env={"NOTIFY_SOCKET": path})
    try:
        d.wait_for(lambda r: r["event"] == "ready")
        while_ready = datagrams(sock, 0.5)
        d.proc.send_signal(signal.SIGTERM)
        code = d.finish()
        yield Notified(d, code, while_ready, while_ready + datagrams(sock, 0.5))
    finally:
        d.kill()
        sock.close()


def test_sigterm_in_service_mode_sends_stopping_and_exits_0(
    notified: Notified,
) -> None:
    d, code, _, sent = notified
    assert code == 0
    assert any(m.startswith("READY=1") for m in sent)
    assert any(m.startswith("STOPPING=1") for m in sent)
    assert not d.events("command") or all(r["command"] == "SHUTDOWN" for r in d.events("command"))


def test_the_log_warns_which_loop_kernels_run_their_python_fallback(
    daemons: Callable[..., Daemon], tmp_path: Path
) -> None:
    # no gcc on PATH and an empty cache: no kernel can be built, each runs its Python form
    env = {"PATH": str(tmp_path), "STEWARTD_CACHE_DIR": str(tmp_path / "cache")}
    d = daemons("--config", SIM, "--service", "--lockstep", env=env)
    record = d.wait_for(lambda r: r["event"] == "loop_kernels")
    assert record["level"] == "warning"
    assert record["python"] == "law, feedback, checks, kinematics, shaper, telemetry"


def test_ctrl_c_to_the_process_group_does_not_kill_the_loop(
    daemons: Callable[..., Daemon],
) -> None:
    d = daemons("--config", SIM, "--service", "--lockstep")
    loop_pid = d.loop_pid()
    d.wait_for(lambda r: r["event"] == "ready")
    os.kill(loop_pid, signal.SIGINT)  # what a terminal's Ctrl-C does to the loop process
    time.sleep(0.3)
    d.proc.send_signal(signal.SIGINT)
    assert d.finish() == 0
    assert not [r for r in d.records if r.get("code") == "LOOP_DIED"]


# ---- the loop process dies or hangs -------------------------------------------------------


def test_loop_death_nulls_the_valves_and_reports_loop_died(
    daemons: Callable[..., Daemon], tmp_path: Path
) -> None:
    d = daemons("--config", no_spin_rig(tmp_path), "--service")
    d.wait_for(lambda r: r["event"] == "ready")
    os.kill(d.loop_pid(), signal.SIGKILL)
    assert d.finish() == daemon.EXIT_LOOP_DIED
    fault = d.wait_for(lambda r: r["event"] == "fault")
    assert fault["code"] == "LOOP_DIED"
    assert "SIGKILL" in fault["detail"]
    nulled = d.events("valves_null")
    assert [r["reason"] for r in nulled] == ["loop died"]


def test_hung_loop_is_killed_and_the_valves_nulled(
    daemons: Callable[..., Daemon], tmp_path: Path
) -> None:
    d = daemons("--config", no_spin_rig(tmp_path), "--service")
    d.wait_for(lambda r: r["event"] == "ready")
    loop_pid = d.loop_pid()
    os.kill(loop_pid, signal.SIGSTOP)
    try:
        assert d.finish() == daemon.EXIT_LOOP_DIED
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(loop_pid, signal.SIGCONT)
    fault = d.wait_for(lambda r: r["event"] == "fault")
    assert fault["code"] == "LOOP_DIED"
    assert "heartbeat stopped" in fault["detail"]
    assert [r["reason"] for r in d.events("valves_null")] == ["loop hung"]


# ---- watchdog -----------------------------------------------------------------------------


def test_watchdog_pings_stop_while_the_heartbeat_stops(
    fake_systemd: tuple[str, socket.socket], tmp_path: Path
) -> None:
    path, sock = fake_systemd
    code = (
        "import sys; from controller.companion.daemon import run; "
        f"sys.exit(run({no_spin_rig(tmp_path)!r}, service=True, stall_timeout_s=None))"
    )
    env = {**os.environ, "NOTIFY_SOCKET": path, "WATCHDOG_USEC": "200000"}
    proc = subprocess.Popen(
        [sys.executable, "-c", code], cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True
    )
    loop_pid = 0
    try:
        assert proc.stdout
        for line in proc.stdout:  # a warning may come first (e.g. the stream port is taken)
            record = json.loads(line)
            if record["event"] == "loop_started":
                loop_pid = record["pid"]
                break
        assert loop_pid, "the daemon ended before it started its loop"
        sent = []
        deadline = time.monotonic() + 30
        while not any(m.startswith("READY=1") for m in sent) and time.monotonic() < deadline:
            sent += datagrams(sock, 0.1)
        assert "WATCHDOG=1" in datagrams(sock, 0.5)  # pinged at half the period
        os.kill(loop_pid, signal.SIGSTOP)
        datagrams(sock, 0.15)  # a ping already on its way
        stalled = datagrams(sock, 0.8)
        os.kill(loop_pid, signal.SIGCONT)
        resumed = datagrams(sock, 0.5)
        assert "WATCHDOG=1" not in stalled
        assert "WATCHDOG=1" in resumed
        proc.send_signal(signal.SIGTERM)
        # 0.8 s behind schedule is far past loop.overrun_fault_ms: OVERRUN latched, exit 1.
        assert proc.wait(60) == daemon.EXIT_FAULT
    finally:
        if proc.poll() is None:
            if loop_pid:
                os.kill(loop_pid, signal.SIGCONT)
            proc.kill()
            proc.wait(10)


def test_watchdog_is_not_pinged_without_watchdog_usec(
    notified: Notified,
) -> None:
    _, code, while_ready, sent = notified
    assert code == 0
    assert "WATCHDOG=1" not in while_ready and "WATCHDOG=1" not in sent


def failing_loop(config: object, shared_name: str, lockstep: bool) -> int:
    """A loop process that cannot open its backend (run in the spawned child)."""
    from controller.ipc.region import Shared

    shared = Shared.attach(shared_name)
    shared.post_message("loop: cannot start the 'sim' backend: no device (test)")
    shared.close()
    return 3


def test_loop_that_fails_to_start_is_reported_and_exits_1(capsys: Any) -> None:
    code = daemon.run(SIM, service=True, loop_main=f"{__name__}:failing_loop")
    records = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert code == daemon.EXIT_FAULT
    events = [r["event"] for r in records]
    assert "ready" not in events
    assert "loop_start_failed" in events
    assert any("no device (test)" in r.get("text", "") for r in records)
    assert [r["reason"] for r in records if r["event"] == "valves_null"] == ["loop failed to start"]


def rejecting_loop(config: object, shared_name: str, lockstep: bool) -> int:
    """A loop process that engages at once but rejects PLAY (run in the spawned child)."""
    from controller.ipc.protocol import Command, EventCode, LoopState, Reject
    from controller.ipc.region import Shared

    shared, state, tick = Shared.attach(shared_name), LoopState.READY, 0
    shared.mark_started(False, lockstep)
    while True:
        tick += 1
        shared.set_state(state, 0)
        shared.beat()
        cmd, arg = shared.poll_command() or (Command.NONE, 0.0)
        if cmd == Command.ENGAGE:
            state = LoopState.ENGAGED
        elif cmd == Command.PLAY:
            shared.push_event(tick, EventCode.REJECTED, Command.PLAY, Reject.BAD_ARG, arg)
        elif cmd == Command.SHUTDOWN:
            shared.mark_exited(0)
            shared.close()
            return 0
        time.sleep(0.001)


def test_a_rejected_command_ends_the_run_with_exit_1(capsys: Any) -> None:
    code = daemon.run(SIM, motion="demo", loop_main=f"{__name__}:rejecting_loop")
    out = capsys.readouterr().out
    records = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    assert code == daemon.EXIT_FAULT
    assert [r["command"] for r in records if r["event"] == "command_rejected"] == ["PLAY"]
    assert "result: the loop rejected PLAY (BAD_ARG)" in out


# ---- safe outputs -------------------------------------------------------------------------


class RecordingBackend:
    """Stands in for a backend with the default null_outputs; records what it is asked."""

    null_outputs = Backend.null_outputs

    def __init__(self, status: Status = Status.OK) -> None:
        self.calls: list[str] = []
        self.status = status

    def open(self) -> None:
        self.calls.append("open")

    def set_safety_output(self, on: bool) -> Status:
        self.calls.append(f"safety_output_{'on' if on else 'off'}")
        return Status.OK

    def write_null(self) -> Status:
        self.calls.append("write_null")
        return self.status

    def close(self) -> None:
        self.calls.append("close")


@pytest.mark.parametrize("status", [Status.OK, Status.NOT_ENABLED])
def test_safe_outputs_writes_null_once_then_closes(
    monkeypatch: pytest.MonkeyPatch, capsys: Any, status: Status
) -> None:
    backend = RecordingBackend(status)
    monkeypatch.setattr(safe_outputs, "make_backend", lambda config: backend)
    assert safe_outputs.safe_outputs(SIM) == 0
    assert backend.calls == ["open", "safety_output_off", "write_null", "close"]
    assert '"event": "valves_null"' in capsys.readouterr().out


def test_safe_outputs_reports_a_failed_write_and_still_closes(
    monkeypatch: pytest.MonkeyPatch, capsys: Any
) -> None:
    backend = RecordingBackend(Status.WRITE_FAILED)
    monkeypatch.setattr(safe_outputs, "make_backend", lambda config: backend)
    assert safe_outputs.safe_outputs(SIM) == 1
    assert backend.calls == ["open", "safety_output_off", "write_null", "close"]
    assert "valves_null_failed" in capsys.readouterr().out


def test_safe_outputs_on_the_simulated_rig() -> None:
    result = subprocess.run(
        [*CLI, "safe-outputs", "--config", SIM], cwd=ROOT, capture_output=True, text=True
    )
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout.splitlines()[-1])["event"] == "valves_null"


def test_safe_outputs_with_a_bad_config_exits_2(tmp_path: Path, capsys: Any) -> None:
    assert safe_outputs.safe_outputs(write_rig(tmp_path, "polarity", "3")) == 2
    assert "valves.polarity" in capsys.readouterr().err


@pytest.fixture
def leftover(tmp_path: Path) -> Iterator[tuple[subprocess.Popen, Path, Path]]:
    """A process listed in a fake cgroup-v2 tree, as a loop process left behind would be."""
    proc = subprocess.Popen(["sleep", "60"])
    group = "system.slice/stewartd.service"
    (tmp_path / "cg" / group).mkdir(parents=True)
    (tmp_path / "cg" / group / "cgroup.procs").write_text(f"{os.getpid()}\n{proc.pid}\n")
    (tmp_path / "self_cgroup").write_text(f"0::/{group}\n")
    yield proc, tmp_path / "self_cgroup", tmp_path / "cg"
    proc.kill()
    proc.wait()


def test_stop_post_ends_what_the_service_left_in_its_cgroup(
    leftover: tuple[subprocess.Popen, Path, Path],
) -> None:
    proc, self_cgroup, root = leftover
    log = logs.get_logger("test")
    env = {"SERVICE_RESULT": "watchdog"}
    assert safe_outputs.end_leftovers(log, env, self_cgroup, root) == [proc.pid]
    assert proc.wait(5) == -signal.SIGKILL


def test_outside_systemd_stop_post_touches_no_process(
    leftover: tuple[subprocess.Popen, Path, Path],
) -> None:
    proc, self_cgroup, root = leftover
    assert safe_outputs.end_leftovers(logs.get_logger("test"), {}, self_cgroup, root) == []
    assert proc.poll() is None


def test_a_cgroup_that_is_not_a_service_is_left_alone(
    leftover: tuple[subprocess.Popen, Path, Path],
) -> None:
    proc, self_cgroup, root = leftover
    self_cgroup.write_text("0::/user.slice/session-1.scope\n")
    env = {"SERVICE_RESULT": "success"}
    assert safe_outputs.end_leftovers(logs.get_logger("test"), env, self_cgroup, root) == []
    assert proc.poll() is None


def test_summary_tracking_error_is_reference_minus_measured_while_engaged() -> None:
    from controller.companion.report import TelemetrySummary
    from controller.ipc import protocol as shm

    rows = np.zeros((4, shm.N_COLUMNS))
    rows[:, shm.COL_STATE] = [shm.LoopState.ENGAGING, *[shm.LoopState.ENGAGED] * 3]
    rows[:, shm.COL_R] = [0.5, 0.003, -0.004, 0.0]  # the ENGAGING row is ignored
    summary = TelemetrySummary()
    summary.add(rows)
    leg1 = summary.tracking()[0]
    assert leg1.max_mm == pytest.approx(4.0)
    assert leg1.rms_mm == pytest.approx(np.sqrt((9 + 16) / 3))


def test_logs_are_one_json_object_per_line(capsys: Any) -> None:
    logs.configure()
    logs.get_logger("test").info("hello", value_m=np.float64(0.25), leg=np.int64(3))
    record = json.loads(capsys.readouterr().out)
    assert record["event"] == "hello"
    assert record["value_m"] == 0.25
    assert record["leg"] == 3
    assert record["level"] == "info"
    assert record["ts"].endswith("Z")


def test_non_finite_numbers_are_logged_as_strings_not_invalid_json(capsys: Any) -> None:
    logs.configure()
    logs.get_logger("test").info("odd", p99_us=float("nan"), value=float("-inf"))
    record = json.loads(capsys.readouterr().out)
    assert (record["p99_us"], record["value"]) == ("nan", "-inf")
