"""A fourth law installed from its own package is a law like the built-ins: the rig file
names it and bounds its gains, the closed loop runs it, the daemon engages it, and ``gains``
and ``set_gains`` know it (issue 26 §1). The package, tests/laws/p_law, is the law's folder
and its installed metadata, whose entry_points.txt is the one line ``p = p_law:LAW``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from test_operator import Rig, another_rig

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = ROOT / "tests" / "laws" / "p_law"
P_LAW = "controller:\n  law: p\n  p: {kp_v_per_m: 3000.0}\n"


@pytest.fixture(scope="module")
def installed() -> Path:
    """The P law's package as pip installs one (the package and its ``.dist-info`` with the
    entry point line), on the path of this module's processes only (PYTHONPATH)."""
    return PACKAGE


def _env(site: Path) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(ROOT)])}


def _python(site: Path, code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], env=_env(site), cwd=ROOT,
                          capture_output=True, text=True, timeout=300)  # fmt: skip


def _rig_file(tmp_path: Path) -> str:
    """config/sim.yaml (under another rig name) running the P law at Kp 3000 V/m."""
    path = Path(another_rig(tmp_path))
    text = path.read_text()
    assert text.count("controller:\n  law: fuzzy_mrac") == 1
    path.write_text(text.replace("controller:\n  law: fuzzy_mrac", P_LAW.rstrip("\n")))
    return str(path)


def test_the_law_is_unknown_until_its_package_is_installed(tmp_path: Path):
    done = subprocess.run(
        [sys.executable, "-c", "import sys; from controller.cli import main; sys.exit(main())",
         "check-config", _rig_file(tmp_path)],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode != 0
    assert "controller.law: got 'p'; expected one of 'paper', 'fuzzy_mrac', 'pid'" in done.stderr


def test_the_installed_law_loads_from_the_rig_file_and_its_bounds_refuse_a_bad_gain(
    installed: Path, tmp_path: Path
):
    good = _rig_file(tmp_path)
    bad = tmp_path / "bad.yaml"
    bad.write_text(Path(good).read_text().replace("kp_v_per_m: 3000.0", "kp_v_per_m: 2.0e5"))
    code = (
        "import json; from controller.config.load import load, derive; "
        "from controller.config.records import ConfigError\n"
        f"c = load({good!r})\n"
        "out = {'law': c.controller.law, 'laws': list(c.controller.gains),"
        " 'kp': [g.kp_v_per_m for g in c.controller.channel_gains['p']]}\n"
        "for how in ('file', 'derive'):\n"
        "    try:\n"
        f"        load({str(bad)!r}) if how == 'file' else "
        "derive(c, {'controller': {'p': {'kp_v_per_m': 2.0e5}}})\n"
        "    except ConfigError as exc:\n"
        "        out[how] = exc.lines\n"
        "print(json.dumps(out))"
    )
    done = _python(installed, code)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["law"] == "p" and out["laws"] == ["paper", "fuzzy_mrac", "pid", "p"]
    assert out["kp"] == [3000.0] * 6
    for how in ("file", "derive"):
        (line,) = out[how]
        assert (
            "controller.p.kp_v_per_m: got 200000.0; expected a number >= 0 and <= 100000 V/m"
            in line
        )
        assert "one 68 µm A/D count" in line


def test_the_closed_loop_runs_the_installed_law_to_the_step(installed: Path, tmp_path: Path):
    """Through the daemon's own loop (the lockstep harness): a 5 mm step, half the tracking
    limit the supervisor judges a law that follows r against."""
    code = (
        "from controller.bench import closed_loop as cl; from controller.config.load import load\n"
        f"c = load({_rig_file(tmp_path)!r})\n"
        "t = cl.run(c, cl.step_reference(0.1, 0.0, 0.005), 1.5)\n"
        "print(float(abs(t.y_m[-1] - 0.005).max()), float(abs(t.u_v[101]).min()))"
    )
    done = _python(installed, code)
    assert done.returncode == 0, done.stderr
    error_m, kick_v = map(float, done.stdout.split())
    # the step reaches every valve through Kp: 3000 V/m · 5 mm, clipped at 10 V (less the
    # pressure feedback config/sim.yaml adds after any law: under 0.1 V at that tick)
    assert 9.9 < kick_v <= 10.0
    assert error_m < 0.0005  # a P law leaves a steady error: under 0.5 mm on this rig


def test_the_daemon_engages_the_installed_law_and_gains_and_set_gains_know_it(
    installed: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    monkeypatch.setenv("PYTHONPATH", _env(installed)["PYTHONPATH"])
    rig = Rig(tmp_path, "--lockstep", config=_rig_file(tmp_path))
    try:
        status = rig.status()
        assert status["law"] == "p" and status["tracked"] == "r"
        gains = rig.ok("gains")
        assert gains["law"] == "p" and "p" in gains["laws"]
        assert gains["p"] == {"kp_v_per_m": 3000.0}
        bad = rig.ask("set_gains", law="p", gains={"kp_v_per_m": 2.0e5})
        assert bad["error"]["code"] == "out_of_range"
        assert "controller.p.kp_v_per_m: got 200000.0" in bad["error"]["message"]
        rig.ok("set_gains", law="p", gains={"kp_v_per_m": 2500.0})
        rig.wait_state("READY")
        assert rig.ok("gains")["p"] == {"kp_v_per_m": 2500.0}
        rig.ok("engage")
        rig.wait_state("ENGAGED")
        rig.ok("play", motion="step_10mm")
        assert rig.status()["law"] == "p"
    finally:
        rig.client.close()
        rig.kill()
