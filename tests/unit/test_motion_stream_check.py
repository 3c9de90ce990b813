"""The streaming check of a motion file (what `play FILE` and `run --motion` use) refuses
exactly what the whole-file check refuses, the load too, whatever its windows."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest

import controller.rig.long_check as long_check
import controller.rig.motion_file as motion_file
from controller.config.load import load
from controller.rig.motion_file import (
    LEG_COLUMNS,
    POSE_COLUMNS,
    MotionFileError,
    check,
    check_stream,
    parse_text,
)

DT = 0.001
SIM_YAML = Path(__file__).resolve().parents[2] / "config" / "sim.yaml"
UPRIGHT = load(SIM_YAML.with_name("sim-upright.yaml"))  # the legs that drag the platform
HOME_Z_M = 1.0  # config/sim.yaml's home height


def _text(header: tuple[str, ...], t: np.ndarray, columns: list[np.ndarray]) -> str:
    rows = "".join(f"{a:.4f}," + ",".join(f"{c[k]:.6f}" for c in columns) + "\n"
                   for k, a in enumerate(t))  # fmt: skip
    return ",".join(header) + "\n" + rows


def _legs(t: np.ndarray, *columns: np.ndarray) -> str:
    zero = np.zeros_like(t)
    return _text(LEG_COLUMNS, t, [*columns, *[zero] * (6 - len(columns))])


T = np.arange(0.0, 3.0, 0.001)
UNEVEN = np.arange(0.0, 2.5, 0.0037)
FILES = {
    "feasible": _legs(T, *[0.002 * np.sin(2 * np.pi * 0.2 * T)] * 6),
    "cavitation and supply (one leg, 1.5 Hz)": _legs(T, 0.010 * np.sin(2 * np.pi * 1.5 * T)),
    "valve opening (one leg, 30 mm at 0.5 Hz)": _legs(T, 0.03 * np.sin(2 * np.pi * 0.5 * T)),
    "speed": _legs(T, *[0.02 * np.sin(2 * np.pi * 2 * T)] * 6),
    "stroke": _legs(T, *[0.2 * np.sin(2 * np.pi * 0.1 * T)] * 6),
    "uneven rows, two legs": _legs(UNEVEN, 0.012 * np.sin(2 * np.pi * 1.2 * UNEVEN),
                                   np.zeros_like(UNEVEN), 0.01 * np.sin(2 * np.pi * 0.7 * UNEVEN)),
    "pose, feasible": _text(POSE_COLUMNS, T, [0.01 * np.sin(2 * np.pi * 0.3 * T), 0 * T,
                                              HOME_Z_M + 0.01 * np.sin(2 * np.pi * 0.2 * T),
                                              0 * T, 0.02 * np.sin(2 * np.pi * 0.25 * T), 0 * T]),
    "pose, too fast a yaw": _text(POSE_COLUMNS, T, [0 * T, 0 * T, HOME_Z_M + 0 * T, 0 * T, 0 * T,
                                                    0.3 * np.sin(2 * np.pi * 1.0 * T)]),
}  # fmt: skip


def _stream_verdict(config, text: str) -> tuple[bool, str]:
    out = io.BytesIO()
    try:
        result = check_stream(config, io.BytesIO(text.encode()), "m.csv", out)
    except MotionFileError as exc:
        return False, str(exc)
    assert len(out.getvalue()) == result.samples * 48
    return True, ""


@pytest.mark.parametrize("name", list(FILES))
@pytest.mark.parametrize("windows", [(65536, 32768, 4096), (499, 613, 11), (1000, 333, 5)])
def test_the_streaming_check_refuses_exactly_what_the_whole_file_check_refuses(
    sim_config, monkeypatch, name, windows
):
    grid, chunk, load = windows
    monkeypatch.setattr(motion_file, "GRID_BLOCK", grid)
    monkeypatch.setattr(motion_file, "STREAM_CHUNK_ROWS", chunk)
    monkeypatch.setattr(long_check, "LOAD_WINDOW", load)
    whole = check(sim_config, parse_text(FILES[name], DT, "m.csv"))
    ok, problems = _stream_verdict(sim_config, FILES[name])
    assert ok == whole.ok
    assert problems == "\n".join(whole.problems[: motion_file.MAX_PROBLEMS])


def test_a_file_the_valves_cannot_carry_under_the_load_is_refused_by_the_stream_check():
    ok, problems = _stream_verdict(UPRIGHT, FILES["valve opening (one leg, 30 mm at 0.5 Hz)"])
    assert not ok
    # row 63 since 5f0086d (the valve opening of the simulated valve's real edge law)
    assert problems.startswith("m.csv: row 63 (t = 0.061 s): leg 1 at t = 0.060 s: ")
    assert "V of valve opening, over the 10 V limit by" in problems


def test_the_summary_of_a_feasible_file_carries_its_load(sim_config):
    result = check_stream(sim_config, io.BytesIO(FILES["feasible"].encode()), "m.csv",
                          io.BytesIO())  # fmt: skip
    assert result.summary.startswith("legs, 2.999 s, 3000 rows, 3000 samples: feasible; load:")


def test_bench_motion_check_prints_both_files_against_the_floor(capsys):
    from controller.bench.motion_check import run

    code = run(str(SIM_YAML), ["--rows", "2000", "--repeat", "1"])
    out = capsys.readouterr().out
    assert code in (0, 1)
    rows = [line.split() for line in out.splitlines() if line.startswith(("legs ", "pose "))]
    assert [r[0] for r in rows] == ["legs", "pose"]
    assert all(r[-1] in ("met", "MET") for r in rows)
    assert ("NOT MET" in out) == (code == 1)
