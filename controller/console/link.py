"""The console's connection to the daemon's command socket (docs: the socket contract).

One Unix-socket connection carries everything: the console subscribes to the decimated
telemetry (at the daemon's default rate if it refuses the console's), polls ``status`` a few
times a second and forwards the operator's commands. Replies come back in order and carry
the request's ``id``; unsolicited ``event`` lines go to a callback. When the daemon goes away
(EOF, error, or a status reply later than ``reply_timeout_s``) the link reports itself down
and reconnects by itself. Not real-time: this runs in the console process, never in the loop
process.
"""

from __future__ import annotations

import asyncio
import itertools
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

PROTOCOL_VERSION = 1
LINE_LIMIT_BYTES = 4 * 1024 * 1024
ESTOP_SUFFIX = ".estop"  # the e-stop socket: the command socket's path + this (docs/protocol.md)
REFUSAL_READ_S = 0.5  # after a failed write, the wait for the daemon's refusal line
ESTOP_REPLY_S = 2.0  # it answers within 50 ms; past this, the command socket


class LinkDownError(Exception):
    """The daemon is not connected, or went away before it replied."""


class DaemonLink:
    """A self-reconnecting client of the command socket.

    ``on_event(line)`` receives each unsolicited line (telemetry, log); ``on_status(status or
    None)`` each status reply, and None when the link goes down. Both are called on the
    event loop and must not block.
    """

    def __init__(
        self,
        socket_path: Path,
        on_event: Callable[[dict[str, Any]], None],
        on_status: Callable[[dict[str, Any] | None], None],
        *,
        rate_hz: float = 30.0,
        status_period_s: float = 0.2,
        reply_timeout_s: float = 2.0,  # 0.6 s flapped at load 14 with the console at nice 10
        retry_s: float = 0.25,
    ) -> None:
        self.socket_path = Path(socket_path)
        self._on_event = on_event
        self._on_status = on_status
        self._rate_hz = rate_hz
        self._status_period_s = status_period_s
        self._reply_timeout_s = reply_timeout_s
        self._retry_s = retry_s
        self._ids = itertools.count(1)
        self._pending: dict[int, asyncio.Future[dict[str, Any]]] = {}
        self._writer: asyncio.StreamWriter | None = None
        self.connected = False
        self.last_error = "not connected yet"
        self._refusal = ""  # the daemon's refusal of this connection (not_permitted, busy)

    async def run(self) -> None:
        """Connect, serve, and reconnect forever (cancel the task to stop)."""
        while True:
            self._refusal = ""
            try:
                await self._session()
            except (TimeoutError, OSError, ValueError, LinkDownError) as exc:
                self.last_error = self._refusal or _describe(exc, self.socket_path)
            finally:
                self._down()
            await asyncio.sleep(self._retry_s)

    async def request(self, cmd: str, timeout_s: float = 5.0, **args: Any) -> dict[str, Any]:
        """Send one request; return the reply (``ok`` true or false) as the daemon sent it.

        ``estop`` goes to the e-stop socket first, as ``stewartctl estop`` does: its own
        process, which the companion's poll cannot delay, and reachable while this link is
        down; the command socket if it gives no reply.
        """
        if cmd == "estop" and not args:
            reply = await self._estop_socket(timeout_s)
            if reply is not None:
                return reply
        writer = self._writer
        if writer is None or not self.connected:
            raise LinkDownError(f"daemon not connected ({self.last_error})")
        ident = next(self._ids)
        future: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()
        self._pending[ident] = future
        line = json.dumps({"v": PROTOCOL_VERSION, "id": ident, "cmd": cmd, **args})
        try:
            writer.write(line.encode() + b"\n")
            await writer.drain()
            # asyncio.timeout, not wait_for: on Python 3.11 wait_for loses a cancel that
            # arrives as the reply does (gh-86296), and run() then never ends at shutdown
            async with asyncio.timeout(timeout_s):
                return await future
        except (TimeoutError, OSError) as exc:
            raise LinkDownError(f"no reply to {cmd!r}: {_describe(exc)}") from exc
        finally:
            self._pending.pop(ident, None)

    async def _estop_socket(self, timeout_s: float) -> dict[str, Any] | None:
        """The e-stop socket's reply to one ``estop``; None if it is not there or silent."""
        path = self.socket_path.with_name(self.socket_path.name + ESTOP_SUFFIX)
        line = json.dumps({"v": PROTOCOL_VERSION, "id": next(self._ids), "cmd": "estop"})
        try:
            async with asyncio.timeout(min(timeout_s, ESTOP_REPLY_S)):
                reader, writer = await asyncio.open_unix_connection(str(path))
                try:
                    writer.write(line.encode() + b"\n")
                    await writer.drain()
                    answer = await reader.readline()
                finally:
                    writer.close()
            message = json.loads(answer, parse_constant=_not_a_number)
        except (TimeoutError, OSError, ValueError):
            return None
        return message if isinstance(message, dict) and "ok" in message else None

    async def _session(self) -> None:
        reader, writer = await asyncio.open_unix_connection(
            str(self.socket_path), limit=LINE_LIMIT_BYTES
        )
        self._writer = writer
        self.connected = True
        read_task = asyncio.create_task(self._read(reader))
        try:
            reply = await self.request(
                "subscribe", timeout_s=self._reply_timeout_s, rate_hz=self._rate_hz
            )
            if not reply.get("ok"):  # above the daemon's operator.subscribe_rate_max_hz
                await self.request("subscribe", timeout_s=self._reply_timeout_s)
            while not read_task.done():
                reply = await self.request("status", timeout_s=self._reply_timeout_s)
                if reply.get("ok"):
                    self.last_error = ""
                    self._on_status(reply["result"])
                await asyncio.wait({read_task}, timeout=self._status_period_s)
            read_task.result()
        except (OSError, LinkDownError):
            # A refusal (not_permitted, busy) is one line and a close, which a write can meet
            # first: the reader takes the line that waits, so the console can say why.
            await asyncio.wait({read_task}, timeout=REFUSAL_READ_S)
            raise
        finally:
            read_task.cancel()
            # gather, not a suppressed await: a cancel of this task that arrives here must still
            # end it (a suppressed CancelledError left run() reconnecting forever at shutdown).
            await asyncio.gather(read_task, return_exceptions=True)
            writer.close()

    async def _read(self, reader: asyncio.StreamReader) -> None:
        try:
            while True:
                self._dispatch(await reader.readline())
        except Exception as exc:
            self.last_error = _describe(exc)
            self._fail_pending()
            raise

    def _dispatch(self, line: bytes) -> None:
        if not line:
            raise LinkDownError("the daemon closed the connection")
        message = json.loads(line, parse_constant=_not_a_number)
        if isinstance(message, dict):
            if "event" in message:
                self._on_event(message)
                return
            future = self._pending.get(message.get("id"))
            if future is not None and not future.done():
                future.set_result(message)
            elif message.get("id") is None and message.get("ok") is False:
                error = message.get("error") or {}
                self._refusal = f"refused: {error.get('code')}: {error.get('message')}"
                raise LinkDownError(self._refusal)

    def _fail_pending(self) -> None:
        for future in self._pending.values():
            if not future.done():
                future.set_exception(LinkDownError(f"daemon went away ({self.last_error})"))

    def _down(self) -> None:
        was_up = self.connected
        self.connected = False
        self._writer = None
        self._fail_pending()
        self._pending.clear()
        if was_up or self.last_error:
            self._on_status(None)


def _describe(exc: BaseException, path: Path | None = None) -> str:
    if isinstance(exc, TimeoutError):
        return "the daemon did not reply in time"
    if isinstance(exc, FileNotFoundError | ConnectionRefusedError) and path is not None:
        return f"no daemon listening at {path}"
    return str(exc) or type(exc).__name__


def _not_a_number(name: str) -> None:
    """NaN and ±Infinity (not JSON, which a browser refuses) are read as null."""
    return None
