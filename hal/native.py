"""Compiled kernels beside their Python reference: a C source built once into a private cache.

A kernel that the 1 ms path calls (the simulated legs, the adaptive law, the loop's checks and
inverse kinematics) is a small C file next to the Python code it mirrors. :func:`build`
compiles it on first use with gcc into :func:`cache_dir`, one library per source version (a
digest of the source and the flags in the name), and loads it with ctypes. :func:`build_module`
does the same for a CPython extension module: a kernel that reads and writes the loop's own
lists of floats, whose call costs what a Python function's does (0.1 µs) where a ctypes call
costs 0.5–1 µs and wants buffers. Without a compiler (or Python's headers), or where no
private cache can be had, both return None and the caller runs its Python form, which stays
the reference. ``-ffp-contract=off``: no fused multiply-add, so the C arithmetic rounds
exactly as Python's (bit-identical results where the operations are written in the same order).

Loading a library runs its code in the loop's process, so a cached one is trusted only where
nobody else could have put it: the directory and the file must belong to this user and be
writable by nobody else (a planted ``libkernel-….so`` in a shared or group-writable cache is
refused, never loaded).
"""

from __future__ import annotations

import ctypes
import hashlib
import importlib.machinery
import importlib.util
import os
import shutil
import stat
import subprocess
import sys
import sysconfig
from pathlib import Path
from types import ModuleType

__all__ = ["FLAGS", "HEADER", "build", "build_module", "cache_dir", "library_path", "private",
           "private_stat"]  # fmt: skip

FLAGS = ("-O2", "-Wall", "-ffp-contract=off", "-shared", "-fPIC")
HEADER = Path(__file__).with_name("native_seq.h")
"""The sequence helpers every extension kernel includes (its text is part of their digest)."""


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


def library_path(source: Path, flags: tuple[str, ...] = FLAGS, extra: bytes = b"") -> Path:
    """Where ``source``'s compiled library lives: the cache, one file per version (``extra``:
    the text of what it includes)."""
    text = source.read_bytes() + extra + " ".join(flags).encode()
    return cache_dir() / f"lib{source.stem}-{hashlib.sha256(text).hexdigest()[:16]}.so"


def private_stat(st: os.stat_result) -> bool:
    """Whether what ``st`` describes belongs to this user and nobody else may write it."""
    return st.st_uid == os.geteuid() and not st.st_mode & (stat.S_IWGRP | stat.S_IWOTH)


def private(path: Path) -> bool:
    """Whether ``path`` (not a symlink) belongs to this user and nobody else may write it."""
    try:
        st = path.lstat()
    except OSError:
        return False
    return not stat.S_ISLNK(st.st_mode) and private_stat(st)


def _built(source: Path, cc: str, flags: tuple[str, ...], extra: bytes = b"") -> Path | None:
    """The private cache's library of ``source`` (compiled now if missing), or None."""
    out = library_path(source, flags, extra)
    out.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    if not private(out.parent):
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
    return out if private(out) else None


def build(source: Path, cc: str = "gcc", flags: tuple[str, ...] = FLAGS) -> ctypes.CDLL | None:
    """``source`` compiled (once) and loaded; None if ``cc`` is missing or fails, or if the
    cache is not private to this user."""
    try:
        out = _built(source, cc, flags)
        return None if out is None else ctypes.CDLL(str(out))
    except OSError:
        return None


def build_module(source: Path, name: str, cc: str = "gcc") -> ModuleType | None:
    """``source``, a CPython extension whose init is ``PyInit_<name>``, compiled (once per
    interpreter ABI) and imported; None as :func:`build`, or without Python's headers."""
    include = sysconfig.get_paths().get("include", "")
    if not (Path(include) / "Python.h").exists():
        return None
    abi = sysconfig.get_config_var("SOABI") or sys.version.split()[0]
    flags = (*FLAGS, f"-I{include}", f"-I{HEADER.parent}", f"-DSTEWARTD_ABI={abi}")
    try:
        out = _built(source, cc, flags, HEADER.read_bytes())
        if out is None:
            return None
        loader = importlib.machinery.ExtensionFileLoader(name, str(out))
        spec = importlib.util.spec_from_file_location(name, out, loader=loader)
        if spec is None:
            return None
        module = importlib.util.module_from_spec(spec)
        loader.exec_module(module)
        return module
    except (OSError, ImportError):
        return None
