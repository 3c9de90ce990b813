"""Operator tools off-line: log formats, recordings, stewartctl's parsing and screens, plots."""

from __future__ import annotations

import errno
import gzip
import io
import math
import os
import time
from pathlib import Path

import numpy as np
import pytest

from controller import cli, ctl
from controller.bench import plots, replay
from controller.bench.closed_loop import motion_reference, run
from controller.companion import logs
from controller.companion import recorder as recorder_module
from controller.companion.paths import candidate_paths, daemon_socket_path
from controller.companion.recorder import (
    Recorder,
    RecordingError,
    load_recording,
    read_recording,
    rig_preamble,
)
from controller.companion.status import accepts
from controller.ipc.protocol import COL_STATE, COL_TICK, COL_TRUE_STROKE, N_COLUMNS, LoopState
from controller.rig.motions import make_motion


class Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_log_lines_are_for_people_on_a_terminal_and_json_under_systemd_or_in_a_pipe():
    assert logs.resolve_format("auto", Tty(), {}) == "console"
    assert logs.resolve_format("auto", Tty(), {"JOURNAL_STREAM": "8:1"}) == "json"
    assert logs.resolve_format("auto", io.StringIO(), {}) == "json"
    assert logs.resolve_format("json", Tty(), {}) == "json"
    with pytest.raises(ValueError, match="allowed"):
        logs.resolve_format("xml")


def test_console_lines_carry_the_event_and_fields_readably():
    out = Tty()
    logs.configure(out, fmt="console")
    logs.get_logger().info("state", state="READY")
    text = out.getvalue()
    assert "state" in text and "state=READY" in text and not text.startswith("{")
    logs.configure(io.StringIO())


def rows(n: int, first_tick: int = 0) -> np.ndarray:
    data = np.zeros((n, N_COLUMNS))
    data[:, COL_TICK] = np.arange(first_tick, first_tick + n)
    data[:, COL_STATE] = LoopState.ENGAGED
    data[:, COL_TRUE_STROKE:] = np.nan
    return data


def test_a_gz_recording_is_gzip_with_the_header_and_every_row(tmp_path):
    path = tmp_path / "r.csv.gz"
    rec = Recorder(path)
    rec.write(rows(5))
    rec.write(rows(3, 5))
    rec.close()
    with gzip.open(path, "rt") as f:
        assert f.readline().startswith("t_s,tick,state,fault,motion")
    _, data = read_recording(path)
    assert data.shape == (8, N_COLUMNS) and list(data[:, COL_TICK]) == list(range(8))
    assert rec.info() == {"file": str(path), "rows": 8, "lost": 0}


@pytest.mark.parametrize("name", ["r.csv", "r.csv.gz"])
def test_a_recording_written_by_its_child_process_is_the_one_the_thread_writes(tmp_path, name):
    data = rows(2000)
    data[:, 5:20] = np.random.default_rng(1).normal(size=(2000, 15))
    written = {}
    for child in (False, True):
        path = tmp_path / str(child) / name
        path.parent.mkdir()
        rec = Recorder(path, preamble=("rig 'x'",), child=child)
        rec.write(data[:1500])
        rec.write(data[1500:])
        rec.close()
        assert rec.info() == {"file": str(path), "rows": 2000, "lost": 0}
        written[child] = read_recording(path)[1]
    assert np.array_equal(written[True], written[False], equal_nan=True)


def test_a_child_process_formats_the_rows_so_the_companion_spends_almost_no_cpu(tmp_path):
    """Issue 25: formatting a kilohertz of rows in the companion held the GIL that its
    e-stop path needs (bench estop, recording beside CPU hogs: p99 308 ms)."""
    data = rows(20000)
    spent = {}
    for child in (False, True):
        rec = Recorder(tmp_path / f"{child}.csv", child=child)
        t0 = time.process_time()
        for k in range(0, 20000, 20):  # as the companion's polls hand them over
            rec.write(data[k : k + 20])
        rec.close()
        spent[child] = time.process_time() - t0
        assert rec.rows == 20000
    assert spent[True] < 0.25 * spent[False]


