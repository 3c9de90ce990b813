"""Setpoint streaming from a host simulator: a UDP socket in the companion (docs/protocol.md).

One datagram per setpoint (:mod:`controller.companion.stream_frame`: 76 bytes, or 108 with
the keyed MAC). Each datagram is judged on the daemon's own clock: the time the kernel
received it (``SO_TIMESTAMPNS``), never the sender's stamp. Counted once, in the first of
these that applies:

- ``unauthorized``: source not in ``stream.allow``;
- ``ignored``: the stream is not enabled, or halted after a timeout;
- ``foreign``: another source than the one the stream is bound to (the address:port given
  at ``stream on``, else the sender of the first frame taken after it); logged with its
  source (``stream_foreign``: the first of each source at once, then a count once a second);
- ``unauthenticated``: ``stream.key_file`` is set and the frame has no MAC or a wrong one;
- ``malformed``: size, magic, version, flags, CRC, a non-finite value;
- ``duplicate`` / ``out_of_order``: sequence equal to / below the last taken;
- ``jumped``: the sequence jumped further than the sender can count in the time since the
  last frame taken, or the host time runs ahead of the receive clock by more than
  ``stream.max_age_s`` (beyond the fastest transit seen): refused, never adopted, so one such
  frame cannot lock out the real host;
- ``stale``: host time not after the last taken, or in transit ``stream.max_age_s`` longer
  than the fastest frame seen;
- ``replayed``: no frame taken yet since ``stream on``, and by the host clock as an earlier
  session learnt it the frame was sent before that ``stream on`` (more than
  ``stream.max_age_s``, plus :data:`OFFSET_CREEP` per second since then): a captured frame
  played again. ``stream on`` with ``new_clock`` forgets that clock (a host that rebooted);
- ``superseded``: valid so far, but a newer one arrived in the same poll (only the newest of
  each poll is judged further and goes to the loop);
- ``rejected``: outside the workspace or faster than the speed limits over the receive-time
  difference (plus ``stream.jitter_s``): :class:`controller.rig.feasibility.SetpointCheck`;
  the first frame after enabling must lie within :data:`START_DISTANCE_M` of the held pose;
- ``frames_ok``: went to the loop.

The loop shapes whatever comes (speed and acceleration limits, :mod:`controller.loop.shaper`)
so no sequence of frames can move the rig faster than the rig file allows. Valid setpoints go
through the setpoint slot, stamped with their receive time (the loop measures its own
packet → reference latency from it). No valid frame for ``stream.timeout_s``: the loop keeps
the last pose as its target (its shaper stops there), ``timeouts`` counts one, and the stream
stays halted until enabled again. Streaming runs only in ENGAGED and only after
:meth:`StreamReceiver.enable`; leaving ENGAGED disables it. Nothing raises out of
:meth:`poll`. Not real-time (the companion).
"""

from __future__ import annotations

import collections
import contextlib
import ipaddress
import math
import os
import select
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from controller.companion.signals import start_thread
from controller.companion.stream_frame import (
    FRAME_SIZE,
    MAGIC,
    VERSION,
    KeyFileError,
    decode_frame,
    encode_frame,
    load_key,
    mac_ok,
)
from controller.ipc.protocol import COL_MOTION, COL_R, LoopState, SetpointMode
from controller.rig.feasibility import SetpointCheck

if TYPE_CHECKING:
    from controller.config.records import RigConfig
    from controller.ipc.region import Shared

MAX_PER_POLL = 256  # datagrams read in one poll; the rest wait (kernel-stamped) for the next
GIL_SWITCH_S = 2e-4
STREAM_PRIORITY_BELOW = 10  # SCHED_FIFO priority of the thread: the loop's minus this
SERVE_TICK_S = 0.005  # the thread's longest sleep while enabled: how late a timeout is seen
IDLE_TICK_S = 0.1  # … and while not (nothing to time out)
FLOOD_DATAGRAMS = 64  # a poll that read this many …
FLOOD_PAUSE_S = 0.002  # … is followed by this pause (a flood costs ≤ ~15 % of a CPU)
START_DISTANCE_M = 0.005
OFFSET_CREEP = 1e-3  # s/s: how fast the fastest-transit estimate may drift (host clock)
SEQ_SLACK = 64  # a sequence may skip this many frames (lost datagrams) …
SEQ_RATE_FACTOR = 4  # … plus this many per loop period since the last frame taken
FOREIGN_LOG_S = 1.0
FOREIGN_SOURCES_MAX = 64
COUNTERS = ("frames_ok", "malformed", "stale", "duplicate", "out_of_order", "jumped",
            "replayed", "rejected", "unauthorized", "foreign", "unauthenticated", "superseded",
            "ignored", "timeouts")  # fmt: skip
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform == "linux" else None)
_TIMESPEC = struct.Struct("@qq")
_ANC_SIZE = socket.CMSG_SPACE(_TIMESPEC.size)


