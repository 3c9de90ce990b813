"""The socket protocol's line format, standard library only: strict JSON in, replies out.

Shared by the command socket's parser (:mod:`.requests`) and the e-stop socket's listener
(:mod:`.estop_listener`), which must start in a few milliseconds and so imports nothing of
the package beyond this. :func:`strict_loads` refuses duplicate keys and NaN/Infinity;
:func:`encode` makes one reply or event line (non-finite numbers become null). Pure
functions. Not real-time.
"""

from __future__ import annotations

import json
import math
from typing import Any

__all__ = [
    "PROTOCOL_VERSION",
    "encode",
    "error_reply",
    "is_scalar",
    "ok_reply",
    "reason",
    "show",
    "strict_loads",
]

PROTOCOL_VERSION = 1


def strict_loads(line: bytes) -> Any:
    """One JSON value from a line; ValueError (or UnicodeDecodeError, RecursionError) for
    bad UTF-8, bad JSON, NaN/Infinity or an object with a key twice."""
    return json.loads(
        line.decode("utf-8"), parse_constant=_no_constant, object_pairs_hook=_unique_keys
    )


def ok_reply(req_id: Any, result: dict[str, Any]) -> dict[str, Any]:
    return {"v": PROTOCOL_VERSION, "id": req_id, "ok": True, "result": result}


def error_reply(req_id: Any, code: str, message: str) -> dict[str, Any]:
    error = {"code": code, "message": message}
    return {"v": PROTOCOL_VERSION, "id": req_id, "ok": False, "error": error}


def encode(message: dict[str, Any]) -> bytes:
    """One reply or event line (UTF-8, newline-terminated); NaN and ±inf become null."""
    try:
        text = json.dumps(message, allow_nan=False, separators=(",", ":"), default=_plain)
    except ValueError:
        text = json.dumps(_finite(message), separators=(",", ":"), default=_plain)
    return text.encode("utf-8") + b"\n"


def is_scalar(value: Any) -> bool:
    return value is None or isinstance(value, str | int | float | bool)


def reason(exc: BaseException) -> str:
    """A short reason for a parse error (its first line)."""
    if isinstance(exc, RecursionError):
        return "nested too deeply"
    return str(exc).splitlines()[0][:200] if str(exc) else type(exc).__name__


def show(value: Any) -> str:
    """A value as JSON for a message, at most 60 characters."""
    try:
        text = json.dumps(value, default=str) if not isinstance(value, float) else repr(value)
    except (ValueError, RecursionError):
        text = type(value).__name__
    return text if len(text) <= 60 else text[:57] + "..."


def _finite(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def _plain(value: Any) -> Any:
    """numpy arrays and scalars become lists and numbers; anything else its ``str``."""
    tolist = getattr(value, "tolist", None)
    return tolist() if callable(tolist) else str(value)


def _no_constant(name: str) -> None:
    raise ValueError(f"{name} is not JSON")


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """An object whose keys are all different: ``{"cmd":"status","cmd":"estop"}`` is refused
    (json would keep the last one, which a reader of the line may not expect)."""
    data: dict[str, Any] = {}
    for key, value in pairs:
        if key in data:
            raise ValueError(f"duplicate key {show(key)[:60]}")
        data[key] = value
    return data
