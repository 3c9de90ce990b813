"""The console page in a real browser (Debian's headless chromium driven by Playwright).

Against the fake daemon (tests/fake_daemon.py): buttons follow ``accepts``, the page says
"disconnected" within 1 s and comes back by itself, confirmations stay inside the page and
never cover or disable E-STOP, Space and Esc are E-STOP, motions and motion files show their
verdicts, each panel shows what the status carries, and (serial, on request) the charts draw
30 frames a second or more while playing. Screenshots (``console-*.png``) go to
``$STEWARTD_TEST_ARTIFACTS`` when set (``make test``: build/test-artifacts/), else to the
test's temporary directory. The run against the real daemon on the
simulated rig is tests/process/test_console_e2e.py.
"""

from __future__ import annotations

import concurrent.futures
import os
import re
import time
from pathlib import Path

import pytest

pytest.importorskip("playwright.sync_api", reason="playwright missing: pip install -e '.[test]'")

from controller.console.browser import (
    START_TIMEOUT_S,
    artifact,
    browser_cpu_s,
    browser_pids,
    console_cpu_s,
    free_port,
    headless_browser,
    missing_browser,
    new_page,
    running_console,
)

from fake_daemon import FakeDaemon

ROOT = Path(__file__).resolve().parents[2]
SIM_YAML = ROOT / "config" / "sim.yaml"

QUIET_HZ = 2.0
"""Telemetry rows a second from the fake daemon unless a test asks for the console's 60 Hz:
an open page draws its charts for each row (~30 ms of renderer CPU a frame on the 2-core VM),
which a test of buttons, panels or the link does not look at."""

pytestmark = pytest.mark.skipif(missing_browser() is not None, reason=str(missing_browser()))


@pytest.fixture(scope="module")
def browser():
    with headless_browser() as context:
        yield context


@pytest.fixture(scope="module")
def _page(browser):
    page = new_page(browser)
    yield page
    page.close()


@pytest.fixture
def page(_page):
    """The module's one page, left blank after each test (about:blank: the test's document,
    its websocket and timers gone before the next test's fake daemon is reset). A new page
    per test cost ~0.3 CPU-s and ~1 s more than a navigation at load 14 (2.0-2.9 s and
    0.73-0.85 CPU-s of chromium against 1.1-1.8 s and 0.44-0.53)."""
    yield _page
    _page.goto("about:blank")


@pytest.fixture(scope="module")
def _fake_console(tmp_path_factory):
    daemon = FakeDaemon(tmp_path_factory.mktemp("console") / "control.sock").start()
    try:
        with running_console(SIM_YAML, daemon.socket_path, free_port()) as url:
            yield daemon, url
    finally:
        daemon.close()


@pytest.fixture
def fake_console(_fake_console):
    daemon, url = _fake_console
    daemon.reset()
    daemon.telemetry_hz = QUIET_HZ
    return daemon, url


@pytest.fixture(scope="module")
def _read_only_page(browser, _fake_console):
    page = new_page(browser)
    page.goto(_fake_console[1])
    yield page
    page.close()


@pytest.fixture
def read_only_page(fake_console, _read_only_page):
    """One page, opened once, for the checks that only read it (a page load is ~1-2 CPU-s of
    chromium); the fake daemon is reset to READY before each, as for any test."""
    return _read_only_page


def wait_text(page, selector: str, text: str, timeout_s: float = 60.0) -> None:
    page.wait_for_function(
        "([s, t]) => document.querySelector(s).textContent.includes(t)",
        arg=[selector, text],
        timeout=timeout_s * 1000,
    )


def received(daemon: FakeDaemon, cmd: str, timeout_s: float = 60.0) -> list[dict]:
    """The requests ``cmd`` the fake daemon has received, once there is one (the page logs a
    command as it sends it, before the console's link has passed it on)."""
    deadline = time.monotonic() + timeout_s
    while not (got := [r for r in daemon.received if r["cmd"] == cmd]):
        assert time.monotonic() < deadline, f"no {cmd!r} reached the daemon in {timeout_s:g} s"
        time.sleep(0.02)
    return got


def enabled(page, button: str) -> bool:
    return page.is_enabled(f"#btn-{button}")


