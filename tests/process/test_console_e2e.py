"""The console in headless chromium against ``stewartd run --service`` on the simulated rig.

One operator's session, in order: open the page, engage, play the six-leg sine and see the
traces move, e-stop and see FAULT with its message, acknowledge, park. The screenshot taken
during the sine is written to ``$STEWARTD_CONSOLE_SCREENSHOT`` when set (docs/console.png);
both screenshots go to ``$STEWARTD_TEST_ARTIFACTS`` when set (``make test``), else the test's
temporary directory.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
import yaml

pytest.importorskip("playwright.sync_api", reason="playwright missing: pip install -e '.[test]'")

from controller.console.browser import (
    artifact,
    daemon_console_and_browser,
    free_port,
    missing_browser,
    new_page,
    wait_for_verdicts,
)

ROOT = Path(__file__).resolve().parents[2]
SIM_YAML = ROOT / "config" / "sim.yaml"
SINE = "sine_50mm_0.25hz"

# serial: a real-time daemon (nice -10) and a browser; beside another worker at load 10-12 the
# page's renderer got 6-10 % of a core and the header missed the 8 s sine (make test runs it alone).
# Still, 2026-12-24: alone beside two CPU hogs (load 12-14) it passed 2 of 2; in the parallel
# part beside them (-n 3, load 12-24) it failed 2 of 2: a park click that never sent, a
# "disconnected: no data" at READY (the console server at nice 10 starved for over 1 s).
pytestmark = [
    pytest.mark.serial,
    pytest.mark.skipif(missing_browser() is not None, reason=str(missing_browser())),
]


DOCS_PICTURE = bool(os.environ.get("STEWARTD_CONSOLE_SCREENSHOT"))
"""The whole page only for the docs' picture: the artifacts show the 1600 x 1100 viewport (a
full page, 1600 x 1603, took 1.0-1.4 s a screenshot against 0.6-0.7 s at load 12, and
4.5 s against the real daemon)."""

# Generous: at load 14 on the 2-core machine, beside the daemon's loop at nice -10, the page's
# renderer got 6-10 % of a core, a click took 50 s and the page drew ~1 frame a second.
PAGE_TIMEOUT_S = 300.0


def wait_state(page, state: str, timeout_s: float = PAGE_TIMEOUT_S) -> None:
    page.wait_for_function(
        "s => document.querySelector('#state').textContent === s",
        arg=state,
        timeout=timeout_s * 1000,
    )


def wait_or_say(page, condition: str, arg: object = None) -> None:
    """Wait for ``condition``; if it never holds, fail with the page's command log and events.
    Polled every 0.1 s (0.25 s until 2026-12-24: ~0.6 s of the test's five waits)."""
    try:
        page.wait_for_function(condition, arg=arg, timeout=PAGE_TIMEOUT_S * 1000, polling=100)
    except Exception:
        said = page.evaluate("[document.querySelector('#log').innerText,"
                             " document.querySelector('#events').innerText]")  # fmt: skip
        pytest.fail(f"{condition} never held; commands:\n{said[0]}\nevents:\n{said[1]}")


TEXT = "(s => document.querySelector(s).textContent)"
STATE = f"(s => {TEXT}('#state') === s)"
READY = f"{STATE}('READY')"
CONNECTED = f"{TEXT}('#link') === 'connected'"
DISABLED = "(b => document.querySelector('#btn-' + b).disabled)"

SWINGING = """([rows, mm]) => {
    const spread = (chart, series) => {
        const values = window.stewartConsole.buffers[chart].data[series].filter(Number.isFinite);
        return values.length ? Math.max(...values) - Math.min(...values) : 0;
    };
    return window.stewartConsole.rows > rows && spread("leg1", 1) > mm && spread("leg6", 3) > mm;
}"""


def wait_for_the_sine(page, rows_before: int) -> None:
    """Until the page has drawn 30 rows more and leg 1's r and leg 6's y each swing by more
    than 10 mm on their charts (a 50 mm sine). A wait on the page, not a rate: a loaded
    machine draws fewer frames a second (the drawing rate is the browser test's)."""
    wait_or_say(page, SWINGING, [rows_before + 30, 10.0])


def tolerant_rig(tmp_path: Path) -> Path:
    """sim.yaml with overruns never faulting: the shared VM stalls for ms at a time
    (docs/results.md); and the fastest engage/park ramp allowed: parking in real time takes
    2 s, not 9. Its own rig name: the shared memory of another run's daemon on sim.yaml that
    was killed (its loop PID reused) refused this daemon "already driven"."""
    data = yaml.safe_load(SIM_YAML.read_text())
    data["name"] = f"console e2e {os.getpid()}"
    data["loop"]["overrun_fault_ms"] = 1000.0
    data["motion"]["ramp_speed_m_s"] = 0.1
    path = tmp_path / "sim-tolerant.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_an_operator_engages_plays_estops_acknowledges_and_parks_in_the_browser(tmp_path) -> None:
    socket_path = tmp_path / "control.sock"
    rig = tolerant_rig(tmp_path)
    started = daemon_console_and_browser(rig, socket_path, free_port(), timeout_s=PAGE_TIMEOUT_S)
    with started as (_, url, browser):
        wait_for_verdicts(socket_path)  # their CPU-bound child starved the page at load 12
        page = new_page(browser)
        page.set_default_timeout(PAGE_TIMEOUT_S * 1000)
        page.goto(url)
        # One predicate, not asserts after the wait: beside two CPU hogs the console server (at
        # nice 10) sent nothing for over 1 s just after READY and the page said "disconnected:
        # no data" (as it should); the page must still get to READY, connected, and these.
        wait_or_say(
            page, f"() => {READY} && {CONNECTED} && {DISABLED}('play') && {DISABLED}('ack')"
        )

        page.click("#btn-engage")
        page.click("#confirm-yes")
        wait_state(page, "ENGAGED")
        page.select_option("#motion-select", SINE)
        page.click("#btn-play")
        page.click("#confirm-yes")
        # the header says "playing" while it plays; a starved page may see only the log's record
        wait_or_say(
            page,
            "() => document.querySelector('#motion').textContent.includes('playing')"
            " || document.querySelector('#events').textContent.includes('motion_started')",
        )
        rows_before = page.evaluate("window.stewartConsole.rows")
        wait_for_the_sine(page, rows_before)
        if DOCS_PICTURE:
            page.wait_for_timeout(3000)  # the docs' picture: a few seconds of the sine drawn
        shot = artifact("console-e2e-sine.png", tmp_path)
        page.screenshot(path=shot, full_page=DOCS_PICTURE)
        if DOCS_PICTURE:
            shutil.copy(shot, os.environ["STEWARTD_CONSOLE_SCREENSHOT"])

        page.click("#btn-estop")
        wait_or_say(
            page,
            f"() => {STATE}('FAULT') && {CONNECTED} && !{DISABLED}('ack')"
            f" && {DISABLED}('engage') && {TEXT}('#fault').includes('e-stop')",
        )

        page.click("#btn-ack")
        wait_or_say(page, f"() => {READY} && document.querySelector('#fault').hidden")
        page.click("#btn-park")
        page.wait_for_function(
            "() => document.querySelector('#log').textContent.includes('\"command\":\"park\"')",
            timeout=PAGE_TIMEOUT_S * 1000,
        )
        wait_state(page, "READY")
        log = page.inner_text("#log")
        for sent in ("engage", "play", "estop", "ack", "park"):
            assert f'"cmd":"{sent}"' in log
        assert "refused" not in log
        page.screenshot(path=artifact("console-e2e-parked.png", tmp_path), full_page=DOCS_PICTURE)
