"""The CAN backend's words reach the operator: its events and its open-time notes, from the
loop process through the shared region to the companion's log and the fault's message.

The daemon runs in this process (``daemon.run``) with a loop process whose entry is
:func:`can_loop`: the real loop and CAN backend, with the emulated nodes in the loop process
on python-can's ``virtual`` bus (which does not cross processes), in lockstep.
"""

from __future__ import annotations

import json
import uuid
from pathlib import Path
from typing import Any

import pytest

from controller.companion import daemon
from controller.config.backend import make_backend
from controller.config.load import load
from controller.emulate.can import VirtualPeer, plant_for
from controller.ipc.protocol import EventCode, FaultCode, LoopState
from controller.ipc.region import Shared
from controller.loop.cycle import Loop
from hal.can import events as ev

from canrig import CAN_YAML, PumpClock, short_park

EMCY_NODE, EMCY_CODE, EMCY_REGISTER = 2, 0x2310, 0x03
EMCY_TEXT = (
    "EMCY from node 2 (analog output module (CiA 401)): 0x2310 current, device output side "
    "(current), error register 0x03"
)
EMCY_AFTER_TICKS = 200  # of ENGAGED


class EmcyClock(PumpClock):
    """Lockstep time that pumps the nodes; node 2 sends an EMCY once engaged a while."""

    def __init__(self, peer: VirtualPeer, shared: Shared) -> None:
        super().__init__(peer)
        self.shared, self.engaged_ticks = shared, 0

    def wait_until(self, deadline_ns: int) -> None:
        if self.shared.state()[0] == LoopState.ENGAGED:
            self.engaged_ticks += 1
            if self.engaged_ticks == EMCY_AFTER_TICKS:
                self.peer.emulator.emcy(EMCY_NODE, EMCY_CODE, EMCY_REGISTER)
        super().wait_until(deadline_ns)


def can_loop(config: Any, shared_name: str, lockstep: bool) -> int:
    """The loop process on a virtual CAN bus, the emulated nodes beside it (spawned child)."""
    return _run(config, shared_name, emcy=False)


def can_loop_emcy(config: Any, shared_name: str, lockstep: bool) -> int:
    """:func:`can_loop` whose node 2 sends an EMCY once engaged a while."""
    return _run(config, shared_name, emcy=True)


def _run(config: Any, shared_name: str, emcy: bool) -> int:
    shared = Shared.attach(shared_name)
    peer = VirtualPeer(config.hal.params, plant_for(config))
    clock = EmcyClock(peer, shared) if emcy else PumpClock(peer)
    with peer.serving():
        loop = Loop(config, make_backend(config), clock, shared=shared)
    shared.mark_started(False, True)
    shared.push_event(0, EventCode.LOOP_STARTED, 0, 0, config.loop.period_s)
    try:
        loop.run()
        code = loop.exit_code
    finally:
        loop.close()
        peer.close()
    shared.push_event(shared.tick(), EventCode.LOOP_EXIT, code, 0, 0.0)
    shared.mark_exited(code)
    shared.close()
    return int(code)


@pytest.fixture
def virtual_rig(tmp_path: Path) -> Path:
    """config/can.yaml on a fresh python-can virtual channel, ramping at the fastest speed
    allowed (0.1 m/s, not 0.02) to a park 30 mm below home, not 120: the lockstep park from
    home is ~500 ticks of the loop and the nodes, not 9400; these judge what reaches the log,
    not the park."""
    text = CAN_YAML.read_text()
    text = text.replace("interface: socketcan", "interface: virtual", 1)
    text = text.replace("channel: can0", f"channel: op-{uuid.uuid4().hex}", 1)
    rig = tmp_path / "can-virtual.yaml"
    short_park(rig, text)
    return rig


def test_the_loop_copies_the_backend_s_events_before_the_fault_they_cause(virtual_rig):
    config = load(virtual_rig)
    peer = VirtualPeer(config.hal.params, plant_for(config))
    with Shared.create(4096) as shared:
        with peer.serving():
            loop = Loop(config, make_backend(config), PumpClock(peer), shared=shared)
        try:
            loop.run_for(0.05)
            shared.drain_hal_events()
            loop.events()
            peer.emulator.emcy(EMCY_NODE, EMCY_CODE, EMCY_REGISTER)
            loop.run_for(0.01)
            hal = shared.drain_hal_events()
            faults = [e for e in loop.events() if e[1] == EventCode.FAULT]
            assert hal[0][1:] == (ev.K_EMCY, EMCY_NODE, EMCY_CODE, EMCY_REGISTER)
            assert faults[0][2] == FaultCode.HAL_READ
            assert hal[0][0] == faults[0][0]  # the same tick, pushed before the fault
            assert any("bus load at 1000 kbit/s" in m for m in shared.read_messages())
        finally:
            loop.close()
            peer.close()


def test_an_emcy_reaches_the_companion_s_log_and_the_fault_message_in_the_node_s_words(
    virtual_rig, capsys
):
    code = daemon.run(
        str(virtual_rig),
        motion="demo",
        lockstep=True,
        loop_main=f"{__name__}:can_loop_emcy",
        log_format="json",
        serve=False,
    )
    out = capsys.readouterr().out
    records = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    assert code == daemon.EXIT_FAULT, out
    hal = [r for r in records if r["event"] == "hal_event" and r["kind"] == "emcy"]
    assert [(r["level"], r["backend"], r["text"]) for r in hal] == [("error", "can", EMCY_TEXT)]
    fault = next(r for r in records if r["event"] == "fault")
    assert (fault["code"], fault["detail"]) == ("HAL_READ", EMCY_TEXT)
    assert fault["tick"] == hal[0]["tick"]
    assert f"result: FAULT HAL_READ: HAL read failed: {EMCY_TEXT}; valves null, exit 1" in out


def test_what_the_backend_found_at_open_is_logged_at_start_up(virtual_rig, capsys):
    code = daemon.run(
        str(virtual_rig),
        motion="step_10mm",
        duration_s=0.2,
        lockstep=True,
        loop_main=f"{__name__}:can_loop",
        log_format="json",
        serve=False,
    )
    records = [json.loads(x) for x in capsys.readouterr().out.splitlines() if x.startswith("{")]
    notes = [r["text"] for r in records if r["event"] == "backend_note"]
    assert code == daemon.EXIT_OK
    assert any(t.startswith("bus load at 1000 kbit/s and 1000 Hz: 49 % nominal") for t in notes)
    assert any(t.startswith("SDO configuration done:") for t in notes)
    first_note = next(k for k, r in enumerate(records) if r["event"] == "backend_note")
    ready = next(k for k, r in enumerate(records) if r["event"] == "ready")
    assert first_note < ready
