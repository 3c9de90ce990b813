"""``stewartd bench console``: does the console slow the loop? Overruns with and without it.

One daemon (``stewartd run --service`` on the rig file, real time) plays a motion over and
over for the whole run. The run is cut into windows that alternate: without the console, then
with ``stewartd console`` serving a headless chromium page that draws the traces. Each window
counts the loop's overruns and missed deadlines (status ``loop`` deltas), so both sides see
the same machine in the same run, interleaved against drift. Set-up and tear-down of the
console happen between windows, outside the counts. Default: 10 windows of 60 s (10 min).

``--draw``: the drawing rate instead. One console and one browser stay up; the windows
alternate between a blank page that only counts its animation frames (what the machine gives
a page that draws nothing) and the console page, each opened before its window and closed
after it. The console's windows count frames drawn, animation frames with new rows, rows
received and chromium's renderer and GPU CPU a frame drawn (over 30 frames a second at
least); the floor is a median of 30
frames/s or more at 6 ms or less a frame (``tests/process/test_console_browser.py`` judges the
same page against the fake daemon). Default: 10 windows of 10 s.

The rig file's ``loop.overrun_fault_ms`` is raised to 1000 ms in a copy, so that a stall of the
shared machine does not end the run in FAULT. Needs the ``test`` extra and chromium.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

from controller.console.browser import (
    browser_cpu_s,
    console_and_browser,
    free_port,
    missing_browser,
    new_page,
    running_daemon,
)

ENGAGE_TIMEOUT_S = 90.0
FLOOR_FPS = 30.0
FRAME_BUDGET_MS = 6.0  # renderer + GPU CPU a frame drawn: 30 frames/s in 18 % of a core
BLANK_PAGE = """<!doctype html><title>blank</title><script>
window.stewartConsole = { frames: 0, chances: 0, rows: 0 };
const tick = () => { window.stewartConsole.chances += 1; requestAnimationFrame(tick); };
requestAnimationFrame(tick);
</script>"""


class _Control:
    """A blocking client of the command socket, for driving the daemon from the bench."""

    def __init__(self, path: Path) -> None:
        self.sock = socket.socket(socket.AF_UNIX)
        self.sock.connect(str(path))
        self.lines = self.sock.makefile("r", encoding="utf-8")

    def ask(self, cmd: str, **args: Any) -> dict[str, Any]:
        self.sock.sendall((json.dumps({"v": 1, "cmd": cmd, **args}) + "\n").encode())
        return json.loads(self.lines.readline())

    def status(self) -> dict[str, Any]:
        return self.ask("status")["result"]


def run(config_path: str, argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    if args.seconds is None:
        args.seconds = 10.0 if args.draw else 60.0
    why = missing_browser()
    if why:
        print(f"stewartd bench console: {why}")
        return 2
    with tempfile.TemporaryDirectory(prefix="stewartd-console-bench-") as tmp:
        rig = _tolerant_copy(Path(config_path), Path(tmp))
        socket_path = Path(tmp) / "control.sock"
        with running_daemon(rig, socket_path):
            control = _Control(socket_path)
            _engage(control)
            if args.draw:
                return _draw(control, rig, socket_path, args)
            print(f"stewartd bench console: {args.windows} windows of {args.seconds:g} s, "
                  f"motion {args.motion} on repeat, real time")  # fmt: skip
            print(HEADER, flush=True)
            windows = []
            for n in range(args.windows):
                windows.append(_window(n, control, rig, socket_path, args))
                print(_line(n + 1, windows[-1], args), flush=True)
    _summary(windows)
    return 0


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="stewartd bench console")
    parser.add_argument("--windows", type=int, default=10, help="alternating windows (even)")
    parser.add_argument(
        "--seconds",
        type=float,
        default=None,
        help="length of each window (default 60 s; with --draw, 10 s)",
    )
    parser.add_argument(
        "--draw",
        action="store_true",
        help="the console's drawing rate against a blank page's animation frames",
    )
    parser.add_argument("--motion", default="sine_50mm_0.25hz", help="motion played on repeat")
    return parser


def _draw(control: _Control, rig: Path, sock: Path, args: Any) -> int:
    print(f"stewartd bench console --draw: {args.windows} windows of {args.seconds:g} s, a "
          f"blank page and the console in turn, {args.motion} on repeat, real time")  # fmt: skip
    print(DRAW_HEADER, flush=True)
    windows = []
    with console_and_browser(rig, sock, free_port()) as (url, browser):
        for n in range(args.windows):
            page = new_page(browser)
            console = n % 2 == 1
            if console:
                page.goto(url)
                page.wait_for_function("() => window.stewartConsole.rows > 60", timeout=60_000)
            else:
                page.set_content(BLANK_PAGE)
            windows.append({"console": console, **_count_frames(control, args, page)})
            page.close()
            print(_draw_line(n + 1, windows[-1]), flush=True)
    return draw_verdict(windows)


def _count_frames(control: _Control, args: Any, page: Any) -> dict[str, Any]:
    """Frames drawn, animation frames (with new rows), rows and renderer + GPU CPU over one
    window, the motion kept playing (the bench's one browser shows one page at a time)."""
    probe = "(v => [v.frames, v.chances, v.rows])(window.stewartConsole)"
    (frames0, chances0, rows0), cpu0 = page.evaluate(probe), browser_cpu_s()
    start, t_end = time.monotonic(), time.monotonic() + args.seconds
    while time.monotonic() < t_end:
        status = control.status()
        if status["state"] == "ENGAGED" and status["motion"] is None:
            control.ask("play", motion=args.motion)
        page.wait_for_timeout(500)
    (frames1, chances1, rows1), cpu1 = page.evaluate(probe), browser_cpu_s()
    seconds = time.monotonic() - start
    frames = frames1 - frames0
    return {
        "fps": frames / seconds,
        "animation_fps": (chances1 - chances0) / seconds,
        "rows_s": (rows1 - rows0) / seconds,
        # over 30 frames a second at least: a starved page's work of each second (telemetry,
        # panels) is not charged to its fewer frames
        "ms_a_frame": 1e3 * (cpu1 - cpu0) / max(frames, FLOOR_FPS * seconds) if frames else None,
        "load": os.getloadavg()[0],
    }


DRAW_HEADER = " window  page     animation frames/s  frames drawn/s  rows/s  ms a frame  load"


def _draw_line(n: int, w: dict[str, Any]) -> str:
    ms = "—" if w["ms_a_frame"] is None else f"{w['ms_a_frame']:.2f}"
    fps = f"{w['fps']:14.1f}" if w["console"] else f"{'—':>14s}"
    return (f"  {n:5d}  {'console' if w['console'] else 'blank':7s}  {w['animation_fps']:18.1f}  "
            f"{fps}  {w['rows_s']:6.1f}  {ms:>10s}  {w['load']:4.1f}")  # fmt: skip


def draw_verdict(windows: list[dict[str, Any]]) -> int:
    """Print the drawing rate's medians, worst and ratio to the blank page; 1 if NOT MET."""
    pages = [w for w in windows if w["console"]]
    blank = [w["animation_fps"] for w in windows if not w["console"]]
    if not pages:
        print("drawing rate: no console window: NOT MET")
        return 1
    fps = [w["fps"] for w in pages]
    costs = [w["ms_a_frame"] for w in pages if w["ms_a_frame"] is not None]
    loads = [w["load"] for w in windows]
    median_fps = statistics.median(fps)
    median_ms = statistics.median(costs) if costs else float("inf")
    blank_fps = statistics.median(blank) if blank else 0.0
    ratio = (f", {median_fps / blank_fps:.2f}× the blank page's animation frames "
             f"({blank_fps:.1f}/s)") if blank_fps else ""  # fmt: skip
    met = median_fps >= FLOOR_FPS and median_ms <= FRAME_BUDGET_MS
    print(f"drawing rate: median {median_fps:.1f} frames/s, worst {min(fps):.1f} over {len(fps)} "
          f"windows{ratio}; {median_ms:.2f} ms renderer + GPU CPU a frame (median, worst "
          f"{max(costs, default=float('inf')):.2f}); load {min(loads):.1f}–{max(loads):.1f}"
          )  # fmt: skip
    print(f"floor: median ≥ {FLOOR_FPS:g} frames/s at ≤ {FRAME_BUDGET_MS:g} ms a frame: "
          f"{'MET' if met else 'NOT MET'}")  # fmt: skip
    return 0 if met else 1


def _tolerant_copy(config: Path, tmp: Path) -> Path:
    data = yaml.safe_load(config.read_text())
    data.setdefault("loop", {})["overrun_fault_ms"] = 1000.0
    if "fuzzy_tables" in data.get("controller", {}):
        data["controller"]["fuzzy_tables"] = str(config.parent / data["controller"]["fuzzy_tables"])
    path = tmp / config.name
    path.write_text(yaml.safe_dump(data))
    return path


def _engage(control: _Control) -> None:
    deadline = time.monotonic() + ENGAGE_TIMEOUT_S
    while control.status()["state"] != "READY":
        if time.monotonic() > deadline:
            raise RuntimeError("the daemon never reached READY")
        time.sleep(0.05)
    control.ask("engage")
    while control.status()["state"] != "ENGAGED":
        if time.monotonic() > deadline:
            raise RuntimeError("the daemon never reached ENGAGED")
        time.sleep(0.05)


def _window(n: int, control: _Control, rig: Path, sock: Path, args: Any) -> dict[str, Any]:
    with_console = n % 2 == 1
    if not with_console:
        return {"console": False, **_count(control, args, None)}
    with console_and_browser(rig, sock, free_port()) as (url, browser):
        page = new_page(browser)
        page.goto(url)
        page.wait_for_function("() => window.stewartConsole.rows > 10", timeout=60_000)
        counted = _count(control, args, page)
        if n == args.windows - 1:
            control.ask("park")  # the rig parks while the console and the browser close
        return {"console": True, **counted}


def _count(control: _Control, args: Any, page: Any) -> dict[str, Any]:
    """Overruns, misses and rows drawn over one window, the motion kept playing."""
    start, rows0 = control.status(), page.evaluate("window.stewartConsole.rows") if page else 0
    t0 = time.monotonic()
    t_end = t0 + args.seconds
    while time.monotonic() < t_end:
        status = control.status()
        if status["state"] == "ENGAGED" and status["motion"] is None:
            control.ask("play", motion=args.motion)
        step_s = max(0.0, min(0.5, t_end - time.monotonic()))  # no further than the window's end
        if page is not None:
            page.wait_for_timeout(1000 * step_s)
        else:
            time.sleep(step_s)
    end = control.status()
    rows = page.evaluate("window.stewartConsole.rows") - rows0 if page else 0
    wall_s = time.monotonic() - t0  # the window as counted (a status call past t_end)
    loop0, loop1 = start["loop"], end["loop"]
    return {
        "seconds": (loop1["ticks"] - loop0["ticks"]) / 1000.0,
        "wall_s": wall_s,
        "overruns": loop1["overruns"] - loop0["overruns"],
        "misses": loop1["misses"] - loop0["misses"],
        "rows": rows,
        "state": end["state"],
    }


HEADER = " window  console  loop s  overruns  misses  page rows/s  state"


def _line(n: int, w: dict[str, Any], args: Any) -> str:
    rate = w["rows"] / w["wall_s"] if w["console"] else 0.0
    return (f"  {n:5d}  {'with' if w['console'] else 'without':7s}  {w['seconds']:6.1f}  "
            f"{w['overruns']:8d}  {w['misses']:6d}  {rate:11.1f}  {w['state']}")  # fmt: skip


def _summary(windows: list[dict[str, Any]]) -> None:
    for side in (False, True):
        some = [w for w in windows if w["console"] is side]
        if not some:
            continue
        total = sum(w["overruns"] for w in some)
        per_min = 60.0 * total / sum(w["seconds"] for w in some)
        median = statistics.median(w["overruns"] for w in some)
        print(f"{'with' if side else 'without'} console: {total} overruns in {len(some)} "
              f"windows, {per_min:.1f}/min, median {median:g} per window")  # fmt: skip
