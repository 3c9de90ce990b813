"""End to end through the command socket: the daemon on the simulated rig, driven as an operator.

A real ``stewartd run --service`` subprocess (lockstep unless pacing matters) with its socket
in a temporary directory (``$STEWARTD_SOCKET``); requests go through ``stewartctl``'s client
or its command line. Each test that engages starts its own daemon (the law adapts while
engaged, and a fresh daemon starts from the rig file's seeds); the tests that stay in READY
share one, in :mod:`test_operator_ready`.
"""

from __future__ import annotations

import contextlib
import gzip
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from controller.companion.recorder import read_recording
from controller.companion.stream import encode_frame
from controller.config.load import load
from controller.ctl import Client, UnreachableError
from controller.ctl import main as ctl_main
from controller.ipc.protocol import COL_TICK, COL_TRUE_STROKE, TELEMETRY_COLUMNS

ROOT = Path(__file__).resolve().parents[2]
SIM = str(ROOT / "config" / "sim.yaml")
CLI = [sys.executable, "-c", "import sys; from controller.cli import main; sys.exit(main())"]
CTL = [sys.executable, "-c", "import sys; from controller.ctl import main; sys.exit(main())"]
REPLY_S = 120.0
"""A reply's wait: generous, since a file's check runs in a child niced below the daemon, and
beside two CPU hogs (or at load 35) a `play` of a file waited over 20 s for it."""


class Rig:
    """A service-mode daemon and a connected client."""

    def __init__(self, tmp: Path, *args: str, config: str = SIM) -> None:
        self.socket = tmp / "control.sock"
        self.config = str(Path(config).resolve())
        self.state_dir = tmp / "state"  # motion_dir and record_dir under it
        self.env = {**os.environ, "STEWARTD_SOCKET": str(self.socket),
                    "STATE_DIRECTORY": str(self.state_dir)}  # fmt: skip
        self.log_path = tmp / "daemon.log"
        self.log = open(self.log_path, "w")  # noqa: SIM115
        self.mark = 0  # records() reads the log from this line on
        self.proc = subprocess.Popen(
            [*CLI, "run", "--service", "--config", config, *args],
            cwd=ROOT,
            env=self.env,
            stdout=self.log,
            stderr=subprocess.STDOUT,
            text=True,
        )
        try:
            deadline = time.monotonic() + 180  # two interpreters' start on a loaded machine
            while not self.socket.exists():
                assert self.proc.poll() is None, self.log_path.read_text()
                assert time.monotonic() < deadline, "no socket"
                time.sleep(0.05)
            self.client = Client(self.socket, timeout_s=REPLY_S)
            self.wait_state("READY")
        except BaseException:
            self.kill()
            raise

    def kill(self) -> None:
        """The daemon and its loop process, whatever state they are in (test clean-up).

        An e-stop first, so SIGTERM ends it at once instead of parking (9 s of ramp).
        """
        if self.proc.poll() is None:
            with contextlib.suppress(UnreachableError):
                estop = Client(self.socket, timeout_s=5)
                estop.request("estop")
                estop.close()
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self.log.close()

    def ask(self, cmd: str, **args: Any) -> dict[str, Any]:
        try:
            return self.client.request(cmd, **args)
        except (BrokenPipeError, ConnectionResetError):  # closed as idle (operator.idle_timeout_s)
            self.client = Client(self.socket, timeout_s=REPLY_S)
            return self.client.request(cmd, **args)

    def ok(self, cmd: str, **args: Any) -> dict[str, Any]:
        reply = self.ask(cmd, **args)
        assert reply["ok"], reply
        return reply["result"]

    def status(self) -> dict[str, Any]:
        return self.ok("status")

    def wait_state(self, state: str, timeout_s: float = 60) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            status = self.status()
            if status["state"] == state:
                return status
            time.sleep(0.02)
        raise AssertionError(f"not {state} within {timeout_s} s: {self.status()}")

    def records(self) -> list[dict[str, Any]]:
        out = []
        for line in self.log_path.read_text().splitlines()[self.mark :]:
            with contextlib.suppress(json.JSONDecodeError):
                out.append(json.loads(line))
        return out

    def stop(self) -> int:
        self.client.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        code = self.proc.wait(60)
        self.log.close()
        return code


