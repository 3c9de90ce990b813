"""Everything the loop publishes, drained once a poll and handed to whoever reads it.

:meth:`Fanout.drain` empties the region's rings: backend events to the HAL log, loop events
to the :class:`~.loop_view.LoopView`, telemetry rows to the run summary, the recording
(:class:`Recordings`) and the socket's subscribers (:class:`Subscribers`, each at its own
rate), the loop's messages to the log and the warnings, and the state to systemd's STATUS=.
Each reader takes the rows as they are; none reaches into another. Not real-time.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from controller.companion.events import enum_name
from controller.companion.files import FileAccessError, open_in
from controller.companion.recorder import Recorder, RecordingError
from controller.companion.requests import PROTOCOL_VERSION, encode
from controller.companion.status import PoseTracker, adaptive_values
from controller.ipc.protocol import (
    COL_R,
    COL_STATE,
    COL_T,
    COL_U,
    COL_Y,
    COL_YM,
    LoopState,
    parse_kernels,
)

if TYPE_CHECKING:
    from collections.abc import Callable

    from controller.companion.hal_log import HalLog
    from controller.companion.loop_view import LoopView
    from controller.companion.report import TelemetrySummary
    from controller.companion.sdnotify import Notifier
    from controller.companion.server import ControlServer
    from controller.config.records import RigConfig
    from controller.ipc.region import Shared

__all__ = ["STATUS_EVERY_S", "Fanout", "Recordings", "Subscribers"]

STATUS_EVERY_S = 10.0


class Recordings:
    """The recording being written (at most one) and those done, with their final counts."""

    def __init__(self, log: Any, record_dir: Path, preamble: Callable[[], tuple[str, ...]]) -> None:
        self.log, self.record_dir, self._preamble = log, record_dir, preamble
        self.current: Recorder | None = None
        self.done: list[dict[str, Any]] = []
        self._closing: list[Recorder] = []  # stopped, still writing their queue

    def start(
        self, path: str, *, confined: bool = False, what: str = "record start", **source: Any
    ) -> dict[str, Any]:
        """Record to ``path``; ``confined`` (a socket client's, the command line's): only
        inside ``record_dir``, refusals naming ``what`` asked."""
        preamble = self._preamble()
        if confined:
            try:
                fd, where = open_in(self.record_dir, path, what, create=True)
            except FileAccessError as exc:
                raise RecordingError(str(exc).removeprefix("record start: ")) from None
            self.current = Recorder(where, fd=fd, preamble=preamble, child=True)
        else:
            self.current = Recorder(Path(path), preamble=preamble, child=True)
        self.log.info("record_start", file=str(self.current.path), **source)
        return self.current.info()

    def stop(self, wait: bool = True, **source: Any) -> dict[str, Any]:
        """Stop; ``wait`` False: the writer ends its queue by itself (:meth:`finished`)."""
        recorder, self.current = self.current, None
        recorder.close(wait=wait)
        if not wait:
            self._closing.append(recorder)
        info = recorder.info()
        self.done.append(info)
        self.log.info("record_stop", **info, **source)
        return info

    def finished(self, path: Path) -> dict[str, Any] | None:
        """The final counts of a stopped recording once its writer ended, else None."""
        for recorder in list(self._closing):
            if recorder.path == path and recorder.done():
                self._closing.remove(recorder)
                info = recorder.info()
                for k, done in enumerate(self.done):
                    if done["file"] == info["file"]:
                        self.done[k] = info
                return info
        return None

    def write(self, rows: np.ndarray) -> None:
        if self.current is not None:
            self.current.write(rows)

    def close(self) -> None:
        if self.current is not None:
            self.stop(source="cli")
        for recorder in self._closing:
            recorder.close(wait=True)


class Subscribers:
    """Telemetry and log events for the socket's subscribers, each at its own rate."""

    def __init__(self, config: RigConfig) -> None:
        self.server: ControlServer | None = None
        self.pose = PoseTracker(config)

    def log_record(self, record: dict[str, Any]) -> None:
        if self.server is not None and self.server.subscribers():
            self.server.send_event({"v": PROTOCOL_VERSION, "event": "log", "log": record})

    def publish(self, rows: np.ndarray) -> None:
        server = self.server
        if server is None:
            return
        for client in server.subscribers():
            buckets = np.floor(rows[:, COL_T] * client.rate_hz).astype(np.int64)
            keep = np.flatnonzero(buckets != np.concatenate(([client.bucket], buckets[:-1])))
            keep = keep[buckets[keep] != client.bucket]
            if len(keep) == 0:
                continue
            client.bucket = int(buckets[keep[-1]])
            event = {"v": PROTOCOL_VERSION, "event": "telemetry",
                     "rows": [self._row(rows[k]) for k in keep]}  # fmt: skip
            server.send_to(client, encode(event))

    def _row(self, row: np.ndarray) -> dict[str, Any]:
        return {
            "t_s": float(row[COL_T]),
            "state": enum_name(LoopState, int(row[COL_STATE])),
            "r_m": row[COL_R : COL_R + 6].tolist(),
            "y_m": row[COL_Y : COL_Y + 6].tolist(),
            "ym_m": row[COL_YM : COL_YM + 6].tolist(),
            "u_v": row[COL_U : COL_U + 6].tolist(),
            "pose": self.pose.update(row[COL_Y : COL_Y + 6]),
            "adaptive": adaptive_values(row),
        }