def test_each_button_is_enabled_only_where_the_daemon_accepts_its_command(
    fake_console, page
) -> None:
    _, url = fake_console
    page.goto(url)
    wait_text(page, "#state", "READY")
    buttons = ("engage", "park", "play", "stop", "home", "ack", "estop")
    assert [b for b in buttons if enabled(page, b)] == ["engage", "park", "estop"]
    page.click("#btn-engage")
    page.click("#confirm-yes")
    wait_text(page, "#state", "ENGAGED")
    assert [b for b in buttons if enabled(page, b)] == ["park", "play", "stop", "home", "estop"]


def test_a_refused_command_shows_what_was_sent_and_the_reason(fake_console, page) -> None:
    daemon, url = fake_console
    page.goto(url)
    wait_text(page, "#state", "READY")
    daemon.state = "ENGAGED"  # the page may still show READY for up to 0.2 s
    page.evaluate("send({cmd: 'engage'})")
    wait_text(page, "#log", "refused wrong_state")
    assert '→ {"cmd":"engage"}' in page.inner_text("#log")


def test_the_page_says_disconnected_within_1_s_and_reconnects_by_itself(fake_console, page) -> None:
    daemon, url = fake_console
    page.goto(url)
    wait_text(page, "#state", "READY")
    daemon.stop()
    gone = time.monotonic()
    wait_text(page, "#link", "disconnected", timeout_s=30.0)
    assert time.monotonic() - gone < 1.0
    daemon.start()
    wait_text(page, "#state", "READY")
    assert page.inner_text("#link") == "connected"


def test_engage_and_play_ask_inside_the_page_and_a_cancel_sends_nothing(
    fake_console, browser
) -> None:
    daemon, url = fake_console
    page = browser.new_page()  # not new_page: no dialog may be accepted here
    page.set_default_timeout(START_TIMEOUT_S * 1000)
    dialogs = []
    page.on("dialog", lambda dialog: (dialogs.append(dialog.message), dialog.dismiss()))
    try:
        page.goto(url)
        wait_text(page, "#state", "READY")
        page.click("#btn-engage")
        assert page.is_visible("#confirm")
        assert (
            page.inner_text("#confirm-text") == "Engage the platform? The legs will move to home."
        )
        page.click("#confirm-no")
        assert page.is_hidden("#confirm")
        page.wait_for_timeout(300)
        assert "engage" not in [r["cmd"] for r in daemon.received]
        assert daemon.state == "READY" and dialogs == []
    finally:
        page.close()


def test_a_confirmation_never_covers_or_disables_e_stop(fake_console, page, tmp_path) -> None:
    daemon, url = fake_console
    page.goto(url)
    wait_text(page, "#state", "READY")
    page.click("#btn-engage")
    assert page.is_visible("#confirm") and page.is_enabled("#btn-estop")
    box = page.locator("#btn-estop").bounding_box()
    on_top = page.evaluate(
        "([x, y]) => document.elementFromPoint(x, y).id",
        [box["x"] + box["width"] / 2, box["y"] + box["height"] / 2],
    )
    assert on_top == "btn-estop"
    page.screenshot(path=artifact("console-confirm.png", tmp_path))
    page.click("#btn-estop")
    wait_text(page, "#state", "FAULT")
    assert page.is_hidden("#confirm")
    assert [r["cmd"] for r in daemon.received if r["cmd"] not in ("status", "subscribe",
            "motions", "gains", "record")] == ["estop"]  # fmt: skip


@pytest.mark.parametrize("key", ["Space", "Escape"])
def test_space_or_esc_is_an_e_stop_as_the_page_says(fake_console, page, key) -> None:
    daemon, url = fake_console
    page.goto(url)
    wait_text(page, "#state", "READY")
    assert "Space" in page.inner_text(".estop-keys") and "Esc" in page.inner_text(".estop-keys")
    page.click("#btn-engage")  # even with a confirmation open
    page.keyboard.press(key)
    wait_text(page, "#state", "FAULT")
    assert daemon.fault["name"] == "ESTOP"
    assert "engage" not in [r["cmd"] for r in daemon.received]


