"""The operator's requests that leave the daemon READY, on one daemon shared by this module.

Apart from :mod:`test_operator` (whose tests engage, each on a daemon of its own) because a
module-scoped daemon lives until the worker leaves its module: there it ran READY through
all the engaging tests too, ~100 s at 2x the wall clock (companion/gate.py IDLE_SPEED), about
16 CPU-s of its loop process for six requests of under a second each.
"""

from __future__ import annotations

import json
import signal
import subprocess
import time
from collections.abc import Iterator

import pytest
from test_operator import CLI, CTL, SIM, Rig

from controller.ctl import Client


@pytest.fixture(scope="module")
def _shared_rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Rig]:
    r = Rig(tmp_path_factory.mktemp("operator"), "--lockstep")
    yield r
    r.client.close()
    r.kill()


# A lockstep daemon left in READY runs up to 2x the wall clock (companion/gate.py IDLE_SPEED),
# and the docking rig sinks with its valves null onto its stops. That latches nothing: the
# sensors span past the stops and HARD_LIMIT latches only while the law drives
# (docs/architecture.md, "Resting on the stops"), so the shared daemon stays READY.


@pytest.fixture
def ready_rig(_shared_rig: Rig) -> Rig:
    """The module's daemon of config/sim.yaml, for tests that never engage: READY (a test's
    e-stop acknowledged), its log read from here on."""
    r = _shared_rig
    if r.status()["state"] == "FAULT":
        r.ask("ack")
    deadline = time.monotonic() + 10
    while (status := r.status())["state"] != "READY":
        assert time.monotonic() < deadline, status
        time.sleep(0.05)
    r.mark = 0
    assert not [x for x in r.records() if x["event"] == "command" and x["command"] == "ENGAGE"]
    r.mark = len(r.log_path.read_text().splitlines())
    return r


def test_a_command_the_state_does_not_allow_is_refused_and_changes_nothing(ready_rig: Rig):
    rig = ready_rig
    reply = rig.ask("play", motion="demo")
    assert reply["error"]["code"] == "wrong_state"
    assert "ENGAGED" in reply["error"]["message"]
    assert rig.ask("ack")["error"]["code"] == "wrong_state"
    assert rig.status()["state"] == "READY"


def test_estop_works_in_ready_too(ready_rig: Rig):
    rig = ready_rig
    rig.ok("estop")
    assert rig.wait_state("FAULT")["fault"]["name"] == "ESTOP"


def test_a_subscriber_receives_telemetry_at_about_its_rate(ready_rig: Rig):
    rig = ready_rig
    sub = Client(rig.socket, timeout_s=10)
    try:
        assert sub.request("subscribe", rate_hz=50)["result"]["rate_hz"] == 50
        events = [sub.read() for _ in range(5)]
        rows = [row for e in events if e.get("event") == "telemetry" for row in e["rows"]]
        assert rows and set(rows[0]) >= {"t_s", "state", "r_m", "y_m", "ym_m", "u_v", "pose"}
        times = [row["t_s"] for row in rows]
        assert times == sorted(times)
        assert len(times) - 1 <= (times[-1] - times[0]) * 50 + 1  # decimated to 50 a second
    finally:
        sub.close()


def test_stewartctl_prints_status_for_people_and_json_for_scripts(ready_rig: Rig):
    rig = ready_rig
    human = subprocess.run([*CTL, "status"], env=rig.env, capture_output=True, text=True)
    assert human.returncode == 0 and "READY" in human.stdout and "leg" in human.stdout
    js = subprocess.run([*CTL, "--json", "status"], env=rig.env, capture_output=True, text=True)
    assert json.loads(js.stdout)["result"]["state"] == "READY"
    refused = subprocess.run([*CTL, "ack"], env=rig.env, capture_output=True, text=True)
    assert refused.returncode == 1 and "wrong_state" in refused.stderr


def _sigint_as_at_a_terminal() -> None:
    """SIGINT at its default: the tests may run with it ignored (a job that a non-interactive
    shell starts in the background does: CI's), and a child inherits that through exec."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_stewartctl_subscribe_prints_each_event_as_one_json_line_until_interrupted(
    ready_rig: Rig,
):
    rig = ready_rig
    sub = subprocess.Popen([*CTL, "subscribe", "--rate", "20"], env=rig.env, text=True,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           preexec_fn=_sigint_as_at_a_terminal)  # fmt: skip
    try:
        lines = [sub.stdout.readline() for _ in range(3)]
    finally:
        sub.send_signal(signal.SIGINT)
        _, err = sub.communicate(timeout=120)
    events = [json.loads(line) for line in lines]
    assert all(isinstance(e, dict) and "event" in e for e in events), lines
    rows = [row for e in events if e["event"] == "telemetry" for row in e["rows"]]
    assert rows and set(rows[0]) >= {"t_s", "state", "r_m", "y_m", "u_v"}
    assert sub.returncode == 130 and "Traceback" not in err, err


def test_a_second_daemon_on_the_same_rig_and_socket_refuses_to_start_naming_the_first(
    ready_rig: Rig,
):
    rig = ready_rig
    second = subprocess.run(
        [*CLI, "run", "--service", "--lockstep", "--config", SIM],
        env=rig.env, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert second.returncode == 2 and f"PID {rig.proc.pid}" in second.stderr
    assert rig.status()["state"] == "READY"
