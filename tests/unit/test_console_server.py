"""The console's HTTP and WebSocket endpoints against a fake daemon (tests/fake_daemon.py)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import sys
import time
from collections.abc import AsyncIterator
from pathlib import Path

import pytest
from aiohttp import WSMsgType
from aiohttp.test_utils import TestClient, TestServer

from controller.console.hub import Hub
from controller.console.link import DaemonLink
from controller.console.server import Settings, make_app, merged

from fake_daemon import FakeDaemon

TOKEN = "0123456789abcdef-console"
GENERATED = "generated-at-start-0123456789"
FAKE_PLOT = (
    "import sys, pathlib; out = pathlib.Path(sys.argv[sys.argv.index('--out') + 1]); "
    "out.mkdir(exist_ok=True); (out / 'legs.png').write_bytes(b'\\x89PNG fake')"
)


@pytest.fixture
def daemon(tmp_path: Path) -> FakeDaemon:
    fake = FakeDaemon(tmp_path / "control.sock").start()
    yield fake
    fake.close()


@contextlib.asynccontextmanager
async def console(socket_path: Path, token: str | None = None) -> AsyncIterator[TestClient]:
    """A console; without ``token`` a generated one that the client sends on every request."""
    settings = Settings(
        socket_path=socket_path,
        token=token or GENERATED,
        plot_command=(sys.executable, "-c", FAKE_PLOT),
    )
    headers = {} if token else {"Authorization": f"Bearer {GENERATED}"}
    async with TestClient(TestServer(make_app(settings)), headers=headers) as client:
        yield client


async def connected(client: TestClient, up: bool = True, within_s: float = 30.0, **kw) -> dict:
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        body = await (await client.get("/api/status", **kw)).json()
        if body["connected"] is up:
            return body
        await asyncio.sleep(0.05)
    raise AssertionError(f"console never became connected={up}: {body}")


def run(coro) -> None:
    asyncio.run(coro)


def test_the_page_and_every_asset_it_loads_are_served_by_the_package(daemon) -> None:
    async def go() -> None:
        async with console(daemon.socket_path) as client:
            page = await client.get("/")
            html = await page.text()
            assert page.status == 200 and "<title>stewartd console</title>" in html
            for src in ("/static/vendor/uplot/uPlot.iife.min.js", "/static/console.js",
                        "/static/vendor/uplot/uPlot.min.css", "/static/console.css"):  # fmt: skip
                assert src in html
                asset = await client.get(src)
                assert asset.status == 200, src
                assert len(await asset.read()) > 500, src
            assert "http" not in html.replace("http-equiv", "")
            license_ = await client.get("/static/vendor/uplot/LICENSE")
            assert "MIT License" in await license_.text()

    run(go())


@pytest.mark.parametrize(
    "path", ["/static/nothing.js", "/static/../server.py", "/static/%2e%2e/link.py"]
)
def test_a_static_path_outside_the_assets_is_not_found(daemon, path: str) -> None:
    async def go() -> None:
        async with console(daemon.socket_path) as client:
            assert (await client.get(path)).status == 404

    run(go())


def test_status_carries_the_daemons_state_and_the_commands_it_accepts(daemon) -> None:
    async def go() -> None:
        async with console(daemon.socket_path) as client:
            body = await connected(client)
            assert body["status"]["state"] == "READY"
            assert {"engage", "estop"} <= set(body["status"]["accepts"])
            assert "play" not in body["status"]["accepts"]

    run(go())


def test_status_says_disconnected_with_the_reason_when_there_is_no_daemon(tmp_path) -> None:
    async def go() -> None:
        async with console(tmp_path / "absent.sock") as client:
            await asyncio.sleep(0.3)
            body = await (await client.get("/api/status")).json()
            assert body["connected"] is False and body["status"] is None
            assert "absent.sock" in body["error"]

    run(go())


def test_motions_lists_what_the_daemon_can_play(daemon) -> None:
    async def go() -> None:
        async with console(daemon.socket_path) as client:
            await connected(client)
            body = await (await client.get("/api/motions")).json()
            motions = body["reply"]["result"]["motions"]
            assert [m["name"] for m in motions] == ["demo", "sine_50mm_0.25hz", "leg1_square_10mm"]
            assert [m["feasible"] for m in motions] == [True, True, False]

    run(go())


def test_an_accepted_command_returns_what_was_sent_and_the_daemons_reply(daemon) -> None:
    async def go() -> None:
        async with console(daemon.socket_path) as client:
            await connected(client)
            response = await client.post("/api/command", json={"cmd": "engage"})
            body = await response.json()
            assert response.status == 200
            assert body["sent"] == {"cmd": "engage"}
            assert body["reply"]["ok"] is True
            assert daemon.state == "ENGAGING"

    run(go())


def test_a_refused_command_returns_409_with_the_daemons_reason(daemon) -> None:
    async def go() -> None:
        async with console(daemon.socket_path) as client:
            await connected(client)
            response = await client.post("/api/command", json={"cmd": "play", "motion": "demo"})
            body = await response.json()
            assert response.status == 409
            assert body["reply"]["error"]["code"] == "wrong_state"
            assert "READY" in body["reply"]["error"]["message"]

    run(go())


BAD_COMMANDS = [
    ("not json", "not JSON"),
    ("[1, 2]", "JSON object"),
    ('{"cmd": "subscribe"}', "expected one of engage"),
    ('{"cmd": "set_gains"}', "missing field 'gains'"),
    ('{"cmd": "set_gains", "gains": {"kp_v_per_m": "fast"}}', "expected {name: number"),
    ('{"cmd": "set_gains", "gains": {"kp_v_per_m": true}}', "expected {name: number"),
    ('{"cmd": "engage", "force": "yes"}', "unknown field 'force'"),
    ('{"cmd": "play"}', "missing field 'motion'"),
    ('{"cmd": "play", "motion": 3}', "expected a non-empty string"),
    ('{"cmd": "record", "action": "erase"}', "record.action"),
    ('{"cmd": "record", "action": "start"}', "missing field 'file'"),
    ('{"cmd": "commission", "action": "start"}', "start it with stewartctl commission start"),
    ('{"cmd": "commission", "action": "abort", "legs": "1"}', "unknown field 'legs'"),
]


@pytest.mark.parametrize(("body", "problem"), BAD_COMMANDS)
def test_a_malformed_command_is_refused_with_400_naming_the_problem_and_never_sent(
    daemon, body: str, problem: str
) -> None:
    async def go() -> None:
        async with console(daemon.socket_path) as client:
            await connected(client)
            before = len(daemon.received)
            response = await client.post(
                "/api/command", data=body, headers={"Content-Type": "application/json"}
            )
            reply = await response.json()
            assert response.status == 400
            assert reply["error"]["code"] == "bad_request"
            assert problem in reply["error"]["message"]
            sent = [r["cmd"] for r in daemon.received[before:]]
            assert set(sent) <= {"status"}

    run(go())


def test_a_command_that_is_not_json_content_is_refused(daemon) -> None:
    async def go() -> None:
        async with console(daemon.socket_path) as client:
            response = await client.post("/api/command", data="cmd=engage")
            assert response.status == 400
            assert "Content-Type application/json" in (await response.json())["error"]["message"]

    run(go())


def test_a_command_while_the_daemon_is_away_returns_503_disconnected(tmp_path) -> None:
    async def go() -> None:
        async with console(tmp_path / "absent.sock") as client:
            response = await client.post("/api/command", json={"cmd": "estop"})
            assert response.status == 503
            assert (await response.json())["error"]["code"] == "disconnected"

    run(go())


ENDPOINTS = [
    ("GET", "/"),
    ("GET", "/static/console.js"),
    ("GET", "/api/status"),
    ("GET", "/api/motions"),
    ("POST", "/api/command"),
    ("GET", "/api/recordings"),
    ("POST", "/api/plot"),
    ("GET", "/api/plot"),
    ("GET", "/ws"),
]


@pytest.mark.parametrize(("method", "path"), ENDPOINTS)
def test_with_a_token_every_endpoint_refuses_a_request_without_it(
    daemon, method: str, path: str
) -> None:
    async def go() -> None:
        async with console(daemon.socket_path, TOKEN) as client:
            response = await client.request(method, path, json={"cmd": "estop"})
            assert response.status == 401
            assert "console token" in (await response.json())["error"]["message"]
            wrong = await client.request(method, path, headers={"Authorization": "Bearer nope"})
            assert wrong.status == 401

    run(go())


def test_with_a_token_a_bearer_header_is_let_through(daemon) -> None:
    async def go() -> None:
        async with console(daemon.socket_path, TOKEN) as client:
            auth = {"Authorization": f"Bearer {TOKEN}"}
            await connected(client, headers=auth)
            response = await client.post("/api/command", json={"cmd": "engage"}, headers=auth)
            assert response.status == 200

    run(go())


def test_the_token_in_the_page_address_sets_a_cookie_that_opens_the_rest(daemon) -> None:
    async def go() -> None:
        async with console(daemon.socket_path, TOKEN) as client:
            page = await client.get("/", params={"token": TOKEN})
            assert page.status == 200
            assert "HttpOnly" in page.headers["Set-Cookie"]
            assert (await client.get("/api/status")).status == 200
            ws = await client.ws_connect("/ws")
            message = await ws.receive_json(timeout=30)
            assert message["type"] == "status"
            await ws.close()

    run(go())


@pytest.mark.parametrize(
    "host",
    ["evil.example:8140", "127.0.0.1.rebind.evil.example", "127.0.0.1.rebind.evil.example:8140"],
)
def test_a_host_header_that_is_not_exactly_a_served_name_is_refused(daemon, host) -> None:
    async def go() -> None:
        async with console(daemon.socket_path) as client:
            await connected(client)
            response = await client.post("/api/command", json={"cmd": "engage"},
                                         headers={"Host": host})  # fmt: skip
            assert response.status == 403
            assert "not a name this console serves" in (await response.json())["error"]["message"]
            assert daemon.state == "READY"

    run(go())


def test_on_loopback_too_a_request_without_the_token_is_refused(daemon) -> None:
    """Another local user, refused by the socket, must not engage through the console."""

    async def go() -> None:
        settings = Settings(socket_path=daemon.socket_path, token=GENERATED)
        async with TestClient(TestServer(make_app(settings))) as client:
            response = await client.post("/api/command", json={"cmd": "engage"})
            assert response.status == 401
            assert daemon.state == "READY"

    run(go())


def test_a_command_from_another_sites_page_is_refused(daemon) -> None:
    async def go() -> None:
        async with console(daemon.socket_path) as client:
            await connected(client)
            headers = {"Origin": "http://evil.example"}
            response = await client.post("/api/command", json={"cmd": "engage"}, headers=headers)
            assert response.status == 403
            assert daemon.state == "READY"

    run(go())


def test_a_websocket_from_another_sites_page_is_refused(daemon) -> None:
    async def go() -> None:
        async with console(daemon.socket_path) as client:
            response = await client.get(
                "/ws",
                headers={"Origin": "http://evil.example", "Upgrade": "websocket",
                         "Connection": "Upgrade", "Sec-WebSocket-Version": "13",
                         "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ=="},
            )  # fmt: skip
            assert response.status == 403

    run(go())


def test_the_websocket_pushes_status_and_telemetry_at_about_60_hz(daemon) -> None:
    async def go() -> None:
        async with console(daemon.socket_path) as client:
            await connected(client)
            ws = await client.ws_connect("/ws")
            # A second of telemetry time (the rows' t_s, the clock the hub thins on), not of
            # the wall: at load 20 the test's own event loop may take its rows late.
            rows, statuses = [], 0
            deadline = time.monotonic() + 60
            while not rows or rows[-1]["t_s"] - rows[0]["t_s"] < 1.0 or statuses < 3:
                assert time.monotonic() < deadline, (len(rows), statuses)
                message = await ws.receive(timeout=30)
                assert message.type == WSMsgType.TEXT
                body = json.loads(message.data)
                if body["type"] == "telemetry":
                    rows += body["rows"]
                else:
                    statuses += 1
            await ws.close()
            second = [row for row in rows if row["t_s"] < rows[0]["t_s"] + 1.0]
            assert 45 <= len(second) <= 66  # 60 Hz: the page draws 40 frames a second
            assert {"t_s", "r_m", "y_m", "ym_m", "u_v", "pose", "adaptive"} <= set(rows[0])
            assert statuses >= 3

    run(go())


def test_the_console_sees_the_daemon_go_within_1_s_and_reconnects_by_itself(daemon) -> None:
    async def go() -> None:
        async with console(daemon.socket_path) as client:
            await connected(client)
            daemon.stop()
            gone = time.monotonic()
            await connected(client, up=False, within_s=1.0)
            assert time.monotonic() - gone < 1.0
            daemon.start()
            body = await connected(client, up=True)
            assert body["status"]["state"] == "READY"

    run(go())


def test_recordings_are_listed_with_their_plots_which_are_served(daemon, tmp_path) -> None:
    async def go() -> None:
        async with console(daemon.socket_path) as client:
            await connected(client)
            file = str(tmp_path / "run1.csv")
            start = {"cmd": "record", "action": "start", "file": file}
            assert (await client.post("/api/command", json=start)).status == 200
            stop = {"cmd": "record", "action": "stop"}
            assert (await client.post("/api/command", json=stop)).status == 200
            listed = await (await client.get("/api/recordings")).json()
            assert listed["recordings"] == [
                {"file": file, "rows": 1, "lost": 0, "active": False, "plots": []}
            ]
            made = await client.post("/api/plot", json={"file": file})
            assert made.status == 200 and (await made.json())["plots"] == ["legs.png"]
            png = await client.get("/api/plot", params={"file": file, "name": "legs.png"})
            assert png.status == 200 and png.content_type == "image/png"
            assert (tmp_path / "run1.plots" / "legs.png").read_bytes() == await png.read()

    run(go())


@pytest.mark.parametrize(
    ("file", "name"), [("/etc/passwd", "legs.png"), ("LISTED", "../run1.csv"), ("LISTED", "x.png")]
)
def test_only_pngs_of_a_listed_recording_are_served(daemon, tmp_path, file, name) -> None:
    async def go() -> None:
        async with console(daemon.socket_path) as client:
            await connected(client)
            listed = str(tmp_path / "run1.csv")
            daemon.recordings.append(listed)
            (tmp_path / "run1.plots").mkdir()
            (tmp_path / "run1.plots" / "legs.png").write_bytes(b"png")
            query = {"file": listed if file == "LISTED" else file, "name": name}
            assert (await client.get("/api/plot", params=query)).status == 404

    run(go())


class _SilentWriter:
    def write(self, data: bytes) -> None:
        pass

    async def drain(self) -> None:
        pass


def test_a_cancel_that_arrives_with_the_reply_still_cancels_the_request(tmp_path) -> None:
    """The console's shutdown cancels its link; a reply landing in the same instant must not
    swallow that cancel (Python 3.11's wait_for did, and the console never exited)."""

    async def go() -> None:
        link = DaemonLink(tmp_path / "none.sock", lambda event: None, lambda status: None)
        link._writer, link.connected = _SilentWriter(), True  # type: ignore[assignment]
        task = asyncio.create_task(link.request("status"))
        await asyncio.sleep(0)
        (future,) = link._pending.values()
        future.set_result({"ok": True, "result": {}})
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task

    run(go())


def test_the_gains_and_the_daemons_event_log_are_served_and_the_log_is_kept(daemon) -> None:
    async def go() -> None:
        async with console(daemon.socket_path) as client:
            await connected(client)
            gains = await (await client.get("/api/gains")).json()
            assert gains["reply"]["result"]["fuzzy_mrac"]["kp_v_per_m"] == 4000.0
            daemon.log("request", level="debug", command="status")
            daemon.log("motion_done", motion="demo", reason="stopped")
            deadline = time.monotonic() + 3
            while not (events := (await (await client.get("/api/events")).json())["events"]):
                assert time.monotonic() < deadline
                await asyncio.sleep(0.05)
            assert [(e["event"], e["reason"]) for e in events] == [("motion_done", "stopped")]

    run(go())


def test_set_gains_and_home_are_forwarded_to_the_daemon(daemon) -> None:
    async def go() -> None:
        async with console(daemon.socket_path) as client:
            await connected(client)
            sent = {"cmd": "set_gains", "gains": {"kp_v_per_m": 3900}}
            response = await client.post("/api/command", json=sent)
            assert response.status == 200
            assert (await response.json())["reply"]["result"]["fuzzy_mrac"]["kp_v_per_m"] == 3900
            sent = {"cmd": "set_gains", "law": "p", "gains": {"kp_v_per_m": 2000}}
            response = await client.post("/api/command", json=sent)
            assert response.status == 200  # which laws exist is the daemon's registry's to say
            assert daemon.received[-1]["law"] == "p"
            daemon.state = "ENGAGED"
            response = await client.post("/api/command", json={"cmd": "home"})
            assert response.status == 200
            # the link's status poll (5 Hz) may land after it
            assert [r["cmd"] for r in daemon.received if r["cmd"] != "status"][-1] == "home"

    run(go())


def test_a_run_of_one_warning_is_kept_as_one_counted_record_and_pushed_rarely() -> None:
    hub = Hub(30.0)
    page = hub.join()
    page.queue.get_nowait()  # the last status
    hub.log({"event": "fault", "level": "error", "code": "TRACKING_ERROR"})
    for tick in range(250):
        hub.log({"event": "overrun", "level": "warning", "tick": tick})
    hub.log({"event": "state", "level": "info", "state": "READY"})
    assert [(e["event"], e.get("repeated")) for e in hub.events] == [
        ("fault", None), ("overrun", 250), ("state", None)]  # fmt: skip
    pushed = [page.queue.get_nowait()["record"] for _ in range(page.queue.qsize())]
    assert [(r["event"], r.get("repeated")) for r in pushed] == [
        ("fault", None), ("overrun", None), ("overrun", 100), ("overrun", 200),
        ("state", None)]  # fmt: skip


def test_a_daemon_that_refuses_60_hz_telemetry_is_subscribed_at_its_default(daemon) -> None:
    daemon.subscribe_rate_max_hz = 30.0  # the rig file's operator.subscribe_rate_max_hz

    async def go() -> None:
        async with console(daemon.socket_path) as client:
            await connected(client)
            ws = await client.ws_connect("/ws")
            while (body := json.loads((await ws.receive(timeout=5)).data))["type"] != "telemetry":
                pass
            await ws.close()
            assert body["rows"]
            assert [r.get("rate_hz") for r in daemon.received if r["cmd"] == "subscribe"] == [
                60.0, None]  # fmt: skip

    run(go())


def test_what_queued_for_a_slow_page_goes_as_one_message_the_telemetry_merged_in_order() -> None:
    status = {"type": "status", "connected": True}
    event = {"type": "event", "record": {"event": "fault"}}
    rows = [{"type": "telemetry", "rows": [{"t_s": t}]} for t in range(4)]
    assert merged([rows[0], rows[1], status, rows[2], event, rows[3]]) == [
        {"type": "telemetry", "rows": [{"t_s": 0}, {"t_s": 1}]}, status,
        rows[2], event, rows[3]]  # fmt: skip
    assert merged([rows[0], rows[1], rows[2]]) == [
        {"type": "telemetry", "rows": [{"t_s": 0}, {"t_s": 1}, {"t_s": 2}]}]  # fmt: skip
    assert rows[0] == {"type": "telemetry", "rows": [{"t_s": 0}]}  # not changed in place
