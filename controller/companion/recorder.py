"""Recording every tick to CSV, from the rows the companion drains off the telemetry ring.

The loop never waits for a recording, and neither does the companion's poll: :meth:`write`
only counts and queues the drained rows (at most :data:`QUEUE_ROWS`; beyond that they are
lost and counted), and a writer thread formats and writes them, so a slow disk or a busy
machine delays no ``status``, ``record stop`` or ``estop``. Rows the ring overwrote before
they were drained are counted as lost too (the tick column shows the gap). A write that
fails (a full disk) is cut back to the last whole row (``ftruncate``), its rows and every
later one that cannot be written are counted as lost and the error is kept (``info()``),
so the file always ends on a whole row. The header is
:data:`~controller.ipc.protocol.TELEMETRY_COLUMNS`, whose names carry their SI unit
(``t_s``, ``r_m1``, ``u_v1``, ``load_force_n1``); ``state`` and ``fault`` are the numbers of
``LoopState`` and ``FaultCode``; NaN is written as ``nan``. A name ending in ``.gz`` is
gzip-compressed (each batch flushed to a byte boundary, so a cut file still reads up to its
last whole batch). :func:`read_recording` reads a file whose last row is cut and says so.
Not real-time.

Before the header the recording may carry ``#`` lines (as motion files): the rig's name, the
rig file that made it and that file's text as the daemon runs it (``# rig| `` lines, with
any ``set_gains`` merged), so ``stewartd plot`` needs nothing from the checkout.
"""

from __future__ import annotations

import collections
import contextlib
import fcntl
import gzip
import io
import json
import os
import struct
import subprocess
import sys
import threading
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np

from controller.companion.signals import start_thread
from controller.ipc.protocol import COL_TICK, TELEMETRY_COLUMNS

__all__ = [
    "RIG_PREFIX",
    "Recorder",
    "Recording",
    "RecordingError",
    "load_recording",
    "read_preamble",
    "read_recording",
    "rig_preamble",
]

RIG_PREFIX = "rig| "  # a preamble line that is one line of the rig file's text

_INT_COLUMNS = {"tick", "state", "fault", "motion"}
_LINE = ",".join("%d" if n in _INT_COLUMNS else "%.9g" for n in TELEMETRY_COLUMNS) + "\n"
QUEUE_ROWS = 1 << 16  # rows waiting for the writer (65 s at 1 kHz) before rows are lost


class RecordingError(Exception):
    """The recording file could not be created or written."""


class _Sink:
    """Formats rows and writes them to ``fd``: whole rows or none (a failed write is cut back
    to the last whole row and its rows counted lost; gzip stops at the first hole)."""

    def __init__(self, fd: int, path: Path, gz: bool) -> None:
        self.fd, self.path = fd, path
        self.gzip = zlib.compressobj(3, zlib.DEFLATED, 31) if gz else None
        self.good = 0  # bytes of the file that end on a whole row
        self.rows = self.lost = 0
        self.error: str | None = None

    def rows_out(self, rows: np.ndarray) -> None:
        text = "".join(_LINE % tuple(r) for r in rows.tolist())
        self.emit(text.encode("ascii"), len(rows))

    def emit(self, data: bytes, n_rows: int, compressed: bool = False) -> None:
        if self.error is not None and self.gzip is not None:
            self.lost += n_rows  # a gzip stream cannot go on past a hole
            return
        if self.gzip is not None and not compressed:
            data = self.gzip.compress(data) + self.gzip.flush(zlib.Z_SYNC_FLUSH)
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(self.fd, view) :]
        except OSError as exc:
            self.lost += n_rows
            self.error = f"cannot write {self.path}: {exc.strerror or exc}"
            try:
                os.ftruncate(self.fd, self.good)
                os.lseek(self.fd, self.good, os.SEEK_SET)
            except OSError:
                pass
            return
        self.good += len(data)
        self.rows += n_rows

    def finish(self) -> None:
        if self.gzip is not None and self.error is None:
            self.emit(self.gzip.flush(zlib.Z_FINISH), 0, compressed=True)
        os.close(self.fd)


