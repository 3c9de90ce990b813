"""Backend registry: built-in names extended from the ``stewartd.backends`` entry points.

A backend's module is imported only when it is chosen, so a missing vendor library breaks
only that backend (as python-can's ``BACKENDS``).
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from hal.base import HalInitializationError

if TYPE_CHECKING:
    from hal.base import Backend, RigIO

ENTRY_POINT_GROUP = "stewartd.backends"

BUILTIN_BACKENDS: dict[str, str] = {
    "sim": "hal.sim:SimBackend",
    "daq": "hal.daq:DaqBackend",
    "can": "hal.can:CanBackend",
}


class UnknownBackendError(HalInitializationError):
    """The config names a backend nobody registered."""


_INSTALLED: dict[str, tuple[tuple[object, ...], tuple[tuple[str, str], ...]]] = {}


def entry_points(**selection: str) -> Any:
    """:func:`importlib.metadata.entry_points`, the module imported at the first scan: a
    process that asks only for built-in names (a loop process on the sim, daq or can backend
    with a built-in law) never imports it (~30 ms of CPU at each start)."""
    from importlib import metadata  # the standard library's, not the package's

    return metadata.entry_points(**selection)


def _path_key() -> tuple[object, ...]:
    """``sys.path`` and each of its directories' mtime: installing or removing a distribution
    adds or removes its ``*.dist-info`` there, which changes the directory's mtime."""
    key: list[object] = []
    for entry in sys.path:
        try:
            key.append((entry, os.stat(entry or ".").st_mtime_ns))
        except OSError:
            key.append((entry, None))
    return tuple(key)


def installed(group: str) -> tuple[tuple[str, str], ...]:
    """(name, ``module:attr``) of the group's installed entry points. Read from the
    distributions' metadata again only when :func:`_path_key` changed (the scan of every
    distribution took ~1.2 ms, six times per rig file loaded)."""
    key = _path_key()
    cached = _INSTALLED.get(group)
    if cached is None or cached[0] != key:
        found = tuple((ep.name, ep.value) for ep in entry_points(group=group))
        _INSTALLED[group] = cached = (key, found)
    return cached[1]


def registered(group: str, builtins: Mapping[str, str]) -> dict[str, str]:
    """Name → ``module:attr`` of an entry-point group, ``builtins`` first (an installed entry
    point of a built-in's name does not replace it). Also the law registry's."""
    found = dict(builtins)
    for name, value in installed(group):
        found.setdefault(name, value)
    return found


def load_target(target: str) -> object:
    """The attribute ``attr`` of ``module:attr``, importing the module now; ImportError or
    AttributeError as they come."""
    module_name, _, attr = target.partition(":")
    return getattr(importlib.import_module(module_name), attr)


def available_backends() -> dict[str, str]:
    """Backend name → ``module:attr``, built-ins first, then installed entry points."""
    return registered(ENTRY_POINT_GROUP, BUILTIN_BACKENDS)


def _import(target: str) -> type:
    try:
        return load_target(target)  # type: ignore[return-value]
    except ImportError as exc:
        module_name = target.partition(":")[0]
        raise HalInitializationError(f"cannot import {module_name}: {exc}") from exc


def _allowed_text() -> str:
    names = sorted(available_backends())
    return "allowed backends: " + ", ".join(names)


def backend_class(name: str) -> type[Backend]:
    """The class registered as ``name``; imported now, not before. A built-in name needs no
    scan of the entry points (an installed one of its name does not replace it)."""
    if name in BUILTIN_BACKENDS:
        return _import(BUILTIN_BACKENDS[name])
    backends = available_backends()
    if name in backends:
        return _import(backends[name])
    raise UnknownBackendError(f"unknown backend {name!r}; {_allowed_text()}")


def params_type(name: str) -> type:
    """The dataclass schema of backend ``name``'s YAML section."""
    if not isinstance(name, str):
        raise UnknownBackendError(f"backend must be a name; {_allowed_text()}")
    if name not in BUILTIN_BACKENDS and name not in available_backends():
        raise UnknownBackendError(f"unknown backend; {_allowed_text()}")
    return backend_class(name).Params


def build_backend(name: str, params: object, rig: RigIO) -> Backend:
    """Backend ``name`` built from its own parameters and the rig numbers; not opened yet."""
    return backend_class(name)(params, rig)
