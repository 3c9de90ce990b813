"""`stewartd run --motion FILE.csv`: the daemon checks the file first, then feeds the ring;
`--motion` and `--record` name files only inside operator.motion_dir / record_dir."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from test_daemon import fast_ramp_rig

from controller.ipc.protocol import BufferEnd

ROOT = Path(__file__).resolve().parents[2]
SIM = str(ROOT / "config" / "sim.yaml")
CLI = [sys.executable, "-c", "import sys; from controller.cli import main; sys.exit(main())"]
HEADER = "t_s,leg1_m,leg2_m,leg3_m,leg4_m,leg5_m,leg6_m"


def _run(state: Path, *args: str, config: str = SIM) -> subprocess.CompletedProcess:
    env = {**os.environ, "STATE_DIRECTORY": str(state)}
    return subprocess.run([*CLI, "run", "--config", config, "--no-socket", *args], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=240)  # fmt: skip


def _motions(state: Path) -> Path:
    (state / "motions").mkdir(parents=True, exist_ok=True)
    return state / "motions"


def test_a_motion_file_plays_through_the_ring_to_its_end_and_the_run_parks(tmp_path):
    path = _motions(tmp_path) / "lift.csv"
    rows = [f"{k * 0.1:.1f}," + ",".join([f"{0.004 * min(k, 10 - k) / 5:.4f}"] * 6)
            for k in range(11)]  # fmt: skip
    path.write_text(HEADER + "\n" + "\n".join(rows) + "\n")
    done = _run(tmp_path, "--motion", "lift.csv", "--lockstep", config=fast_ramp_rig(tmp_path))
    assert done.returncode == 0, done.stderr
    records = [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]
    assert len([r for r in records if r["event"] == "motion_done"]) == 1
    halts = [r for r in records if r["event"] == "buffer_halt"]
    assert [h["reason"] for h in halts] == [BufferEnd.END.name.lower()]  # to its end, never starved
    assert "result: parked; valves null, exit 0" in done.stdout


def test_an_infeasible_motion_file_starts_nothing_and_exits_2(tmp_path):
    path = _motions(tmp_path) / "fast.csv"
    path.write_text(f"{HEADER}\n0,0,0,0,0,0,0\n0.1,0,0,0.05,0,0,0\n")
    done = _run(tmp_path, "--motion", str(path), "--lockstep")
    assert done.returncode == 2
    assert "fast.csv: row 3 (t = 0.1 s): leg 3 asks 0.500 m/s" in done.stderr
    assert "nothing started" in done.stderr and "loop_started" not in done.stdout


def test_a_motion_file_outside_the_motion_dir_is_refused_naming_it_and_the_dir(tmp_path):
    outside = tmp_path / "lift.csv"
    outside.write_text(f"{HEADER}\n0,0,0,0,0,0,0\n1,0,0,0,0,0,0\n")
    done = _run(tmp_path / "state", "--motion", str(outside), "--lockstep")
    assert done.returncode == 2
    motions = tmp_path / "state" / "motions"
    assert f"--motion: '{outside}' is outside {motions}, the only place allowed" in done.stderr
    assert "nothing started" in done.stderr and "loop_started" not in done.stdout


def test_a_motion_file_that_is_a_symlink_in_the_motion_dir_is_refused(tmp_path):
    target = tmp_path / "real.csv"
    target.write_text(f"{HEADER}\n0,0,0,0,0,0,0\n1,0,0,0,0,0,0\n")
    (_motions(tmp_path) / "link.csv").symlink_to(target)
    done = _run(tmp_path, "--motion", "link.csv", "--lockstep")
    assert done.returncode == 2
    assert "'link.csv' is a symbolic link; links are not followed" in done.stderr


def test_a_recording_outside_the_record_dir_is_refused_naming_it_and_the_dir(tmp_path):
    outside = tmp_path / "run.csv"
    done = _run(tmp_path / "state", "--motion", "none", "--duration", "0.1", "--lockstep",
                "--record", str(outside))  # fmt: skip
    assert done.returncode == 2
    records = tmp_path / "state" / "recordings"
    assert f"--record: '{outside}' is outside {records}, the only place allowed" in done.stderr
    assert not outside.exists() and "loop_started" not in done.stdout


def test_a_recording_named_relative_goes_into_the_record_dir(tmp_path):
    done = _run(tmp_path, "--motion", "none", "--duration", "0.2", "--lockstep",
                "--record", "run.csv", config=fast_ramp_rig(tmp_path))  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "recordings" / "run.csv").stat().st_size > 0