def test_set_gains_in_ready_asks_first_and_the_gains_are_shown_read_only(
    fake_console, page
) -> None:
    daemon, url = fake_console
    page.goto(url)
    wait_text(page, "#state", "READY")
    wait_text(page, "#gains", "fuzzy_mrac.kp_v_per_m")
    assert "fuzzy_mrac.kff_bounds_ratio" in page.inner_text("#gains")
    page.fill("#gain-key", "kp_v_per_m")
    page.fill("#gain-value", "3900")
    page.click("#btn-set-gains")
    wait_text(page, "#confirm-text", "Set kp_v_per_m = 3900?")
    assert "set_gains" not in [r["cmd"] for r in daemon.received]
    page.click("#confirm-yes")
    wait_text(page, "#gains", "3900")
    assert [r["gains"] for r in daemon.received if r["cmd"] == "set_gains"] == [
        {"kp_v_per_m": 3900}
    ]
    daemon.state = "ENGAGED"
    page.wait_for_function("() => document.querySelector('#btn-set-gains').disabled")


def test_after_a_daemon_restart_the_old_command_log_and_recordings_are_cleared(
    fake_console, page, tmp_path
) -> None:
    daemon, url = fake_console
    daemon.recordings = [str(tmp_path / "old.csv")]
    page.goto(url)
    wait_text(page, "#recordings", "old.csv")
    page.evaluate("send({cmd: 'park'})")
    wait_text(page, "#log", "park")
    daemon.stop()
    wait_text(page, "#link", "disconnected", timeout_s=2.0)
    daemon.recordings = []
    daemon.start()
    wait_text(page, "#state", "READY")
    page.wait_for_function("() => !document.querySelector('#log').textContent.includes('park')")
    assert "old.csv" not in page.inner_text("#recordings")


def test_an_all_zero_chart_is_not_scaled_0_to_100_and_negative_labels_fit(
    fake_console, page, tmp_path
) -> None:
    daemon, url = fake_console
    daemon.telemetry_zero, daemon.telemetry_hz = True, None
    page.goto(url)
    page.wait_for_function("() => window.stewartConsole.rows > 30")
    scale = page.evaluate("(() => { const s = window.stewartConsole.charts.error.scales.mm;"
                          " return [s.min, s.max]; })()")  # fmt: skip
    assert scale[0] < 0 < scale[1] and scale[1] - scale[0] < 1.0
    # every y axis is wider than its longest tick label, the minus sign included
    fits = page.evaluate("""() => Object.values(window.stewartConsole.charts).every((u) =>
        u.axes.slice(1).every((axis) => {
          if (!axis._values) return true;
          const ctx = u.ctx;
          ctx.font = axis.font[0];
          const widest = Math.max(...axis._values.map((v) => ctx.measureText(v).width));
          return axis._size * devicePixelRatio >= widest + 10;
        }))""")
    assert fits
    labels = page.evaluate("window.stewartConsole.charts.error.axes[1]._values")
    assert any(label.startswith(("-", "−")) for label in labels)
    page.screenshot(path=artifact("console-zero.png", tmp_path))


def test_the_panels_show_pose_tracking_stream_safety_adaptive_and_the_rig(
    read_only_page, tmp_path
) -> None:
    page = read_only_page
    wait_text(page, "#state", "READY")
    assert "rig fake rig · backend sim · law fuzzy_mrac" in page.inner_text("#rig")
    pose = page.inner_text("#pose")
    assert "commanded" in pose and "measured" in pose and "-400.0 … 500.0" in pose
    assert "1.00" in pose  # commanded x, mm
    wait_text(page, "#tracking", "of ±10 mm")
    assert "-0.005" not in page.inner_text("#tracking")  # leg 6: y − r −5.00 mm
    assert "-5.00 / 2.50 of ±10 mm" in page.inner_text("#tracking")
    stream = page.inner_text("#stream")
    assert "127.0.0.1:7410" in stream and "frames ok\t7" in stream and "refused\t4" in stream
    safety = page.inner_text("#safety")
    assert "off (commanded)" in safety and "no interlock input" in safety
    assert "ok ok ok ok ok ok" in safety
    assert "37.300 … 233.300" in page.inner_text("#adaptive")
    page.screenshot(path=artifact("console-panels.png", tmp_path), full_page=True)


