"""The field DSL of every backend's ``Params`` and every config record, and its parser.

Here in ``hal``, below the controller, so that a backend (a third party's too) declares its
rig-file section with nothing but ``hal``. Typed, validating conversion of plain YAML data
into frozen dataclasses.

A schema is a frozen dataclass whose fields carry their constraints in metadata
(made with :func:`num`, :func:`per_channel`, :func:`choice`, ...). :func:`parse` walks the
data, converts every value to the declared type and collects *every* problem with its key
path, so a user sees all mistakes at once. Nothing here is used on the real-time path.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
import weakref
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

N_CHANNELS = 6

Vec3 = tuple[float, float, float]
Six = tuple[float, float, float, float, float, float]


MAX_SHOWN_CHARS = 80  # a value in a message: never more (an alias bomb expands to gigabytes)
MAX_PATH_CHARS = 200
MAX_INTEGER = 10**15  # beyond this an integer is no rig quantity (and float() overflows at 1e308)

ABSENT = type("Absent", (), {"__repr__": lambda self: "<absent>"})()


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a configuration: where, what was found, what is allowed."""

    path: str
    value: Any
    allowed: str

    def render(self, source: str) -> str:
        path = self.path or "<top>"
        path = path if len(path) <= MAX_PATH_CHARS else path[: MAX_PATH_CHARS - 3] + "..."
        where = f"{source}: {path}"
        if self.value is ABSENT:
            return f"{where}: {self.allowed}"
        return f"{where}: got {show(self.value)}; {self.allowed}"


class CrossFieldError(ValueError):
    """Raised from a schema's ``__post_init__`` for cross-field rules: which key, what value."""

    def __init__(self, *problems: tuple[str, Any, str]) -> None:
        super().__init__("; ".join(f"{k}: {a}" for k, _, a in problems))
        self.items = problems


class SchemaError(Exception):
    """Raised by :func:`parse` with every problem found."""

    def __init__(self, problems: Sequence[Problem]) -> None:
        super().__init__(f"{len(problems)} configuration problem(s)")
        self.problems = tuple(problems)


_MISSING = object()


def num(
    default: Any = dataclasses.MISSING,
    *,
    ge: float | None = None,
    le: float | None = None,
    gt: float | None = None,
    lt: float | None = None,
    unit: str = "",
    doc: str = "",
    why: str = "",
) -> Any:
    """A numeric field (float or int), finite, with optional bounds.

    ``why`` is the reason for the bounds (a safety function they keep able to act, a
    physical limit); it is part of the message when a value is refused.
    """
    meta = {"ge": ge, "le": le, "gt": gt, "lt": lt, "unit": unit, "doc": doc, "why": why}
    return field(default=default, metadata=meta)


def per_channel(
    default: Any = dataclasses.MISSING,
    *,
    ge: float | None = None,
    le: float | None = None,
    gt: float | None = None,
    lt: float | None = None,
    unit: str = "",
    doc: str = "",
    why: str = "",
) -> Any:
    """Six values, one per channel; YAML may give one scalar for all six or a list of six."""
    if default is not dataclasses.MISSING and not isinstance(default, tuple):
        default = (default,) * N_CHANNELS
    meta = {"ge": ge, "le": le, "gt": gt, "lt": lt, "unit": unit, "broadcast": True}
    meta.update(doc=doc, why=why)
    return field(default=default, metadata=meta)


def vectors(count: int, *, unit: str = "", doc: str = "") -> Any:
    """A required list of ``count`` 3-vectors."""
    return field(metadata={"count": count, "unit": unit})


