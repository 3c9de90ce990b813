"""Opening the console in Debian's headless chromium (Playwright), for the tests and the bench.

Playwright drives ``/usr/bin/chromium`` (never a browser it downloads) with a fresh profile
and the flags a root user needs. Also starts ``stewartd run --service`` and ``stewartd
console`` as child processes (the socket in a given place, the console on a free loopback
port). Needs the ``test`` extra (playwright) and ``apt-get install chromium``.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
import weakref
from collections.abc import Callable, Iterator
from pathlib import Path

from playwright.sync_api import BrowserContext, Page, sync_playwright

CHROMIUM = Path("/usr/bin/chromium")
FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)
START_TIMEOUT_S = 60.0  # generous: the shared 2-core machine is often loaded


def missing_browser() -> str | None:
    """Why the browser cannot run here, or None."""
    if not CHROMIUM.exists():
        return f"{CHROMIUM} is not installed (as root: tools/install-test-deps.sh)"
    return None


@contextlib.contextmanager
def headless_browser(width: int = 1600, height: int = 1100) -> Iterator[BrowserContext]:
    """Chromium with a fresh profile; open pages with :func:`new_page`."""
    with sync_playwright() as pw, tempfile.TemporaryDirectory() as profile:
        context = pw.chromium.launch_persistent_context(
            profile,
            executable_path=str(CHROMIUM),
            headless=True,
            args=list(FLAGS),
            viewport={"width": width, "height": height},
        )
        try:
            yield context
        finally:
            context.close()


def new_page(context: BrowserContext) -> Page:
    """A page whose confirmation dialogs (engage, play) are accepted, and whose clicks and
    waits give up after START_TIMEOUT_S, not Playwright's 30 s (a loaded machine)."""
    page = context.new_page()
    page.set_default_timeout(START_TIMEOUT_S * 1000)
    page.on("dialog", lambda dialog: dialog.accept())
    return page


def _drawing(cmd: bytes) -> bool:
    return b"--type=renderer" in cmd or b"--type=gpu-process" in cmd


def browser_cpu_s(skip: frozenset[int] = frozenset()) -> float:
    """CPU seconds used so far by this process's chromium renderers and GPU processes (what
    drawing the page costs; the browser and its helpers are left out), but those in ``skip``
    (another browser's: :func:`browser_pids` before this one started)."""
    return _descendants_cpu_s(_drawing, skip)


def browser_pids() -> frozenset[int]:
    """The PIDs of this process's chromium renderers and GPU processes now."""
    found: set[int] = set()
    _descendants_cpu_s(_drawing, frozenset(), found)
    return frozenset(found)


def console_cpu_s() -> float:
    """CPU seconds used so far by the ``stewartd console`` servers this process started."""
    return _descendants_cpu_s(lambda cmd: b"controller.cli\0console\0" in cmd)


def _descendants_cpu_s(
    chosen: Callable[[bytes], bool],
    skip: frozenset[int] = frozenset(),
    found: set[int] | None = None,
) -> float:
    """CPU seconds of this process's descendants whose command line is ``chosen``, those in
    ``skip`` left out; their PIDs are added to ``found``."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            with contextlib.suppress(OSError, ValueError, IndexError):
                stat = Path(f"/proc/{entry}/stat").read_text()
                children.setdefault(int(stat[stat.rfind(")") + 2 :].split()[1]), []).append(
                    int(entry)
                )
    total, todo = 0.0, [os.getpid()]
    while todo:
        pid = todo.pop()
        todo += children.get(pid, [])
        with contextlib.suppress(OSError, ValueError, IndexError):
            if pid not in skip and chosen(Path(f"/proc/{pid}/cmdline").read_bytes()):
                if found is not None:
                    found.add(pid)
                fields = Path(f"/proc/{pid}/stat").read_text()
                fields = fields[fields.rfind(")") + 2 :].split()
                total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return total


def artifact(name: str, fallback: Path) -> str:
    """Where a screenshot ``name`` goes: ``$STEWARTD_TEST_ARTIFACTS`` (``make test`` sets
    ``build/test-artifacts/``, which git ignores) when set, else the directory ``fallback``."""
    kept = os.environ.get("STEWARTD_TEST_ARTIFACTS")
    if kept:
        Path(kept).mkdir(parents=True, exist_ok=True)
    return str(Path(kept or fallback) / name)


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@contextlib.contextmanager
def running_daemon(
    config: Path, socket_path: Path, *extra: str, timeout_s: float = START_TIMEOUT_S
) -> Iterator[subprocess.Popen]:
    """``stewartd run --service`` with its command socket at ``socket_path`` within
    ``timeout_s``; SIGTERM at the end.

    Its log goes to ``daemon.log`` beside the socket (a pipe nobody reads would stall it).
    """
    with _daemon(config, socket_path, extra, timeout_s, contextlib.nullcontext()) as (child, _):
        yield child


@contextlib.contextmanager
def daemon_console_and_browser(
    config: Path, socket_path: Path, port: int, timeout_s: float = START_TIMEOUT_S
) -> Iterator[tuple[subprocess.Popen, str, BrowserContext]]:
    """:func:`running_daemon` and :func:`console_and_browser` started side by side (the
    console's link connects once the daemon's socket is there: it retries every 0.25 s);
    yields the daemon, the console's URL and the browser, once all three are up."""
    both = console_and_browser(config, socket_path, port, timeout_s)
    with _daemon(config, socket_path, (), timeout_s, both) as (child, (url, browser)):
        yield child, url, browser


