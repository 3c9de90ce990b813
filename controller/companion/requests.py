"""The command socket's wire format: one JSON object a line, checked before anything acts.

:func:`parse_request` turns one line (bytes, without its newline) into a :class:`Request`
whose arguments have the declared types and ranges, or raises :class:`ProtocolError` with an
error code of the contract (docs/protocol.md) and a message naming the field, the value and
what is allowed. :func:`encode` makes a reply line (non-finite numbers become null). Pure
functions: no state, no I/O, so they can be fuzzed. Not real-time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from controller.companion.wire import (
    PROTOCOL_VERSION,
    encode,
    error_reply,
    ok_reply,
    strict_loads,
)
from controller.companion.wire import is_scalar as _is_scalar
from controller.companion.wire import reason as _reason
from controller.companion.wire import show as _show
from controller.law.registry import law_names

__all__ = [
    "COMMANDS",
    "ERROR_CODES",
    "PROTOCOL_VERSION",
    "ProtocolError",
    "Request",
    "encode",
    "error_reply",
    "ok_reply",
    "parse_request",
]

ERROR_CODES = (
    "bad_json",
    "bad_request",
    "unknown_command",
    "bad_version",
    "out_of_range",
    "wrong_state",
    "not_permitted",
    "busy",
    "internal",
)
MAX_TEXT = 4096  # longest string argument (a file path), characters
MAX_GAINS = 32


class ProtocolError(Exception):
    """A request that cannot be served: ``code`` (a slug of :data:`ERROR_CODES`), message."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code, self.message = code, message
        self.id: Any = None


@dataclass(frozen=True)
class Request:
    """A checked request: ``cmd`` is a key of :data:`COMMANDS`, ``args`` its checked fields."""

    cmd: str
    id: Any = None
    args: dict[str, Any] = field(default_factory=dict)


def _text(name: str, value: Any) -> str:
    if not isinstance(value, str) or not value:
        raise ProtocolError(
            "bad_request", f"{name}: expected a non-empty string, got {_show(value)}"
        )
    if len(value) > MAX_TEXT or "\x00" in value:
        raise ProtocolError("out_of_range", f"{name}: at most {MAX_TEXT} characters, no NUL")
    return value


