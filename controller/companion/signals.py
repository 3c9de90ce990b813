"""SIGTERM/SIGINT for the companion: handlers that only write to a socketpair.

As nobodd: no work happens inside a handler; the main loop ``select``s on the pipe and turns
what arrives into commands, which also makes shutdown testable. Not real-time.
"""

from __future__ import annotations

import contextlib
import signal
import socket
import threading
from collections.abc import Iterator
from multiprocessing import resource_tracker

__all__ = [
    "STOP_SIGNALS",
    "SignalPipe",
    "children_ignore_stop_signals",
    "ignore_stop_signals",
    "start_thread",
]

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


class SignalPipe:
    """While entered, SIGTERM/SIGINT write their number to a socketpair; :meth:`read` them."""

    def __enter__(self) -> SignalPipe:
        self._rx, self._tx = socket.socketpair()
        self._rx.setblocking(False)
        self._tx.setblocking(False)
        self._previous = {s: signal.signal(s, self._handler) for s in STOP_SIGNALS}
        return self

    def __exit__(self, *exc: object) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._rx.close()
        self._tx.close()

    def _handler(self, signum: int, frame: object) -> None:
        with contextlib.suppress(OSError):
            self._tx.send(bytes((signum,)))

    def fileno(self) -> int:
        return self._rx.fileno()

    def read(self) -> list[int]:
        """Signal numbers received since the last call."""
        try:
            return list(self._rx.recv(64))
        except BlockingIOError:
            return []


@contextlib.contextmanager
def children_ignore_stop_signals() -> Iterator[None]:
    """While a child starts, SIGINT/SIGTERM are blocked in this thread only; the child inherits
    them blocked and ignores them itself before it unblocks them (:func:`ignore_stop_signals`).

    Our handlers stay: a signal that arrives meanwhile is handled here, whichever thread the
    kernel hands it to (one that does not block it: a library's native thread, such as
    OpenBLAS's, started by ``import numpy``). Ignoring them here while the child started, as
    before, discarded one handed to such a thread: a SIGTERM a few milliseconds into start-up
    was lost. The child must not die of a signal meant for us (a terminal's ^C reaches the
    whole group): blocked from its first instruction, ignored from its first line.
    multiprocessing's resource tracker, started by the first spawn, unblocks them in the
    thread that starts it (3.11: ``ensure_running``'s bpo-33613 mask), so it starts first.
    """
    resource_tracker.ensure_running()
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


def ignore_stop_signals(signals: tuple[signal.Signals, ...] = STOP_SIGNALS) -> None:
    """A child's first line: ``signals`` ignored (one pending meanwhile is discarded), then
    unblocked (:func:`children_ignore_stop_signals` started it with them blocked)."""
    for signum in signals:
        signal.signal(signum, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, signals)


def start_thread(thread: threading.Thread) -> None:
    """Start ``thread`` with SIGINT/SIGTERM blocked in it (a new thread inherits the mask of
    the one that starts it), so that the kernel hands them to the main thread only.

    The main thread's ``select`` then wakes for them at once (Python runs handlers in the main
    thread; one taken by another thread waits for the main thread's next bytecode). The
    companion's pulse thread (pulse.c) blocks all.
    """
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        thread.start()
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