def test_gaps_in_the_ticks_count_as_lost_rows(tmp_path):
    rec = Recorder(tmp_path / "r.csv")
    rec.write(rows(5))
    rec.write(rows(5, 10))
    rec.close()
    assert rec.lost == 5


def test_an_existing_file_is_not_overwritten(tmp_path):
    (tmp_path / "r.csv").write_text("keep")
    with pytest.raises(RecordingError, match="exists"):
        Recorder(tmp_path / "r.csv")


def test_the_socket_path_follows_env_then_rig_file_then_systemd_then_the_user(monkeypatch):
    monkeypatch.delenv("STEWARTD_SOCKET", raising=False)
    monkeypatch.delenv("RUNTIME_DIRECTORY", raising=False)
    monkeypatch.setenv("XDG_RUNTIME_DIR", "/run/user/1000")
    assert str(daemon_socket_path(None)) == "/run/user/1000/stewartd/control.sock"
    assert str(daemon_socket_path("/srv/s.sock")) == "/srv/s.sock"
    monkeypatch.setenv("RUNTIME_DIRECTORY", "/run/stewartd")
    assert str(daemon_socket_path(None)) == "/run/stewartd/control.sock"
    assert str(candidate_paths()[0]) == "/run/stewartd/control.sock"
    monkeypatch.setenv("STEWARTD_SOCKET", "/tmp/t.sock")
    assert [str(p) for p in candidate_paths("/srv/s.sock")] == ["/tmp/t.sock"]


def test_set_gains_arguments_must_be_key_equals_number():
    args = ctl._parser().parse_args(["set-gains", "--law", "pid", "kp_v_per_m=10"])
    assert ctl._request_of(args) == {"cmd": "set_gains", "gains": {"kp_v_per_m": 10.0},
                                     "law": "pid"}  # fmt: skip
    with pytest.raises(ValueError, match="KEY=NUMBER"):
        ctl._request_of(ctl._parser().parse_args(["set-gains", "kp=fast"]))


def test_global_options_go_before_or_after_the_command():
    after = ctl._parser().parse_args(["status", "--json", "--socket", "/s", "--timeout", "3"])
    before = ctl._parser().parse_args(["--json", "--socket", "/s", "--timeout", "3", "status"])
    for args in (after, before):
        assert (args.json, args.socket, args.timeout) == (True, "/s", 3.0)
    plain = ctl._parser().parse_args(["--socket", "/s", "engage", "--wait"])
    assert (plain.json, plain.socket, plain.timeout, plain.wait) == (False, "/s", 10.0, True)


def test_the_gains_screen_prints_lists_booleans_and_null_as_the_rig_file_does():
    result = {"law": "fuzzy_mrac", "state": "READY", "reference_model": {"wn_rad_s": 15.0},
              "fuzzy_mrac": {"kff_bounds_ratio": [0.4, 2.5], "prefilter": True, "x": None},
              "channel_overrides": {"3": {"kp_v_per_m": 300.0}}}  # fmt: skip
    screen = ctl.render("set-gains", result)
    assert "fuzzy_mrac.kff_bounds_ratio = [0.4, 2.5]" in screen
    assert "fuzzy_mrac.prefilter = true" in screen and "fuzzy_mrac.x = null" in screen
    assert "channel 3: kp_v_per_m = 300" in screen


def test_stream_on_and_off_print_the_switch_and_the_counters_not_a_state():
    counters = {"enabled": True, "halted": False, "available": True, "frames_ok": 5,
                "stale": 1, "last_reason": None, "address": "127.0.0.1:7410"}  # fmt: skip
    assert ctl.render("stream", counters) == "stream on at 127.0.0.1:7410: frames_ok 5, stale 1"
    off = ctl.render("stream", {**counters, "enabled": False})
    assert off.startswith("stream off at") and "None" not in off