def _flag(name: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ProtocolError("bad_request", f"{name}: expected true or false, got {_show(value)}")
    return value


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ProtocolError("bad_request", f"{name}: expected a number, got {_show(value)}")
    value = float(value)
    if not math.isfinite(value):
        raise ProtocolError("out_of_range", f"{name}: expected a finite number")
    return value


def _rate(name: str, value: Any) -> float:
    rate = _number(name, value)
    if not 0.0 <= rate <= 1000.0:
        allowed = "allowed 0 (stop) to 1000 Hz"
        raise ProtocolError("out_of_range", f"{name}: got {rate:g}; {allowed}")
    return rate


def _law(name: str, value: Any) -> str:
    """A registered law's name (:mod:`controller.law.registry`)."""
    laws = law_names()
    if not isinstance(value, str) or value not in laws:
        allowed = ", ".join(repr(n) for n in laws)
        raise ProtocolError("out_of_range", f"{name}: got {_show(value)}; allowed {allowed}")
    return value


def _gains(name: str, value: Any) -> dict[str, float]:
    """Names and numbers only; which names and ranges is the rig file's validation."""
    if not isinstance(value, dict) or not value:
        raise ProtocolError("bad_request", f"{name}: expected a non-empty object of gain: number")
    if len(value) > MAX_GAINS:
        raise ProtocolError("out_of_range", f"{name}: at most {MAX_GAINS} gains")
    return {_text(f"{name} key", k): _number(f"{name}.{k}", v) for k, v in value.items()}


def _action(name: str, value: Any) -> str:
    if value not in ("start", "stop", "list"):
        allowed = "allowed 'start', 'stop', 'list'"
        raise ProtocolError("out_of_range", f"{name}: got {_show(value)}; {allowed}")
    return value


COMMISSION_ACTIONS = ("start", "status", "confirm", "abort", "stop")
MAX_TESTS_TEXT = 200


def _commission_action(name: str, value: Any) -> str:
    if value not in COMMISSION_ACTIONS:
        allowed = ", ".join(repr(a) for a in COMMISSION_ACTIONS)
        raise ProtocolError("out_of_range", f"{name}: got {_show(value)}; allowed {allowed}")
    return value


def _legs(name: str, value: Any) -> list[int]:
    """Distinct leg numbers 1-6, at least one."""
    ok = isinstance(value, list) and 0 < len(value) <= 6
    ok = ok and all(isinstance(n, int) and not isinstance(n, bool) for n in value)
    if not ok or not all(1 <= n <= 6 for n in value) or len(set(value)) != len(value):
        raise ProtocolError(
            "out_of_range", f"{name}: got {_show(value)}; allowed distinct leg numbers 1-6"
        )
    return sorted(value)


def _leg(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 6:
        raise ProtocolError("out_of_range", f"{name}: got {_show(value)}; allowed 1 to 6")
    return value


def _tests(name: str, value: Any) -> str:
    """'all', 'quick' or test names separated by commas (the names are checked by the
    commissioning process, which knows them)."""
    text = _text(name, value)
    if len(text) > MAX_TESTS_TEXT or not all(c.isalpha() or c in ", " for c in text):
        allowed = "allowed all, quick or names like null,gain"
        raise ProtocolError("out_of_range", f"{name}: got {_show(value)}; {allowed}")
    return text


Check = Callable[[str, Any], Any]
# command → {field: (check, required)}
COMMANDS: dict[str, dict[str, tuple[Check, bool]]] = {
    "status": {},
    "engage": {},
    "park": {},
    "stop": {},
    "home": {},
    "estop": {},
    "ack": {},
    "play": {"motion": (_text, True)},
    "motions": {},
    "gains": {},
    "set_gains": {"law": (_law, False), "gains": (_gains, True)},
    "stream": {"enable": (_flag, True), "source": (_text, False), "new_clock": (_flag, False)},
    "record": {"action": (_action, True), "file": (_text, False)},
    "subscribe": {"rate_hz": (_rate, False)},
    "commission": {
        "action": (_commission_action, True), "legs": (_legs, False), "tests": (_tests, False),
        "out": (_text, False), "quick": (_flag, False), "from_truth": (_flag, False),
        "leg": (_leg, False), "stroke_mm": (_number, False),
    },
}  # fmt: skip
_COMMISSION_FIELDS = {
    "start": {"legs", "tests", "out", "quick", "from_truth"},
    "confirm": {"leg", "stroke_mm"},
}
_ENVELOPE = ("v", "id", "cmd")


def parse_request(line: bytes) -> Request:
    """Check one request line; raises :class:`ProtocolError` (``id`` attribute set if known)."""
    try:
        data = strict_loads(line)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise ProtocolError("bad_json", f"not a JSON object on one line: {_reason(exc)}") from None
    if not isinstance(data, dict):
        raise ProtocolError("bad_json", f"expected a JSON object, got {type(data).__name__}")
    req_id = data.get("id")
    try:
        return _check(data, req_id)
    except ProtocolError as exc:
        exc.id = req_id if _is_scalar(req_id) else None
        raise


def _check(data: dict[str, Any], req_id: Any) -> Request:
    if not _is_scalar(req_id):
        raise ProtocolError("bad_request", "id: expected a JSON scalar (string, number, null)")
    if "v" not in data:
        raise ProtocolError(
            "bad_request", f"missing field 'v' (protocol version {PROTOCOL_VERSION})"
        )
    version = data["v"]
    if isinstance(version, bool) or version != PROTOCOL_VERSION:
        raise ProtocolError(
            "bad_version", f"v: got {_show(version)}; this daemon speaks v{PROTOCOL_VERSION}"
        )
    cmd = data.get("cmd")
    if not isinstance(cmd, str):
        raise ProtocolError("bad_request", f"cmd: expected a command name, got {_show(cmd)}")
    spec = COMMANDS.get(cmd)
    if spec is None:
        known = ", ".join(COMMANDS)
        raise ProtocolError("unknown_command", f"unknown command {_show(cmd)}; known: {known}")
    extra = sorted(set(data) - set(_ENVELOPE) - set(spec))
    if extra:
        allowed = ", ".join(spec) or "none"
        raise ProtocolError(
            "bad_request",
            f"{cmd}: unknown field(s) {', '.join(map(repr, extra))}; allowed: {allowed}",
        )
    args = {}
    for name, (check, required) in spec.items():
        if name in data:
            args[name] = check(name, data[name])
        elif required:
            raise ProtocolError("bad_request", f"{cmd}: missing field {name!r}")
    if cmd == "record" and args["action"] == "start" and "file" not in args:
        raise ProtocolError("bad_request", "record start: missing field 'file'")
    if cmd == "commission":
        _check_commission(args)
    return Request(cmd, req_id, args)


def _check_commission(args: dict[str, Any]) -> None:
    """Each action takes only its own fields; confirm needs both of its."""
    action = args["action"]
    allowed = _COMMISSION_FIELDS.get(action, set())
    extra = sorted(set(args) - {"action"} - allowed)
    if extra:
        shown = ", ".join(map(repr, sorted(allowed))) or "none"
        names = ", ".join(map(repr, extra))
        raise ProtocolError(
            "bad_request", f"commission {action}: field(s) {names} not taken; allowed: {shown}"
        )
    if action == "confirm" and not {"leg", "stroke_mm"} <= set(args):
        raise ProtocolError("bad_request", "commission confirm: give both 'leg' and 'stroke_mm'")