@contextlib.contextmanager
def _daemon(
    config: Path,
    socket_path: Path,
    extra: tuple[str, ...],
    timeout_s: float,
    beside: contextlib.AbstractContextManager,
) -> Iterator[tuple[subprocess.Popen, object]]:
    command = [sys.executable, "-m", "controller.cli", "run", "--config", str(config),
               "--service", *extra]  # fmt: skip
    env = {**os.environ, "STEWARTD_SOCKET": str(socket_path)}
    log_path = socket_path.with_name("daemon.log")
    with log_path.open("wb") as log:
        child = subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        with beside as other:  # entered while the daemon starts
            deadline = time.monotonic() + timeout_s
            while not socket_path.exists():
                if child.poll() is not None or time.monotonic() > deadline:
                    tail = log_path.read_text(errors="replace")[-2000:]
                    raise RuntimeError(f"stewartd run did not open {socket_path}:\n{tail}")
                time.sleep(0.1)
            try:
                yield child, other
            finally:
                _signal(child, signal.SIGTERM)  # it shuts down while ``beside`` closes
    finally:
        _stop(child, signal.SIGTERM, 40.0)


@contextlib.contextmanager
def running_console(
    config: Path, socket_path: Path, port: int, timeout_s: float = START_TIMEOUT_S
) -> Iterator[str]:
    """``stewartd console`` as a child; yields its URL, with the token it printed, once it
    answers (within ``timeout_s``)."""
    with _console(config, socket_path, port, timeout_s, contextlib.nullcontext()) as (url, _):
        yield url


@contextlib.contextmanager
def console_and_browser(
    config: Path, socket_path: Path, port: int, timeout_s: float = START_TIMEOUT_S
) -> Iterator[tuple[str, BrowserContext]]:
    """:func:`running_console` and :func:`headless_browser` started side by side (each takes
    ~1.5 s on the 2-core VM); yields the console's URL and the browser, closed first."""
    with _console(config, socket_path, port, timeout_s, headless_browser()) as both:
        yield both


@contextlib.contextmanager
def _console(
    config: Path,
    socket_path: Path,
    port: int,
    timeout_s: float,
    beside: contextlib.AbstractContextManager[BrowserContext | None],
) -> Iterator[tuple[str, BrowserContext | None]]:
    command = [sys.executable, "-m", "controller.cli", "console", "--config", str(config),
               "--socket", str(socket_path), "--port", str(port)]  # fmt: skip
    child = subprocess.Popen(command, stdout=subprocess.PIPE, text=True, env=dict(os.environ))
    try:
        with beside as other:  # entered while the console's interpreter starts
            first = child.stdout.readline()  # "stewartd console: http://HOST:PORT/?token=T ..."
            token = first.partition("?token=")[2].split(" ")[0]
            url = f"http://127.0.0.1:{port}/?token={token}"
            _wait_until_up(f"http://127.0.0.1:{port}/api/status?token={token}", child, timeout_s)
            try:
                yield url, other
            finally:
                _signal(child, signal.SIGTERM)  # it stops while the browser closes
    finally:
        _stop(child, signal.SIGTERM, 10.0)


def wait_for_verdicts(socket_path: Path, timeout_s: float = 600.0) -> None:
    """Until every built-in motion has its feasibility verdict (the daemon computes them in a
    CPU-bound child at its first ``motions``; a page opened meanwhile competes with it)."""
    deadline = time.monotonic() + timeout_s
    with socket.socket(socket.AF_UNIX) as sock:
        sock.connect(str(socket_path))
        lines = sock.makefile("r", encoding="utf-8")
        while True:
            sock.sendall(b'{"v": 1, "cmd": "motions"}\n')
            motions = json.loads(lines.readline())["result"]["motions"]
            if all(m["feasible"] is not None for m in motions):
                return
            if time.monotonic() > deadline:
                raise RuntimeError(f"motion verdicts not in after {timeout_s:g} s")
            time.sleep(0.1)  # they take 0.2-0.3 s at load 28: a 0.5 s poll waited 0.6


_SIGNALLED: weakref.WeakSet[subprocess.Popen] = weakref.WeakSet()


def _signal(child: subprocess.Popen, how: int) -> None:
    """``how`` to ``child`` once: a daemon takes a second SIGTERM as an e-stop."""
    if child.poll() is None and child not in _SIGNALLED:
        child.send_signal(how)
        _SIGNALLED.add(child)


def _stop(child: subprocess.Popen, how: int, timeout_s: float) -> None:
    """``how`` (unless already sent), then up to ``timeout_s`` for ``child`` to end; killed
    after that."""
    _signal(child, how)
    try:
        child.wait(timeout_s)
    except subprocess.TimeoutExpired:
        child.kill()
        child.wait()


def _wait_until_up(url: str, child: subprocess.Popen, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if child.poll() is not None:
            raise RuntimeError(f"stewartd console exited with {child.returncode}")
        with contextlib.suppress(OSError), urllib.request.urlopen(url, timeout=1):
            return
        time.sleep(0.1)
    raise RuntimeError(f"stewartd console did not answer at {url} in {timeout_s:g} s")