def test_relative_files_are_sent_as_given_for_the_daemon_to_find_in_its_directory(
    tmp_path, monkeypatch
):
    monkeypatch.chdir(tmp_path)  # never the client's working directory
    args = ctl._parser().parse_args(["record", "start", "r.csv"])
    assert ctl._request_of(args)["file"] == "r.csv"
    assert ctl._request_of(ctl._parser().parse_args(["play", "m.csv"]))["motion"] == "m.csv"


def _disk_fills_after(monkeypatch, budget: list[int]) -> None:
    """os.write in the recorder writes at most ``budget[0]`` bytes more, then ENOSPC."""
    real = os.write

    def write(fd: int, data) -> int:
        if budget[0] <= 0:
            raise OSError(errno.ENOSPC, "No space left on device")
        n = real(fd, bytes(data[: budget[0]]))
        budget[0] -= n
        return n

    monkeypatch.setattr(recorder_module.os, "write", write)


def test_a_full_disk_counts_the_rows_it_could_not_write_and_ends_on_a_whole_row(
    tmp_path, monkeypatch
):
    path = tmp_path / "r.csv"
    rec = Recorder(path)
    rec.write(rows(5))
    rec.close(wait=False)  # let the writer drain, then fill the disk mid-batch
    while not rec.done():
        time.sleep(0.01)
    rec = Recorder(tmp_path / "full.csv")
    rec.write(rows(5))
    deadline = time.monotonic() + 10
    while rec.info()["rows"] < 5:
        assert time.monotonic() < deadline
        time.sleep(0.01)
    _disk_fills_after(monkeypatch, [3000])
    rec.write(rows(20, 5))
    rec.write(rows(10, 25))
    rec.close()
    info = rec.info()
    assert info["rows"] + info["lost"] == 35 and info["lost"] >= 20
    assert "No space left" in info["error"]
    text = (tmp_path / "full.csv").read_text()
    assert text.endswith("\n") and len(text.splitlines()) == 1 + info["rows"]


def test_plot_and_replay_read_a_recording_whose_last_row_is_cut_and_say_so(tmp_path):
    path = tmp_path / "cut.csv"
    rec = Recorder(path)
    rec.write(rows(4))
    rec.close()
    text = path.read_text()
    path.write_text(text[: text.rindex("\n", 0, len(text) - 1) + 20])  # row 4 cut mid-way
    recording = load_recording(path)
    assert len(recording.rows) == 3 and "last row is cut off" in recording.cut
    _, data = read_recording(path)
    assert len(data) == 3


def status_reply(**overrides):
    legs = [{"leg": n, "y_m": 0.001 * n, "r_m": 0.0, "ym_m": 0.0, "u_v": 0.5,
             "y_minus_r_m": 0.001 * n, "y_minus_ym_m": 0.0, "soft_limit_m": 0.13,
             "hard_limit_m": 0.14} for n in range(1, 7)]  # fmt: skip
    reply = {
        "state": "FAULT", "rig": "r", "law": "fuzzy_mrac", "since_engage_s": None,
        "fault": {"code": 9, "name": "ESTOP", "message": "operator e-stop", "leg": None},
        "motion": None, "legs": legs, "pose": [0, 0, 2.0, 0, 0, math.radians(1)],
        "loop": {"ticks": 10, "overruns": 2, "misses": 3, "wake_p50_us": 5.0,
                 "wake_p99_us": None, "compute_p50_us": 20.0, "compute_p99_us": 40.0,
                 "telemetry_dropped": 0, "lockstep": False},
        "stream": {"enabled": False}, "warnings": ["no SCHED_FIFO"], "recording": None,
        "accepts": accepts(LoopState.FAULT),
    }  # fmt: skip
    return {**reply, **overrides}


def test_the_status_screen_shows_state_fault_legs_pose_and_loop():
    screen = ctl.render_status(status_reply())
    assert "FAULT" in screen and "ESTOP: operator e-stop" in screen
    assert "+6.000" in screen  # leg 6: y − r in mm
    assert "+1.000°" in screen.replace(" ", "") or "+1.000" in screen
    assert "2 overruns" in screen and "3 misses" in screen
    assert "no SCHED_FIFO" in screen and "ack" in screen