class StreamError(Exception):
    """The stream cannot be set up (bind, key) or switched on now; the message says why."""


Sink = Callable[[tuple[float, ...], float], None]
EventSink = Callable[[str, dict[str, Any]], None]
Source = tuple[Any, int]


class StreamReceiver:
    """The UDP endpoint: select on :meth:`fileno`, call :meth:`poll` when readable and at least
    every companion poll (the timeout needs it). Binds and loads the key in the constructor
    (:class:`StreamError`).

    ``sink(pose, received_s)`` takes each valid setpoint (default: the shared setpoint slot,
    POSE); ``on_event(name, fields)`` hears "stream_enabled", "stream_disabled",
    "stream_timeout", "stream_bound", "stream_foreign"; ``clock`` (tests) replaces both the
    kernel's receive stamps and the monotonic clock.
    """

    def __init__(
        self,
        config: RigConfig,
        shared: Shared | None,
        *,
        sink: Sink | None = None,
        on_event: EventSink | None = None,
        clock: Callable[[], float] | None = None,
    ) -> None:
        sc = config.stream
        self.shared = shared
        self.clock = clock or time.monotonic
        self._kernel_stamps = clock is None and SO_TIMESTAMPNS is not None
        self.sink = sink or self._to_slot
        self.on_event = on_event or (lambda name, fields: None)
        self.timeout_s, self.max_age_s, self.jitter_s = sc.timeout_s, sc.max_age_s, sc.jitter_s
        self.seq_rate_hz = SEQ_RATE_FACTOR * config.loop.rate_hz
        # the thread's priority: real time (where allowed) but below the loop's
        self.rt_priority = max(0, config.loop.rt_priority - STREAM_PRIORITY_BELOW)
        self.allow = frozenset(ipaddress.ip_address(a) for a in sc.allow)
        try:
            self.key = None if sc.key_file is None else load_key(sc.key_file)
        except KeyFileError as exc:
            raise StreamError(str(exc)) from None
        self.check = SetpointCheck(config, sc.extend_speed_max_m_s, sc.retract_speed_max_m_s)
        self.counts = dict.fromkeys(COUNTERS, 0)
        self.enabled = self.halted = False
        self.last_reason: str | None = None
        self.last_pose: tuple[float, ...] | None = None
        self.sender: Source | None = None  # the source the stream is bound to
        self._bound_at_enable = False
        self._seq: int | None = None
        self._host_t = self._offset = self._valid_at = self._enabled_at = 0.0
        self._prior: tuple[float, float] | None = None  # (offset, last taken) of a session
        self._start_legs: list[float] | None = None
        self._foreign: dict[str, int] = {}
        self._foreign_logged: dict[str, int] = {}
        self._foreign_log_at = 0.0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._queued: collections.deque[tuple[str, dict[str, Any]]] = collections.deque()
        self._read_last = 0
        self._last_source: Any = None
        self._last_src: Source = (None, 0)
        self._buf = bytearray(512)
        self._bufs = [self._buf]
        self.sock = _bind(sc.bind_address, sc.port, self._kernel_stamps)
        self.address = self.sock.getsockname()[:2]

    def fileno(self) -> int:
        return self.sock.fileno()

    def start(self) -> None:
        """Serve the socket from a thread of its own: it wakes on each datagram and takes it
        to the loop at once, whatever the companion's main thread is doing (telemetry,
        recording, clients). Events then wait in a queue for :meth:`deliver_events`, so the
        caller's logging never runs on this thread."""
        events = self._queued
        self.on_event = lambda name, fields: events.append((name, fields))
        # The thread waits for the GIL at most this long (default 5 ms) when it wakes on a
        # datagram while the main thread computes.
        sys.setswitchinterval(min(sys.getswitchinterval(), GIL_SWITCH_S))
        self._thread = threading.Thread(target=self._serve, name="stream", daemon=True)
        start_thread(self._thread)

    def deliver_events(self, on_event: EventSink) -> None:
        """Hand the events the thread queued to ``on_event`` (the caller's thread)."""
        events = self._queued
        while events:
            on_event(*events.popleft())

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self.sock.close()

    def _serve(self) -> None:
        if self.rt_priority:
            with contextlib.suppress(OSError, AttributeError):  # unprivileged: as it is
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.rt_priority))
        sock, stop = self.sock, self._stop
        while not stop.is_set():
            try:
                select.select([sock], [], [], SERVE_TICK_S if self.enabled else IDLE_TICK_S)
            except (OSError, ValueError):  # closed under us
                return
            self.poll()
            if self._read_last >= FLOOD_DATAGRAMS:
                time.sleep(FLOOD_PAUSE_S)  # a flood: leave the CPU to everything else

    def counters(self) -> dict[str, Any]:
        """For ``status``: enabled, halted, every counter, the last rejection's reason, the
        address it listens on, the sender it is bound to, whether frames need the MAC."""
        with self._lock:
            return self._counters()

    def _counters(self) -> dict[str, Any]:
        return {"enabled": self.enabled, "halted": self.halted, **self.counts,
                "last_reason": self.last_reason,
                "address": f"{self.address[0]}:{self.address[1]}",
                "sender": None if self.sender is None else _text(self.sender),
                "authenticated": self.key is not None}  # fmt: skip

    def enable(self, on: bool, source: str | None = None, new_clock: bool = False) -> None:
        """Switch streaming on (only in ENGAGED: :class:`StreamError` otherwise) or off.

        ``source`` ("address:port", "[v6]:port") binds the stream to that sender; without
        it the sender of the first frame taken after this call is the one. ``new_clock``:
        the host's clock restarted, so earlier sessions say nothing of when a frame was sent.
        """
        with self._lock:
            self._enable(on, source, new_clock)

    def _enable(self, on: bool, source: str | None, new_clock: bool = False) -> None:
        if not on:
            self._disable("request")
            return
        sender = None if source is None else parse_source(source)
        state = self._state()
        if state != LoopState.ENGAGED:
            raise StreamError(
                f"streaming can be enabled only in ENGAGED; the loop is {_name(state)}"
            )
        row = None if self.shared is None else self.shared.latest_telemetry()
        if row is not None and row[COL_MOTION] >= 0:
            raise StreamError("streaming cannot be enabled while a motion plays; stop it first")
        self._flush()
        self.check.reset()
        if self._seq is not None and math.isfinite(self._offset):  # the host clock, learnt
            self._prior = (self._offset, self._valid_at)
        if new_clock:
            self._prior = None
        self._seq, self._offset, self.halted = None, math.inf, False
        self.sender, self._bound_at_enable = sender, sender is not None
        self._foreign.clear()
        self._foreign_logged.clear()
        self._start_legs = self._held_reference()
        self.enabled, self._valid_at = True, self.clock()
        self._enabled_at = self._valid_at
        self.on_event("stream_enabled", {"sender": None if sender is None else _text(sender)})

    def poll(self) -> int:
        """Read every pending datagram, forward the newest valid pose; the count forwarded."""
        try:
            with self._lock:
                return self._poll()
        except Exception as exc:  # never out of the receiver: count it, keep the rig held
            self.last_reason = f"internal error: {exc!r}"
            return 0

    # ---- internals ------------------------------------------------------------------------

    def _poll(self) -> int:
        if self.enabled and self._state() != LoopState.ENGAGED:
            self._disable("left ENGAGED")
        newest = None
        to_mono = time.monotonic() - time.time()  # kernel stamps are CLOCK_REALTIME
        self._read_last = 0
        for _ in range(MAX_PER_POLL):
            got = self._receive(to_mono)
            if got is None:
                break
            self._read_last += 1
            n, source, now = got
            frame = self._screen(memoryview(self._buf)[:n], source, now, newest)
            if frame is not None:
                if newest is not None:
                    self.counts["superseded"] += 1
                newest = frame
        forwarded = 0
        if newest is not None and self._judge(*newest):
            forwarded = 1
        now = self.clock()
        started = self._seq is not None  # before the first frame the loop holds anyway
        if self.enabled and started and not self.halted and now - self._valid_at > self.timeout_s:
            self.halted = True
            self.counts["timeouts"] += 1
            self.on_event("stream_timeout", {"after_s": round(now - self._valid_at, 4),
                                             "last_pose": self.last_pose})  # fmt: skip
        if self._foreign and now - self._foreign_log_at >= FOREIGN_LOG_S:
            self._log_foreign(now)
        return forwarded

    def _frame(self, data: memoryview, source: Any, now: float) -> tuple[float, ...] | None:
        """One datagram on its own, every check: the pose if it went to the sink."""
        frame = self._screen(data, source, now, None)
        return frame[2] if frame is not None and self._judge(*frame) else None

    def _receive(self, to_mono: float) -> tuple[int, Any, float] | None:
        """One datagram into the buffer: (size, source, receive time), or None if none."""
        try:
            if not self._kernel_stamps:
                n, source = self.sock.recvfrom_into(self._buf)
                return n, source, self.clock()
            n, anc, _flags, source = self.sock.recvmsg_into(self._bufs, _ANC_SIZE)
        except OSError:  # BlockingIOError: nothing more; anything else: try next poll
            return None
        for level, kind, data in anc:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(data) >= 16:
                sec, nsec = _TIMESPEC.unpack_from(data)
                return n, source, sec + nsec * 1e-9 + to_mono
        return n, source, time.monotonic()

    def _screen(
        self, data: memoryview, source: Any, now: float, newest: tuple | None
    ) -> tuple | None:
        """The cheap checks of one datagram, in the order of the module doc up to
        ``superseded``; (seq, host time, pose, source, now) if it may be judged further."""
        counts = self.counts
        if self.allow and _address(source) not in self.allow:
            counts["unauthorized"] += 1
            return None
        if not self.enabled or self.halted:
            counts["ignored"] += 1
            return None
        if source != self._last_source:
            self._last_source, self._last_src = source, _source(source)
        src = self._last_src
        sender = self.sender if self.sender is not None else (newest and newest[3])
        if sender and src != sender:
            self._count_foreign(src)
            return None
        key = self.key
        if key is not None and not mac_ok(data, key):
            counts["unauthenticated"] += 1
            return None
        frame = decode_frame(data, key)
        if frame is None:
            counts["malformed"] += 1
            return None
        seq, host_t, pose = frame
        last_seq = self._seq if newest is None else newest[0]
        last_host_t = self._host_t if newest is None else newest[1]
        if last_seq is not None:
            if seq == last_seq:
                counts["duplicate"] += 1
                return None
            if seq < last_seq:
                counts["out_of_order"] += 1
                return None
        reason = self._jump(seq, host_t, now)
        if reason is not None:
            counts["jumped"] += 1
            self.last_reason = reason
            return None
        if self._seq is None and self._prior is not None:
            reason = self._replayed(host_t)
            if reason is not None:
                counts["replayed"] += 1
                self.last_reason = reason
                return None
        transit = now - host_t
        offset = min(self._offset + OFFSET_CREEP * (now - self._valid_at), transit)
        if (last_seq is not None and host_t <= last_host_t) or transit - offset > self.max_age_s:
            counts["stale"] += 1
            return None
        return seq, host_t, pose, src, now

    def _jump(self, seq: int, host_t: float, now: float) -> str | None:
        """Why a frame's sequence or host time jumps away from the frames taken, or None."""
        if self._seq is None:
            return None
        elapsed = max(0.0, now - self._valid_at)
        allowed = SEQ_SLACK + self.seq_rate_hz * elapsed
        if seq - self._seq > allowed:
            return (f"sequence jumps by {seq - self._seq} in {elapsed * 1e3:.1f} ms; at most "
                    f"{allowed:.0f} frames can be lost in that time")  # fmt: skip
        ahead = (self._offset + OFFSET_CREEP * elapsed) - (now - host_t)
        if ahead > self.max_age_s:
            return (f"host time jumps {ahead * 1e3:.1f} ms ahead of the receive clock, beyond "
                    f"stream.max_age_s {self.max_age_s * 1e3:g} ms")  # fmt: skip
        return None

    def _replayed(self, host_t: float) -> str | None:
        """Why a first frame after ``stream on`` was sent before it, or None."""
        offset, last_at = self._prior
        sent_at = host_t + offset  # its receive time at the fastest transit seen
        allowed = self.max_age_s + OFFSET_CREEP * max(0.0, self._enabled_at - last_at)
        early = self._enabled_at - sent_at
        if early <= allowed:
            return None
        return (f"sent {early:.3f} s before this stream on, by the host clock the last session "
                "showed: a replay of an old frame? (stream on with new_clock if the host's "
                "clock restarted)")  # fmt: skip

    def _judge(self, seq: int, host_t: float, pose: tuple, src: Source, now: float) -> bool:
        """The workspace, speed and start checks of the newest frame of a poll; forward it."""
        reason = self.check.check(now + self.jitter_s, pose)
        if reason is None and self._start_legs is not None:
            far = self.check.distance_m(self._start_legs)
            if far > START_DISTANCE_M:
                reason = (f"first setpoint {far * 1e3:.1f} mm from the held pose; it must "
                          f"start within {START_DISTANCE_M * 1e3:g} mm")  # fmt: skip
        if reason is not None:
            self.counts["rejected"] += 1
            self.last_reason = reason
            return False
        self.check.accept(now)
        transit = now - host_t
        offset = min(self._offset + OFFSET_CREEP * (now - self._valid_at), transit)
        self._seq, self._host_t, self._offset, self._valid_at = seq, host_t, offset, now
        self._start_legs = None
        if self.sender is None:
            self.sender = src
            self.on_event("stream_bound", {"sender": _text(src)})
        self.counts["frames_ok"] += 1
        self.last_pose = pose
        self.sink(pose, now)
        return True

    def _count_foreign(self, src: Source) -> None:
        self.counts["foreign"] += 1
        name = _text(src)
        seen = self._foreign
        if name not in seen:
            if len(seen) >= FOREIGN_SOURCES_MAX:
                name = "other"
            else:
                self.on_event("stream_foreign", {"source": name, "frames": 1,
                                                 "sender": _text(self.sender)})  # fmt: skip
                self._foreign_logged[name] = 1
        seen[name] = seen.get(name, 0) + 1

    def _log_foreign(self, now: float) -> None:
        """Once a second: each foreign source with frames since it was last logged."""
        self._foreign_log_at = now
        logged = self._foreign_logged
        for name, frames in self._foreign.items():
            if frames > logged.get(name, 0):
                self.on_event("stream_foreign", {"source": name, "frames": frames,
                                                 "sender": _text(self.sender)})  # fmt: skip
                logged[name] = frames

    def _disable(self, why: str) -> None:
        if self.enabled:
            self.enabled = False
            self.on_event("stream_disabled", {"why": why})

    def _flush(self) -> None:
        """Drop datagrams that queued while the stream was off."""
        for _ in range(MAX_PER_POLL):
            try:
                self.sock.recvfrom_into(self._buf)
            except OSError:
                return
            self.counts["ignored"] += 1

    def _state(self) -> int:
        return LoopState.ENGAGED if self.shared is None else self.shared.state()[0]

    def _held_reference(self) -> list[float] | None:
        row = None if self.shared is None else self.shared.latest_telemetry()
        return None if row is None else [float(v) for v in row[COL_R : COL_R + 6]]

    def _to_slot(self, pose: tuple[float, ...], received_s: float) -> None:
        if self.shared is not None:
            self.shared.write_setpoint(SetpointMode.POSE, pose, received_s)