def another_rig(tmp_path: Path, extra: str = "", *, fast_ramp: bool = False) -> str:
    """config/sim.yaml under another rig name (and with ``extra`` YAML): its own rig lock, so
    its daemon may run beside the shared one of :func:`ready_rig`. ``fast_ramp``: the fastest
    engage/park ramp allowed (0.1 m/s: a park takes 2 s of loop time, not 9), for tests of
    what is printed or answered, not of the ramp."""
    text, count = re.subn(r"^name: .*$", "name: another rig", Path(SIM).read_text(), flags=re.M)
    assert count == 1
    if fast_ramp:
        text, count = re.subn(r"^  ramp_speed_m_s: \S+", "  ramp_speed_m_s: 0.1", text, flags=re.M)
        assert count == 1
    path = tmp_path / "rig.yaml"
    path.write_text(text + extra)
    return str(path)


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    r = Rig(tmp_path, "--lockstep", config=another_rig(tmp_path, fast_ramp=True))
    yield r
    r.client.close()
    r.kill()


def test_engage_play_estop_ack_park_through_the_socket(rig: Rig):
    assert "engage" in rig.status()["accepts"]
    assert rig.ok("engage")["command"] == "engage"
    rig.wait_state("ENGAGED")
    assert rig.ok("play", motion="step_10mm")["motion"] == "step_10mm"
    status = rig.status()
    assert status["motion"]["name"] == "step_10mm" or status["motion"] is None
    assert rig.ok("estop")["command"] == "estop"
    status = rig.wait_state("FAULT")
    assert status["fault"]["name"] == "ESTOP" and status["fault"]["message"] == "operator e-stop"
    assert all(leg["u_v"] == 0.0 for leg in status["legs"])
    assert status["fault_text"].startswith("FAULT ESTOP")
    rig.ok("ack")
    ready = rig.wait_state("READY")
    assert ready["fault"] is None and ready["fault_text"] is None  # issue 25 §5: not the old one
    rig.ok("park")
    rig.wait_state("READY")
    assert rig.stop() == 0
    commands = [r for r in rig.records() if r["event"] == "command" and r["source"] == "socket"]
    assert [c["command"] for c in commands] == ["ENGAGE", "PLAY", "ESTOP", "ACK", "PARK"]
    assert all(c["peer_pid"] == os.getpid() for c in commands)


def test_status_shows_each_leg_the_pose_and_the_loop(rig: Rig):
    rig.ok("engage")
    status = rig.wait_state("ENGAGED")
    assert [leg["leg"] for leg in status["legs"]] == [1, 2, 3, 4, 5, 6]
    for leg in status["legs"]:
        assert leg["y_minus_r_m"] == pytest.approx(leg["y_m"] - leg["r_m"])
        assert abs(leg["y_m"]) < 0.005
    assert status["pose"][2] == pytest.approx(1.0, abs=0.005)  # config/sim.yaml's home
    assert status["loop"]["ticks"] > 0 and status["since_engage_s"] is not None
    assert len(status["true_stroke_m"]) == 6


def test_a_client_vanishing_mid_request_leaves_the_daemon_serving(rig: Rig):
    for partial in (b'{"v": 1, "cmd": "engage"}', b'{"v": 1, "cmd": "engage"}\n'):
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.connect(str(rig.socket))
        sock.sendall(partial)
        sock.close()
    time.sleep(0.3)
    # the line without its newline did nothing; the whole one (reply never read) engaged
    status = rig.wait_state("ENGAGED")
    assert status["state"] == "ENGAGED"
    engages = [r for r in rig.records() if r["event"] == "command" and r["command"] == "ENGAGE"]
    assert len(engages) == 1


def test_gains_change_in_ready_validated_as_the_rig_file_and_not_when_engaged(rig: Rig):
    bad = rig.ask("set_gains", gains={"kp_v_per_m": -5.0})
    assert bad["error"]["code"] == "out_of_range"
    assert "controller.fuzzy_mrac.kp_v_per_m" in bad["error"]["message"]
    unknown = rig.ask("set_gains", gains={"kp": 1.0})
    assert unknown["error"]["code"] == "out_of_range" and "kp" in unknown["error"]["message"]
    assert rig.ok("gains")["fuzzy_mrac"]["kp_v_per_m"] == load(SIM).controller.fuzzy_mrac.kp_v_per_m
    changed = rig.ok("set_gains", gains={"kp_v_per_m": 400.0})
    assert changed["fuzzy_mrac"]["kp_v_per_m"] == 400.0 and changed["state"] == "READY"
    assert rig.ok("gains")["fuzzy_mrac"]["kp_v_per_m"] == 400.0
    rig.ok("engage")
    rig.wait_state("ENGAGED")
    refused = rig.ask("set_gains", gains={"kp_v_per_m": 300.0})
    assert refused["error"]["code"] == "wrong_state"
    assert rig.ok("gains")["fuzzy_mrac"]["kp_v_per_m"] == 400.0