class Fanout:
    """One drain of the region a poll, to the view, the summary, the recording, subscribers."""

    def __init__(
        self,
        shared: Shared,
        view: LoopView,
        hal: HalLog,
        summary: TelemetrySummary,
        recordings: Recordings,
        subscribers: Subscribers,
        notifier: Notifier,
        log: Any,
        backend: str,
    ) -> None:
        self.shared, self.view, self.hal, self.summary = shared, view, hal, summary
        self.recordings, self.subscribers = recordings, subscribers
        self.notifier, self.log, self.backend = notifier, log, backend
        self.ready_sent = False
        self._status_at = time.monotonic()
        self._messages_seen = self._events_dropped = 0

    def drain(self) -> None:
        shared, view = self.shared, self.view
        view.drained_hb = shared.heartbeat()
        events = shared.drain_events()
        # After the events: the backend events pushed before a fault seen above are all here.
        for record in shared.drain_hal_events():
            self.hal.event(*record)
        bias = False
        for event in events:
            bias = view.on_event(*event) or bias
        view.flush_overruns(shared.tick())  # a burst's record once its second has passed
        if bias:
            self.publish_status()
        rows = shared.drain_telemetry()
        self.summary.add(rows)
        if len(rows):
            view.last_row = rows[-1]
            self.recordings.write(rows)
            self.subscribers.publish(rows)
        self._messages()
        dropped = shared.events_dropped()
        if dropped != self._events_dropped:
            self.log.warning("events_dropped", total=dropped)
            self._events_dropped = dropped
        state, fault = shared.state()
        if (state, fault) != (view.state, view.fault):
            self._on_state(state, fault)
        elif time.monotonic() - self._status_at > STATUS_EVERY_S:
            self.publish_status()

    def _messages(self) -> None:
        for line in self.shared.read_messages()[self._messages_seen :]:
            self._messages_seen += 1
            kernels = parse_kernels(line)
            if kernels is not None:  # one line at start: which form each kernel runs
                slow = [name for name, form in kernels.items() if form != "compiled"]
                log = self.log.warning if slow else self.log.info
                log("loop_kernels", **kernels, **({"python": ", ".join(slow)} if slow else {}))
                continue
            note = self.hal.note(line)
            if note is None:
                self.log.warning("loop_message", text=line)
            if note is None and "warning" in line:
                self.view.warnings.append(line.removeprefix("loop: "))
            elif note is not None and note[0] == "warning":
                self.view.warnings.append(f"{self.backend}: {note[1]}")

    def _on_state(self, state: int, fault: int) -> None:
        self.view.on_state(state, fault)
        if self.ready_sent or state in (LoopState.OFF, LoopState.EXITED):
            self.publish_status()
            return
        self.ready_sent = True
        self._status_at = time.monotonic()
        self.notifier.ready(self._status_text())
        self.log.info("ready", state=enum_name(LoopState, state), realtime=self.shared.realtime())

    def publish_status(self) -> None:
        self._status_at = time.monotonic()
        self.notifier.status(self._status_text())

    def _status_text(self) -> str:
        stats = self.shared.stats()
        return self.view.status_text(stats["ticks"], stats["overruns"])
