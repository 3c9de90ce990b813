"""The command socket's wire format: what is accepted, what is refused and how it says so."""

from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.companion.requests import (
    COMMANDS,
    ERROR_CODES,
    ProtocolError,
    Request,
    encode,
    parse_request,
)


def line(**fields: object) -> bytes:
    return json.dumps({"v": 1, **fields}).encode()


def refused(raw: bytes) -> ProtocolError:
    with pytest.raises(ProtocolError) as info:
        parse_request(raw)
    return info.value


def test_a_well_formed_request_keeps_its_id_command_and_arguments():
    request = parse_request(line(id="a1", cmd="play", motion="demo"))
    assert request == Request("play", "a1", {"motion": "demo"})


def test_garbage_is_bad_json():
    assert refused(b"{nope").code == "bad_json"
    assert refused(b"\xff\xfe").code == "bad_json"
    assert refused(b"[1, 2]").code == "bad_json"


def test_a_duplicate_key_is_refused_so_status_cannot_hide_an_estop():
    """Issue 25 §5: ``{"cmd":"status","cmd":"estop"}`` e-stopped (json keeps the last key)."""
    error = refused(b'{"v": 1, "cmd": "status", "cmd": "estop"}')
    assert error.code == "bad_json" and 'duplicate key "cmd"' in error.message
    nested = refused(b'{"v": 1, "cmd": "set_gains", "gains": {"kp_v_per_m": 1, "kp_v_per_m": 2}}')
    assert nested.code == "bad_json"


def test_nan_and_infinity_are_not_json():
    assert refused(b'{"v": 1, "cmd": "subscribe", "rate_hz": NaN}').code == "bad_json"


def test_a_missing_or_other_version_is_refused_naming_the_version():
    assert "'v'" in refused(json.dumps({"cmd": "status"}).encode()).message
    error = refused(json.dumps({"v": 2, "cmd": "status", "id": 7}).encode())
    assert (error.code, error.id) == ("bad_version", 7)
    assert "v1" in error.message


def test_an_unknown_command_lists_the_known_ones():
    error = refused(line(cmd="launch"))
    assert error.code == "unknown_command"
    assert "launch" in error.message and "engage" in error.message


def test_an_unknown_field_is_named_with_the_allowed_ones():
    error = refused(line(cmd="play", motion="demo", speed=2))
    assert error.code == "bad_request"
    assert "'speed'" in error.message and "motion" in error.message


def test_a_missing_argument_is_named():
    error = refused(line(cmd="play"))
    assert (error.code, "'motion'" in error.message) == ("bad_request", True)


def test_wrong_types_are_bad_requests():
    assert refused(line(cmd="stream", enable="yes")).code == "bad_request"
    assert refused(line(cmd="subscribe", rate_hz=True)).code == "bad_request"
    assert refused(line(cmd="set_gains", gains={"kp_v_per_m": "high"})).code == "bad_request"


def test_values_out_of_range_are_out_of_range():
    assert refused(line(cmd="subscribe", rate_hz=-1)).code == "out_of_range"
    assert refused(line(cmd="set_gains", law="bangbang", gains={"k": 1})).code == "out_of_range"
    assert refused(line(cmd="record", action="pause")).code == "out_of_range"
    assert refused(line(cmd="play", motion="x" * 5000)).code == "out_of_range"


def test_record_start_needs_a_file():
    assert "file" in refused(line(cmd="record", action="start")).message


def test_an_id_that_is_not_a_scalar_is_refused_and_not_echoed():
    error = refused(line(cmd="status", id=[1, 2]))
    assert (error.code, error.id) == ("bad_request", None)


def test_nesting_too_deep_is_bad_json_not_a_crash():
    assert refused(b"[" * 100000 + b"]" * 100000).code == "bad_json"


