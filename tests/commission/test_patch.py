"""The proposed patch: ``check-config`` accepts it, ``commission apply`` writes a new rig file
beside the old one and never over a file, and a patch that breaks the rig changes nothing."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from controller.cli import main
from controller.commission.identify import Estimate, VelocityLine
from controller.commission.patch import apply, patch_text
from controller.commission.procedure import LegResult, Result
from controller.config.load import load
from controller.config.records import ConfigError
from tests.conftest import SIM_YAML


def _patch(tmp_path: Path, null_v: float = -0.25) -> Path:
    rig = tmp_path / "rig.yaml"
    shutil.copy(SIM_YAML, rig)
    config = load(rig)
    leg = LegResult(3, null_v=Estimate(null_v, 0.004),
                    sensor_gain_m_per_v=Estimate(0.0294, 2e-5),
                    sensor_offset_m=Estimate(-0.1495, 3e-5))  # fmt: skip
    text = patch_text(config, Result(config, True, ("null", "sensor"), [leg]), "a test")
    path = tmp_path / "rig.patch.yaml"
    path.write_text(text)
    return path


def test_every_line_of_the_patch_says_where_it_came_from(tmp_path):
    lines = _patch(tmp_path).read_text().splitlines()
    assert all("#" in line for line in lines)
    assert any("leg 4: ± 2e-05 (1σ); the file had 0.03" in line for line in lines)


def test_check_config_accepts_the_patch_and_names_the_rig_it_applies_to(tmp_path, capsys):
    patch = _patch(tmp_path)
    assert main(["check-config", str(patch)]) == 0
    out = capsys.readouterr().out
    assert f"OK: {patch} applies to {tmp_path / 'rig.yaml'}" in out
    valves = next(line for line in out.splitlines() if line.startswith("valves"))
    assert "null [0, 0, 0, -0.25, 0, 0] V" in valves


def test_apply_writes_a_new_rig_file_beside_the_old_and_never_over_one(tmp_path):
    patch = _patch(tmp_path)
    before = (tmp_path / "rig.yaml").read_bytes()
    first, second = apply(patch), apply(patch)
    assert first == tmp_path / "rig.commissioned.yaml"
    assert second == tmp_path / "rig.commissioned-2.yaml"
    assert (tmp_path / "rig.yaml").read_bytes() == before
    patched = load(first)
    assert patched.valves.null_offset_v[3] == pytest.approx(-0.25)
    assert patched.sensors.gain_m_per_v[3] == pytest.approx(0.0294)
    assert patched.sensors.offset_m[:3] == load(SIM_YAML).sensors.offset_m[:3]


def test_a_patch_that_breaks_the_rig_is_refused_and_writes_nothing(tmp_path, capsys):
    patch = _patch(tmp_path, null_v=2.5)
    with pytest.raises(ConfigError) as caught:
        apply(patch)
    assert "valves.null_offset_v[3]: got 2.5" in "\n".join(caught.value.lines)
    assert main(["commission", "apply", str(patch)]) == 2
    assert "configuration refused" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rig.patch.yaml", "rig.yaml"]


def test_the_patch_seeds_the_law_with_each_legs_identified_velocity_gains(tmp_path):
    rig = tmp_path / "rig.yaml"
    shutil.copy(SIM_YAML, rig)
    config = load(rig)
    u = np.array([0.8, 1.2])

    def line(gain: float, friction: float) -> VelocityLine:
        return VelocityLine(Estimate(gain, 1e-5), Estimate(friction, 0.01), 0.5, math.nan, 2,
                            u, gain * (u - friction), math.nan)  # fmt: skip

    leg = LegResult(1, extend=line(0.0125, 0.4), retract=line(0.016, 0.9))
    text = patch_text(config, Result(config, False, ("gain",), [leg]), "a test")
    assert all("#" in x for x in text.splitlines())
    path = tmp_path / "rig.patch.yaml"
    path.write_text(text)
    patched = load(apply(path))
    mine, other = patched.controller.channel_gains["fuzzy_mrac"][1:3]
    assert mine.kff_extend_v_s_per_m == pytest.approx(80.0)
    assert mine.kff_retract_v_s_per_m == pytest.approx(62.5)
    assert mine.friction_retract_v == pytest.approx(1.35)
    assert other == config.controller.channel_gains["fuzzy_mrac"][2]


def test_a_friction_seed_beyond_the_laws_limit_is_proposed_at_the_limit(tmp_path):
    rig = tmp_path / "rig.yaml"
    shutil.copy(SIM_YAML, rig)
    config = load(rig)
    u = np.array([3.5, 4.0])
    line = VelocityLine(Estimate(0.01, 1e-5), Estimate(3.1, 0.01), 3.2, math.nan, 2, u,
                        0.01 * (u - 3.1), math.nan)  # fmt: skip
    leg = LegResult(4, extend=line, retract=line)
    path = tmp_path / "rig.patch.yaml"
    path.write_text(patch_text(config, Result(config, False, ("gain",), [leg]), "a test"))
    gains = load(apply(path)).controller.channel_gains["fuzzy_mrac"][4]
    assert gains.friction_retract_v == pytest.approx(gains.friction_limit_v)
