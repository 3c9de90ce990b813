"""The console reaches the daemon as the user who runs it, and the socket's rules apply to it
(issue 25 §2).

On main the console was served by the daemon itself: another local user, refused by the
command socket, engaged and played through the console, and the daemon logged ``peer_uid 0``.
The console is now a client of the command socket like ``stewartctl``; these tests run its
link as another user against the daemon's own socket server.
"""

from __future__ import annotations

import json
import os
import select
import shutil
import subprocess
import sys
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from controller.companion.server import ControlServer, Peer

NOBODY = 65534
as_root = pytest.mark.skipif(os.geteuid() != 0, reason="needs root to act as another user")

# Imports first, as root (the checkout may be closed to others), then the console's link runs
# as the other user until its first status (or None when the link goes down).
CONSOLE_AS = """
import asyncio, json, os, sys
from controller.console.link import DaemonLink
os.setgroups([]); os.setgid({uid}); os.setuid({uid})

async def main():
    first = asyncio.get_running_loop().create_future()
    def on_status(status):
        if not first.done():
            first.set_result(status)
    link = DaemonLink(sys.argv[1], lambda event: None, on_status, reply_timeout_s=60, retry_s=60)
    task = asyncio.create_task(link.run())
    status = await asyncio.wait_for(first, 120)
    print(json.dumps({{"status": status, "error": link.last_error}}), flush=True)
    task.cancel()

asyncio.run(main())
"""


class _Log:
    def __getattr__(self, level: str):
        return lambda event, **fields: None


@pytest.fixture
def public_dir() -> Iterator[Path]:
    """A directory the other user can reach (pytest's tmp_path is closed to others)."""
    path = Path(tempfile.mkdtemp(dir="/tmp"))
    path.chmod(0o755)
    yield path
    shutil.rmtree(path)


def _console_as_nobody_against(path: Path, group: str, peers: list[Peer]) -> dict:
    """Serve the command socket at ``path`` for ``group`` while the console's link runs as
    nobody; the link's first status and last error."""

    def handler(request, peer: Peer) -> dict:
        peers.append(peer)
        return {"state": "READY", "peer_uid": peer.uid}

    server = ControlServer(path, handler, _Log(), mode=0o666, group=group)
    server.open()
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            readable, writable, _ = select.select(server.readers(), server.writers(), [], 0.05)
            server.service(readable, writable)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        child = subprocess.run(
            [sys.executable, "-c", CONSOLE_AS.format(uid=NOBODY), str(path)],
            capture_output=True, text=True, timeout=300,
        )  # fmt: skip
    finally:
        stop.set()
        thread.join()
        server.close()
    assert child.returncode == 0, child.stderr
    return json.loads(child.stdout)


@as_root
def test_the_daemon_sees_the_console_as_the_user_who_runs_it(public_dir: Path) -> None:
    peers: list[Peer] = []
    seen = _console_as_nobody_against(public_dir / "control.sock", "nogroup", peers)
    assert seen["status"] == {"state": "READY", "peer_uid": NOBODY}
    assert peers and {peer.uid for peer in peers} == {NOBODY}


@as_root
def test_a_console_run_by_a_user_the_socket_refuses_gets_nothing_from_the_daemon(
    public_dir: Path,
) -> None:
    peers: list[Peer] = []
    seen = _console_as_nobody_against(public_dir / "control.sock", "no-such-group-x", peers)
    assert seen["status"] is None and peers == []
    # the refusal's line, when it arrives before the link's first write fails (not always)
    assert "not_permitted" in seen["error"] or "Connection lost" in seen["error"]