class Recorder:
    """One open recording: :meth:`write` the drained rows, :meth:`close` at the end.

    ``fd``: an already opened descriptor for ``path`` (a socket client's file, confined by
    :mod:`controller.companion.files`); else ``path`` is created, never through a link.
    ``child``: the rows are formatted and written by a child process (:func:`main`, nice
    :data:`CHILD_NICE`), the companion's thread only hands their bytes to its pipe (its
    ``write`` waits outside the GIL): formatting a kilohertz of rows in the companion held
    its GIL for ~10 ms at a time and so every e-stop behind it (``stewartd bench estop``,
    recording beside CPU hogs). Without ``child`` the same writing runs in the thread.
    """

    def __init__(
        self, path: str | Path, *, fd: int | None = None, overwrite: bool = False,
        preamble: tuple[str, ...] = (), child: bool = False,
    ) -> None:  # fmt: skip
        self.path = Path(path)
        self.queue_lost = 0
        self._last_tick: int | None = None
        if fd is None:
            flags = os.O_WRONLY | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC
            flags |= os.O_TRUNC if overwrite else os.O_EXCL
            try:
                fd = os.open(self.path, flags, 0o640)
            except FileExistsError:
                why = f"{self.path} exists; choose another name or remove it"
                raise RecordingError(why) from None
            except OSError as exc:
                raise RecordingError(f"cannot create {self.path}: {exc.strerror or exc}") from exc
        self._queue: collections.deque[np.ndarray] = collections.deque()
        self._queued = 0
        self._cv = threading.Condition()
        self._closing = False
        head = "".join(f"# {line}\n" for line in preamble) + ",".join(TELEMETRY_COLUMNS) + "\n"
        gz = self.path.suffix == ".gz"
        self._sink: _Sink | None = None
        self._child: subprocess.Popen | None = None
        self._status = (0, 0, None)  # the child's rows, lost, error
        self._status_buf = b""
        if child:
            try:
                self._child = _spawn(fd, self.path, gz, head.encode("utf-8"))
            finally:
                os.close(fd)
        else:
            self._sink = _Sink(fd, self.path, gz)
            self._sink.emit(head.encode("utf-8"), 0)
        self._thread = threading.Thread(target=self._run, name="stewartd-recorder", daemon=True)
        start_thread(self._thread)

    @property
    def rows(self) -> int:
        return self._counts()[0]

    @property
    def lost(self) -> int:
        return self._counts()[1]

    @property
    def error(self) -> str | None:
        return self._counts()[2]

    def write(self, rows: np.ndarray) -> None:
        """Count and queue rows of shape (n, N_COLUMNS); never blocks, never raises."""
        if len(rows) == 0:
            return
        ticks = rows[:, COL_TICK]
        first = int(ticks[0])
        lost = 0
        if self._last_tick is not None and first > self._last_tick + 1:
            lost += first - self._last_tick - 1
        steps = np.diff(ticks)
        lost += int(np.sum(steps[steps > 1] - 1))
        self._last_tick = int(ticks[-1])
        with self._cv:
            self.queue_lost += lost
            if self._closing or self._queued + len(rows) > QUEUE_ROWS:
                self.queue_lost += len(rows)
                return
            self._queue.append(rows)
            self._queued += len(rows)
            self._cv.notify()

    def _run(self) -> None:
        pipe = None if self._child is None else self._child.stdin
        while True:
            with self._cv:
                while not self._queue and not self._closing:
                    self._cv.wait()
                if not self._queue:
                    break
                rows = self._queue.popleft()
                self._queued -= len(rows)
            if self._sink is not None:
                self._sink.rows_out(rows)
            elif pipe is not None:
                try:
                    view = memoryview(np.ascontiguousarray(rows, dtype=np.float64).tobytes())
                    while view:
                        view = view[pipe.write(view) :]
                except (OSError, ValueError):  # the child is gone: what is left is lost
                    with self._cv:
                        self.queue_lost += len(rows)
                self._read_status()  # so that the child never waits on its status pipe
        if self._sink is not None:
            self._sink.finish()
        elif pipe is not None:
            with contextlib.suppress(OSError, ValueError):
                pipe.close()
            self._child.wait()

    def _counts(self) -> tuple[int, int, str | None]:
        """(rows written, rows lost, the write error): the sink's or the child's last word."""
        if self._sink is not None:
            return self._sink.rows, self.queue_lost + self._sink.lost, self._sink.error
        if not self._thread.is_alive():
            self._read_status()
        rows, lost, error = self._status
        return rows, self.queue_lost + lost, error

    def _read_status(self) -> None:
        out = self._child.stdout if self._child is not None else None
        if out is None:
            return
        with contextlib.suppress(BlockingIOError, OSError, ValueError):
            while chunk := os.read(out.fileno(), 65536):
                self._status_buf += chunk
        lines = self._status_buf.split(b"\n")
        self._status_buf = lines.pop()
        for line in reversed(lines):
            with contextlib.suppress(ValueError, TypeError):
                rows, lost, error = json.loads(line)
                self._status = (int(rows), int(lost), error)
                break

    def close(self, wait: bool = True) -> None:
        """No more rows; the writer finishes the queue and closes the file (``wait``: join)."""
        with self._cv:
            self._closing = True
            self._cv.notify()
        if wait:
            self._thread.join()

    def done(self) -> bool:
        """The writer has written (or lost) every queued row and closed the file."""
        return not self._thread.is_alive()

    def info(self) -> dict[str, object]:
        rows, lost, error = self._counts()
        info: dict[str, object] = {"file": str(self.path), "rows": rows, "lost": lost}
        if error:
            info["error"] = error
        return info


