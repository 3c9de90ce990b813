"""Compiled kernels beside their Python reference: a C source built once into a private cache.

A kernel that the 1 ms path calls (the simulated legs, the adaptive law) is a small C file
next to the Python code it mirrors. :func:`build` compiles it on first use with gcc into
:func:`cache_dir`, one library per source version (a digest of the source and the flags in
the name), and loads it with ctypes. Without a compiler, or where no private cache can be had,
it returns None and the caller runs its Python form, which stays the reference.
``-ffp-contract=off``: no fused multiply-add, so the C arithmetic rounds exactly as Python's
(bit-identical results where the operations are written in the same order).

Loading a library runs its code in the loop's process, so a cached one is trusted only where
nobody else could have put it: the directory and the file must belong to this user and be
writable by nobody else (a planted ``libkernel-….so`` in a shared or group-writable cache is
refused, never loaded).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import stat
import subprocess
from pathlib import Path

__all__ = ["FLAGS", "build", "cache_dir", "library_path"]

FLAGS = ("-O2", "-Wall", "-ffp-contract=off", "-shared", "-fPIC")


def cache_dir() -> Path:
    """Where compiled kernels live: ``$STEWARTD_CACHE_DIR``; else systemd's
    ``$CACHE_DIRECTORY`` (the unit's ``CacheDirectory=``); else ``$XDG_CACHE_HOME/stewartd``
    or ``~/.cache/stewartd``."""
    explicit = os.environ.get("STEWARTD_CACHE_DIR")
    if explicit:
        return Path(explicit)
    systemd = os.environ.get("CACHE_DIRECTORY")
    if systemd:
        return Path(systemd.split(":")[0])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "stewartd"


def library_path(source: Path, flags: tuple[str, ...] = FLAGS) -> Path:
    """Where ``source``'s compiled library lives: the cache, one file per version."""
    digest = hashlib.sha256(source.read_bytes() + " ".join(flags).encode()).hexdigest()[:16]
    return cache_dir() / f"lib{source.stem}-{digest}.so"


def _private(path: Path) -> bool:
    """Whether ``path`` (not a symlink) belongs to this user and nobody else may write it."""
    try:
        st = path.lstat()
    except OSError:
        return False
    if stat.S_ISLNK(st.st_mode):
        return False
    return st.st_uid == os.geteuid() and not st.st_mode & (stat.S_IWGRP | stat.S_IWOTH)


def build(source: Path, cc: str = "gcc", flags: tuple[str, ...] = FLAGS) -> ctypes.CDLL | None:
    """``source`` compiled (once) and loaded; None if ``cc`` is missing or fails, or if the
    cache is not private to this user."""
    try:
        out = library_path(source, flags)
        out.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        if not _private(out.parent):
            return None
        if not out.exists():
            compiler = shutil.which(cc)
            if compiler is None:
                return None
            tmp = out.with_name(f".{out.name}.{os.getpid()}")
            cmd = [compiler, *flags, "-o", str(tmp), str(source), "-lm"]
            if subprocess.run(cmd, capture_output=True, check=False).returncode != 0:
                tmp.unlink(missing_ok=True)
                return None
            tmp.replace(out)
        if not _private(out):
            return None
        return ctypes.CDLL(str(out))
    except OSError:
        return None