def test_plot_without_matplotlib_says_how_to_get_it(tmp_path, no_matplotlib, capsys):
    assert plots.plot_recording(str(tmp_path / "x.csv"), str(tmp_path), "config/sim.yaml") == 2
    assert "[plot]" in capsys.readouterr().err


def engaged_recording(tmp_path, sim_config, seconds=0.5, preamble=()):
    """A short recording of the lockstep harness, written as the companion would."""
    trace = run(sim_config, motion_reference(make_motion("step_10mm", sim_config)),
                seconds)  # fmt: skip
    data = rows(len(trace.t_s))
    data[:, 0] = trace.t_s
    for col, block in ((7, trace.r_m), (13, trace.y_m), (19, trace.ym_m), (25, trace.u_v)):
        data[:, col : col + 6] = block
    path = tmp_path / "rec.csv"
    rec = Recorder(path, preamble=preamble)
    rec.write(data)
    rec.close()
    return path, data


def test_replay_with_the_same_gains_reproduces_the_recording(tmp_path, sim_config):
    _, data = engaged_recording(tmp_path, sim_config, 1.5)  # through the 10 mm step at 1 s
    old, new = replay.compare(data, sim_config)
    assert old[:, 1].min() > 1.0  # |y − r| reaches millimetres: the step is in it
    assert np.allclose(old[:, :2], new[:, :2], rtol=0.02)


def test_replay_prints_old_against_new_per_leg(tmp_path, sim_config, capsys):
    path, _ = engaged_recording(tmp_path, sim_config)
    assert replay.replay(str(path), "config/sim.yaml", "pid") == 0
    out = capsys.readouterr().out
    assert "through pid" in out
    assert [line.split()[0] for line in out.splitlines()[2:]] == ["1", "2", "3", "4", "5", "6"]


def test_plot_writes_the_pngs(tmp_path, sim_config):
    pytest.importorskip("matplotlib")
    path, _ = engaged_recording(tmp_path, sim_config, 0.2)
    assert plots.plot_recording(str(path), str(tmp_path / "out"), "config/sim.yaml") == 0
    names = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert names == ["errors.png", "pose.png", "position.png", "valves.png"]


def test_plot_outside_the_checkout_takes_the_rig_from_the_recording(
    tmp_path, sim_config, monkeypatch
):
    pytest.importorskip("matplotlib")
    text = Path(sim_config.source).read_text()
    preamble = rig_preamble(sim_config.name, sim_config.source, text)
    path, _ = engaged_recording(tmp_path, sim_config, 0.2, preamble)
    assert read_recording(path)[0][0] == "t_s"
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert cli.main(["plot", str(path), "--out", "out"]) == 0
    assert sorted(p.name for p in (elsewhere / "out").iterdir()) == [
        "errors.png",
        "pose.png",
        "position.png",
        "valves.png",
    ]


def test_plot_of_a_recording_without_its_rig_says_what_to_give_and_draws_nothing(
    tmp_path, sim_config, monkeypatch, capsys
):
    pytest.importorskip("matplotlib")
    path, _ = engaged_recording(tmp_path, sim_config, 0.2)
    monkeypatch.chdir(tmp_path)
    assert cli.main(["plot", str(path), "--out", "out"]) == 2
    assert "carries no rig file: give the rig that recorded it with --config FILE" in (
        capsys.readouterr().err
    )
    assert not (tmp_path / "out").exists()


def test_stream_on_with_a_new_clock_asks_the_daemon_to_forget_the_host_clock():
    on = ctl._request_of(ctl._parser().parse_args(["stream", "on", "--new-clock"]))
    assert on == {"cmd": "stream", "enable": True, "new_clock": True}
    assert ctl._request_of(ctl._parser().parse_args(["stream", "on"])) == {
        "cmd": "stream", "enable": True}  # fmt: skip


def test_the_status_screen_shows_the_pose_error_in_mm_and_mrad():
    screen = ctl.render_status(status_reply(pose_error={"mm": 0.123, "mrad": 0.456}))
    assert "pose err  0.123 mm, 0.456 mrad from the commanded pose" in screen