def test_record_start_and_stop_write_every_tick_with_the_sim_truth(rig: Rig, tmp_path: Path):
    out = rig.state_dir / "recordings" / "run.csv.gz"
    rig.ok("record", action="start", file="run.csv.gz")
    rig.ok("engage")
    rig.wait_state("ENGAGED")
    time.sleep(0.3)
    info = rig.ok("record", action="stop")
    assert info["file"] == str(out) and info["lost"] == 0 and info["rows"] > 0
    with gzip.open(out, "rt") as f:
        lines = f.read().splitlines()
    preamble = [line for line in lines if line.startswith("#")]
    assert preamble[:2] == [
        "# stewartd recording of rig 'another rig'",
        f"# rig file: {rig.config}",
    ]
    assert "# rig| name: another rig" in preamble
    assert lines[len(preamble)].split(",") == list(TELEMETRY_COLUMNS)
    _, rows = read_recording(out)
    assert len(rows) == info["rows"]
    assert np.all(np.diff(rows[:, COL_TICK]) == 1)
    assert np.isfinite(rows[:, COL_TRUE_STROKE : COL_TRUE_STROKE + 6]).all()
    assert rig.ask("record", action="stop")["error"]["code"] == "wrong_state"


def test_stewartctl_without_a_daemon_says_where_it_looked(tmp_path: Path):
    env = {**os.environ, "STEWARTD_SOCKET": str(tmp_path / "none.sock")}
    done = subprocess.run([*CTL, "status"], env=env, capture_output=True, text=True)
    assert done.returncode == 3 and "none.sock" in done.stderr


def test_a_csv_motion_file_plays_through_the_socket_and_a_bad_one_is_refused_with_its_row(
    rig: Rig, tmp_path: Path
):
    header = "t_s,leg1_m,leg2_m,leg3_m,leg4_m,leg5_m,leg6_m"
    good = rig.state_dir / "motions" / "lift.csv"
    lines = [f"{k * 0.1:.1f}," + ",".join([f"{0.004 * min(k, 10 - k) / 5:.4f}"] * 6)
             for k in range(11)]  # fmt: skip
    good.write_text(header + "\n" + "\n".join(lines) + "\n")
    bad = rig.state_dir / "motions" / "fast.csv"
    bad.write_text(f"{header}\n0,0,0,0,0,0,0\n0.1,0,0,0.05,0,0,0\n")
    deadline = time.monotonic() + 300  # motions lists motion_dir's files with their verdicts
    files = rig.ok("motions")["files"]
    while any(f["feasible"] is None for f in files):
        assert time.monotonic() < deadline, files
        time.sleep(0.2)
        files = rig.ok("motions")["files"]
    assert {f["name"]: f["feasible"] for f in files} == {"fast.csv": False, "lift.csv": True}
    rig.ok("engage")
    rig.wait_state("ENGAGED")
    refused = rig.ask("play", motion=str(bad))
    assert refused["error"]["code"] == "bad_request" and "row" in refused["error"]["message"]
    assert rig.ok("play", motion="lift.csv")["motion"] == "lift.csv"
    deadline = time.monotonic() + 60
    while not any(r["event"] == "motion_done" for r in rig.records()):
        assert time.monotonic() < deadline
        time.sleep(0.05)
    assert rig.status()["state"] == "ENGAGED"
    # issue 25 §5: a file motion is logged by its file name, not by the ring's number 1000
    started = [r for r in rig.records() if r["event"] in ("motion_started", "motion_done")]
    assert [r["motion"] for r in started] == ["lift.csv", "lift.csv"]


def test_streaming_is_enabled_by_the_socket_counts_frames_and_times_out(tmp_path: Path):
    config = another_rig(tmp_path, "\nstream: {port: 0, timeout_s: 0.2}\n")
    rig = Rig(tmp_path, "--lockstep", config=config)
    try:
        assert rig.ask("stream", enable=True)["error"]["code"] == "wrong_state"
        rig.ok("engage")
        status = rig.wait_state("ENGAGED")
        host, port = status["stream"]["address"].rsplit(":", 1)
        assert rig.ok("stream", enable=True)["enabled"] is True
        udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        home = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]  # config/sim.yaml's home
        for seq in range(1, 51):
            udp.sendto(encode_frame(seq, time.monotonic(), home), (host, int(port)))
            time.sleep(0.005)
        udp.sendto(b"garbage", (host, int(port)))
        time.sleep(0.3)
        udp.close()
        deadline = time.monotonic() + 20
        while rig.status()["stream"]["timeouts"] < 1:
            assert time.monotonic() < deadline, rig.status()["stream"]
            time.sleep(0.05)
        stream = rig.status()["stream"]
        assert stream["frames_ok"] > 0 and stream["malformed"] == 1
        assert rig.status()["state"] == "ENGAGED"
        assert rig.ok("stream", enable=False)["enabled"] is False
    finally:
        rig.client.close()
        rig.kill()