CHILD_NICE = 0  # absolute: below the companion (-10), level with ordinary work
STATUS_S = 0.2  # the child reports its counts this often (and at its end)


def _spawn(fd: int, path: Path, gz: bool, head: bytes) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-m", "controller.companion.recorder", str(fd), str(path),
         "1" if gz else "0"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
        pass_fds=(fd,), bufsize=0,
    )  # fmt: skip
    with contextlib.suppress(OSError):
        fcntl.fcntl(proc.stdin.fileno(), F_SETPIPE_SZ, 1 << 20)  # ~1 s of rows in the pipe
    os.set_blocking(proc.stdout.fileno(), False)
    proc.stdin.write(struct.pack("<Q", len(head)) + head)
    return proc


F_SETPIPE_SZ = getattr(fcntl, "F_SETPIPE_SZ", 1031)


def main(argv: list[str]) -> int:
    """The child: rows (float64, N_COLUMNS a row) on stdin into the file on fd argv[0];
    ``[rows, lost, error]`` JSON lines on stdout."""
    fd, path, gz = int(argv[0]), Path(argv[1]), argv[2] == "1"
    with contextlib.suppress(OSError):
        os.setpriority(os.PRIO_PROCESS, 0, CHILD_NICE)
    sink = _Sink(fd, path, gz)
    source = sys.stdin.buffer
    (size,) = struct.unpack("<Q", source.read(8) or bytes(8))
    sink.emit(source.read(size), 0)
    row_bytes = 8 * len(TELEMETRY_COLUMNS)
    pending, said = b"", 0.0

    def say() -> None:
        sys.stdout.write(json.dumps([sink.rows, sink.lost, sink.error]) + "\n")
        sys.stdout.flush()

    while chunk := source.read1(1 << 20):
        pending += chunk
        whole = len(pending) // row_bytes * row_bytes
        if whole:
            rows = np.frombuffer(pending[:whole], dtype=np.float64).reshape(
                -1, len(TELEMETRY_COLUMNS)
            )
            pending = pending[whole:]
            sink.rows_out(rows)
        if time.monotonic() - said >= STATUS_S:
            said = time.monotonic()
            say()
    sink.finish()
    say()
    return 0


@dataclass(frozen=True)
class Recording:
    """A recording as read: the columns, the whole rows, and why it ends early (None: whole)."""

    header: tuple[str, ...]
    rows: np.ndarray
    cut: str | None


def load_recording(path: str | Path) -> Recording:
    """Read a recording (gzip or plain); a cut last row or gzip stream is dropped and noted."""
    path = Path(path)
    raw = path.read_bytes()
    cut = None
    if path.suffix == ".gz":
        d = zlib.decompressobj(31)
        try:
            raw = d.decompress(raw)
        except zlib.error as exc:
            raw, cut = b"", f"not a readable gzip stream ({exc})"
        if cut is None and not d.eof:
            cut = "the gzip stream ends early (the recording was cut off)"
    text = raw.decode("utf-8", errors="replace")
    lines = text.split("\n")
    k = 0
    while k < len(lines) - 1 and lines[k].startswith("#"):
        k += 1
    header = tuple(lines[k].strip().split(","))
    body = lines[k + 1 :]
    if body and body[-1] == "":
        body.pop()
    elif body:
        body.pop()
        cut = f"its last row is cut off{'; ' + cut if cut else ''}"
    if body and len(body[-1].split(",")) != len(header):
        body.pop()
        cut = cut or "its last row is cut off"
    data = np.loadtxt(io.StringIO("\n".join(body)), delimiter=",", ndmin=2) if body else None
    if data is None or data.size == 0:
        data = np.empty((0, len(header)))
    return Recording(header, data, None if cut is None else f"{path}: {cut}; read {len(data)} rows")


def read_recording(path: str | Path) -> tuple[tuple[str, ...], np.ndarray]:
    """(column names, rows) of a recording (gzip or plain), a cut last row dropped."""
    recording = load_recording(path)
    return recording.header, recording.rows


def read_preamble(path: str | Path) -> list[str]:
    """The ``#`` lines before a recording's header, without the ``# `` (empty if none)."""
    lines = []
    with _open(Path(path)) as f:
        for line in f:
            if not line.startswith("#"):
                break
            lines.append(line[1:].removeprefix(" ").rstrip("\n"))
    return lines


def rig_preamble(name: str, source: str, text: str | None) -> tuple[str, ...]:
    """The preamble naming the rig and carrying its file's ``text`` (None: not readable)."""
    lines = [f"stewartd recording of rig {name!r}", f"rig file: {Path(source).resolve()}"]
    if text is not None:
        lines += [RIG_PREFIX + line for line in text.splitlines()]
    return tuple(lines)


def _open(path: Path) -> IO[str]:
    if path.suffix == ".gz":
        return gzip.open(path, "rt", encoding="utf-8")
    return open(path, encoding="utf-8")


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
