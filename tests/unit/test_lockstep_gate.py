"""Lockstep's gate (controller/loop/gate.py, controller/companion/gate.py)."""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable

from controller.companion.commands import LoopCommands
from controller.companion.gate import IDLE_SPEED, LockstepGate
from controller.ipc.protocol import LoopState
from controller.loop.gate import GatedClock, pack_ticks, unpack_ticks


def _stopped_at(gate: LockstepGate, ran: int) -> None:
    gate.loop_ends[0].send_bytes(pack_ticks(ran))  # what GatedClock sends at its limit
    gate.take()


def test_a_waiting_loop_gets_the_held_commands_first_then_one_step_of_loop_time() -> None:
    heartbeat = [0]
    gate = LockstepGate(lambda: heartbeat[0], rate_hz=1000.0)
    limits = gate.loop_ends[1]
    _stopped_at(gate, 0)
    assert gate.waiting and gate.decided_hb() == 0
    order: list[str] = []
    gate.open(lambda: order.append("held commands into the ring"))
    assert order == ["held commands into the ring"]
    assert unpack_ticks(limits.recv_bytes()) == 100  # 0.1 s at 1 kHz
    assert not gate.waiting and gate.decided_hb() == 100  # decided now: after tick 100


def test_a_plan_step_that_ends_earlier_stops_the_loop_at_its_tick() -> None:
    heartbeat = [250]
    gate = LockstepGate(lambda: heartbeat[0], rate_hz=1000.0)
    limits = gate.loop_ends[1]
    _stopped_at(gate, 250)
    gate.stop_at(280)
    gate.open(lambda: None)
    assert unpack_ticks(limits.recv_bytes()) == 280
    heartbeat[0] = 280
    _stopped_at(gate, 280)
    gate.open(lambda: None)
    assert unpack_ticks(limits.recv_bytes()) == 380  # the stop was used once


def test_a_loop_with_nothing_to_do_runs_no_faster_than_idle_speed_times_the_wall_clock() -> None:
    now = [100.0]
    gate = LockstepGate(lambda: 0, rate_hz=1000.0, wall=lambda: now[0])
    limits = gate.loop_ends[1]
    steps = 0
    for ran in range(0, 100_000, 100):  # a READY loop stopping at each of its gates
        _stopped_at(gate, gate._ran + 100 if ran else 0)
        gate.open(lambda: None, idle=True)
        while gate.waiting:  # the companion's next polls, 1 ms apart
            now[0] += 0.001
            gate.open(lambda: None, idle=True)
        steps += 1
        limits.recv_bytes()
        if now[0] >= 110.0:
            break
    loop_s, wall_s = steps * 0.1, now[0] - 100.0
    assert loop_s <= IDLE_SPEED * wall_s + 0.1, f"{loop_s} s of loop time in {wall_s} s"
    assert loop_s >= 0.9 * IDLE_SPEED * wall_s  # and not slower


def test_a_waiting_loop_with_a_command_held_or_a_plan_step_due_runs_on_at_once() -> None:
    heartbeat = [0]
    gate = LockstepGate(lambda: heartbeat[0], rate_hz=1000.0, wall=lambda: 100.0)
    limits = gate.loop_ends[1]
    _stopped_at(gate, 0)
    gate.open(lambda: None, idle=True)  # the first look: at once
    limits.recv_bytes()
    heartbeat[0] = 100
    _stopped_at(gate, 100)
    gate.open(lambda: None, idle=False)  # a command held: at once
    assert not gate.waiting
    limits.recv_bytes()
    heartbeat[0] = 200
    _stopped_at(gate, 200)
    gate.stop_at(250)
    gate.open(lambda: None, idle=True)  # READY, but the run plan acts at 250
    assert not gate.waiting and unpack_ticks(limits.recv_bytes()) == 250
    heartbeat[0] = 250
    _stopped_at(gate, 250)
    gate.open(lambda: None, idle=True)  # READY with nothing due: waits its turn
    assert gate.waiting


def test_a_gated_clock_whose_companion_is_gone_runs_on() -> None:
    reached_r, reached_w = multiprocessing.Pipe(duplex=False)
    limits_r, limits_w = multiprocessing.Pipe(duplex=False)
    clock = GatedClock(reached_w, limits_r)
    limits_w.close()
    for k in range(5):
        clock.wait_until((k + 1) * 1_000_000)
    assert clock.ran == 5 and clock.now_ns() == 5_000_000
    assert unpack_ticks(reached_r.recv_bytes()) == 0  # it stopped once, at its first limit


class _Region:
    """The two words LoopCommands.open_gate reads of the shared region."""

    def __init__(self, state: LoopState) -> None:
        self.state_now = state

    def state(self) -> tuple[int, int]:
        return self.state_now, 0

    def estop_socket_pending(self) -> bool:
        return False


class _Gate:
    """Records the ``idle`` of each open."""

    def __init__(self) -> None:
        self.idle: list[bool] = []

    def open(self, flush: Callable[[], None], idle: bool = False) -> None:
        self.idle.append(idle)


def _paced(state: LoopState, **look: bool) -> bool:
    commands = LoopCommands(_Region(state), log=None, on_full=lambda why: None)  # type: ignore[arg-type]
    gate = _Gate()
    commands.use_gate(gate)  # type: ignore[arg-type]
    commands.open_gate(**look)
    return gate.idle == [True]


def test_an_engaged_or_faulted_loop_that_only_holds_is_paced_as_a_ready_one() -> None:
    """Flat out, an ENGAGED lockstep loop held a core (and the companion draining its rows
    much of the other) while a test or the console only looked at it."""
    assert _paced(LoopState.READY)
    assert _paced(LoopState.ENGAGED, at_rest=True)
    assert _paced(LoopState.FAULT, at_rest=True)


def test_a_loop_that_moves_or_has_an_estop_to_take_runs_flat_out() -> None:
    assert not _paced(LoopState.ENGAGED)  # a motion plays or is fed, a stream, commissioning
    assert not _paced(LoopState.FAULT)
    assert not _paced(LoopState.ENGAGING, at_rest=True)
    assert not _paced(LoopState.PARKING, at_rest=True)
    assert not _paced(LoopState.ENGAGED, at_rest=True, estop_asked=True)
    assert not _paced(LoopState.READY, estop_asked=True)
