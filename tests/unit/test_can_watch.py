"""The CAN node supervision keeps its nodes' verdict between changes: the same as a full scan."""

from __future__ import annotations

import random

from hal.base import Status
from hal.can import protocol as co
from hal.can.events import EventRing
from hal.can.watch import Watch

from canrig import can_params

PARAMS = can_params(heartbeat_period_s=0.02, heartbeat_timeout_s=0.05)
STATES = (co.OPERATIONAL,) * 12 + (co.BOOTUP, co.STOPPED, co.PRE_OPERATIONAL)
ERROR_FRAMES = (  # (CAN id flags, controller byte): protocol errors, passive, active, ...
    *[(co.CAN_ERR_PROT, 0)] * 3,
    (co.CAN_ERR_CRTL, co.CAN_ERR_CRTL_TX_PASSIVE),
    *[(co.CAN_ERR_CRTL, co.CAN_ERR_CRTL_ACTIVE)] * 2,
    (co.CAN_ERR_BUSOFF, 0),
    *[(co.CAN_ERR_RESTARTED, 0)] * 2,
)


class ScanningWatch(Watch):
    """The same supervision, its nodes scanned at every check."""

    def check(self, syncs: int) -> Status:
        self._rescan = True
        return super().check(syncs)


def _pair(fresh: list[bool]) -> tuple[Watch, Watch, EventRing, EventRing]:
    rings = EventRing(), EventRing()
    kept = Watch(PARAMS, 0.001, [0x281, 0x381], fresh, rings[0])
    scanned = ScanningWatch(PARAMS, 0.001, [0x281, 0x381], list(fresh), rings[1])
    return kept, scanned, *rings


def _random_event(rng: random.Random, syncs: int) -> tuple[str, tuple] | None:
    """One tick's frame or command as (method name, args), or None."""
    slot, roll = rng.randrange(2), rng.random()
    if roll < 0.04:  # sparse, so that verdicts are kept for long stretches
        return "heartbeat", (slot, bytes((rng.choice(STATES),)))
    if roll < 0.05:
        return "expect", (slot, rng.choice((co.OPERATIONAL, co.STOPPED)), syncs)
    if roll < 0.055:
        return "emcy", (slot, bytes((rng.choice((0, 0x10)), 0x32, 1)), syncs)
    if roll < 0.065:
        can_id, ctrl = rng.choice(ERROR_FRAMES)
        return "error_frame", (can_id, bytes((0, ctrl)), syncs)
    return None


def test_the_kept_verdict_equals_a_scan_at_every_check_through_random_traffic():
    """Heartbeats in every state, silences past the timeout, NMT commands, EMCY and its
    reset, error frames, lost TPDOs, and checks with no new SYNC or several."""
    rng = random.Random(20261218)
    kept, scanned, kept_events, scanned_events = _pair([False, False])
    syncs = 0
    for _ in range(50_000):
        syncs += rng.choice((0, 1, 1, 1, 1, 2))
        fresh = [rng.random() < 0.9, rng.random() < 0.9]
        event = _random_event(rng, syncs)
        for watch in (kept, scanned):
            watch._fresh[:] = fresh
            if event is not None:
                getattr(watch, event[0])(*event[1])
        assert kept.check(syncs) == scanned.check(syncs)
    assert kept_events.recent() == scanned_events.recent()
    assert len({kind for _, kind, *_ in kept_events.recent()}) >= 4  # verdicts did change


def _heard_operational(*watches: Watch) -> None:
    for watch in watches:
        watch.heartbeat(0, bytes((co.OPERATIONAL,)))
        watch.heartbeat(1, bytes((co.OPERATIONAL,)))
        watch._fresh[:] = [True, True]


def test_a_silent_node_is_lost_on_the_check_its_heartbeat_timeout_passes():
    kept, scanned, _, _ = _pair([True, True])
    _heard_operational(kept, scanned)
    first_timeout = None
    for tick in range(1, 60):
        kept._fresh[:] = scanned._fresh[:] = [True, True]
        status = kept.check(tick)
        assert status == scanned.check(tick)
        if status and first_timeout is None:
            first_timeout = tick
    assert first_timeout == 51  # 50 ms allowed at 1 kHz: the 51st tick without one


def test_an_error_frame_is_a_read_fault_at_the_next_check_only():
    kept, scanned, _, _ = _pair([True, True])
    _heard_operational(kept, scanned)
    statuses = []
    for tick in range(1, 5):
        for watch in (kept, scanned):
            watch._fresh[:] = [True, True]
            if tick == 2:
                watch.error_frame(co.CAN_ERR_PROT, bytes(8), tick)
        statuses.append((kept.check(tick), scanned.check(tick)))
    assert statuses == [(Status.OK,) * 2, (Status.READ_FAILED,) * 2, (Status.OK,) * 2,
                        (Status.OK,) * 2]  # fmt: skip


def test_a_started_node_not_operational_faults_when_its_grace_ends_until_it_is_stopped():
    """NMT start at SYNC 10; the node keeps saying pre-operational and sends nothing new;
    NMT stop at SYNC 70 makes its state what is expected again."""
    kept, scanned, _, _ = _pair([True, True])
    _heard_operational(kept, scanned)
    failed = {"kept": [], "scanned": []}
    for name, watch in (("kept", kept), ("scanned", scanned)):
        watch.heartbeat(1, bytes((co.PRE_OPERATIONAL,)))
        for tick in range(1, 80):
            if tick == 10:
                watch.expect(1, co.OPERATIONAL, tick)
            if tick == 70:
                watch.expect(1, co.STOPPED, tick)
            watch._fresh[:] = [True, True]
            if watch.check(tick) & Status.READ_FAILED:
                failed[name].append(tick)
    assert failed["kept"] == failed["scanned"] == list(range(61, 70))  # 50 SYNCs of grace