def test_motions_and_the_motion_dir_files_show_their_verdicts_and_a_file_plays(
    fake_console, page
) -> None:
    daemon, url = fake_console
    page.goto(url)
    page.wait_for_function("() => document.querySelector('#motion-select').options.length == 5")
    option = page.locator("#motion-select option[value='leg1_square_10mm']")
    assert option.is_disabled() and "NOT FEASIBLE" in option.inner_text()
    assert page.input_value("#motion-select") == "demo"
    files = page.locator("#motion-select optgroup").nth(1)
    assert files.get_attribute("label") == "files in /fake/motions"
    slam = page.locator("#motion-select option[value='slam.csv']")
    assert slam.is_disabled() and "NOT FEASIBLE" in slam.inner_text()
    assert "leg 2 speed" in slam.get_attribute("title")
    daemon.state = "ENGAGED"
    page.wait_for_function("() => !document.querySelector('#btn-play').disabled")
    page.select_option("#motion-select", "lift.csv")
    page.click("#btn-play")
    wait_text(page, "#confirm-text", "Play motion 'lift.csv'?")
    page.click("#confirm-yes")
    wait_text(page, "#log", '"motion":"lift.csv"')
    assert [r["motion"] for r in received(daemon, "play")] == ["lift.csv"]


def test_the_event_history_is_timestamped_and_survives_a_reload(fake_console, page) -> None:
    daemon, url = fake_console
    page.goto(url)
    wait_text(page, "#state", "READY")
    daemon.log("fault", level="error", code="TRACKING_ERROR", leg=3)
    daemon.log("motion_done", motion="demo", reason="stopped")
    wait_text(page, "#events", "motion_done motion=demo reason=stopped")
    page.reload()
    wait_text(page, "#events", "fault code=TRACKING_ERROR leg=3")
    assert re.search(r"\d+:\d\d:\d\d", page.inner_text("#events"))


FLOOR_FPS = 30.0
FRAME_BUDGET_MS = 6.0
"""CPU of chromium's renderer and GPU process a frame drawn, over 30 frames a second at least:
30 frames/s in 18 % of a core. The page that redrew every chart each frame took 6.7-7.4 ms
idle and 8-16 ms at load 12."""
FPS_WINDOW_S = 1.5
"""45 frames or more at the floor: a frame more or less is 0.7 frames/s of the 30, a CPU tick
(10 ms) 0.22 ms a frame of the 6 ms budget (2 s, 60 frames, until 2026-12-24)."""
SOAK = os.environ.get("STEWARTD_SOAK") == "1"
"""The budget a frame is judged in the soak form (and by `stewartd bench console`), printed in
the default run: CPU seconds stretch with the VM's speed, which drifts 2-3x (last stop's tree,
unchanged, took 5.1 ms a frame at 07:40 and 8.9 ms at 10:42 on 2026-12-24, idle both times)."""