def show(value: Any, limit: int = MAX_SHOWN_CHARS) -> str:
    """``repr`` of a value from a file, floats to 10 digits, never longer than ``limit``.

    Built piece by piece and stopped at the limit, so a huge or deeply shared value costs no
    more than ``limit`` characters of work (``repr`` of the whole would expand it).
    """
    out: list[str] = []
    budget = [limit + 1]

    def emit(text: str) -> bool:
        out.append(text[: budget[0]])
        budget[0] -= len(text)
        return budget[0] > 0

    def walk(v: Any, depth: int) -> bool:
        if depth > 20:
            return emit("...")
        if isinstance(v, list | tuple):
            if not emit("["):
                return False
            for i, item in enumerate(v):
                if (i and not emit(", ")) or not walk(item, depth + 1):
                    return False
            return emit("]")
        if isinstance(v, dict):
            if not emit("{"):
                return False
            for i, (k, item) in enumerate(v.items()):
                if i and not emit(", "):
                    return False
                if not walk(k, depth + 1) or not emit(": ") or not walk(item, depth + 1):
                    return False
            return emit("}")
        if isinstance(v, float) and math.isfinite(v):
            return emit(repr(float(f"{v:.10g}")))
        if isinstance(v, int) and not isinstance(v, bool) and v.bit_length() > 256:
            digits = int(v.bit_length() * math.log10(2))
            return emit(f"{'-' if v < 0 else ''}<an integer of about {digits} digits>")
        if isinstance(v, str) and len(v) > limit:
            return emit(repr(v[: limit + 1]))
        return emit(repr(v))

    walk(value, 0)
    text = "".join(out)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _bounds_text(meta: Mapping[str, Any]) -> str:
    parts = []
    for key, word in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
        if meta.get(key) is not None:
            parts.append(f"{word} {meta[key]:g}")
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    return (" and ".join(parts) + unit) if parts else ""


