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

__all__ = ["STOP_SIGNALS", "SignalPipe", "children_ignore_stop_signals", "start_thread"]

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
    """While a child starts, SIGINT/SIGTERM are blocked here and ignored (inherited by it).

    Blocking first keeps a signal that arrives meanwhile pending for our own handler.
    """
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    handlers = {s: signal.signal(s, signal.SIG_IGN) for s in STOP_SIGNALS}
    try:
        yield
    finally:
        for signum, handler in handlers.items():
            signal.signal(signum, handler)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


def start_thread(thread: threading.Thread) -> None:
    """Start ``thread`` with SIGINT/SIGTERM blocked in it (a new thread inherits the mask of
    the one that starts it), so that the kernel hands them to the main thread only.

    While a child starts, the main thread blocks them and ignores them
    (:func:`children_ignore_stop_signals`); one handed meanwhile to a thread that did not block
    them was discarded as ignored: a SIGTERM a few milliseconds into start-up was lost, and the
    daemon ran on until it was killed. The companion's pulse thread (pulse.c) blocks all.
    """
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        thread.start()
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