def test_replies_never_carry_nan():
    assert json.loads(encode({"x": float("nan"), "y": [float("inf"), 1.0]})) == {
        "x": None,
        "y": [None, 1.0],
    }


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=12,
)
requests_ish = st.fixed_dictionaries(
    {},
    optional={
        "v": st.sampled_from([1, 2, "1", None, True, 1.0]),
        "cmd": st.sampled_from([*COMMANDS, "nope", 3]) | st.text(max_size=8),
        "id": json_values,
        "motion": json_values,
        "enable": json_values,
        "rate_hz": json_values,
        "action": st.sampled_from(["start", "stop", "list"]) | json_values,
        "file": json_values,
        "law": st.sampled_from(["fuzzy_mrac", "pid"]) | json_values,
        "gains": st.dictionaries(st.text(max_size=12), json_values, max_size=4) | json_values,
        "extra": json_values,
    },
)


def _checked_or_refused(raw: bytes) -> None:
    try:
        request = parse_request(raw)
    except ProtocolError as exc:
        assert exc.code in ERROR_CODES and exc.message
        return
    spec = COMMANDS[request.cmd]
    assert set(request.args) <= set(spec)
    assert all(name in request.args for name, (_, required) in spec.items() if required)
    for value in request.args.values():
        assert value is not None


@settings(max_examples=400, deadline=None)
@given(requests_ish)
def test_fuzzed_objects_are_either_fully_checked_or_refused_with_a_code(data):
    _checked_or_refused(json.dumps(data).encode())


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_fuzzed_bytes_never_raise_anything_but_a_protocol_error(raw):
    _checked_or_refused(raw)


# ---- commission -------------------------------------------------------------------------


def test_commission_start_takes_its_legs_tests_and_out_directory():
    req = parse_request(line(cmd="commission", action="start", legs=[3, 1], tests="null,gain",
                             out="run1", quick=True))  # fmt: skip
    assert req.args == {"action": "start", "legs": [1, 3], "tests": "null,gain", "out": "run1",
                        "quick": True}  # fmt: skip


@pytest.mark.parametrize(
    ("legs", "shown"),
    [([0], "[0]"), ([7], "[7]"), ([1, 1], "[1, 1]"), ("1,3", "'1,3'"), ([], "[]"),
     ([True], "[true]"), ([1.5], "[1.5]")],
)  # fmt: skip
def test_commission_start_refuses_legs_that_are_not_distinct_numbers_1_to_6(legs, shown):
    err = refused(line(cmd="commission", action="start", legs=legs))
    assert err.code == "out_of_range"
    assert "legs" in err.message and "distinct leg numbers 1-6" in err.message


@pytest.mark.parametrize("tests", ["null;rm -rf", "../x", "null\ngain", "x" * 300])
def test_commission_start_refuses_tests_that_are_not_names(tests):
    err = refused(line(cmd="commission", action="start", tests=tests))
    assert (
        err.code == "out_of_range"
        and "tests" in err.message
        and "allowed all, quick" in err.message
    )


def test_commission_refuses_an_unknown_action_naming_the_allowed_ones():
    err = refused(line(cmd="commission", action="begin"))
    assert err.code == "out_of_range" and '"begin"' in err.message
    assert "'start', 'status', 'confirm', 'abort', 'stop'" in err.message


def test_commission_actions_take_only_their_own_fields():
    err = refused(line(cmd="commission", action="status", legs=[1]))
    assert (
        err.code == "bad_request" and "'legs'" in err.message and "commission status" in err.message
    )
    err = refused(line(cmd="commission", action="confirm", leg=2))
    assert err.code == "bad_request" and "'stroke_mm'" in err.message


def test_commission_confirm_takes_a_leg_1_to_6_and_a_finite_stroke():
    ok = parse_request(line(cmd="commission", action="confirm", leg=2, stroke_mm=-19.98))
    assert ok.args == {"action": "confirm", "leg": 2, "stroke_mm": -19.98}
    assert refused(line(cmd="commission", action="confirm", leg=0, stroke_mm=1.0)).code == (
        "out_of_range")  # fmt: skip
    assert "finite" in refused(b'{"v":1,"cmd":"commission","action":"confirm","leg":1,'
                               b'"stroke_mm":1e999}').message  # fmt: skip
