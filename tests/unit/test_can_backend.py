"""The CAN backend against emulated CANopen nodes on python-can's virtual bus, in lockstep."""

from __future__ import annotations

import array
import errno
import tracemalloc
from collections.abc import Iterator

import can
import numpy as np
import pytest

from controller.emulate.can import VirtualPeer, plant_for
from hal.base import EVENT_WORDS, HalInitializationError, Status
from hal.can import CanBackend, setup
from hal.can import protocol as co
from hal.can.events import K_EMCY, K_OUTPUTS_STOPPED, K_SEND, frame_name

from canrig import CONFIG, NULL_V, RIG, CanRig, can_params, open_can_rig

AI_LSB_V = 10.0 / 32767
INPUT_NODE, OUTPUT_NODE = 1, 2


@pytest.fixture
def rig() -> Iterator[CanRig]:
    r = open_can_rig()
    yield r
    r.close()


def _sim_volts(r: CanRig) -> np.ndarray:
    out = np.zeros(6)
    r.sim.read(out)
    return out


# ---- lifecycle -----------------------------------------------------------------------------


def test_open_writes_the_pdo_configuration_by_sdo_and_starts_only_the_input_nodes():
    r = open_can_rig(enable=False)
    try:
        written = [(n, i, s, v) for n, i, s, _, v in r.backend.sdo_plan()]
        assert r.emulator.sdo_log == [(n, i, s, v & 0xFFFFFFFF) for n, i, s, v in written]
        assert r.emulator.nodes[INPUT_NODE].objects[(0x1801, 2)] == 1  # synchronous TPDO2
        assert r.emulator.nodes[INPUT_NODE].objects[(0x1A01, 1)] == 0x64010110  # AI 1, 16 bit
        assert r.emulator.state(INPUT_NODE) == co.OPERATIONAL
        assert r.emulator.state(OUTPUT_NODE) == co.PRE_OPERATIONAL
    finally:
        r.close()


def test_enable_starts_the_output_nodes_with_the_next_tick_and_disable_stops_them(rig):
    assert rig.emulator.state(OUTPUT_NODE) == co.PRE_OPERATIONAL
    rig.tick()
    assert rig.emulator.state(OUTPUT_NODE) == co.OPERATIONAL
    rig.backend.disable()
    rig.peer.pump()
    assert rig.emulator.state(OUTPUT_NODE) == co.STOPPED
    assert rig.emulator.state(INPUT_NODE) == co.OPERATIONAL


def test_close_stops_every_node():
    r = open_can_rig()
    r.backend.close()
    r.peer.pump()
    assert {n.state for n in r.emulator.nodes.values()} == {co.STOPPED}
    r.peer.close()


def test_before_enable_the_valves_get_their_null_and_write_says_not_enabled():
    r = open_can_rig(enable=False)
    try:
        _, write = r.tick(NULL_V + 2.0)
        assert write == Status.NOT_ENABLED
        assert r.emulator.valve_v == pytest.approx(list(NULL_V))
    finally:
        r.close()


def test_an_unknown_interface_is_an_initialisation_error_naming_it():
    backend = CanBackend(can_params(interface="no_such_can"), RIG)
    with pytest.raises(HalInitializationError, match="interface 'no_such_can'"):
        backend.open()


def test_open_names_the_node_that_does_not_answer_its_sdo():
    params = can_params(sdo_timeout_s=0.2)
    peer = VirtualPeer(params, plant_for(CONFIG))
    peer.emulator.silence(OUTPUT_NODE)
    backend = CanBackend(params, RIG)
    with peer.serving(), pytest.raises(HalInitializationError, match=r"node 2 .* did not answer"):
        backend.open()
    peer.close()


def test_open_reports_an_sdo_the_device_refuses_with_the_abort_reason():
    params = can_params()
    peer = VirtualPeer(params, plant_for(CONFIG))
    peer.emulator.refuse[(OUTPUT_NODE, 0x1017, 0)] = 0x06010002
    backend = CanBackend(params, RIG)
    with peer.serving(), pytest.raises(HalInitializationError, match="read-only object"):
        backend.open()
    peer.close()


