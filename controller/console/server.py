"""The console's HTTP and WebSocket endpoints (aiohttp), in their own process.

Routes:

- ``GET /`` the page; ``GET /static/...`` its script, style and the vendored uPlot.
- ``GET /api/status`` the daemon's last status (``connected`` false when it is away).
- ``GET /api/motions`` the motions the daemon can play, each with its verdict on the rig.
- ``GET /api/gains`` the law, every registered law's gains and their names (``laws``: what
  ``set_gains``' optional ``law`` may name); ``GET /api/events`` the daemon's last log records.
- ``POST /api/command`` ``{"cmd": "engage"|"park"|"stop"|"home"|"estop"|"ack"|"play"|"record"|
  "set_gains"|"commission", ...}`` (commission: ``action`` ``abort`` or ``status`` only; a
  commissioning is started with ``stewartctl commission start``):
  forwarded to the daemon; the reply is ``{"sent": ..., "reply": ...}``, status 200 when the
  daemon accepted it, 409 when it refused (``reply.error`` names why), 400 for a request the
  console itself refuses, 503 when the daemon is not connected.
- ``GET /api/recordings`` the daemon's recordings, each with the plots found next to it;
  ``POST /api/plot`` ``{"file": ...}`` makes them (``stewartd plot``, at low priority);
  ``GET /api/plot?file=...&name=...`` serves one PNG of a listed recording.
- ``GET /ws`` a WebSocket that pushes ``status`` (5 Hz), ``telemetry`` decimated to 60 Hz
  (the rows of one daemon line in one message; a page that fell behind gets what queued for
  it merged, one message) and each ``event`` (a log record of the daemon).

Every request passes :func:`controller.console.access.check` first.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import sys
from collections.abc import AsyncIterator
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from aiohttp import WSMsgType, web

from controller.console import access, recordings
from controller.console.hub import Hub
from controller.console.link import DaemonLink, LinkDownError

STATIC = resources.files("controller.console") / "static"
TELEMETRY_RATE_HZ = 60.0  # the page draws 40 frames a second, so most have a new row
WS_HEARTBEAT_S = 30.0  # a ping every 30 s, its pong due within 15 s
NO_ARGS: tuple[str, ...] = ()
COMMANDS: dict[str, tuple[str, ...]] = {
    "engage": NO_ARGS,
    "park": NO_ARGS,
    "stop": NO_ARGS,
    "home": NO_ARGS,
    "estop": NO_ARGS,
    "ack": NO_ARGS,
    "play": ("motion",),
    "record": ("action", "file"),
    "set_gains": (
        "gains",
        "law",
    ),  # law: a name of the gains reply's "laws" (the daemon's registry)
    "commission": ("action",),
}
RECORD_ACTIONS = ("start", "stop")
COMMISSION_ACTIONS = ("abort", "status")
LINK_KEY = web.AppKey("link", DaemonLink)
HUB_KEY = web.AppKey("hub", Hub)
SETTINGS_KEY = web.AppKey("settings", "Settings")


@dataclass(frozen=True)
class Settings:
    """What one console serves: the daemon's socket, the token every request carries, and
    the Host names it answers to (:func:`controller.console.access.served_names`)."""

    socket_path: Path
    token: str
    names: frozenset[str] = access.LOOPBACK_NAMES
    rate_hz: float = TELEMETRY_RATE_HZ
    plot_command: tuple[str, ...] = (sys.executable, "-m", "controller.cli", "plot")


class BadRequestError(Exception):
    """A request the console refuses before it reaches the daemon."""


def make_app(settings: Settings) -> web.Application:
    """The application; the daemon link starts and stops with it."""
    app = web.Application(middlewares=[_guard], client_max_size=64 * 1024)
    hub = Hub(settings.rate_hz)
    app[SETTINGS_KEY] = settings
    app[HUB_KEY] = hub
    app[LINK_KEY] = DaemonLink(
        settings.socket_path,
        on_event=lambda event: _on_event(hub, event),
        on_status=lambda status: hub.status(status, app[LINK_KEY].last_error),
        rate_hz=settings.rate_hz,
    )
    app.cleanup_ctx.append(_run_link)
    app.add_routes(
        [
            web.get("/", _index),
            web.get("/static/{path:.+}", _static),
            web.get("/api/status", _status),
            web.get("/api/motions", _motions),
            web.get("/api/gains", _gains),
            web.get("/api/events", _events),
            web.post("/api/command", _command),
            web.get("/api/recordings", _recordings),
            web.post("/api/plot", _make_plots),
            web.get("/api/plot", _plot),
            web.get("/ws", _websocket),
        ]
    )
    return app


async def _run_link(app: web.Application) -> AsyncIterator[None]:
    task = asyncio.create_task(app[LINK_KEY].run())
    yield
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task


def _on_event(hub: Hub, event: dict[str, Any]) -> None:
    if event.get("event") == "telemetry" and isinstance(event.get("rows"), list):
        hub.telemetry(event["rows"])
    elif event.get("event") == "log" and isinstance(event.get("log"), dict):
        hub.log(event["log"])


@web.middleware
async def _guard(request: web.Request, handler: Any) -> web.StreamResponse:
    settings = request.app[SETTINGS_KEY]
    refusal = access.check(request, settings.token, settings.names)
    if refusal is not None:
        return _error(refusal.status, "not_permitted", refusal.reason)
    try:
        response = await handler(request)
    except BadRequestError as exc:
        return _error(400, "bad_request", str(exc))
    if access.token_from_query(request, request.app[SETTINGS_KEY].token):
        response.set_cookie(
            access.COOKIE, request.query["token"], httponly=True, samesite="Strict", path="/"
        )
    return response


def _error(status: int, code: str, message: str) -> web.Response:
    return web.json_response({"error": {"code": code, "message": message}}, status=status)


async def _index(request: web.Request) -> web.Response:
    html = (STATIC / "index.html").read_text(encoding="utf-8")
    return web.Response(text=html, content_type="text/html", headers=_no_store())


async def _static(request: web.Request) -> web.Response:
    path = request.match_info["path"]
    parts = path.split("/")
    if any(p in ("", ".", "..") for p in parts):
        raise web.HTTPNotFound()
    resource = STATIC.joinpath(*parts)
    if not resource.is_file():
        raise web.HTTPNotFound()
    kind = _CONTENT_TYPES.get(Path(path).suffix, "application/octet-stream")
    return web.Response(body=resource.read_bytes(), content_type=kind)


_CONTENT_TYPES = {
    ".js": "text/javascript",
    ".css": "text/css",
    ".html": "text/html",
    ".txt": "text/plain",
    ".png": "image/png",
}


def _no_store() -> dict[str, str]:
    return {"Cache-Control": "no-store"}


async def _status(request: web.Request) -> web.Response:
    return web.json_response(request.app[HUB_KEY].last_status)


async def _motions(request: web.Request) -> web.Response:
    reply = await _ask(request, {"cmd": "motions"})
    return _reply_response({"cmd": "motions"}, reply)


async def _gains(request: web.Request) -> web.Response:
    reply = await _ask(request, {"cmd": "gains"})
    return _reply_response({"cmd": "gains"}, reply)


async def _events(request: web.Request) -> web.Response:
    return web.json_response({"events": list(request.app[HUB_KEY].events)})


async def _command(request: web.Request) -> web.Response:
    sent = _validated_command(await _json_body(request))
    reply = await _ask(request, sent)
    return _reply_response(sent, reply)


async def _json_body(request: web.Request) -> Any:
    if request.content_type != "application/json":
        kind = request.content_type
        raise BadRequestError(f"expected Content-Type application/json, got {kind!r}")
    try:
        return json.loads(await request.read())
    except (ValueError, UnicodeDecodeError) as exc:
        raise BadRequestError(f"body is not JSON: {exc}") from exc


def _validated_command(body: Any) -> dict[str, Any]:
    """The request to send, or BadRequestError naming the field and what is allowed."""
    if not isinstance(body, dict):
        raise BadRequestError('expected a JSON object {"cmd": ...}')
    cmd = body.get("cmd")
    if cmd not in COMMANDS:
        raise BadRequestError(f"cmd: got {cmd!r}; expected one of {', '.join(COMMANDS)}")
    allowed = COMMANDS[cmd]
    for key, value in body.items():
        if key == "cmd":
            continue
        if key not in allowed:
            names = ", ".join(allowed) or "none"
            raise BadRequestError(f"{cmd}: unknown field {key!r}; allowed: {names}")
        if key == "gains":
            _check_gains(value)
            continue
        if not isinstance(value, str) or not value:
            raise BadRequestError(f"{cmd}.{key}: got {value!r}; expected a non-empty string")
    if cmd == "set_gains" and "gains" not in body:
        raise BadRequestError("set_gains: missing field 'gains' ({\"name\": number, ...})")
    if cmd == "play" and "motion" not in body:
        raise BadRequestError("play: missing field 'motion' (a name from /api/motions)")
    if cmd == "record":
        if body.get("action") not in RECORD_ACTIONS:
            actions = ", ".join(RECORD_ACTIONS)
            raise BadRequestError(f"record.action: got {body.get('action')!r}; expected {actions}")
        if body["action"] == "start" and "file" not in body:
            raise BadRequestError("record start: missing field 'file'")
    if cmd == "commission" and body.get("action") not in COMMISSION_ACTIONS:
        actions = ", ".join(COMMISSION_ACTIONS)
        raise BadRequestError(f"commission.action: got {body.get('action')!r}; expected {actions}"
                              " (start it with stewartctl commission start)")  # fmt: skip
    return dict(body)


def _check_gains(value: Any) -> None:
    """A non-empty {name: finite number}; the daemon validates names and bounds."""
    numbers = isinstance(value, dict) and value and all(
        isinstance(k, str) and isinstance(v, int | float) and not isinstance(v, bool)
        and math.isfinite(v) for k, v in value.items()
    )  # fmt: skip
    if not numbers:
        raise BadRequestError(f"set_gains.gains: got {value!r}; expected {{name: number, ...}}")


async def _ask(request: web.Request, sent: dict[str, Any]) -> dict[str, Any]:
    args = {k: v for k, v in sent.items() if k != "cmd"}
    try:
        return await request.app[LINK_KEY].request(sent["cmd"], **args)
    except LinkDownError as exc:
        raise web.HTTPServiceUnavailable(
            text=json.dumps({"sent": sent, "error": {"code": "disconnected", "message": str(exc)}}),
            content_type="application/json",
        ) from exc


def _reply_response(sent: dict[str, Any], reply: dict[str, Any]) -> web.Response:
    return web.json_response({"sent": sent, "reply": reply}, status=200 if reply.get("ok") else 409)


async def _recordings(request: web.Request) -> web.Response:
    reply = await _ask(request, {"cmd": "record", "action": "list"})
    if not reply.get("ok"):
        return _reply_response({"cmd": "record", "action": "list"}, reply)
    return web.json_response({"recordings": recordings.describe(reply.get("result"))})


async def _make_plots(request: web.Request) -> web.Response:
    body = await _json_body(request)
    file = body.get("file") if isinstance(body, dict) else None
    listed = await _listed_file(request, file)
    result = await recordings.make_plots(request.app[SETTINGS_KEY].plot_command, listed)
    return web.json_response(result, status=200 if result["ok"] else 500)


async def _plot(request: web.Request) -> web.Response:
    listed = await _listed_file(request, request.query.get("file"))
    png = recordings.plot_file(listed, request.query.get("name", ""))
    if png is None:
        raise web.HTTPNotFound(text=f"no plot {request.query.get('name')!r} for {listed}")
    return web.Response(body=png.read_bytes(), content_type="image/png")


async def _listed_file(request: web.Request, file: Any) -> Path:
    """``file`` if the daemon lists it as a recording (nothing else is ever read)."""
    if not isinstance(file, str) or not file:
        raise BadRequestError("file: expected the name of a listed recording")
    reply = await _ask(request, {"cmd": "record", "action": "list"})
    listed = {r["file"]: r for r in recordings.describe(reply.get("result"))}
    if file not in listed:
        raise web.HTTPNotFound(text=f"{file!r} is not a recording the daemon lists")
    return Path(file)


async def _websocket(request: web.Request) -> web.WebSocketResponse:
    # A pong may come late from a browser on a loaded machine (its page then said "console
    # server unreachable" at load 12): the page's own 1 s staleness check says "no data".
    ws = web.WebSocketResponse(heartbeat=WS_HEARTBEAT_S)
    await ws.prepare(request)
    hub = request.app[HUB_KEY]
    page = hub.join()
    sender = asyncio.create_task(_send(ws, page.queue))
    try:
        async for message in ws:
            if message.type == WSMsgType.ERROR:
                break
    finally:
        hub.leave(page)
        sender.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await sender
    return ws


async def _send(ws: web.WebSocketResponse, queue: asyncio.Queue[dict[str, Any]]) -> None:
    with contextlib.suppress(ConnectionError, RuntimeError):
        while not ws.closed:
            batch = [await queue.get()]
            while not queue.empty():
                batch.append(queue.get_nowait())
            for message in merged(batch):
                await ws.send_str(json.dumps(message))


def merged(messages: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """``messages`` in order, each run of telemetry messages as one (its rows in order)."""
    out: list[dict[str, Any]] = []
    for message in messages:
        if message.get("type") == "telemetry" and out and out[-1].get("type") == "telemetry":
            out[-1] = {"type": "telemetry", "rows": [*out[-1]["rows"], *message["rows"]]}
        else:
            out.append(message)
    return out
