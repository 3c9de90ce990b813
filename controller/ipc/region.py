"""The shared region between the loop process and its companion (vocabulary: :mod:`.protocol`).

One file in ``/dev/shm`` (:data:`SHM_DIR`, ``$STEWARTD_SHM_DIR`` for tests), mapped by both
processes, with fixed views laid out once at creation. Creation allocates the whole file
(``posix_fallocate``), touches every page and locks the mapping (``mlock``, best effort: the
loop's ``mlockall`` locks its own mapping), so a full ``/dev/shm`` is a clean start-up error
(:class:`RegionFullError`) instead of a SIGBUS in the middle of a motion. Segments are named
``stewartd.<rig key>.<creator pid>.<token>``, so that at start a daemon can remove what a
killed daemon of the same rig left behind (:func:`remove_stale`), and nothing else.

Parts of the region:

- header words: heartbeat, state, fault, ring heads/tails, loop pid, exit code, flags, the
  companion's PID and its pulse (``CLOCK_MONOTONIC`` ns, stamped by the companion's own
  native thread, :mod:`controller.companion.pulse`; the loop's watch on it is
  :mod:`controller.loop.parent`);
- a command ring (companion → loop, 16 slots), a setpoint slot under a sequence lock;
- a trajectory ring (companion → loop, :data:`TRJ_SLOTS` samples of six float64: poses or
  leg outputs at the loop rate). The companion fills it ahead of time and the loop takes one
  sample a tick; an end word says where the trajectory ends, so an empty ring before it is
  starvation (the loop then halts smoothly), an empty ring at it is the end;
- an event ring (loop → companion; a full ring drops the *new* event and counts it);
- a HAL event ring (loop → companion, the same rules): the backend's raw events (an EMCY,
  a silent node) as ints, which the companion puts into words
  (:meth:`hal.base.Backend.event_text`);
- a telemetry ring (loop → companion; the loop never waits: old rows are overwritten and
  the reader counts what it lost, detecting torn rows by re-reading the head);
- the loop statistics block (:mod:`controller.ipc.stats`), read by the companion in place;
- a message area for start-up text (real-time set-up warnings, errors), not real-time;
- the commissioning table (companion → loop, :mod:`controller.ipc.commission_table`): a
  test's excitation, one value a tick, and its control words.

Every ring has a single producer and a single consumer. Each index is an aligned 8-byte word
written by one side only; on x86-64 (total store order) a reader that sees a head also sees
the data written before it. Loop-side methods are real-time safe: no allocation beyond
transient numbers, no locks, no system calls. Companion-side methods may allocate.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import math
import mmap
import os
import re
import secrets
import struct
from collections.abc import MutableSequence, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from controller.ipc import commission_table as _commission
from controller.ipc import kernel
from controller.ipc import stats as _stats
from controller.ipc.protocol import COL_ADAPT, COL_R, COL_TRUE_STROKE, N_COLUMNS, LoopState
from hal.schema import N_CHANNELS

MAGIC = 0x5354_4557_4152_5444  # "STEWARTD"
VERSION = 5


EVENT_FIELDS = 5  # tick, code, a, b, value (stored as float64)
HAL_FIELDS = 5  # tick, kind, a, b, c (int64; hal.base.EVENT_WORDS after the tick)
HAL_SLOTS = 256
CMD_SLOTS = 16
TRJ_SLOTS = 8192  # 8.2 s at 1 kHz, 1.6 s at the fastest loop rate (5 kHz)
TRJ_FIELDS = 6
NO_END = 2**62  # the end word while the companion has more samples to come
MESSAGE_BYTES = 16384

# Header words (int64).
(
    H_MAGIC,
    H_VERSION,
    H_TEL_ROWS,
    H_EV_SLOTS,
    H_HEARTBEAT,
    H_STATE,
    H_FAULT,
    H_CMD_HEAD,
    H_CMD_TAIL,
    H_SP_SEQ,
    H_SP_MODE,
    H_TEL_HEAD,
    H_EV_HEAD,
    H_EV_TAIL,
    H_EV_DROPPED,
    H_LOOP_PID,
    H_EXIT_CODE,
    H_FLAGS,
    H_MSG_LEN,
    H_TICK,
    H_TRJ_HEAD,
    H_TRJ_TAIL,
    H_TRJ_END,
    H_TRJ_MODE,
    H_HAL_HEAD,
    H_HAL_TAIL,
    H_HAL_DROPPED,
    H_ESTOP,
    H_COMPANION_PID,
    H_PULSE_NS,
) = range(30)
HEADER_WORDS = 32
# The e-stop socket's words (controller.companion.estop_listener): the last two header words,
# each with one writer: the listener bumps H_ESTOP_SOCKET, the loop copies it to
# H_ESTOP_TAKEN when it latches. They outlive a loop (a set_gains restart): a request made
# while no loop ran differs from the last one taken, so the next loop latches it at once.
H_ESTOP_SOCKET, H_ESTOP_TAKEN = HEADER_WORDS - 2, HEADER_WORDS - 1
SETPOINT_WORDS = 8
FLAG_STARTED, FLAG_REALTIME, FLAG_LOCKSTEP, FLAG_EXITED = 1, 2, 4, 8
NO_EXIT = -(2**31)


SHM_DIR = "/dev/shm"
PREFIX = "stewartd."
PAGE = mmap.PAGESIZE
_KEY_RE = re.compile(r"[^a-z0-9-]+")


_ROW = struct.Struct(f"{N_COLUMNS}d")
"""One telemetry row as the ring stores it (native float64, as the numpy view reads it)."""
_ROW_BUT_ADAPT = struct.Struct(
    f"{COL_ADAPT}d{8 * (COL_TRUE_STROKE - COL_ADAPT)}x{N_COLUMNS - COL_TRUE_STROKE}d"
)
"""The row with a hole where the adaptive parameters go (packed as zero bytes, then copied)."""
_ROW_LAYOUT = {"N_COLUMNS": N_COLUMNS, "COL_R": COL_R, "COL_ADAPT": COL_ADAPT,
               "COL_TRUE_STROKE": COL_TRUE_STROKE}  # fmt: skip
"""The columns publish.c's ``row`` writes, where the protocol places them."""