def test_open_without_sdo_configuration_still_needs_a_tpdo_from_every_input():
    """The wait for the first TPDOs 0.3 s, not the default 1 s, of which all was waited out:
    one dropped TPDO is missing either way. The nodes answer from a thread of this process,
    which a loaded machine can starve past that: TPDO1 may be named missing beside TPDO3."""
    params = can_params(configure_pdos=False, sdo_writes=(), open_timeout_s=0.3)
    peer = VirtualPeer(params, plant_for(CONFIG))
    peer.emulator.drop(0x381, 1000)
    backend = CanBackend(params, RIG)
    missing = r"no (TPDO1 0x281 of node 1 \([^)]*\)\), )?TPDO3 0x381 of node 1 \(.* within 0\.3 s"
    with peer.serving(), pytest.raises(HalInitializationError, match=missing):
        backend.open()
    peer.close()


def test_a_send_that_fails_during_open_is_an_initialisation_error():
    params = can_params()
    peer = VirtualPeer(params, plant_for(CONFIG), rx_queue_size=1)
    peer.emulator.stall()
    backend = CanBackend(params, RIG)
    with pytest.raises(HalInitializationError, match="open failed on the bus: Could not send"):
        backend.open()
    assert backend.bus is None
    peer.close()


def test_open_refuses_traffic_the_bus_cannot_carry():
    backend = CanBackend(can_params(preset="cia408_406", bitrate=500_000), RIG)
    with pytest.raises(HalInitializationError, match=r"needs 18\d % of 500000 bit/s"):
        backend.open()


# ---- the synchronous cycle -------------------------------------------------------------------


def test_read_returns_the_volts_the_sensors_sampled_at_the_last_sync(rig):
    sampled = _sim_volts(rig)  # what the input node samples at the next SYNC
    rig.tick(NULL_V + 1.0)
    assert rig.backend.read(rig.volts) == Status.OK
    assert rig.volts == pytest.approx(sampled, abs=AI_LSB_V)


def test_sensor_values_are_one_tick_older_than_the_plant(rig):
    drive = NULL_V + 3.0
    rig.ticks(20, drive)
    truth_before_last_step = None
    for _ in range(5):
        truth_before_last_step = _sim_volts(rig)
        rig.tick(drive)
    assert rig.backend.read(rig.volts) == Status.OK
    assert rig.volts == pytest.approx(truth_before_last_step, abs=AI_LSB_V)
    assert rig.volts != pytest.approx(_sim_volts(rig), abs=AI_LSB_V)


def test_the_valves_get_the_commanded_volts_at_the_sync_after_the_write(rig):
    command = NULL_V + np.array([1.0, -2.0, 3.0, -4.0, 5.0, -6.0])
    read, write = rig.tick(command)
    assert (read, write) == (Status.OK, Status.OK)
    assert rig.emulator.valve_v == pytest.approx(list(command), abs=AI_LSB_V)
    assert rig.sim.valve_command_v == pytest.approx(list(command - NULL_V), abs=AI_LSB_V)


def test_commands_beyond_the_counts_saturate_and_not_a_number_is_null(rig):
    rig.tick(np.array([50.0, -50.0, np.nan, 0.0, 0.0, 0.0]))
    assert rig.emulator.valve_v[:3] == pytest.approx([10.0, -10.0003, NULL_V[2]], abs=1e-3)


def test_real_time_calls_keep_no_memory(rig):
    """python-can allocates each received Message; the backend must drop it within the call."""
    command = NULL_V + 0.5

    def ticks(count: int) -> None:
        for _ in range(count):
            rig.backend.read(rig.volts)
            rig.backend.write(command)
            rig.peer.pump()

    ticks(1500)  # the virtual bus and the emulator settle within ~1000 ticks (not traced: 5x)
    tracemalloc.start()
    try:
        ticks(200)
        before, _ = tracemalloc.get_traced_memory()
        ticks(500)  # one Message kept a tick would be >= 50 kB; a float alone 12 kB
        after, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert after - before < 2048


