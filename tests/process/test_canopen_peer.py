"""Issue 29: the CAN backend against a peer it did not write (CiA 401 modules on the
``canopen`` library, :mod:`controller.emulate.canopen_peer`), across processes on python-can's
``udp_multicast`` in a network namespace made for the test (no vcan needed; root needed).

The daemon runs ``config/can-udp.yaml`` (fast ramps); the peer reports its outputs on stdout
with the monotonic time, so a kill's time to null is the peer's own view.
"""

from __future__ import annotations

import json
import os
import signal
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from controller.bench.can_kill import (
    ROOT,
    Daemon,
    Kill,
    NotMovingError,
    Peer,
    consumer_time_s,
    netns,
    netns_problem,
    one_kill,
    parse_outputs,
    parse_stats,
    rig_copy,
)
from controller.companion.lock import lock_key
from controller.config.load import load
from controller.ipc.region import remove_stale

from canrig import short_park

pytestmark = pytest.mark.skipif(bool(netns_problem()), reason=netns_problem() or "ok")

# Judged on time (the null within the consumer time; a stall's TPDOs late, not stale): the
# Python peer must keep up with 1 kHz of frames, and beside another worker on two cores it
# falls behind by more than the guard's times, so `make test` runs these alone. The others
# (bring-up, the product check, the mapping, the pressures, no guard) judge what the bus
# carries, not when: they run in the parallel part (the peer and the loop are SCHED_FIFO).
serial = pytest.mark.serial


@pytest.fixture(scope="module")
def ns() -> Iterator[str]:
    with netns() as name:
        yield name


@pytest.fixture
def make_rig(tmp_path: Path) -> Iterator[Callable[..., Path]]:
    """``rig_copy`` of a multicast group of its own; after the test, the shared segments its
    killed daemons left removed (no later daemon of that rig will, and each is 45 MB)."""
    made: list[Path] = []

    def make(**can_keys: object) -> Path:
        made.append(rig_copy(tmp_path, **can_keys))
        return made[-1]

    yield make
    for path in made:
        remove_stale(lock_key(load(path)))


@pytest.fixture
def rig(make_rig: Callable[..., Path]) -> Path:
    """For the tests of what the bus carries: the loop without its spin before each deadline
    (``loop.spin_s: 0``; it held ~30 % of a core for nothing), and the short park."""
    path = make_rig()
    text = path.read_text().replace("\nloop:\n", "\nloop:\n  spin_s: 0.0\n", 1)
    assert "spin_s: 0.0" in text
    short_park(path, text)
    return path


@pytest.fixture(scope="module")
def kill_rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """One rig copy for the kill tests, their peer's; the last killed daemon's segment
    removed after (each daemon of the rig removes the one the daemon before it left)."""
    path = rig_copy(tmp_path_factory.mktemp("kills"))
    yield path
    remove_stale(lock_key(load(path)))


@pytest.fixture(scope="module")
def kill_ns() -> Iterator[str]:
    """The kill tests' namespace: on one ``lo`` every peer hears every multicast group (a
    socket bound to the port gets them all), and two peers answer one daemon's SDOs."""
    with netns() as name:
        yield name


@pytest.fixture(scope="module")
def kill_peer(kill_ns: str, kill_rig: Path) -> Iterator[Peer]:
    """One canopen peer for every kill test (its start-up is 0.2-0.3 CPU-s, 0.6-0.8 s at load
    25, of the serial part each): a killed host leaves the peer as a crash leaves a rig's
    nodes (outputs at their error values, node 2 out of Operational), and each daemon's open
    puts every node pre-operational and configures it again; a kill is timed from the lines
    after its daemon started. The kill tests come last in this file: the peer idles until the
    module ends (1.6 % of a core), and the starved peer's test does not run beside it."""
    peer = Peer(kill_ns, kill_rig)
    try:
        yield peer
    finally:
        peer.close()


def _notes(out: str) -> list[str]:
    return [json.loads(x)["text"] for x in out.splitlines() if '"event": "backend_note"' in x]


