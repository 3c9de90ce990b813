"""The CAN backend's events: four ints on the real-time path, words from the rig file's names."""

from __future__ import annotations

import array
import errno
import os

import can

from hal.can import events as ev
from hal.can.events import EventRing, describe, exception_code

from canrig import can_params

PARAMS = can_params()


def test_an_emcy_is_decoded_with_the_node_s_name_as_an_error():
    level, kind, text = describe(PARAMS, ev.K_EMCY, 2, 0x2310, 0x03)
    assert (level, kind) == ("error", "emcy")
    assert text == (
        "EMCY from node 2 (analog output module (CiA 401)): 0x2310 current, device output "
        "side (current), error register 0x03"
    )


def test_a_stale_tpdo_names_the_pdo_and_its_node():
    text = describe(PARAMS, ev.K_STALE, 0x281, 3, 0).text
    assert text == (
        "TPDO2 0x281 of node 1 (analog input module (CiA 401)) missing for 3 ticks "
        "(stale sensor data)"
    )


def test_recoveries_are_info_and_the_outputs_stopping_a_warning():
    assert describe(PARAMS, ev.K_EMCY_RESET, 1, 0, 0).level == "info"
    assert describe(PARAMS, ev.K_ACTIVE, 0x004, 0x40, 0).level == "info"
    assert describe(PARAMS, ev.K_OUTPUTS_STOPPED, 0, 0, 0).level == "warning"


def test_a_failed_send_names_the_frame_and_the_operating_system_s_error_text():
    cls, number = exception_code(BrokenPipeError(errno.EPIPE, "Broken pipe"), False)
    text = describe(PARAMS, ev.K_SEND, 0x302, cls, number).text
    assert text == (
        "send of RPDO2 0x302 of node 2 (analog output module (CiA 401)) failed: "
        f"{os.strerror(errno.EPIPE)} (OSError, errno {errno.EPIPE})"
    )


def test_a_failed_sync_or_nmt_send_names_that_frame():
    cls, number = exception_code(ConnectionResetError(errno.ECONNRESET, "reset"), False)
    assert describe(PARAMS, ev.K_SEND, 0x080, cls, number).text.startswith(
        "send of SYNC 0x080 failed: "
    )
    assert describe(PARAMS, ev.K_SEND, 0x000, cls, number).text.startswith("send of NMT failed")


def test_socketcan_s_error_code_is_its_errno_and_other_interfaces_codes_are_their_own():
    exc = can.CanOperationError("Failed to transmit", error_code=errno.ENOBUFS)
    cls, number = exception_code(exc, errno_codes=True)
    assert describe(PARAMS, ev.K_SEND, 0x202, cls, number).text.endswith(
        f"failed: {os.strerror(errno.ENOBUFS)} (CanOperationError, errno {errno.ENOBUFS})"
    )
    cls, number = exception_code(exc, errno_codes=False)
    assert describe(PARAMS, ev.K_SEND, 0x202, cls, number).text.endswith(
        f"failed: the interface refused the operation (CanOperationError, error code "
        f"{errno.ENOBUFS})"
    )


def test_a_python_can_error_without_errno_is_told_by_what_its_class_means():
    cls, number = exception_code(can.CanTimeoutError("Could not send"), False)
    assert describe(PARAMS, ev.K_SEND, 0x080, cls, number).text == (
        "send of SYNC 0x080 failed: the interface timed out (transmit queue full?) "
        "(CanTimeoutError)"
    )


def test_a_receive_wrapped_around_a_socket_error_carries_that_error_s_errno():
    try:
        try:
            raise ConnectionResetError(errno.ECONNRESET, "Connection reset by peer")
        except OSError as exc:
            raise can.CanError(f"Failed to receive: {exc}") from exc
    except can.CanError as wrapped:
        cls, number = exception_code(wrapped, False)
    assert describe(PARAMS, ev.K_RECV, 0, cls, number).text == (
        f"receive failed: {os.strerror(errno.ECONNRESET)} (CanError, errno {errno.ECONNRESET})"
    )


def test_a_node_not_in_the_map_is_named_by_its_id_and_an_unknown_kind_by_its_numbers():
    assert describe(PARAMS, ev.K_HEARTBEAT, 9, 400, 0).text.startswith("node 9: no heartbeat")
    assert describe(PARAMS, 99, 1, 2, 3) == ("warning", "event", "event 99 (1, 2, 3)")


def test_the_ring_hands_each_event_out_once_oldest_first_and_as_many_as_fit():
    ring, out = EventRing(), array.array("q", bytes(8 * 4 * 2))
    for k in range(3):
        ring.record(ev.K_STALE, 0x281 + k, 3, 0, sync=10 + k)
    assert ring.take_into(out) == 2
    assert list(out) == [ev.K_STALE, 0x281, 3, 0, ev.K_STALE, 0x282, 3, 0]
    assert ring.take_into(out) == 1
    assert list(out[:4]) == [ev.K_STALE, 0x283, 3, 0]
    assert ring.take_into(out) == 0
    assert [r[0] for r in ring.recent()] == [10, 11, 12]  # still kept for errors()


def test_events_overwritten_before_they_were_taken_are_skipped():
    ring, out = EventRing(), array.array("q", bytes(8 * 4 * 4))
    for k in range(ev.RING + 2):
        ring.record(ev.K_ERROR_FRAME, k, 0, 0, sync=k)
    assert ring.take_into(out) == 4
    assert out[1] == 2  # events 0 and 1 were overwritten