def row_kernel() -> Any:
    """publish.c's ``row`` (built now if need be), or None without it or if its columns
    differ from the protocol's. Not RT."""
    k = kernel.fits(kernel.load_kernel(), _ROW_LAYOUT)
    return None if k is None else k.row


class RegionFullError(OSError):
    """The region could not be allocated (``/dev/shm`` full); nothing was left behind."""


def shm_dir() -> Path:
    """Where segments live: ``$STEWARTD_SHM_DIR`` (tests mount a small tmpfs), else /dev/shm."""
    return Path(os.environ.get("STEWARTD_SHM_DIR") or SHM_DIR)


def rig_key(text: str) -> str:
    """A file-name-safe key for a rig name or device (lower case, digits, dashes; ≤ 40)."""
    return _KEY_RE.sub("-", text.lower()).strip("-")[:40] or "rig"


class _Segment:
    """One mapped file: ``buf`` (a memoryview of the mapping), ``name`` (its path)."""

    def __init__(self, path: Path, size: int | None) -> None:
        creating = size is not None
        flags = os.O_RDWR | os.O_CLOEXEC | ((os.O_CREAT | os.O_EXCL) if creating else 0)
        fd = os.open(path, flags, 0o600)
        try:
            if creating:
                try:
                    os.posix_fallocate(fd, 0, size)
                except OSError as exc:
                    os.unlink(path)
                    raise RegionFullError(
                        exc.errno,
                        f"cannot allocate {size / 2**20:.1f} MiB of shared memory in "
                        f"{path.parent}: {os.strerror(exc.errno or errno.ENOSPC)}",
                    ) from None
            length = os.fstat(fd).st_size
            self._mmap = mmap.mmap(fd, length)
        finally:
            os.close(fd)
        self.name, self.size = str(path), length
        self.buf = memoryview(self._mmap)
        self.locked = False
        if creating:
            for offset in range(0, length, PAGE):  # fault every page in now, not mid-motion
                self.buf[offset] = 0
            self.locked = _mlock(self._mmap, length)

    def close(self) -> None:
        self.buf.release()
        self._mmap.close()

    def unlink(self) -> None:
        os.unlink(self.name)


def _mlock(region: mmap.mmap, length: int) -> bool:
    """Lock the pages in RAM; False where RLIMIT_MEMLOCK forbids it (not an error)."""
    name = ctypes.util.find_library("c")
    if name is None:
        return False
    libc = ctypes.CDLL(name, use_errno=True)
    anchor = ctypes.c_char.from_buffer(region)
    try:
        return libc.mlock(ctypes.c_void_p(ctypes.addressof(anchor)), ctypes.c_size_t(length)) == 0
    finally:
        del anchor


def segment_path(key: str, directory: Path | None = None) -> Path:
    """A fresh segment path for rig ``key`` owned by this process."""
    name = f"{PREFIX}{rig_key(key)}.{os.getpid()}.{secrets.token_hex(4)}"
    return (directory or shm_dir()) / name


def _pid_alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie, ended but not yet reaped, does not count)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    try:
        stat_text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat_text.rsplit(")", 1)[-1].split()[:1] != ["Z"]


