"""The built-in motions' verdicts kept on disk, keyed by what decides them.

A verdict is a function of the rig's effective configuration and of the code that judges it,
nothing else: the key is a SHA-256 of the configuration (pickled, its ``name`` and ``source``
emptied: labels the check never reads; the child is given that same stripped configuration,
so a verdict is computed from exactly the bytes hashed), of every ``.py`` and ``.c`` file of
the ``controller`` and ``hal`` packages, and of the Python and numpy versions. Any change to
the rig file (a limit, a gain, the reference model, an adaptation seed) or to the code is
another key: a stale verdict can never answer for a rig or a check it was not computed on.

A daemon start on a known rig then reads one small file instead of running the check's
child (1.5–2 CPU-s). The cache is ``verdicts/`` in the compiled kernels' cache
(:func:`hal.native.cache_dir`: ``$STEWARTD_CACHE_DIR``, systemd's ``CacheDirectory=``, else
``~/.cache/stewartd``), mode 0700, trusted as those kernels are (:func:`hal.native.private`):
the directory and the entry must belong to this user, be writable by nobody else and not be
symlinks; an entry is used only if it also names the key and every motion asked. Anything
else (missing, foreign, corrupt) is a miss and the check runs: a bad entry can cost a check,
never pass a motion the check refuses. At most ``MAX_ENTRIES`` files, the oldest removed.
Not real-time.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import pickle
import stat
import sys
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

import controller
import hal
from hal import native

if TYPE_CHECKING:
    from controller.config.records import RigConfig

__all__ = ["MAX_ENTRIES", "cache_dir", "code_digest", "judged_config", "read", "verdict_key",
           "write"]  # fmt: skip

FORMAT = 1
MAX_ENTRIES = 64
MAX_BYTES = 1 << 20
Verdicts = dict[str, tuple[bool, str]]


def cache_dir() -> Path:
    """Where the entries live: ``verdicts/`` beside the compiled kernels."""
    return native.cache_dir() / "verdicts"


def judged_config(config: RigConfig) -> RigConfig:
    """``config`` without its labels: what the check is given and what the key hashes."""
    return dataclasses.replace(config, name="", source="")


def _source_digest() -> str:
    h = hashlib.sha256()
    for package in (controller, hal):
        root = Path(package.__file__).parent
        for path in sorted(root.rglob("*")):
            if path.suffix in (".py", ".c") and "__pycache__" not in path.parts:
                data = path.read_bytes()
                h.update(f"{path.relative_to(root.parent)}\0{len(data)}\0".encode())
                h.update(data)
    return h.hexdigest()


def code_digest(*, fresh: bool = False) -> str:
    """SHA-256 of the code that judges a motion, as it is on disk now (``fresh``) or was at
    this process's first call (the child reports the former, the companion keys the latter)."""
    return _source_digest() if fresh else _first_digest()


@cache
def _first_digest() -> str:
    return _source_digest()


def verdict_key(config: RigConfig, code: str) -> str:
    h = hashlib.sha256(f"{FORMAT}\0{sys.version}\0{np.__version__}\0{code}\0".encode())
    h.update(pickle.dumps(judged_config(config), protocol=5))
    return h.hexdigest()


def read(directory: Path, key: str, names: list[str]) -> Verdicts | None:
    """The verdicts stored under ``key`` for every one of ``names``; None on any doubt."""
    try:
        if not native.private(directory):
            return None
        fd = os.open(directory / f"{key}.json", os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError:
        return None
    with os.fdopen(fd, "rb") as f:
        st = os.fstat(f.fileno())
        if not stat.S_ISREG(st.st_mode) or not native.private_stat(st) or st.st_size > MAX_BYTES:
            return None
        try:
            entry = json.loads(f.read(MAX_BYTES))
            if entry["format"] != FORMAT or entry["key"] != key:
                return None
            stored = entry["verdicts"]
            out = {}
            for name in names:
                ok, report = stored[name]
                if not isinstance(ok, bool) or not isinstance(report, str):
                    return None
                out[name] = (ok, report)
        except (OSError, ValueError, KeyError, TypeError):
            return None
    return out


def write(directory: Path, key: str, verdicts: Verdicts) -> None:
    """Store ``verdicts`` under ``key`` (atomically; quietly nothing where it cannot)."""
    with contextlib.suppress(OSError):
        directory.mkdir(mode=0o700, parents=True, exist_ok=True)
        if not native.private(directory):
            return
        tmp = directory / f".{key}.{os.getpid()}.tmp"
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
        with os.fdopen(fd, "w") as f:
            json.dump({"format": FORMAT, "key": key, "verdicts": verdicts}, f)
        os.replace(tmp, directory / f"{key}.json")
        _prune(directory)


def _prune(directory: Path) -> None:
    entries = []
    for path in directory.glob("*.json"):
        with contextlib.suppress(OSError):
            entries.append((path.stat().st_mtime_ns, path))
    for _, path in sorted(entries, reverse=True)[MAX_ENTRIES:]:
        with contextlib.suppress(OSError):
            path.unlink()