def test_real_time_calls_on_a_broken_bus_return_flags_and_never_raise(rig):
    rig.backend.bus.shutdown()
    assert rig.backend.read(rig.volts) & Status.READ_FAILED
    assert rig.backend.write(NULL_V) & Status.WRITE_FAILED
    assert "Cannot operate on a closed bus" in rig.backend.last_error()


# ---- faults ------------------------------------------------------------------------------------


def test_a_lost_tpdo_holds_the_last_value_and_is_no_fault(rig):
    rig.emulator.drop(0x281, 1)
    results = rig.ticks(5)
    assert all(r == (Status.OK, Status.OK) for r in results)


def test_a_lost_tpdo_s_channels_count_as_held_until_its_next_frame(rig):
    rig.ticks(2)
    rig.emulator.drop(0x281, 2)
    held = []
    for _ in range(4):
        rig.tick()
        held.append(list(rig.backend.held_reads))
    legs_of_tpdo2 = [1, 1, 1, 1, 0, 0]
    assert held == [[0] * 6, legs_of_tpdo2, [2 * n for n in legs_of_tpdo2], [0] * 6]


def test_a_tpdo_missing_for_stale_ticks_is_a_timeout_naming_it(rig):
    rig.emulator.drop(0x281, 3)
    reads = [read for read, _ in rig.ticks(5)]
    assert reads[:3] == [Status.OK] * 3  # the frame of SYNC k is read at tick k + 1
    assert reads[3] == Status.TIMEOUT
    assert "TPDO2 0x281 of node 1 (analog input module (CiA 401)) missing for 3 ticks" in (
        rig.backend.last_error()
    )
    assert reads[4] == Status.OK


def test_a_late_tpdo_is_no_fault_and_the_newest_value_wins(rig):
    rig.ticks(3, NULL_V + 4.0)
    rig.emulator.delay(0x281, 2)
    reads = [read for read, _ in rig.ticks(3, NULL_V + 4.0)]
    assert reads == [Status.OK] * 3
    sampled = _sim_volts(rig)
    rig.tick(NULL_V + 4.0)
    rig.backend.read(rig.volts)
    assert rig.volts[:4] == pytest.approx(sampled[:4], abs=AI_LSB_V)


def test_a_silent_node_is_a_stale_tpdo_then_a_lost_heartbeat():
    r = open_can_rig(heartbeat_timeout_s=0.02, heartbeat_period_s=0.01)
    try:
        r.ticks(30)
        r.emulator.silence(INPUT_NODE)
        reads = [read for read, _ in r.ticks(30)]
        assert reads[4] == Status.TIMEOUT
        assert all(reads[k] == Status.TIMEOUT for k in range(4, 30))
        text = "\n".join(r.backend.errors())
        assert "missing for 3 ticks" in text
        assert "node 1 (analog input module (CiA 401)): no heartbeat" in text
    finally:
        r.close()


def test_a_silent_output_node_is_a_lost_heartbeat():
    r = open_can_rig(heartbeat_timeout_s=0.02, heartbeat_period_s=0.01)
    try:
        r.emulator.silence(OUTPUT_NODE)
        reads = [read for read, _ in r.ticks(40)]
        assert reads[-1] & Status.TIMEOUT
        assert "node 2 (analog output module (CiA 401)): no heartbeat" in r.backend.last_error()
    finally:
        r.close()


def test_an_emcy_is_a_read_fault_with_its_decoded_text_until_the_error_reset(rig):
    rig.emulator.emcy(OUTPUT_NODE, 0x2310, 0x03)
    assert rig.tick(NULL_V)[0] == Status.READ_FAILED
    assert rig.backend.last_error().endswith(
        "EMCY from node 2 (analog output module (CiA 401)): 0x2310 current, device output "
        "side (current), error register 0x03"
    )
    assert rig.tick()[0] == Status.READ_FAILED
    rig.emulator.emcy(OUTPUT_NODE, 0x0000, 0x00)
    rig.tick()
    assert rig.tick()[0] == Status.OK


