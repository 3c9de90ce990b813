"""The console's E-STOP takes the e-stop socket, as `stewartctl estop` does (issue 25 §3).

On main it went through the console's link to the command socket only: behind the
companion's poll, and refused outright while that link was down.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest

from controller.console.link import DaemonLink, LinkDownError


async def _estop_server(path: Path, seen: list[dict]) -> asyncio.AbstractServer:
    async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        request = json.loads(await reader.readline())
        seen.append(request)
        reply = {"v": 1, "id": request["id"], "ok": True,
                 "result": {"state": "FAULT", "command": "estop", "socket": "estop"}}  # fmt: skip
        writer.write(json.dumps(reply).encode() + b"\n")
        await writer.drain()
        writer.close()

    return await asyncio.start_unix_server(serve, path=str(path))


def _link(tmp_path: Path) -> DaemonLink:
    return DaemonLink(tmp_path / "control.sock", lambda event: None, lambda status: None)


def test_the_consoles_estop_goes_to_the_estop_socket_even_with_the_command_link_down(
    tmp_path: Path,
) -> None:
    async def scenario() -> tuple[dict, list[dict]]:
        seen: list[dict] = []
        server = await _estop_server(tmp_path / "control.sock.estop", seen)
        async with server:
            reply = await _link(tmp_path).request("estop")
        return reply, seen

    reply, seen = asyncio.run(scenario())
    assert reply["ok"] and reply["result"]["socket"] == "estop", reply
    assert [r["cmd"] for r in seen] == ["estop"]


def test_without_an_estop_socket_the_consoles_estop_is_the_command_links(tmp_path: Path) -> None:
    with pytest.raises(LinkDownError):  # the link is down: as any other command
        asyncio.run(_link(tmp_path).request("estop"))