class _Walker:
    def __init__(self) -> None:
        self.problems: list[Problem] = []

    def fail(self, path: str, value: Any, allowed: str) -> Any:
        self.problems.append(Problem(path, value, allowed))
        return _MISSING

    def number(self, path: str, value: Any, kind: type, meta: Mapping[str, Any]) -> Any:
        bounds = _bounds_text(meta)
        allowed = f"expected {'an integer' if kind is int else 'a number'}"
        allowed += f" {bounds}" if bounds else ""
        if isinstance(value, bool) or not isinstance(value, int | float):
            return self.fail(path, value, allowed)
        if isinstance(value, int) and abs(value) > MAX_INTEGER:
            return self.fail(path, value, allowed + f" (at most {MAX_INTEGER:.0e} in magnitude)")
        if kind is int and not float(value).is_integer():
            return self.fail(path, value, allowed)
        if not math.isfinite(value):
            return self.fail(path, value, allowed + " (finite)")
        checks: dict[str, Callable[[float, float], bool]] = {
            "gt": lambda v, b: v > b,
            "ge": lambda v, b: v >= b,
            "lt": lambda v, b: v < b,
            "le": lambda v, b: v <= b,
        }
        for key, ok in checks.items():
            bound = meta.get(key)
            if bound is not None and not ok(value, bound):
                why = meta.get("why")
                return self.fail(path, value, f"{allowed} ({why})" if why else allowed)
        return kind(value)

    def value(self, path: str, value: Any, hint: Any, meta: Mapping[str, Any]) -> Any:
        origin = typing.get_origin(hint)
        args = typing.get_args(hint)
        if origin in (types.UnionType, typing.Union):
            if value is None and type(None) in args:
                return None
            inner = [a for a in args if a is not type(None)]
            return self.value(path, value, inner[0], meta)
        if dataclasses.is_dataclass(hint):
            return self.record(path, value, hint)
        if origin is Literal:
            if value not in args:
                return self.fail(path, value, "expected one of " + ", ".join(map(repr, args)))
            return value
        if hint in (float, int):
            return self.number(path, value, hint, meta)
        if hint is bool:
            if not isinstance(value, bool):
                return self.fail(path, value, "expected true or false")
            return value
        if hint is str:
            if not isinstance(value, str) or not value:
                return self.fail(path, value, "expected a non-empty string")
            return value
        if origin is tuple:
            return self.sequence(path, value, args, meta)
        if origin in (dict, Mapping):
            return self.mapping(path, value, args)
        raise TypeError(f"schema type {hint!r} at {path} is not supported")

    def sequence(self, path: str, value: Any, args: tuple, meta: Mapping[str, Any]) -> Any:
        variadic = len(args) == 2 and args[1] is Ellipsis
        count = meta.get("count") if variadic else len(args)
        if meta.get("broadcast") and isinstance(value, int | float) and not isinstance(value, bool):
            value = [value] * N_CHANNELS
        if isinstance(value, str) or not isinstance(value, Sequence):
            shape = f"a list of {count}" if count else "a list"
            extra = " (or one number for all six)" if meta.get("broadcast") else ""
            return self.fail(path, value, f"expected {shape}{extra}")
        if count is not None and len(value) != count:
            return self.fail(path, value, f"expected a list of exactly {count} items")
        elems = [args[0] if variadic else a for a in (args[:1] * len(value) if variadic else args)]
        inner_meta = {k: v for k, v in meta.items() if k not in ("count", "broadcast")}
        out = [
            self.value(f"{path}[{i}]", v, h, inner_meta)
            for i, (v, h) in enumerate(zip(value, elems, strict=True))
        ]
        return _MISSING if any(v is _MISSING for v in out) else tuple(out)

    def mapping(self, path: str, value: Any, args: tuple) -> Any:
        if not isinstance(value, Mapping):
            return self.fail(path, value, "expected a mapping")
        key_t, val_t = args
        out = {}
        for k, v in value.items():
            key = self.value(f"{path}.{k}", k, key_t, {})
            item = self.value(f"{path}.{k}", v, val_t, {})
            if key is not _MISSING and item is not _MISSING:
                out[key] = item
        return out

    def record(self, path: str, value: Any, cls: type) -> Any:
        if value is None:
            value = {}
        if not isinstance(value, Mapping):
            return self.fail(path, value, f"expected a mapping of {_field_list(cls)}")
        hints = _hints(cls)
        fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
        for key in value:
            if key not in fields:
                allowed = f"unknown key; allowed: {_field_list(cls)}"
                self.fail(_join(path, str(key)), ABSENT, allowed)
        kwargs = {}
        for name, f in fields.items():
            sub = _join(path, name)
            if name in value:
                kwargs[name] = self.value(sub, value[name], hints[name], f.metadata)
            elif (
                f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
            ):
                continue
            elif dataclasses.is_dataclass(hints[name]):
                kwargs[name] = self.record(sub, {}, hints[name])
            else:
                kwargs[name] = self.fail(sub, ABSENT, "missing required key")
        if any(v is _MISSING for v in kwargs.values()):
            return _MISSING
        try:
            return cls(**kwargs)
        except CrossFieldError as exc:
            for key, bad, allowed in exc.items:
                self.fail(_join(path, key), bad, allowed)
            return _MISSING


_HINTS: weakref.WeakKeyDictionary[type, dict[str, Any]] = weakref.WeakKeyDictionary()


def _hints(cls: type) -> dict[str, Any]:
    """``cls``'s resolved field types, once per record type (``typing.get_type_hints``
    evaluates every annotation string again each call: ~10 % of a rig file's load). Weakly
    held: a record type made for one load (the controller section's) leaves with it."""
    hints = _HINTS.get(cls)
    if hints is None:
        hints = _HINTS[cls] = typing.get_type_hints(cls)
    return hints


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _field_list(cls: type) -> str:
    return ", ".join(f.name for f in dataclasses.fields(cls) if f.init)


def parse(cls: type, data: Any, path: str = "") -> Any:
    """Convert ``data`` to an instance of dataclass ``cls`` or raise :class:`SchemaError`.

    Cross-field rules live in each dataclass's ``__post_init__`` and raise :class:`CrossFieldError`;
    they run only when every field of that record parsed.
    """
    walker = _Walker()
    result = walker.record(path, data, cls)
    if walker.problems:
        raise SchemaError(walker.problems)
    return result


def to_plain(obj: Any) -> Any:
    """A dataclass tree as plain dicts/lists (for printing and round-trips)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [to_plain(v) for v in obj]
    if isinstance(obj, Mapping):
        return {k: to_plain(v) for k, v in obj.items()}
    return obj