def test_on_a_fault_the_valves_get_null_then_the_outputs_stop(rig):
    drive = NULL_V + 2.0
    rig.tick(drive)
    rig.emulator.emcy(INPUT_NODE, 0x5000)
    read, write = rig.tick(drive)
    assert read == Status.READ_FAILED and write == Status.WRITE_FAILED
    assert rig.emulator.valve_v == pytest.approx(list(NULL_V), abs=AI_LSB_V)
    assert rig.emulator.state(OUTPUT_NODE) == co.STOPPED


def test_outputs_stopped_by_a_fault_stay_stopped_once_it_clears_until_the_loop_drives_again(rig):
    """Issue 29: no NMT start one tick after the cause went, before the acknowledgment; the
    loop's hydraulic enable after it (set_safety_output) starts them."""
    drive = NULL_V + 2.0
    rig.emulator.emcy(INPUT_NODE, 0x5000)
    rig.tick(drive)
    rig.emulator.emcy(INPUT_NODE, 0)
    assert rig.tick(drive)[1] == Status.WRITE_FAILED  # off null to stopped outputs
    assert rig.ticks(20, NULL_V)[-1] == (Status.OK, Status.OK)
    assert rig.emulator.state(OUTPUT_NODE) == co.STOPPED
    assert rig.backend.set_safety_output(True) == Status.OK
    assert rig.tick(drive) == (Status.OK, Status.OK)
    assert rig.emulator.state(OUTPUT_NODE) == co.OPERATIONAL
    assert rig.emulator.safety_output is True
    rig.tick(drive)
    assert rig.emulator.valve_v == pytest.approx(list(drive), abs=AI_LSB_V)


def test_bus_off_is_a_read_fault_until_the_controller_restarts(rig):
    rig.emulator.bus_off()
    reads = [read for read, _ in rig.ticks(5)]
    assert reads[0] == Status.READ_FAILED
    assert reads[-1] == Status.READ_FAILED | Status.TIMEOUT  # and nothing arrives
    assert any("bus-off" in e for e in rig.backend.errors())
    rig.emulator.restart()
    rig.ticks(2)
    assert rig.tick() == (Status.OK, Status.OK)


def test_error_passive_is_a_read_fault_until_error_active(rig):
    rig.emulator.error_passive()
    assert rig.tick()[0] == Status.READ_FAILED
    assert "error-passive" in rig.backend.last_error()
    assert rig.tick()[0] == Status.READ_FAILED
    rig.peer.bus.send(
        can.Message(arbitration_id=co.CAN_ERR_CRTL, is_error_frame=True,
                    data=bytes((0, co.CAN_ERR_CRTL_ACTIVE, 0, 0, 0, 0, 0, 0)))
    )  # fmt: skip
    rig.tick()
    assert rig.tick()[0] == Status.OK