@pytest.mark.serial
def test_the_charts_draw_30_frames_a_second_while_playing_six_legs_and_the_pose(
    request, tmp_path
) -> None:
    """Frames drawn per second over FPS_WINDOW_S of the fake daemon's 8 s sine at the
    console's 60 Hz telemetry (six legs, errors, valves and the pose on screen), in a browser
    of its own.

    Judged on what the page does, not on the machine: 30 frames/s or more in the animation
    frames the browser runs for it, each costing at most FRAME_BUDGET_MS of renderer and GPU
    CPU (its CPU over 30 frames a second when it drew fewer). On a starved machine the browser
    runs fewer animation frames than that (the renderer gets 10-30 % of a core at load 12-25
    on the 2-core VM); the page must then draw in 90 % of those that had new rows (it draws up
    to 40 a second). Its cost a frame is judged under STEWARTD_SOAK=1 (see SOAK).
    """
    # A browser of its own, in a thread of its own (Playwright's sync API allows one a thread,
    # and the module's browser may be open): no other page of the module draws beside it. It
    # starts while the fake daemon and the console do (fake_console, asked for here).
    console: concurrent.futures.Future[tuple[FakeDaemon, str]] = concurrent.futures.Future()
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        n = pool.submit(_count_frames, console, artifact("console-playing.png", tmp_path))
        try:
            daemon, url = request.getfixturevalue("fake_console")
        except BaseException as exc:
            console.set_exception(exc)
            raise
        daemon.telemetry_hz = None  # the console's 60 Hz subscription
        console.set_result((daemon, url))
        n = n.result()
    fps, chances_s, rows_s = (n[k] / n["seconds"] for k in ("frames", "chances", "rows"))
    # over 30 frames a second at least: a starved page's work of each second (the telemetry,
    # the panels) is not charged to its fewer frames
    cost_ms = 1e3 * n["cpu_s"] / max(n["frames"], FLOOR_FPS * n["seconds"])
    wanted = min(FLOOR_FPS, 0.9 * min(chances_s, n["draw_hz"]))
    said = (f"{fps:.1f} frames/s drawn in {chances_s:.1f} animation frames/s with new rows, "
            f"{rows_s:.1f} rows/s received, {cost_ms:.2f} ms renderer + GPU CPU a frame (budget "
            f"{FRAME_BUDGET_MS:g}), console server {100 * n['server_s'] / n['seconds']:.1f} % of "
            f"a core, load {os.getloadavg()[0]:.1f}")  # fmt: skip
    print(f"console: {said}; {'met' if fps >= FLOOR_FPS else 'starved: judged'} at {wanted:.1f}")
    assert daemon.motion is not None, "the sine ended before the count did"
    # the console's 60 Hz reached the page (its server runs at nice 10: at least the floor's)
    assert rows_s >= FLOOR_FPS, said
    assert fps >= wanted, said
    assert cost_ms <= FRAME_BUDGET_MS or not SOAK, said


def _count_frames(
    console: concurrent.futures.Future[tuple[FakeDaemon, str]], screenshot: str
) -> dict[str, float]:
    """Frames, chances to draw and rows over FPS_WINDOW_S of the sine in a new browser, with
    its renderer and GPU CPU (only this browser's) and the console server's; the browser is
    started before ``console`` (the fake daemon and the console's URL) is there."""
    others = browser_pids()
    with headless_browser() as own:
        daemon, url = console.result(2 * START_TIMEOUT_S)  # the console waits up to one
        page = new_page(own)
        page.goto(url)
        wait_text(page, "#state", "READY")
        daemon.state = "ENGAGED"
        page.evaluate("send({cmd: 'play', motion: 'sine_50mm_0.25hz'})")
        wait_text(page, "#log", "← ok")  # the reply: the fake daemon plays it
        daemon.motion["duration_s"] = 600.0  # 8 s: a starved page may take that to get going
        page.wait_for_function("() => window.stewartConsole.rows > 60")
        drawn = page.evaluate("[...window.stewartConsole.visible]")
        assert {f"leg{n}" for n in range(1, 7)} | {"position", "orientation"} <= set(drawn), drawn
        probe = "(v => [v.frames, v.chances, v.rows])(window.stewartConsole)"
        before = [*page.evaluate(probe), browser_cpu_s(skip=others), console_cpu_s()]
        start = time.monotonic()
        page.wait_for_timeout(FPS_WINDOW_S * 1000)
        after = [*page.evaluate(probe), browser_cpu_s(skip=others), console_cpu_s()]
        seconds = time.monotonic() - start
        draw_hz = page.evaluate("window.stewartConsole.drawHz")
        page.screenshot(path=screenshot)
    names = ("frames", "chances", "rows", "cpu_s", "server_s")
    return {"seconds": seconds, "draw_hz": draw_hz,
            **{k: b - a for k, a, b in zip(names, before, after, strict=True)}}  # fmt: skip


def test_adaptive_parameters_that_arrive_get_a_chart_with_one_series_per_leg(
    read_only_page,
) -> None:
    page = read_only_page
    page.wait_for_selector("#chart-adaptive-kc_v", timeout=60_000)
    labels = page.evaluate(
        "window.stewartConsole.buffers['adaptive-kc_v'].spec.series.map(s => s[0])"
    )
    assert labels == [f"kc_v{n}" for n in range(1, 7)]