def test_bring_up_motion_and_park_against_the_canopen_peer_with_only_the_map_s_pdos(ns, rig):
    """The peer's EDS defaults enable TPDO1 (AI 7-8) and TPDO4 of node 1 and TPDO1 of node 2,
    synchronous: unless the backend disables them, the bus carries 5 TPDOs a SYNC, not 2."""
    peer = Peer(ns, rig, stats=100)
    try:
        daemon = Daemon(ns, rig, "--motion", "demo", "--duration", "1")
        assert peer.wait_outputs(False, 60.0, enable=True, alive=daemon.alive), "never engaged"
        code, out = daemon.wait(120)
        assert code in (0, 1), out
        assert out.strip().splitlines()[-1].endswith(f"valves null, exit {code}"), out
        assert peer.wait_outputs(True, 10.0, enable=False) is not None, peer.seen[-5:]
        stats = [parse_stats(x) for x in peer.seen if x.startswith("stats ")]
    finally:
        peer.close()
    assert stats, peer.seen
    assert set(stats[-1]["TPDO"]) == {0x281, 0x381}
    assert set(stats[-1]["RPDO"]) == {0x202, 0x302, 0x402}
    notes = _notes(out)
    assert any(n.startswith("node 2 (analog output module (CiA 401)): device type 0x000a0191 "
                            "(CiA 401), vendor id 0x00000000, product code 0x00040102")
               for n in notes), notes  # fmt: skip
    assert any("device name 'emulated CiA 401 analog input module, 8 x 16 bit'" in n
               for n in notes), notes  # a segmented SDO upload  # fmt: skip
    assert any("7 PDOs to disable do not exist on their node" in n for n in notes), notes


PRESSURE_MODULE = (
    "      - {node_id: 3, role: input, name: pressure input module (CiA 401), "
    f"eds: {ROOT / 'config' / 'eds' / 'cia401-ai16.eds'}, product_code: 0x00040103}}\n"
)


def _with_pressures(rig: Path, leg_force_max_n: float) -> None:
    """The rig copy with transducers: the peer's node 3 (16 analog inputs), twelve pressures
    in its TPDO1-3, and the leg-force rating."""
    text = rig.read_text().replace("    heartbeat_period_s:", PRESSURE_MODULE.rstrip("\n")
                                   + "\n    heartbeat_period_s:", 1)  # fmt: skip
    text = text.replace("safety:\n", f"safety:\n  leg_force_max_n: {leg_force_max_n}\n", 1)
    entries = "".join(f"      - {{cob_id: {0x183 + 0x100 * (k // 4):#x}, offset: {2 * (k % 4)}, "
                      f"index: 0x6401, subindex: {k + 1}}}\n" for k in range(12))  # fmt: skip
    text = text.rstrip("\n") + "\n    pressures:\n" + entries
    rig.write_text(text + "pressure:\n  transducers: true\n")


def test_the_canopen_peer_s_chamber_pressures_latch_leg_force_over_the_rating(ns, rig):
    """Node 3 of the peer (canopen LocalNode, its EDS) carries the plant's twelve chambers in
    the TPDOs the backend mapped by PdoMap.save (its TPDO4 disabled); on the two-chamber
    plant the platform's weight is in them, so a 1 kN rating, under the static leg load,
    latches LEG_FORCE before the rig engages: the enable never rises, the valves stay null."""
    _with_pressures(rig, 1000.0)
    peer = Peer(ns, rig, 5, "--fidelity", "nonlinear")
    try:
        code, out = Daemon(ns, rig, "--motion", "demo", "--duration", "1").wait(120)
        peer.wait_for(lambda line: line.startswith("stats "), 10.0)
        stats = [parse_stats(x) for x in peer.seen if x.startswith("stats ")]
    finally:
        peer.close()
    records = [json.loads(x) for x in out.splitlines() if x.startswith("{")]
    faults = [r for r in records if r.get("event") == "fault"]
    assert faults and faults[0].get("code") == "LEG_FORCE", out[-3000:]
    assert code != 0
    assert stats and set(stats[-1]["TPDO"]) == {0x281, 0x381, 0x183, 0x283, 0x383}, peer.seen
    outputs = [o for o in map(parse_outputs, peer.seen) if o is not None]
    assert outputs and all(o.safe and not o.enable for o in outputs), peer.seen


