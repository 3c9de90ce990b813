"""Where the command socket lives; the daemon and ``stewartctl`` resolve it the same way.

In order: ``$STEWARTD_SOCKET`` (tests, several daemons on one machine), the rig file's
``operator.socket_path``, then the default for the environment: under systemd (the unit's
``RuntimeDirectory=stewartd`` sets ``$RUNTIME_DIRECTORY``) ``/run/stewartd/control.sock``,
otherwise ``$XDG_RUNTIME_DIR/stewartd/control.sock``, otherwise
``/tmp/stewartd-<uid>/control.sock``. ``stewartctl`` without a rig file takes the first of
those defaults whose socket exists. Not real-time.

The socket's directory (:func:`prepare_socket_dir`): made if missing; a pre-existing one is
used only if it is a real directory (not a symlink) owned by the daemon's user that nobody
else may write to, and, for the per-user defaults (``$XDG_RUNTIME_DIR/stewartd``,
``/tmp/stewartd-<uid>``), of mode 0700 exactly: another user's ``/tmp/stewartd-0`` could
otherwise hold a socket of theirs. ``stewartctl`` in turn trusts an answer only from a
server running as root, as its own user or as the ``stewartd`` user (:func:`trusted_server_uids`,
SO_PEERCRED).
"""

from __future__ import annotations

import contextlib
import os
import pwd
import stat
import tempfile
from pathlib import Path

__all__ = [
    "INSTALLED_UNIT",
    "SERVICE_USER",
    "SOCKET_ENV",
    "SOCKET_NAME",
    "SocketDirError",
    "candidate_paths",
    "daemon_socket_path",
    "estop_socket_path",
    "prepare_socket_dir",
    "trusted_server_uids",
]

INSTALLED_UNIT = Path("/etc/systemd/system/stewartd.service")
"""The systemd unit ``check-config --service`` checks against (:mod:`.unit_check`)."""
SOCKET_ENV = "STEWARTD_SOCKET"
SOCKET_NAME = "control.sock"  # the e-stop socket beside it: estop_socket_path
SYSTEM_DIR = Path("/run/stewartd")
SERVICE_USER = "stewartd"


class SocketDirError(Exception):
    """The socket's directory cannot be trusted or made; the message names it and says why."""


def _user_dirs() -> list[Path]:
    dirs = []
    xdg = os.environ.get("XDG_RUNTIME_DIR")
    if xdg:
        dirs.append(Path(xdg) / "stewartd")
    dirs.append(Path(tempfile.gettempdir()) / f"stewartd-{os.getuid()}")
    return dirs


def daemon_socket_path(configured: str | None) -> Path:
    """The path the daemon binds: env override, the rig file's, or the environment's default."""
    if os.environ.get(SOCKET_ENV):
        return Path(os.environ[SOCKET_ENV])
    if configured:
        return Path(configured)
    runtime = os.environ.get("RUNTIME_DIRECTORY")
    if runtime:
        return Path(runtime.split(":")[0]) / SOCKET_NAME
    return _user_dirs()[0] / SOCKET_NAME


def estop_socket_path(control: Path) -> Path:
    """The e-stop socket beside the command socket ``control``: ``control.sock`` →
    ``control.sock.estop`` (:mod:`controller.companion.estop_listener`)."""
    return control.with_name(control.name + ".estop")


def candidate_paths(configured: str | None = None) -> list[Path]:
    """Where ``stewartctl`` looks, best first (an explicit path or the env var alone)."""
    if os.environ.get(SOCKET_ENV):
        return [Path(os.environ[SOCKET_ENV])]
    if configured:
        return [Path(configured)]
    return [SYSTEM_DIR / SOCKET_NAME, *(d / SOCKET_NAME for d in _user_dirs())]


def prepare_socket_dir(directory: Path) -> None:
    """Make ``directory`` (0700 for the per-user defaults, else 0750) or check the one there
    (see the module doc); :class:`SocketDirError` with the reason."""
    private = directory in _user_dirs()
    mode = 0o700 if private else 0o750
    try:
        directory.parent.mkdir(mode=0o755, parents=True, exist_ok=True)
        os.mkdir(directory, mode)
        os.chmod(directory, mode)  # whatever the umask
        return
    except FileExistsError:
        pass
    except OSError as exc:
        raise SocketDirError(f"cannot make {directory}: {exc.strerror or exc}") from None
    st = os.lstat(directory)
    why = None
    if not stat.S_ISDIR(st.st_mode):
        why = "not a directory (a symlink?)"
    elif st.st_uid != os.geteuid():
        why = f"owned by uid {st.st_uid}, not by this daemon's uid {os.geteuid()}"
    elif st.st_mode & 0o022:
        why = f"mode {stat.S_IMODE(st.st_mode):04o}: others may write to it"
    elif private and stat.S_IMODE(st.st_mode) != 0o700:
        why = f"mode {stat.S_IMODE(st.st_mode):04o}: a per-user socket directory must be 0700"
    if why:
        raise SocketDirError(f"refusing the socket directory {directory}: {why}; remove it or "
                             "set operator.socket_path")  # fmt: skip


def trusted_server_uids() -> set[int]:
    """The users a stewartd socket may be served by: root, this user, the service user."""
    uids = {0, os.getuid(), os.geteuid()}
    with contextlib.suppress(KeyError):
        uids.add(pwd.getpwnam(SERVICE_USER).pw_uid)
    return uids
