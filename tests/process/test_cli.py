"""The command line: clear messages and exit codes, never a traceback for user mistakes."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from controller.cli import main

ROOT = Path(__file__).resolve().parents[2]
SIM = str(ROOT / "config" / "sim.yaml")


def test_check_config_prints_ok_and_a_summary(capsys) -> None:
    assert main(["check-config", SIM]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "OK"
    assert any(line.startswith("stroke     hard ±140 mm, soft ±130 mm") for line in out)
    assert len(out) <= 30  # one screen: the law's gains wrap into about ten lines of 100 columns


def test_check_config_says_what_a_leg_resting_on_its_stops_reads(capsys) -> None:
    assert main(["check-config", SIM]) == 0
    out = capsys.readouterr().out
    assert "on the stops (±140 mm) a leg reads 0.333–9.67 V: in range" in out
    assert main(["check-config", str(ROOT / "config" / "paper.yaml")]) == 0
    out = capsys.readouterr().out
    assert "on the stops (±140 mm) a leg reads 0–10 V: out of range, SENSOR_RANGE there" in out


def test_check_config_keeps_every_summary_line_readable(capsys) -> None:
    assert main(["check-config", SIM]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert max(len(line) for line in lines) <= 100
    assert any("kff_bounds_ratio=[0.4, 2.5]" in line for line in lines)


def _check_service(tmp_path: Path, **env: str) -> subprocess.CompletedProcess:
    """``check-config --service`` of the sim rig in a child with an empty kernel cache."""
    env = {**os.environ, "STEWARTD_CACHE_DIR": str(tmp_path / "cache"), **env}
    cmd = [sys.executable, "-m", "controller.cli", "check-config", "--service", "--unit",
           str(tmp_path / "no.service"), SIM]  # fmt: skip
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300, check=False)


@pytest.mark.skipif(shutil.which("gcc") is None, reason="no C compiler")
def test_check_config_service_builds_the_loop_kernels_and_says_they_run_compiled(tmp_path):
    done = _check_service(tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[-1] == (
        "kernels: law compiled, feedback compiled, checks compiled, kinematics compiled, "
        "shaper compiled, telemetry compiled"
    )
    built = {p.name.partition("-")[0] for p in (tmp_path / "cache").glob("*.so")}
    names = {"libkernel", "libpressure_feedback", "libchecks", "libkinematics", "libshaper"}
    assert names | {"libpublish"} <= built


def test_check_config_service_says_when_the_python_fallback_will_run(tmp_path):
    done = _check_service(tmp_path, PATH=str(tmp_path))  # no gcc to be found
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[-1].startswith(
        "kernels: law python, feedback python, checks python, kinematics python, shaper "
        "python, telemetry python (the Python fallback for law, feedback, checks, kinematics, "
        "shaper, telemetry: no gcc"
    )


def test_bench_control_exits_1_when_it_prints_its_floor_not_met(monkeypatch, capsys) -> None:
    from controller.bench import control

    monkeypatch.setattr(control, "FLOOR_P99_US", 0.0)
    assert main(["bench", "control", "--count", "200"]) == 1
    assert "NOT MET" in capsys.readouterr().out


def test_check_config_of_a_bad_file_lists_errors_and_exits_2(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "rig.yaml"
    bad.write_text(Path(SIM).read_text().replace("rate_hz: 1000", "rate_hz: 1e6"))
    assert main(["check-config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert f"{bad}: loop.rate_hz: got 1000000.0; expected a number >= 100" in err
    assert "nothing was started" in err


def test_bad_config_from_the_shell_has_no_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "rig.yaml"
    bad.write_text("geometry: 3\n")
    proc = subprocess.run(
        [sys.executable, "-m", "controller.cli", "check-config", str(bad)],
        capture_output=True, text=True, cwd=ROOT, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "geometry: got 3; expected a mapping" in proc.stderr


def test_check_motion_accepts_a_feasible_motion(capsys) -> None:
    assert main(["check-motion", "demo", "--config", SIM]) == 0
    assert "feasible: peak stroke" in capsys.readouterr().out


def test_check_motion_explains_an_infeasible_motion(capsys) -> None:
    assert main(["check-motion", "leg1_square_10mm", "--config", SIM]) == 1
    assert "leg 1 at t = " in capsys.readouterr().out


def test_unknown_motion_is_a_usage_error(capsys) -> None:
    assert main(["check-motion", "loop_the_loop", "--config", SIM]) == 2
    assert "known: demo" in capsys.readouterr().err


def test_check_config_prints_how_leg_errors_become_pose_errors(capsys) -> None:
    assert main(["check-config", str(ROOT / "config" / "sim.yaml")]) == 0
    out = capsys.readouterr().out
    assert "accuracy   1 mm leg error → ≤ 1.08 mm, 1.27 mrad at home" in out


def test_workspace_prints_the_reach_about_and_along_each_axis(capsys) -> None:
    assert main(["workspace", "--config", str(ROOT / "config" / "sim.yaml")]) == 0
    out = capsys.readouterr().out.splitlines()
    assert any(line.strip().startswith("yaw (about z)    −  20.5 / +  20.5 °") for line in out)
    assert any(line.strip().startswith("x ") for line in out)
    assert any("condition number 2.25 at home" in line for line in out)