def ctl_says(capsys: pytest.CaptureFixture[str], *argv: str, code: int = 0) -> str:
    """What ``stewartctl ARGV`` prints on stdout (run in-process), after checking its exit."""
    done = ctl_main(list(argv))
    out, err = capsys.readouterr()
    assert done == code, f"stewartctl {' '.join(argv)}: exit {done}\n{out}\n{err}"
    assert "Traceback" not in out + err
    return out


def test_every_stewartctl_command_prints_its_result_for_people(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
):
    config = another_rig(tmp_path, "\nstream: {port: 0, timeout_s: 0.2}\n", fast_ramp=True)
    rig = Rig(tmp_path, "--lockstep", config=config)
    monkeypatch.setenv("STEWARTD_SOCKET", str(rig.socket))
    try:
        assert "stewartd  READY   rig 'another rig'" in ctl_says(capsys, "status")
        assert json.loads(ctl_says(capsys, "status", "--json"))["result"]["state"] == "READY"
        deadline = time.monotonic() + 600  # the verdicts' child is niced below the daemon
        while "checking" in (motions := ctl_says(capsys, "motions")):
            assert time.monotonic() < deadline, motions
            time.sleep(0.5)
        lines = {line.split()[0]: line for line in motions.splitlines() if line[0] != " "}
        assert "  feasible  " in lines["demo"]
        assert "  NOT FEASIBLE  " in lines["leg1_square_10mm"]
        assert "extending at 0.110 m/s" in motions  # the reason, under the motion
        gains = ctl_says(capsys, "gains")
        assert "law fuzzy_mrac" in gains and "fuzzy_mrac.kff_bounds_ratio = [0.4, 2.5]" in gains
        changed = ctl_says(capsys, "set-gains", "kp_v_per_m=3900")
        assert "law fuzzy_mrac (state READY)" in changed and "kp_v_per_m = 3900" in changed
        out = rig.state_dir / "recordings" / "run.csv"
        assert f"recording {out}: 0 rows, 0 lost" in ctl_says(capsys, "record", "start", "run.csv")
        assert f"recording now: {out}" in ctl_says(capsys, "record", "list")
        engaged = ctl_says(capsys, "engage", "--wait")
        assert "engage: accepted" in engaged and "engage: done (ENGAGED)" in engaged
        assert re.search(r"^recording .*run\.csv: [1-9]\d* rows, 0 lost$",
                         ctl_says(capsys, "record", "stop"), flags=re.M)  # fmt: skip
        on = ctl_says(capsys, "stream", "on")
        assert re.match(r"stream on at 127\.0\.0\.1:\d+: frames_ok 0, ", on), on
        assert "None" not in on
        from_stream = ctl_says(capsys, "stop", "--wait")  # the stream off, then home
        assert "stop: done (ENGAGED)" in from_stream
        assert rig.status()["stream"]["enabled"] is False
        assert ctl_says(capsys, "stream", "off").startswith("stream off at ")
        assert ctl_main(["play", "leg1_square_10mm"]) == 1
        assert "'leg1_square_10mm' is beyond this rig: not feasible" in capsys.readouterr().err
        assert "play (demo): accepted; state ENGAGED" in ctl_says(capsys, "play", "demo")
        stopped = ctl_says(capsys, "stop", "--wait")
        assert "stop: accepted; state ENGAGED" in stopped and "stop: done (ENGAGED)" in stopped
        assert "motion    none (last: demo, stopped)" in ctl_says(capsys, "status")
        assert "home: done (ENGAGED)" in ctl_says(capsys, "home", "--wait")
        assert "motion    none (last: home, end)" in ctl_says(capsys, "status")
        assert "estop: accepted; state FAULT" in ctl_says(capsys, "estop")
        assert "ESTOP: operator e-stop" in ctl_says(capsys, "status")
        assert "ack: accepted" in ctl_says(capsys, "ack")
        refused = ctl_main(["ack"])
        assert refused == 1 and "wrong_state" in capsys.readouterr().err
        assert "park: done (READY)" in ctl_says(capsys, "park", "--wait", "--timeout", "30")
    finally:
        rig.client.close()
        rig.kill()
