"""Fan-out of the daemon's status and telemetry to the open pages, never waiting on a slow one.

Each page has a bounded queue; when it is full the oldest message is dropped and counted, so
a stalled browser costs memory bounded by ``QUEUE_MESSAGES`` and never delays the link that
reads the daemon's socket. The daemon's log records (its event log: states, faults, motions,
commands) are kept here too, the last ``EVENTS_KEPT``, so a page that reloads sees them.
Telemetry is thinned to ``rate_hz`` on the telemetry clock (``t_s``) whatever rate the daemon
sends.
"""

from __future__ import annotations

import asyncio
import collections
from collections.abc import Iterable
from typing import Any

QUEUE_MESSAGES = 64
EVENTS_KEPT = 300  # the daemon's log records kept for pages that open (or reload) later
QUIET_EVENTS = {"request"}  # read-only requests, logged at debug level by the daemon
REPEAT_SHOWN = 100  # a run of one warning is pushed to the pages at its first and every 100th


class Decimator:
    """Keeps one row per 1/``rate_hz`` of telemetry time; a clock that jumps back restarts it.

    A row up to a quarter period early is kept: the daemon's own decimation at that rate picks
    the first tick of each 1/``rate_hz`` bucket, 16 or 17 ms apart at 60 Hz, and without the
    slack a 16 ms one was dropped (554 of 600 rows kept). The schedule, not the rows, sets
    the rate, so a faster stream is still thinned to ``rate_hz``.
    """

    def __init__(self, rate_hz: float) -> None:
        self.period_s = 1.0 / rate_hz
        self._early_s = 0.25 * self.period_s
        self._next_t_s = self._last_t_s = float("-inf")

    def keep(self, rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
        kept = []
        for row in rows:
            t_s = row.get("t_s")
            if not isinstance(t_s, int | float):
                continue
            if t_s < self._last_t_s:  # the daemon's clock started again
                self._next_t_s = float("-inf")
            if t_s >= self._next_t_s - self._early_s:
                kept.append(row)
                late = t_s - self._next_t_s > self.period_s
                self._next_t_s = (t_s if late else self._next_t_s) + self.period_s
            self._last_t_s = t_s
        return kept


class Page:
    """One open page: a bounded queue of JSON-ready messages."""

    def __init__(self) -> None:
        self.queue: asyncio.Queue[dict[str, Any]] = asyncio.Queue(QUEUE_MESSAGES)
        self.dropped = 0

    def offer(self, message: dict[str, Any]) -> None:
        if self.queue.full():
            self.queue.get_nowait()
            self.dropped += 1
        self.queue.put_nowait(message)


class Hub:
    """The set of open pages and the last status, for pages that arrive later."""

    def __init__(self, rate_hz: float) -> None:
        self.pages: set[Page] = set()
        self.decimator = Decimator(rate_hz)
        self.last_status: dict[str, Any] = {"type": "status", "connected": False, "status": None}
        self.events: collections.deque[dict[str, Any]] = collections.deque(maxlen=EVENTS_KEPT)

    def join(self) -> Page:
        page = Page()
        page.offer(self.last_status)
        self.pages.add(page)
        return page

    def leave(self, page: Page) -> None:
        self.pages.discard(page)

    def status(self, status: dict[str, Any] | None, error: str = "") -> None:
        self.last_status = {
            "type": "status",
            "connected": status is not None,
            "status": status,
            "error": error,
        }
        self._broadcast(self.last_status)

    def telemetry(self, rows: list[dict[str, Any]]) -> None:
        kept = self.decimator.keep(rows)
        if kept:
            self._broadcast({"type": "telemetry", "rows": kept})

    def log(self, record: dict[str, Any]) -> None:
        """One log record of the daemon: kept (the last EVENTS_KEPT) and pushed to the pages."""
        if record.get("level") == "debug" or record.get("event") in QUIET_EVENTS:
            return
        last = self.events[-1] if self.events else None
        if last is not None and record.get("level") == "warning" and (
            last.get("event"), last.get("level")) == (record.get("event"), "warning"):  # fmt: skip
            # a run of one warning (an overrun a tick in a stall): one record, counted, so it
            # neither floods the pages nor pushes the faults out of the kept history
            record = {**record, "repeated": last.get("repeated", 1) + 1}
            self.events[-1] = record
            if record["repeated"] % REPEAT_SHOWN:
                return
        else:
            self.events.append(record)
        self._broadcast({"type": "event", "record": record})

    def _broadcast(self, message: dict[str, Any]) -> None:
        for page in self.pages:
            page.offer(message)