@pytest.fixture(scope="module")
def negative_null_rig(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """A rig copy whose first valve null is negative; the segment its daemons left removed."""
    path = rig_copy(tmp_path_factory.mktemp("negative-null"))
    path.write_text(path.read_text().replace("null_offset_v: [0.03,", "null_offset_v: [-0.27,"))
    assert load(path).valves.null_offset_v[0] == -0.27
    yield path
    remove_stale(lock_key(load(path)))


@pytest.fixture(scope="module")
def negative_null_peer(negative_null_rig: Path) -> Iterator[tuple[str, Peer]]:
    """(its namespace, the peer) on :func:`negative_null_rig`: one start for the test that it
    starts and the product check's daemon, which fails at its first SDO reads whatever the
    nulls (a namespace of its own: a peer hears every multicast group on its ``lo``)."""
    with netns() as name:
        peer = Peer(name, negative_null_rig)
        try:
            yield name, peer
        finally:
            peer.close()


def test_open_refuses_the_peer_when_its_product_is_not_the_rig_file_s(
    negative_null_rig, negative_null_peer, tmp_path
):
    ns, _ = negative_null_peer
    rig = tmp_path / "product.yaml"  # the peer's multicast group, another product code
    rig.write_text(
        negative_null_rig.read_text().replace(
            "product_code: 0x00040102", "product_code: 0x00040199"
        )
    )
    code, out = Daemon(ns, rig, "--motion", "none", "--duration", "1").wait(120)
    assert code != 0
    assert (
        "node 2 (analog output module (CiA 401)) reports product_code 0x00040102 "
        "(0x1018:02); the rig file expects 0x00040199 (hal.can.nodes[1].product_code)"
    ) in out


def test_the_peer_starts_on_a_rig_whose_first_valve_null_is_negative(negative_null_peer):
    """``--null-v -0.27,...`` was taken for an option: the peer exited, and Peer waited 30 s
    for a "ready" that never came, then the daemon's SDO read of node 1 timed out."""
    assert negative_null_peer[1].alive()


def test_a_device_whose_mapping_count_is_read_only_is_mapped_by_canopen_s_pdomap(ns, rig):
    """Some devices refuse a write of a mapping's number of entries (0x1A0x:00 read-only,
    0x06010002). canopen's PdoMap.save fills the fixed count with empty entries and goes on;
    the backend's own SDO sequence stopped at that write and open failed."""
    peer = Peer(ns, rig, 100, "--fixed-map-count")
    try:  # what open configured is judged: the daemon stays in READY (no engage, no park)
        daemon = Daemon(ns, rig, "--service")
        peer.wait_for(lambda line: line.startswith("stats "), 60.0, daemon.alive)
        daemon.proc.send_signal(signal.SIGTERM)
        _, out = daemon.wait(120)
        stats = [parse_stats(x) for x in peer.seen if x.startswith("stats ")]
    finally:
        peer.close()
    assert "refused SDO write" not in out, out[-2000:]
    assert any("SDO configuration done" in n for n in _notes(out)), out[-2000:]
    assert stats and set(stats[-1]["TPDO"]) == {0x281, 0x381}, peer.seen[-5:]


# How long the valves must stay where they were: 5 times the longest time the guard, had it
# been configured, would null them in (the consumer time, 0.2 s; the RPDO deadline is 0.1 s).
NO_GUARD_S = 1.0


def test_without_the_guard_a_killed_loop_leaves_the_valves_where_they_were(ns, make_rig):
    """What issue 29 saw: the peer honours only what the host configured. (The companion
    nulls the valves itself once it sees the loop gone, so the whole daemon is killed.)"""
    rig = make_rig(guard_outputs=False)
    assert load(rig).hal.params.guard_outputs is False
    for _ in range(3):
        try:
            dt = one_kill(ns, rig, "daemon", null_timeout_s=NO_GUARD_S).null_s
        except NotMovingError:
            continue  # faulted before motion on a loaded machine: start again
        except RuntimeError as exc:
            assert str(exc) == f"outputs not null {NO_GUARD_S:g} s after the kill of daemon"
            return
        pytest.fail(f"the valves went to null {dt:.3f} s after the kill with no guard configured")
    pytest.fail("the daemon never moved the valves in 3 starts")


STALLS, STALL_S = 8, 0.04  # 40 ms: under config/can-udp.yaml's stale_ticks (50 at 1 kHz)
STALL_EVERY_S = 0.25  # after each stall: 8 of them in the sine's first 2.3 s
SINE_S = "2.5"  # the stalls and a margin: its peak speed (78 mm/s) at 2 s, then a blend home
LOOP_STALL = 10  # ticks: a run in which the loop itself overran this long is not judged


def _starved_run(ns: str, rig: Path) -> tuple[int, str, int]:
    """The sine on the peer, stopped (SIGSTOP) for STALL_S at a time while the legs move:
    (exit code, the daemon's output, stalls made while it ran)."""
    peer = Peer(ns, rig)
    made = 0
    try:
        daemon = Daemon(ns, rig, "--motion", "sine_50mm_0.25hz", "--duration", SINE_S)
        if peer.wait_outputs(False, 60.0, enable=True, alive=daemon.alive):
            for _ in range(STALLS):
                if not daemon.alive():
                    break
                os.kill(peer.proc.pid, signal.SIGSTOP)
                time.sleep(STALL_S)  # the stall itself, not a wait for something
                os.kill(peer.proc.pid, signal.SIGCONT)
                made += 1
                peer.wait_for(lambda line: False, STALL_EVERY_S, daemon.alive)
        code, out = daemon.wait(120)
    finally:
        peer.close()
    return code, out, made


@serial
def test_a_starved_peer_is_a_late_tpdo_not_a_leg_s_tracking_error(ns, make_rig):
    """Issue 29: under load the emulated demo latched TRACKING_ERROR on a leg while the
    emulator was starved (its TPDOs held). With the tracking limit at 3 mm, 40 ms stalls of
    the peer at up to 78 mm/s put the held readings 3 mm behind: they are not judged, the
    stalls are logged as late TPDOs (or, where the loaded machine stretches one past 50
    ticks, the run ends on stale TPDOs, named), and no leg is blamed. Judged: a run with at
    least one late TPDO that either made every stall or ended on stale ones. A run with none
    late (the first stall already stale, or a fault before it), or in which the daemon's own
    loop overran 10 ticks or more (its stall, not the peer's), is run again, up to three times.

    Seen once in real time (a fresh clone at load 2, not reproduced since at load 13-28):
    TRACKING_ERROR 7 ticks after a stall. The way found: once samples are back, a TPDO one
    tick late (held 1, as a peer catching up after a stall sends them) cut the 40 ticks of
    grace to 1, and the leg was judged while the law still recovered from the stall. The
    grace is now the longest hold's (test_safety, failing on the old code)."""
    rig = make_rig()
    short_park(rig, rig.read_text().replace(  # the stalls are over by the park
        "tracking_error_max_m: 0.010",
        "tracking_error_max_m: 0.003\n  follow_separation_m: 0.002",  # under the tracking limit
    ))  # fmt: skip
    outs = []
    for _ in range(3):
        code, out, made = _starved_run(ns, rig)
        records = [json.loads(x) for x in out.splitlines() if x.startswith("{")]
        if any(r.get("event") == "overrun" and r.get("skipped", 0) >= LOOP_STALL for r in records):
            outs.append(f"the loop itself stalled >= {LOOP_STALL} ticks")
            continue  # the daemon's own stall, not the peer's: not what is judged here
        faults = [r for r in records if r.get("event") == "fault"]
        blamed = [f for f in faults if f.get("code") == "TRACKING_ERROR"]
        assert not blamed, [x for x in out.splitlines() if '"overrun"' in x or "late" in x][-8:]
        assert not blamed, blamed
        stale = "missing for 50 ticks (stale sensor data)" in out
        if "tpdo_late" in out and ((made == STALLS and code == 0) or (code != 0 and stale)):
            return  # the stalls said so: late TPDOs, or stale ones past stale_ticks
        outs.append(out.strip().splitlines()[-1] if out.strip() else "no output")
    pytest.fail("no run to judge in 3: " + " | ".join(outs))


def _kill(ns: str, rig: Path, target: str, peer: Peer) -> Kill:
    """SIGKILL of ``target`` while the valves move, until the peer's outputs are null with the
    enable low. A daemon that faults before the valves move (a loaded machine's stall trips a
    guard or a timeout) is started again, up to three times: the kill is what is judged."""
    why = ""
    for _ in range(3):
        try:
            return one_kill(ns, rig, target, peer=peer)
        except NotMovingError as exc:
            why = str(exc)
    pytest.fail(f"the daemon never moved the valves in 3 starts: {why}")


@serial
@pytest.mark.parametrize("target", ["loop", "daemon"])
def test_sigkill_of_the_host_nulls_the_valves_within_the_consumer_time(
    kill_ns, kill_rig, kill_peer, target
):
    assert _kill(kill_ns, kill_rig, target, kill_peer).null_s <= consumer_time_s(kill_rig)


@serial
def test_sigkill_of_the_companion_nulls_the_valves_within_the_consumer_time(
    kill_ns, kill_rig, kill_peer
):
    """Issue 29: the loop waited for ``getppid`` to change, which happens only once the kernel
    has torn the SIGKILLed companion down (0.2-0.7 s at load 10-14 here: 184-741 ms to null).
    The companion's pulse stops at once; the loop e-stops ``loop.companion_timeout_ms`` later."""
    kill = _kill(kill_ns, kill_rig, "companion", kill_peer)
    assert kill.null_s <= consumer_time_s(kill_rig), kill


@serial
def test_a_companion_that_runs_no_more_but_is_not_gone_has_its_valves_null_in_the_consumer_time(
    kill_ns, kill_rig, kill_peer
):
    """A SIGKILLed companion runs nothing, yet is its loop's parent until the kernel has torn
    it down: 0.2-0.7 s at load 10-14 (184-741 ms to null, issue 29), a few ms on an idle
    machine. SIGSTOP holds that state: the loop sees the pulse stop, not its parent gone (it
    drove the valves on for as long as the companion stayed stopped)."""
    why = ""
    for _ in range(3):
        try:
            kill = one_kill(kill_ns, kill_rig, "companion", null_timeout_s=5.0, sig=signal.SIGSTOP,
                            peer=kill_peer)  # fmt: skip
        except NotMovingError as exc:
            why = str(exc)
            continue
        assert kill.null_s <= consumer_time_s(kill_rig), kill
        return
    pytest.fail(f"the daemon never moved the valves in 3 starts: {why}")
