"""hal.native: kernels are built into a private cache, and only a private library is loaded."""

from __future__ import annotations

import ctypes
import os
from pathlib import Path

import pytest

from hal import native

SOURCE = "double twice(double x) { return 2.0 * x; }\n"


@pytest.fixture
def source(tmp_path: Path) -> Path:
    path = tmp_path / "twice.c"
    path.write_text(SOURCE)
    return path


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    path = tmp_path / "cache"
    monkeypatch.setenv("STEWARTD_CACHE_DIR", str(path))
    return path


def _twice(lib: object) -> float:
    fn = lib.twice  # type: ignore[attr-defined]
    fn.restype, fn.argtypes = ctypes.c_double, [ctypes.c_double]
    return fn(1.5)


@pytest.mark.skipif(not native.shutil.which("gcc"), reason="no gcc on this machine")
def test_a_kernel_is_built_into_a_private_cache_and_loaded(source: Path, cache: Path) -> None:
    lib = native.build(source)
    assert lib is not None and _twice(lib) == 3.0
    assert (cache.stat().st_mode & 0o777) == 0o700
    assert native.library_path(source).parent == cache


def test_the_systemd_cache_directory_is_used_when_the_unit_gives_one(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.delenv("STEWARTD_CACHE_DIR", raising=False)
    monkeypatch.setenv("CACHE_DIRECTORY", f"{tmp_path}/a:{tmp_path}/b")
    assert native.cache_dir() == tmp_path / "a"


@pytest.mark.skipif(not native.shutil.which("gcc"), reason="no gcc on this machine")
def test_a_library_in_a_cache_others_may_write_is_never_loaded(source: Path, cache: Path) -> None:
    assert native.build(source) is not None
    os.chmod(cache, 0o777)
    assert native.build(source) is None


def test_a_planted_library_writable_by_others_is_never_loaded(source: Path, cache: Path) -> None:
    cache.mkdir(mode=0o700)
    planted = native.library_path(source)
    planted.write_bytes(b"not a library")
    os.chmod(planted, 0o666)
    assert native.build(source) is None


def test_a_symlinked_library_is_never_loaded(source: Path, cache: Path, tmp_path: Path) -> None:
    cache.mkdir(mode=0o700)
    elsewhere = tmp_path / "elsewhere.so"
    elsewhere.write_bytes(b"")
    native.library_path(source).symlink_to(elsewhere)
    assert native.build(source) is None


def test_a_cache_that_cannot_be_created_means_the_python_form_not_a_crash(
    source: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv("STEWARTD_CACHE_DIR", str(blocker / "cache"))
    assert native.build(source) is None
