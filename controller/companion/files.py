"""Where a socket client's files may live, and how they are opened: never outside, never a link.

``play FILE`` and ``record start FILE`` name a file inside ``operator.motion_dir`` and
``operator.record_dir``; a relative name is relative to that directory (never to the daemon's
working directory), an absolute one must lie inside it. Defaults (:func:`state_dir`):
``$STATE_DIRECTORY`` (systemd's ``StateDirectory=``), else ``/var/lib/stewartd`` for
``--service``, else the user's ``$XDG_STATE_HOME/stewartd`` (``~/.local/state/stewartd``),
with ``motions/`` and ``recordings/`` under it.

Each name is walked one component at a time from the directory with ``openat`` and
``O_NOFOLLOW``, so neither ``..``, nor a symlink (dangling or not, last component or not),
nor a rename race can lead outside. A motion file must be a regular file, checked on the
open descriptor before a byte is read (a FIFO, ``/dev/zero`` or a directory is refused,
``O_NONBLOCK`` so the open itself cannot hang); a recording is created new (``O_EXCL``).
Messages name the file and the rule, never its content. Not real-time.
"""

from __future__ import annotations

import contextlib
import os
import stat
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

__all__ = ["FileAccessError", "FileRoots", "make_dir_in", "open_in", "state_dir"]

MOTIONS, RECORDINGS = "motions", "recordings"
SERVICE_STATE = Path("/var/lib/stewartd")


class FileAccessError(ValueError):
    """A name that is not allowed, or a file that cannot be opened; says which and why."""


def state_dir(service: bool) -> Path:
    """The state directory: systemd's, the service default, or the user's own."""
    given = os.environ.get("STATE_DIRECTORY")
    if given:
        return Path(given.split(":")[0])
    if service:
        return SERVICE_STATE
    xdg = os.environ.get("XDG_STATE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".local" / "state"
    return base / "stewartd"


@dataclass(frozen=True)
class FileRoots:
    """The two directories socket clients may name files in."""

    motion_dir: Path
    record_dir: Path

    @classmethod
    def from_config(
        cls, motion_dir: str | None, record_dir: str | None, service: bool
    ) -> FileRoots:
        base = state_dir(service)
        return cls(
            Path(motion_dir) if motion_dir else base / MOTIONS,
            Path(record_dir) if record_dir else base / RECORDINGS,
        )

    def create(self) -> list[str]:
        """Make both directories (0750) if missing; the problems, for the log."""
        problems = []
        for path in (self.motion_dir, self.record_dir):
            try:
                path.mkdir(mode=0o750, parents=True, exist_ok=True)
            except OSError as exc:
                problems.append(f"{path}: {exc.strerror or exc}")
        return problems


def _parts(root: Path, name: str, what: str) -> list[str]:
    """The components of ``name`` below ``root``; FileAccessError if it leaves it."""
    if not name or "\x00" in name:
        raise FileAccessError(f"{what}: an empty name or a NUL byte is not a file name")
    path = PurePosixPath(name)
    if ".." in path.parts:
        raise FileAccessError(f"{what}: {name!r}: '..' is not allowed; name a file in {root}")
    if path.is_absolute():
        base = PurePosixPath(os.path.normpath(root))
        if path == base or base not in path.parents:
            raise FileAccessError(f"{what}: {name!r} is outside {root}, the only place allowed")
        path = path.relative_to(base)
    parts = [p for p in path.parts if p not in ("", ".")]
    if not parts:
        raise FileAccessError(f"{what}: {name!r} names the directory {root}, not a file")
    return parts


def open_in(root: Path, name: str, what: str, *, create: bool = False) -> tuple[int, Path]:
    """Open ``name`` inside ``root``: (descriptor, path). ``create``: a new file to write.

    Reading: a regular file only (checked on the descriptor, before any read). Writing: a
    file that does not exist yet (mode 0640). FileAccessError names the file and the rule.
    """
    parts = _parts(root, name, what)
    shown = Path(root, *parts)
    dir_fd = _open_parent(root, parts, what, shown)
    try:
        flags = os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK
        flags |= (os.O_WRONLY | os.O_CREAT | os.O_EXCL) if create else os.O_RDONLY
        try:
            fd = os.open(parts[-1], flags, 0o640, dir_fd=dir_fd)
        except OSError as exc:
            raise FileAccessError(_why(what, shown, parts[-1], exc, create)) from None
    finally:
        os.close(dir_fd)
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            raise FileAccessError(f"{what}: {shown} is not a regular file ({_kind(mode)})")
        os.set_blocking(fd, True)
    except BaseException:
        os.close(fd)
        raise
    return fd, shown


def make_dir_in(root: Path, name: str, what: str) -> Path:
    """Create the new directory ``name`` inside ``root`` (mode 0750; its parents must be
    there), walked as :func:`open_in` walks: no ``..``, no link. FileAccessError if not."""
    parts = _parts(root, name, what)
    shown = Path(root, *parts)
    dir_fd = _open_parent(root, parts, what, shown)
    try:
        try:
            os.mkdir(parts[-1], 0o750, dir_fd=dir_fd)
        except OSError as exc:
            raise FileAccessError(_why(what, shown, parts[-1], exc, create=True)) from None
    finally:
        os.close(dir_fd)
    return shown


def _open_parent(root: Path, parts: list[str], what: str, shown: Path) -> int:
    """A descriptor of the directory that holds ``parts[-1]``, walked from ``root`` one part at
    a time without following a link (O_NOFOLLOW on each). FileAccessError names the part."""
    try:
        dir_fd = os.open(root, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    except OSError as exc:
        raise FileAccessError(f"{what}: cannot open the directory {root}: {exc.strerror}") from None
    for part in parts[:-1]:
        try:
            fd = os.open(part, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC,
                         dir_fd=dir_fd)  # fmt: skip
        except OSError as exc:
            os.close(dir_fd)
            raise FileAccessError(_why(what, shown, part, exc)) from None
        os.close(dir_fd)
        dir_fd = fd
    return dir_fd


def _why(what: str, shown: Path, part: str, exc: OSError, create: bool = False) -> str:
    import errno

    if exc.errno == errno.ELOOP:
        return f"{what}: {shown}: {part!r} is a symbolic link; links are not followed"
    if exc.errno == errno.ENOTDIR:
        return f"{what}: {shown}: {part!r} is not a directory"
    if exc.errno == errno.EEXIST and create:
        return f"{what}: {shown} exists; choose another name or remove it"
    return f"{what}: {shown}: {exc.strerror or exc}"


def _kind(mode: int) -> str:
    for test, kind in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):  # fmt: skip
        if test(mode):
            return kind
    return "not a regular file"


def close_quietly(fd: int) -> None:
    with contextlib.suppress(OSError):
        os.close(fd)
