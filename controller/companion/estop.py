"""The e-stop's path in the companion: the shortest, and shared with nothing that can fill up.

``stewartctl estop`` takes a shorter one still, which does not pass through the companion at
all: the e-stop socket (:mod:`controller.companion.estop_listener`, a process of its own at
SCHED_FIFO with its own word of the region). What follows is the command socket's ``estop``
(the console's, a script's, a client without the e-stop socket).

Every such request (a socket client's ``estop``, also from a connection over the limits,
which the server holds in a reserved slot for it; a second stop signal) ends in
:meth:`EstopPath.request`, which first bumps the region's e-stop word
(:meth:`controller.ipc.region.Shared.request_estop`) and only then logs. The loop reads that
word at the start of every tick, before its command ring, and trips ESTOP (valves null in
that tick). So the e-stop never waits behind queued commands, a full command ring, a state
check, a file or a recording; what can delay it is only the companion's own poll, which
keeps every step bounded (socket reads, datagrams, telemetry rows per poll) and does its
slow work elsewhere (motion files in a child process, recordings in a writer thread).

During a ``set_gains`` restart no loop may be running: the request is kept and the new loop
starts with the word set, so it latches ESTOP at its first tick (valves are null meanwhile:
READY, or no loop at all). ``stewartd bench estop`` measures request → valves null under
attack. Not real-time.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from controller.companion.requests import ProtocolError, parse_request

if TYPE_CHECKING:
    from controller.ipc.region import Shared

__all__ = ["EstopPath", "is_estop_line"]


def is_estop_line(line: bytes) -> bool:
    """Whether one request line (without its newline) is a well-formed ``estop``."""
    try:
        return parse_request(line).cmd == "estop"
    except ProtocolError:
        return False


class EstopPath:
    """The one writer of the e-stop word; counts requests, keeps one for the next loop."""

    def __init__(self, shared: Shared, log: Any) -> None:
        self.shared, self.log = shared, log
        self.requests = 0
        self.loop_running = True  # False while a set_gains restart stops the loop
        self.pending = False  # asked while no loop ran (a restart): the next loop latches it

    def request(self, **who: Any) -> None:
        """E-stop now: the word first, the log line after."""
        running = self.loop_running
        if running:
            self.shared.request_estop()
        else:
            self.pending = True
        self.requests += 1
        self.log.warning("command", command="ESTOP", arg=0.0, pending=not running, **who)

    def noted(self, **who: Any) -> None:
        """The e-stop socket's listener took a request (it wrote its own word): count, log."""
        self.requests += 1
        self.log.warning("command", command="ESTOP", arg=0.0, **who)

    def loop_stopping(self) -> None:
        """A restart stops the loop: from now on keep a request for the next one."""
        self.loop_running = False

    def before_start(self) -> None:
        """A loop is about to start: it latches ESTOP at once if one was asked meanwhile."""
        self.shared.clear_estop(pending=self.pending)
        self.pending = False
        self.loop_running = True