class _TimeoutSpy:
    """The bus, with every timeout the backend passes to ``recv`` and ``send`` noted."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus, self.timeouts = bus, []

    def recv(self, timeout: float | None = None) -> can.Message | None:
        self.timeouts.append(("recv", timeout))
        return self.bus.recv(timeout)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.timeouts.append(("send", timeout))
        self.bus.send(msg, timeout)


def test_a_tick_s_receives_and_sends_never_wait(rig):
    spy = _TimeoutSpy(rig.backend.bus)
    rig.backend.bus = spy
    try:
        rig.ticks(20)
        rig.emulator.emcy(OUTPUT_NODE, 0x2310, 0x03)  # a fault's NMT stop is sent in the tick too
        rig.ticks(5)
    finally:
        rig.backend.bus = spy.bus
    assert {kind for kind, _ in spy.timeouts} == {"recv", "send"}
    assert {timeout for _, timeout in spy.timeouts} == {0.0}


class _CorkSpy:
    """Stands in for :class:`hal.can.setup.Cork`: notes hold, release and the frames sent
    between them; ``release`` raises where asked (a socket that broke)."""

    def __init__(self, bus: can.BusABC, release_fails: bool = False) -> None:
        self.bus, self.calls, self.release_fails = bus, [], release_fails

    def hold(self) -> None:
        self.calls.append("hold")

    def release(self) -> None:
        self.calls.append("release")
        if self.release_fails:
            raise BrokenPipeError(errno.EPIPE, "Broken pipe")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.calls.append(msg.arbitration_id)
        self.bus.send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self.bus.recv(timeout)


def test_a_cork_holds_a_tick_s_rpdos_then_sync_and_releases_after_sync(rig):
    rig.tick()  # the outputs' NMT start and the backend's heartbeat
    spy = _CorkSpy(rig.backend.bus)
    rig.backend._cycle.cork, rig.backend.bus = spy, spy
    try:
        assert rig.ticks(10) == [(Status.OK, Status.OK)] * 10
    finally:
        rig.backend.bus = spy.bus
    assert spy.calls[:6] == ["hold", 0x202, 0x302, 0x402, 0x080, "release"]
    assert spy.calls[-7:] == ["hold", 0x202, 0x302, 0x402, 0x080, 0x77F, "release"]


def test_a_cork_that_cannot_release_is_a_failed_send_of_sync(rig):
    rig.backend._cycle.cork = _CorkSpy(rig.backend.bus, release_fails=True)
    _, write = rig.tick()
    assert write & Status.WRITE_FAILED
    assert "send of SYNC 0x080 failed: Broken pipe" in rig.backend.last_error()


def test_a_send_that_fails_still_releases_the_cork():
    r = open_can_rig()
    spy = _CorkSpy(r.backend.bus)
    r.backend._cycle.cork = spy
    try:
        r.emulator.stall()
        writes = [write for _, write in (r.tick() for _ in range(400))]
        assert writes[-1] & Status.WRITE_FAILED
        assert spy.calls.count("hold") == spy.calls.count("release") == 400
    finally:
        r.emulator.stall(False)
        r.close()


def test_only_a_socketcand_bus_with_tcp_tune_gets_a_cork(rig):
    assert setup.cork(rig.backend.bus, rig.backend.params) is None  # python-can's virtual bus
    assert rig.backend._cycle.cork is None


def test_a_failed_send_is_a_write_fault_with_the_interface_s_reason():
    r = open_can_rig()
    try:
        r.emulator.stall()
        writes = [write for _, write in (r.tick() for _ in range(400))]
        assert writes[0] == Status.OK
        assert writes[-1] & Status.WRITE_FAILED
        assert "Could not send message to one or more recipients" in r.backend.last_error()
    finally:
        r.emulator.stall(False)
        r.close()


def test_a_failed_send_reaches_the_companion_as_ints_that_name_the_frame_in_words():
    r = open_can_rig()
    out = array.array("q", bytes(8 * EVENT_WORDS * 64))
    try:
        r.backend.take_events(out)
        r.emulator.stall()
        for _ in range(400):
            r.tick()
        n = r.backend.take_events(out)
        sends = [out[k : k + 4] for k in range(0, EVENT_WORDS * n, EVENT_WORDS)]
        kind, cob, code, number = next(e for e in sends if e[0] == K_SEND)
        text = CanBackend.event_text(r.backend.params, kind, cob, code, number).text
        assert text == (
            f"send of {frame_name(r.backend.params, cob)} failed: the interface refused the "
            "operation (CanOperationError)"
        )
        assert text.startswith("send of RPDO1 0x202 of node 2 (analog output module (CiA 401))")
    finally:
        r.emulator.stall(False)
        r.close()


def test_a_node_that_reboots_is_a_fault(rig):
    reset = can.Message(arbitration_id=0, is_extended_id=False, data=bytes((co.NMT_RESET_NODE, 1)))
    rig.emulator.handle(reset, rig.peer.now_s)
    reads = [read for read, _ in rig.ticks(3)]
    assert reads[1] & Status.READ_FAILED
    assert "node 1 (analog input module (CiA 401)) rebooted" in "\n".join(rig.backend.errors())


# ---- the safety output -----------------------------------------------------------------------


def test_the_safety_output_is_low_until_set_and_goes_with_the_next_rpdos(rig):
    rig.tick()
    assert rig.emulator.safety_output is False
    assert rig.backend.set_safety_output(True) == Status.OK
    rig.tick()
    assert rig.emulator.safety_output is True
    rig.backend.set_safety_output(False)
    rig.tick()
    assert rig.emulator.safety_output is False


def test_the_safety_output_cannot_be_set_before_enable_and_drops_at_disable():
    r = open_can_rig(enable=False)
    try:
        assert r.backend.set_safety_output(True) == Status.NOT_ENABLED
        r.tick()
        assert r.emulator.safety_output is False
        r.backend.enable()
        r.backend.set_safety_output(True)
        r.tick()
        assert r.emulator.safety_output is True
        r.backend.disable()
        r.peer.pump()
        assert r.emulator.safety_output is False
    finally:
        r.close()


def test_the_safety_output_drops_on_a_fault(rig):
    rig.backend.set_safety_output(True)
    rig.tick()
    rig.emulator.emcy(INPUT_NODE, 0x4210)
    rig.tick()
    assert rig.emulator.safety_output is False
    assert rig.backend.set_safety_output(True) == Status.WRITE_FAILED


# ---- bus load ------------------------------------------------------------------------------


def test_bus_load_of_the_cia401_preset_counts_sync_five_pdos_and_three_heartbeats():
    load = CanBackend(can_params(), RIG).bus_load()
    frames = [0, 8, 4, 1, 8, 4]  # SYNC, TPDO2, TPDO3, RPDO1 (enable), RPDO2, RPDO3
    bits_per_ms = sum(47 + 8 * n for n in frames)
    heartbeats_per_s = 2 * 55 / 0.1 + 55 / 0.01  # the nodes' and the backend's own
    assert load.frames_per_tick == 6
    assert load.nominal == pytest.approx((bits_per_ms * 1000 + heartbeats_per_s) / 1e6)
    assert 0.45 < load.nominal < load.worst < 0.6


def test_bus_load_of_the_cia408_406_preset_fits_only_nominally_at_1_khz():
    load = CanBackend(can_params(preset="cia408_406"), RIG).bus_load()
    bits_per_ms = 47 + 6 * (47 + 16) + 6 * (47 + 32)
    assert load.frames_per_tick == 13
    assert load.nominal == pytest.approx((bits_per_ms * 1000 + 12 * 55 / 0.1 + 55 / 0.01) / 1e6)
    assert load.nominal < 1.0 < load.worst


# ---- what reaches the operator -------------------------------------------------------------


def test_the_events_are_taken_once_as_ints_and_decode_to_the_same_words(rig):
    out = array.array("q", bytes(8 * EVENT_WORDS * 16))
    rig.backend.take_events(out)  # whatever open recorded
    rig.emulator.emcy(OUTPUT_NODE, 0x2310, 0x03)
    rig.tick()
    assert rig.backend.take_events(out) == 2  # the EMCY, then the fault's NMT stop
    assert list(out[:8]) == [K_EMCY, OUTPUT_NODE, 0x2310, 0x03, K_OUTPUTS_STOPPED, 0, 0, 0]
    words = CanBackend.event_text(rig.backend.params, *out[:4])
    assert words.level == "error"
    assert rig.backend.last_error().endswith(words.text)
    assert rig.backend.take_events(out) == 0


def test_open_notes_the_bus_load_at_the_configured_bitrate_and_the_sdo_configuration(rig):
    notes = rig.backend.notes()
    texts = [text for _, text in notes]
    assert rig.backend.bus_load().text() in texts
    assert "bus load at 1000 kbit/s" in rig.backend.bus_load().text()
    writes = len(rig.backend.sdo_plan())
    assert f"SDO configuration done: {writes} writes acknowledged by node 1, 2" in "\n".join(texts)
    assert {level for level, _ in notes} == {"info"}


def test_a_preset_over_the_worst_case_load_notes_a_warning():
    r = open_can_rig(preset="cia408_406")
    try:
        warnings = [text for level, text in r.backend.notes() if level == "warning"]
        assert warnings == ["worst-case bus load over 100 %: frames may be late"]
    finally:
        r.close()