def remove_stale(key: str, directory: Path | None = None) -> tuple[list[str], list[int]]:
    """Remove segments of rig ``key`` whose creator is dead; (removed paths, live loop PIDs).

    A segment whose creator is dead but whose loop process (the region's pid word) still
    runs with the segment mapped is kept and its loop PID returned: that loop may still be
    driving the valves. A live PID that does not map it was reused by another program.
    Segments of other rigs, of live creators and files not named by :func:`segment_path`
    are never touched.
    """
    directory = directory or shm_dir()
    prefix = f"{PREFIX}{rig_key(key)}."
    removed, running = [], []
    try:
        entries = list(directory.iterdir())
    except OSError:
        return removed, running
    for path in entries:
        rest = path.name[len(prefix) :] if path.name.startswith(prefix) else ""
        owner, _, token = rest.partition(".")
        if not owner.isdigit() or not token or _pid_alive(int(owner)):
            continue
        loop_pid = _loop_pid_of(path)
        if loop_pid and _pid_alive(loop_pid) and _maps(loop_pid, path):
            running.append(loop_pid)
            continue
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
            removed.append(str(path))
    return removed, running


def _maps(pid: int, path: Path) -> bool:
    """Whether process ``pid`` has the segment at ``path`` mapped (by device and inode).

    A loop that may still drive the valves has its region mapped; a live process that does
    not is another program that reuses a dead loop's PID (after a reboot, or a long uptime),
    which must not keep the rig refused for ever. Where ``/proc/PID/maps`` cannot be read
    (another user's process, no /proc) the answer is yes: the segment is then kept.
    """
    try:
        st = os.stat(path)
    except OSError:
        return False
    device = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}"
    try:
        with open(f"/proc/{pid}/maps") as maps:
            return any(line.split()[3:5] == [device, str(st.st_ino)] for line in maps)
    except FileNotFoundError:
        return False
    except OSError:
        return True


def _loop_pid_of(path: Path) -> int:
    try:
        with path.open("rb") as f:
            words = f.read(8 * HEADER_WORDS)
    except OSError:
        return 0
    if len(words) < 8 * HEADER_WORDS:
        return 0
    hdr = memoryview(words).cast("q")
    return int(hdr[H_LOOP_PID]) if hdr[H_MAGIC] == MAGIC else 0