def parse_source(text: str) -> Source:
    """``"address:port"`` or ``"[v6 address]:port"`` as a source; :class:`StreamError` if not."""
    host, sep, port = text.rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    ip = _address((host, 0)) if sep else None
    if ip is None or not port.isdigit() or not 0 < int(port) < 65536:
        raise StreamError(f"stream source {text!r}: expected address:port, e.g. "
                          "192.168.1.20:40000 or [fd00::20]:40000 (a literal IP address and a "
                          "port 1-65535)")  # fmt: skip
    return ip, int(port)


def _bind(address: str, port: int, kernel_stamps: bool) -> socket.socket:
    family = socket.AF_INET6 if ipaddress.ip_address(address).version == 6 else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        if kernel_stamps:
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        sock.bind((address, port))
        sock.setblocking(False)
    except OSError as exc:
        sock.close()
        raise StreamError(
            f"stream: cannot bind UDP {address}:{port} (stream.bind_address, stream.port): "
            f"{exc.strerror or exc}"
        ) from exc
    return sock


def _address(source: Any) -> Any:
    try:
        ip = ipaddress.ip_address(source[0])
    except (ValueError, TypeError, IndexError):
        return None
    mapped = getattr(ip, "ipv4_mapped", None)
    return mapped or ip


def _source(source: Any) -> Source:
    """(address, port) of a socket address, IPv4-mapped IPv6 addresses as IPv4."""
    try:
        return _address(source), int(source[1])
    except (TypeError, ValueError, IndexError):
        return None, 0


def _text(source: Source | None) -> str | None:
    if source is None:
        return None
    ip, port = source
    return f"[{ip}]:{port}" if getattr(ip, "version", 4) == 6 else f"{ip}:{port}"


def _name(state: int) -> str:
    try:
        return LoopState(state).name
    except ValueError:
        return str(state)


__all__ = [
    "COUNTERS",
    "FRAME_SIZE",
    "MAGIC",
    "VERSION",
    "StreamError",
    "StreamReceiver",
    "decode_frame",
    "encode_frame",
    "parse_source",
]
