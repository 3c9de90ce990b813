"""Issue 25 §2-§4 as a hostile or careless local user would try them, on a live daemon.

Each test is one reported attack; on the daemon before the fix each one failed (e-stop
`busy` behind 32 idle connections, a FIFO hanging the companion, a symlink's target echoed or
created, a set_gains restart wedged by an e-stop). The daemon runs in lockstep
(``stewartd run --service --lockstep``) with its files under a temporary state directory.
"""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path

import pytest
from test_operator import Rig, another_rig

from controller.ctl import Client


@pytest.fixture
def rig(tmp_path: Path):
    r = Rig(tmp_path, "--lockstep")
    yield r
    r.kill()


@pytest.fixture(scope="module")
def _engaged_rig(tmp_path_factory: pytest.TempPathFactory):
    tmp = tmp_path_factory.mktemp("attacks")
    r = Rig(tmp, "--lockstep", config=another_rig(tmp))  # its own rig lock beside `rig`
    r.ok("engage")
    r.wait_state("ENGAGED")
    yield r
    r.kill()


@pytest.fixture
def engaged_rig(_engaged_rig: Rig) -> Rig:
    """One ENGAGED daemon for the tests whose requests are refused: a refusal changes
    nothing, so each test ends with it still ENGAGED (checked), as the next one needs."""
    assert _engaged_rig.status()["state"] == "ENGAGED"
    yield _engaged_rig
    assert _engaged_rig.status()["state"] == "ENGAGED"


def _estop_within(rig: Rig, seconds: float) -> dict:
    started = time.monotonic()
    client = Client(rig.socket, timeout_s=seconds)
    try:
        reply = client.request("estop")
    finally:
        client.close()
    assert time.monotonic() - started < seconds
    return reply


def test_an_estop_gets_through_32_idle_connections(rig: Rig):
    idle = []
    for _ in range(40):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.connect(str(rig.socket))
        idle.append(s)
    try:
        reply = _estop_within(rig, 5.0)
        assert reply["ok"], reply
        assert rig.wait_state("FAULT")["fault"]["name"] == "ESTOP"
    finally:
        for s in idle:
            s.close()


def test_play_of_a_fifo_is_refused_at_once_and_the_companion_keeps_serving(rig: Rig):
    fifo = rig.state_dir / "motions" / "pipe.csv"
    os.mkfifo(fifo)
    reply = rig.ask("play", motion="pipe.csv")
    assert reply["error"]["code"] in ("bad_request", "wrong_state")
    rig.ok("engage")
    rig.wait_state("ENGAGED")
    reply = rig.ask("play", motion="pipe.csv")
    assert (
        reply["error"]["code"] == "bad_request"
        and "not a regular file" in reply["error"]["message"]
    )
    assert _estop_within(rig, 5.0)["ok"]


def test_an_estop_during_a_set_gains_restart_latches_and_does_not_wedge_it(rig: Rig):
    other = Client(rig.socket, timeout_s=60)
    other.sock.sendall(b'{"v":1,"id":1,"cmd":"set_gains","gains":{"kc_v":3.0}}\n')
    time.sleep(0.05)
    assert _estop_within(rig, 5.0)["ok"]
    other.sock.settimeout(60)
    reply = other.sock.recv(65536)
    other.close()
    assert b'"id":1' in reply
    status = rig.wait_state("FAULT", timeout_s=60)
    assert status["fault"]["name"] == "ESTOP"
    rig.ok("ack")
    assert rig.wait_state("READY")["state"] == "READY"


def test_a_motion_file_is_checked_off_the_poll_while_status_and_estop_answer(rig: Rig):
    path = rig.state_dir / "motions" / "long.csv"
    with path.open("w") as f:  # 2·10^4 rows, 20 s at 1 kHz, a slow 2 mm heave
        f.write("t_s,leg1_m,leg2_m,leg3_m,leg4_m,leg5_m,leg6_m\n")
        for k in range(20_000):
            p = f"{0.002 * (1 - abs(10_000 - k) / 10_000):.6f}"
            f.write(f"{k / 1000:.3f},{p},{p},{p},{p},{p},{p}\n")
    rig.ok("engage")
    rig.wait_state("ENGAGED")
    player = Client(rig.socket, timeout_s=60)
    player.sock.sendall(b'{"v":1,"id":7,"cmd":"play","motion":"long.csv"}\n')
    started = time.monotonic()
    assert rig.status()["state"] == "ENGAGED"
    assert time.monotonic() - started < 2.0  # answered while the file is being checked
    assert _estop_within(rig, 5.0)["ok"]
    player.sock.settimeout(300)
    reply = player.sock.recv(65536)
    player.close()
    assert b'"id":7' in reply  # refused (the rig is e-stopped) or started: never hung


# The tests of the shared ENGAGED daemon come last: it lives until the worker leaves this module,
# and a lockstep daemon ENGAGED runs as fast as the CPU allows (before the two tests above it
# ran through them: ~9 CPU-s of its loop process in a parallel run, for five refusals).


@pytest.mark.parametrize("name", ["/dev/zero", "../../etc/passwd", "/etc/passwd"])
def test_play_outside_the_motion_directory_is_refused(engaged_rig: Rig, name: str):
    rig = engaged_rig
    reply = rig.ask("play", motion=name)
    assert reply["error"]["code"] == "bad_request"
    assert "outside" in reply["error"]["message"] or "'..'" in reply["error"]["message"]


def test_play_of_a_symlink_to_a_secret_is_refused_and_never_quotes_it(
    engaged_rig: Rig, tmp_path: Path
):
    rig = engaged_rig
    secret = tmp_path / "secret.txt"
    secret.write_text("root:TOPSECRET:0:0\n")
    secret.chmod(0o600)
    (rig.state_dir / "motions" / "s.csv").symlink_to(secret)
    reply = rig.ask("play", motion="s.csv")
    assert reply["error"]["code"] == "bad_request"
    assert "symbolic link" in reply["error"]["message"]
    assert "TOPSECRET" not in reply["error"]["message"]


def test_record_start_never_follows_a_dangling_symlink_nor_leaves_its_directory(
    engaged_rig: Rig, tmp_path: Path
):
    rig = engaged_rig
    target = tmp_path / "planted.csv"
    (rig.state_dir / "recordings" / "r.csv").symlink_to(target)
    for name in ("r.csv", str(tmp_path / "x.csv"), "../x.csv"):
        reply = rig.ask("record", action="start", file=name)
        assert reply["error"]["code"] == "bad_request", reply
    assert not target.exists() and not (tmp_path / "x.csv").exists()