class Shared:
    """The mapped region with typed views. Build with :meth:`create` or :meth:`attach`."""

    def __init__(self, shm: _Segment, owner: bool) -> None:
        self._shm = self._segment = shm
        self._owner = owner
        self.name = shm.name
        buf = shm.buf
        self._hdr = buf[: 8 * HEADER_WORDS].cast("q")
        rows, slots = self._hdr[H_TEL_ROWS], self._hdr[H_EV_SLOTS]
        layout = _layout(rows, slots)
        self.telemetry_rows, self.event_slots = rows, slots
        self._cmd = buf[layout["cmd"] : layout["cmd"] + 16 * CMD_SLOTS].cast("d")
        self._sp = buf[layout["sp"] : layout["sp"] + 8 * SETPOINT_WORDS].cast("d")
        self._trj = buf[layout["trj"] : layout["trj"] + 8 * TRJ_FIELDS * TRJ_SLOTS].cast("d")
        self._trj_np = np.frombuffer(self._trj, dtype=np.float64).reshape(TRJ_SLOTS, TRJ_FIELDS)
        ev_end = layout["ev"] + 8 * EVENT_FIELDS * slots
        self._ev = buf[layout["ev"] : ev_end].cast("d")
        self._tel_bytes = buf[layout["tel"] : layout["tel"] + 8 * N_COLUMNS * rows]
        self._tel_flat = self._tel_bytes.cast("d")
        self._tel = np.frombuffer(self._tel_flat, dtype=np.float64).reshape(rows, N_COLUMNS)
        self._ev_np = np.frombuffer(self._ev, dtype=np.float64).reshape(slots, EVENT_FIELDS)
        self._hal = buf[layout["hal"] : layout["hal"] + 8 * HAL_FIELDS * HAL_SLOTS].cast("q")
        self.stats_block = _stats.Stats(buf[layout["stats"] : layout["stats"] + _stats.NBYTES])
        self._msg = buf[layout["msg"] : layout["msg"] + MESSAGE_BYTES]
        self._com = buf[layout["com"] : layout["com"] + _commission.BYTES].cast("d")
        self.commission = _commission.CommissionTable(self._com, self._hdr, H_STATE, H_TICK)
        """The commissioning table (:mod:`controller.ipc.commission_table`)."""
        self._views = [self._hdr, self._cmd, self._sp, self._trj, self._ev, self._hal,
                       self._tel_flat, self._tel_bytes, self._msg, self._com]  # fmt: skip
        self._k_row: Any = None
        self.set_compiled(True)
        self._sp_seen = 0
        self.setpoint_stamp_s = math.nan  # the receive time of the setpoint read last (s)
        self._estop_seen = 0  # the loop latches ESTOP while H_ESTOP differs (a new loop: any)
        self._cmd_result = [0, 0.0]
        self._tel_tail = self._hdr[H_TEL_HEAD]
        self.dropped_rows = 0

    # ---- life cycle (not real-time) -----------------------------------------------------

    @classmethod
    def create(
        cls, telemetry_rows: int = 65536, event_slots: int = 1024, *, key: str = "anon"
    ) -> Shared:
        """A new zeroed region, allocated and touched whole, for rig ``key`` (see module doc).

        Raises :class:`RegionFullError` when the memory is not there. The creator should
        :meth:`unlink` it when done (the context manager does).
        """
        if telemetry_rows < 2 or event_slots < 2:
            raise ValueError("telemetry_rows and event_slots must be at least 2")
        size = _layout(telemetry_rows, event_slots)["end"]
        shm = _Segment(segment_path(key), size)
        hdr = shm.buf[: 8 * HEADER_WORDS].cast("q")
        hdr[H_MAGIC], hdr[H_VERSION] = MAGIC, VERSION
        hdr[H_TEL_ROWS], hdr[H_EV_SLOTS] = telemetry_rows, event_slots
        hdr[H_STATE], hdr[H_EXIT_CODE], hdr[H_SP_MODE] = LoopState.OFF, NO_EXIT, -1
        hdr.release()
        return cls(shm, owner=True)

    @classmethod
    def attach(cls, name: str) -> Shared:
        """Map an existing region by name (its path); raises ``ValueError`` if it is not ours."""
        shm = _Segment(Path(name) if "/" in name else shm_dir() / name, None)
        hdr = shm.buf[: 8 * HEADER_WORDS].cast("q")
        magic, version = hdr[H_MAGIC], hdr[H_VERSION]
        hdr.release()
        if magic != MAGIC or version != VERSION:
            shm.close()
            raise ValueError(f"shared region {name!r} is not a stewartd v{VERSION} region")
        return cls(shm, owner=False)

    def close(self) -> None:
        """Unmap. Views handed out by :meth:`telemetry_row` must be dropped first."""
        if self._shm is None:
            return
        self._tel = self._ev_np = self._trj_np = None
        self.commission.release()
        # BufferError: a caller still holds a view; the mapping goes when that view does.
        with contextlib.suppress(BufferError):
            self.stats_block.release()
        for view in self._views:
            with contextlib.suppress(BufferError):
                view.release()
        with contextlib.suppress(BufferError):
            self._shm.close()
        self._shm = None

    def unlink(self) -> None:
        """Remove the region's name (creator only); mappings stay valid until closed."""
        with contextlib.suppress(FileNotFoundError):
            self._segment.unlink()

    def __enter__(self) -> Shared:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
        if self._owner:
            self.unlink()

    # ---- loop side (real-time safe) -----------------------------------------------------

    def beat(self) -> None:
        """Heartbeat += 1; once a tick."""
        self._hdr[H_HEARTBEAT] += 1

    def set_state(self, state: int, fault: int) -> None:
        self._hdr[H_STATE] = state
        self._hdr[H_FAULT] = fault

    def poll_command(self) -> tuple[int, float] | None:
        """The oldest unread command as (Command, arg), or None. Allocates only on a hit."""
        hdr = self._hdr
        tail = hdr[H_CMD_TAIL]
        if tail == hdr[H_CMD_HEAD]:
            return None
        k = 2 * (tail % CMD_SLOTS)
        cmd = (int(self._cmd[k]), self._cmd[k + 1])
        hdr[H_CMD_TAIL] = tail + 1
        return cmd

    def push_event(self, tick: int, code: int, a: int, b: int, value: float) -> None:
        """Append one event; if the companion is behind by a full ring, drop and count it."""
        hdr = self._hdr
        head = hdr[H_EV_HEAD]
        if head - hdr[H_EV_TAIL] >= self.event_slots:
            hdr[H_EV_DROPPED] += 1
            return
        ev, k = self._ev, EVENT_FIELDS * (head % self.event_slots)
        ev[k], ev[k + 1], ev[k + 2], ev[k + 3], ev[k + 4] = tick, code, a, b, value
        hdr[H_EV_HEAD] = head + 1

    def push_hal_event(self, tick: int, kind: int, a: int, b: int, c: int) -> None:
        """Append one raw backend event; if the companion is a full ring behind, count it."""
        hdr = self._hdr
        head = hdr[H_HAL_HEAD]
        if head - hdr[H_HAL_TAIL] >= HAL_SLOTS:
            hdr[H_HAL_DROPPED] += 1
            return
        ring, k = self._hal, HAL_FIELDS * (head % HAL_SLOTS)
        ring[k], ring[k + 1], ring[k + 2], ring[k + 3], ring[k + 4] = tick, kind, a, b, c
        hdr[H_HAL_HEAD] = head + 1

    def telemetry_row(self) -> np.ndarray:
        """View of the next row to fill; then :meth:`commit_telemetry`. Allocates a view."""
        return self._tel[self._hdr[H_TEL_HEAD] % self.telemetry_rows]

    def write_telemetry(self, row: Any) -> None:
        """Copy one full row (a buffer of N_COLUMNS float64, e.g. array('d')) and commit."""
        head = self._hdr[H_TEL_HEAD]
        k = N_COLUMNS * (head % self.telemetry_rows)
        self._tel_flat[k : k + N_COLUMNS] = row
        self._hdr[H_TEL_HEAD] = head + 1

    def publish(self, state: int, fault: int, tick: int, adapt: Any, *row: float) -> None:
        """The end of a tick in one call: the telemetry row, state, tick number, heartbeat.

        ``row``: every column but the adaptive parameters, packed straight into the ring by
        one C call; ``adapt``: those (``COL_ADAPT`` up to ``COL_TRUE_STROKE``), a buffer of
        float64 such as ``array('d')``, copied as it is (42 floats a tick need not become
        Python objects and back: 1 µs of the 4 the row cost hot)."""
        hdr = self._hdr
        head = hdr[H_TEL_HEAD]
        slot = head % self.telemetry_rows
        _ROW_BUT_ADAPT.pack_into(self._tel_bytes, _ROW.size * slot, *row)
        k = N_COLUMNS * slot
        self._tel_flat[k + COL_ADAPT : k + COL_TRUE_STROKE] = adapt
        hdr[H_TEL_HEAD] = head + 1
        hdr[H_STATE] = state
        hdr[H_FAULT] = fault
        hdr[H_TICK] = tick
        hdr[H_HEARTBEAT] += 1

    @property
    def compiled(self) -> bool:
        """:meth:`publish_tick` packs the row with publish.c (False: struct, in Python)."""
        return self._k_row is not None

    def set_compiled(self, on: bool) -> None:
        """publish.c's row where it builds (``on``), else the Python statements. Not RT."""
        self._k_row = row_kernel() if on else None

    def publish_tick(
        self, state: int, fault: int, tick: int, adapt: Any, t_s: float, motion: int,
        wake_s: float, compute_s: float, r: Any, y: Any, ym: Any, u: Any, stroke: Any,
        force: Any,
    ) -> None:  # fmt: skip
        """:meth:`publish` with the row's vectors as they are (six floats each: lists, or
        buffers of doubles such as a compiled law's ``ym_m``), packed by publish.c where gcc
        builds it (:mod:`controller.ipc.kernel`): the same words, no tuple of 85 arguments
        to build and unpack. Real-time safe."""
        hdr = self._hdr
        head = hdr[H_TEL_HEAD]
        row = self._k_row
        if row is None:
            _ROW_BUT_ADAPT.pack_into(
                self._tel_bytes, _ROW.size * (head % self.telemetry_rows),
                t_s, tick, state, fault, motion, wake_s, compute_s,
                *r, *y, *ym[:], *u, *stroke, *force,
            )  # fmt: skip
            k = N_COLUMNS * (head % self.telemetry_rows)
            self._tel_flat[k + COL_ADAPT : k + COL_TRUE_STROKE] = adapt
        else:
            row(self._tel_flat, head % self.telemetry_rows, t_s, tick, state, fault, motion,
                wake_s, compute_s, r, y, ym, u, adapt, stroke, force)  # fmt: skip
        hdr[H_TEL_HEAD] = head + 1
        hdr[H_STATE] = state
        hdr[H_FAULT] = fault
        hdr[H_TICK] = tick
        hdr[H_HEARTBEAT] += 1

    def commit_telemetry(self) -> None:
        self._hdr[H_TEL_HEAD] += 1

    def read_setpoint(self, out: MutableSequence[float]) -> int:
        """Copy the setpoint into ``out``; returns its mode, or -1 if none or being written.

        On -1 ``out`` is untouched, so the caller keeps the previous setpoint.
        """
        hdr, sp = self._hdr, self._sp
        for _ in range(3):
            seq = hdr[H_SP_SEQ]
            if seq & 1 or seq == 0:
                continue
            mode = hdr[H_SP_MODE]
            v0, v1, v2, v3, v4, v5, stamp = sp[0], sp[1], sp[2], sp[3], sp[4], sp[5], sp[6]
            if hdr[H_SP_SEQ] == seq:
                out[0], out[1], out[2], out[3], out[4], out[5] = v0, v1, v2, v3, v4, v5
                self.setpoint_stamp_s = stamp
                return mode
        return -1

    def read_new_setpoint(self, out: MutableSequence[float]) -> int:
        """:meth:`read_setpoint`, but only a setpoint written since the last call; else -1.

        So a setpoint is applied once, when it arrives, and an old one never comes back.
        """
        seq = self._hdr[H_SP_SEQ]
        if seq == self._sp_seen:
            return -1
        mode = self.read_setpoint(out)
        if mode >= 0:
            self._sp_seen = seq
        return mode

    def take_estop(self) -> bool:
        """True once for each e-stop request word change since the last call. RT safe.

        The e-stop's own words, read every tick before the command ring: the companion's
        (:mod:`controller.companion.estop`) and the e-stop socket's (``H_ESTOP_SOCKET``,
        :mod:`controller.companion.estop_listener`); no queue that can be full.
        """
        hdr = self._hdr
        word, asked = hdr[H_ESTOP], hdr[H_ESTOP_SOCKET]
        if word == self._estop_seen and asked == hdr[H_ESTOP_TAKEN]:
            return False
        self._estop_seen = word
        hdr[H_ESTOP_TAKEN] = asked
        return True

    def trajectory_begin(self, start: int, out: MutableSequence[float]) -> int:
        """Take the ring from index ``start``; its mode (SetpointMode), or -1 if not there.

        -1 when ``start`` is ahead of what the companion wrote, already overwritten, or
        empty (a full ring, ``start == head - TRJ_SLOTS``, is there). On success ``out``
        holds the first sample (not yet taken).
        """
        hdr = self._hdr
        head = hdr[H_TRJ_HEAD]
        if start < 0 or not head - TRJ_SLOTS <= start < head:
            return -1
        hdr[H_TRJ_TAIL] = start
        self._sample_into(start, out)
        return hdr[H_TRJ_MODE]

    def _sample_into(self, index: int, out: MutableSequence[float]) -> None:
        """Ring sample ``index`` into ``out`` (six values), without taking it. RT safe."""
        trj, k = self._trj, TRJ_FIELDS * (index % TRJ_SLOTS)
        out[0], out[1], out[2], out[3], out[4], out[5] = (
            trj[k],
            trj[k + 1],
            trj[k + 2],
            trj[k + 3],
            trj[k + 4],
            trj[k + 5],
        )

    def trajectory_next(self, out: MutableSequence[float]) -> int:
        """Take one sample into ``out``: 1; 0 if the ring is dry; -1 at the trajectory's end."""
        hdr = self._hdr
        tail = hdr[H_TRJ_TAIL]
        if tail == hdr[H_TRJ_HEAD]:
            return -1 if tail >= hdr[H_TRJ_END] else 0
        self._sample_into(tail, out)
        hdr[H_TRJ_TAIL] = tail + 1
        return 1

    def trajectory_peek(self, out: MutableSequence[float]) -> int:
        """The sample the next :meth:`trajectory_next` takes, into ``out`` without taking it:
        1; 0 if it is not written yet. RT safe."""
        hdr = self._hdr
        tail = hdr[H_TRJ_TAIL]
        if tail == hdr[H_TRJ_HEAD]:
            return 0
        self._sample_into(tail, out)
        return 1

    def trajectory_drop(self) -> None:
        """Playback over: discard what is left, so the companion's next trajectory has room."""
        self._hdr[H_TRJ_TAIL] = self._hdr[H_TRJ_HEAD]

    def mark_started(self, realtime: bool, lockstep: bool) -> None:
        flags = FLAG_STARTED | (FLAG_REALTIME if realtime else 0)
        self._hdr[H_FLAGS] = flags | (FLAG_LOCKSTEP if lockstep else 0)
        self._hdr[H_LOOP_PID] = os.getpid()

    def mark_exited(self, code: int) -> None:
        self._hdr[H_EXIT_CODE] = code
        self._hdr[H_FLAGS] |= FLAG_EXITED
        self._hdr[H_STATE] = LoopState.EXITED

    def pulse_ns(self) -> int:
        """The companion's pulse word: its last beat (monotonic ns), 0 before any. RT safe."""
        return self._hdr[H_PULSE_NS]

    def companion_pid(self) -> int:
        """The companion's PID as it wrote it before starting the loop (0: none did)."""
        return self._hdr[H_COMPANION_PID]

    def post_message(self, text: str) -> None:
        """Append one line of start-up text (warnings, errors) for the companion. Not RT."""
        data = (text.rstrip("\n") + "\n").encode("utf-8", "replace")
        used = self._hdr[H_MSG_LEN]
        data = data[: MESSAGE_BYTES - used]
        self._msg[used : used + len(data)] = data
        self._hdr[H_MSG_LEN] = used + len(data)

    # ---- companion side -----------------------------------------------------------------

    def heartbeat(self) -> int:
        return self._hdr[H_HEARTBEAT]

    def state(self) -> tuple[int, int]:
        """(LoopState, FaultCode) as last published by the loop."""
        return self._hdr[H_STATE], self._hdr[H_FAULT]

    def tick(self) -> int:
        return self._hdr[H_TICK]

    def estop_socket_pending(self) -> bool:
        """An e-stop socket request the loop has not taken yet."""
        return self._hdr[H_ESTOP_SOCKET] != self._hdr[H_ESTOP_TAKEN]

    def loop_pid(self) -> int:
        return self._hdr[H_LOOP_PID]

    def started(self) -> bool:
        return bool(self._hdr[H_FLAGS] & FLAG_STARTED)

    def realtime(self) -> bool:
        """True when the loop's real-time set-up had no warnings."""
        return bool(self._hdr[H_FLAGS] & FLAG_REALTIME)

    def exit_code(self) -> int | None:
        """The loop's exit code once it has returned, else None."""
        code = self._hdr[H_EXIT_CODE]
        return None if code == NO_EXIT else code

    def set_companion_pid(self, pid: int) -> None:
        """Companion, before it starts a loop: the PID that loop must keep as its parent."""
        self._hdr[H_COMPANION_PID] = pid

    def pulse_address(self) -> int:
        """The address of the pulse word in this mapping, for the pulse thread (companion).

        Valid while the region is mapped: stop the thread before :meth:`close`.
        """
        anchor = ctypes.c_int64.from_buffer(self._shm._mmap, 8 * H_PULSE_NS)
        try:
            return ctypes.addressof(anchor)
        finally:
            del anchor

    def request_estop(self) -> None:
        """Companion: ask the loop to e-stop at its next tick (the e-stop word; one writer)."""
        self._hdr[H_ESTOP] += 1

    def clear_estop(self, pending: bool = False) -> None:
        """Companion, before a loop starts: 0 (no e-stop), or 1 (``pending``: latch at once)."""
        self._hdr[H_ESTOP] = 1 if pending else 0

    def send_command(self, cmd: int, arg: float = 0.0) -> None:
        """Queue a command; raises ``BufferError`` if 16 are already waiting (loop hung)."""
        hdr = self._hdr
        head = hdr[H_CMD_HEAD]
        if head - hdr[H_CMD_TAIL] >= CMD_SLOTS:
            raise BufferError("command queue full: the loop is not taking commands")
        k = 2 * (head % CMD_SLOTS)
        self._cmd[k], self._cmd[k + 1] = float(int(cmd)), float(arg)
        hdr[H_CMD_HEAD] = head + 1

    def drain_events(self) -> list[tuple[int, int, int, int, float]]:
        """Events since the last drain: (tick, EventCode, a, b, value)."""
        hdr = self._hdr
        tail, head = hdr[H_EV_TAIL], hdr[H_EV_HEAD]
        out = []
        for i in range(tail, head):
            t, c, a, b, v = self._ev_np[i % self.event_slots]
            out.append((int(t), int(c), int(a), int(b), float(v)))
        hdr[H_EV_TAIL] = head
        return out

    def events_dropped(self) -> int:
        return self._hdr[H_EV_DROPPED]

    def drain_hal_events(self) -> list[tuple[int, int, int, int, int]]:
        """Raw backend events since the last drain: (tick, kind, a, b, c)."""
        hdr, ring = self._hdr, self._hal
        tail, head = hdr[H_HAL_TAIL], hdr[H_HAL_HEAD]
        out = []
        for i in range(tail, head):
            k = HAL_FIELDS * (i % HAL_SLOTS)
            out.append((ring[k], ring[k + 1], ring[k + 2], ring[k + 3], ring[k + 4]))
        hdr[H_HAL_TAIL] = head
        return out

    def hal_events_dropped(self) -> int:
        return self._hdr[H_HAL_DROPPED]

    def drain_telemetry(self) -> np.ndarray:
        """Rows committed since the last drain, oldest first (a copy, shape (n, N_COLUMNS)).

        Rows the loop overwrote before they were read are skipped and added to
        ``dropped_rows``; a row being overwritten during the copy is discarded, not torn.
        """
        rows = self.telemetry_rows
        head = self._hdr[H_TEL_HEAD]
        start = max(self._tel_tail, head - rows)
        idx = np.arange(start, head) % rows
        data = self._tel[idx]
        after = self._hdr[H_TEL_HEAD]
        safe_from = max(start, after - rows + 1)
        self.dropped_rows += safe_from - self._tel_tail
        self._tel_tail = head
        return data[safe_from - start :]

    def latest_telemetry(self) -> np.ndarray | None:
        """A copy of the newest row (does not move the drain position), or None before any."""
        head = self._hdr[H_TEL_HEAD]
        if head == 0:
            return None
        return self._tel[(head - 1) % self.telemetry_rows].copy()

    def read_messages(self) -> list[str]:
        """Every start-up line the loop posted so far."""
        used = self._hdr[H_MSG_LEN]
        return bytes(self._msg[:used]).decode("utf-8", "replace").splitlines()

    def write_setpoint(self, mode: int, values: Sequence[float], stamp_s: float = math.nan) -> None:
        """Publish a setpoint: mode 1 = absolute pose (m, rad), 2 = six leg outputs (m).

        ``stamp_s``: when its datagram arrived (``time.monotonic``), or NaN; the loop reads it
        back as :attr:`setpoint_stamp_s` with the setpoint and measures its latency from it.
        """
        if len(values) != N_CHANNELS:
            raise ValueError(f"setpoint needs six values, got {len(values)}")
        hdr = self._hdr
        hdr[H_SP_SEQ] += 1
        for k, v in enumerate(values):
            self._sp[k] = float(v)
        self._sp[N_CHANNELS] = float(stamp_s)
        hdr[H_SP_MODE] = int(mode)
        hdr[H_SP_SEQ] += 1

    def trajectory_open(self, mode: int) -> int:
        """Start writing a new trajectory (SetpointMode POSE or LEGS); its start index.

        Call only while the loop plays nothing from the ring; PLAY_BUFFER then carries the
        returned index.
        """
        hdr = self._hdr
        hdr[H_TRJ_END] = NO_END
        hdr[H_TRJ_MODE] = int(mode)
        return hdr[H_TRJ_HEAD]

    def trajectory_space(self) -> int:
        """Samples the companion may write now without overwriting unplayed ones."""
        return TRJ_SLOTS - (self._hdr[H_TRJ_HEAD] - self._hdr[H_TRJ_TAIL])

    def trajectory_level(self) -> int:
        """Samples written and not yet played."""
        return self._hdr[H_TRJ_HEAD] - self._hdr[H_TRJ_TAIL]

    def trajectory_tail(self) -> int:
        """The index of the next sample the loop takes."""
        return self._hdr[H_TRJ_TAIL]

    def trajectory_write(self, samples: np.ndarray, last: bool = False) -> int:
        """Append up to ``len(samples)`` rows (N, 6) as room allows; the count written.

        ``last``: these are the final rows; once all are written the end word is set, so
        the loop reads an empty ring as the end and not as starvation.
        """
        hdr = self._hdr
        head = hdr[H_TRJ_HEAD]
        n = max(0, min(len(samples), self.trajectory_space()))
        idx = np.arange(head, head + n) % TRJ_SLOTS
        self._trj_np[idx] = samples[:n]
        if last and n == len(samples):
            hdr[H_TRJ_END] = head + n
        hdr[H_TRJ_HEAD] = head + n
        return n

    def stats(self) -> dict:
        """Loop counters and percentiles (controller.ipc.stats.summarise) plus ring counters."""
        out = self.stats_block.summary()
        out["heartbeat"] = self.heartbeat()
        out["events_dropped"] = self.events_dropped()
        out["hal_events_dropped"] = self.hal_events_dropped()
        out["telemetry_dropped"] = self.dropped_rows
        return out


def _layout(rows: int, slots: int) -> dict[str, int]:
    """Byte offsets of each part (every part 64-byte aligned)."""
    parts = (
        ("hdr", 8 * HEADER_WORDS),
        ("cmd", 16 * CMD_SLOTS),
        ("sp", 8 * SETPOINT_WORDS),
        ("trj", 8 * TRJ_FIELDS * TRJ_SLOTS),
        ("ev", 8 * EVENT_FIELDS * slots),
        ("hal", 8 * HAL_FIELDS * HAL_SLOTS),
        ("tel", 8 * N_COLUMNS * rows),
        ("stats", _stats.NBYTES),
        ("msg", MESSAGE_BYTES),
        ("com", _commission.BYTES),
    )
    out, at = {}, 0
    for name, size in parts:
        out[name] = at
        at += -(-size // 64) * 64
    out["end"] = at
    return out


__all__ = ["RegionFullError", "Shared", "remove_stale", "rig_key", "segment_path", "shm_dir"]
