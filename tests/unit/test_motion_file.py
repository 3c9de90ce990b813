"""Motion files: the CSV layouts, resampling to the loop rate, and refusals with row and reason."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.cli import main
from controller.rig.motion_file import (
    LEG_COLUMNS,
    POSE_COLUMNS,
    MotionFileError,
    check,
    load_checked,
    parse_text,
)

POSE_HEADER = ",".join(POSE_COLUMNS)
LEG_HEADER = ",".join(LEG_COLUMNS)
DT = 0.001


def _legs(rows: list[tuple[float, float]]) -> str:
    """A leg file: (t, p) with p on leg 3 only."""
    body = "\n".join(f"{t},0,0,{p},0,0,0" for t, p in rows)
    return f"{LEG_HEADER}\n{body}\n"


def test_a_pose_file_is_resampled_to_the_loop_rate_by_linear_interpolation():
    text = f"# heave\n{POSE_HEADER}\n0.0,0,0,2.0,0,0,0\n0.1,0,0,2.01,0,0,0.02\n"
    m = parse_text(text, DT)
    assert m.space == "pose" and m.duration_s == pytest.approx(0.1)
    assert m.samples.shape == (101, 6)
    assert m.samples[50] == pytest.approx([0, 0, 2.005, 0, 0, 0.01])


def test_rows_may_be_unevenly_spaced_and_time_starts_at_the_first_row():
    m = parse_text(_legs([(5.0, 0.0), (5.01, 0.001), (5.5, 0.001)]), DT)
    assert m.duration_s == pytest.approx(0.5)
    assert m.samples[5, 2] == pytest.approx(0.0005)


def test_a_leg_file_is_told_apart_by_its_header():
    assert parse_text(_legs([(0, 0), (1, 0)]), DT).space == "legs"


def test_an_unknown_header_is_refused_with_the_two_layouts_allowed():
    with pytest.raises(
        MotionFileError, match=r"m.csv: row 1: not a motion file header; expected t_s,x_m"
    ):
        parse_text("t,x\n0,1\n", DT, "m.csv")


def test_a_refusal_never_quotes_the_file(tmp_path):
    """A motion file naming a secret (through a link, say) must not echo its first lines."""
    for text in ("root:SECRET:0:0\n", f"{LEG_HEADER}\n0,0,0,0,0,0,0\n0.1,SECRET,0,0,0,0,0\n"):
        with pytest.raises(MotionFileError) as refused:
            parse_text(text, DT, "m.csv")
        assert "SECRET" not in str(refused.value)


@pytest.mark.parametrize(
    ("row", "why"),
    [
        ("0.2,0,0,abc,0,0,0", r"row 4: column 4 is not a decimal number"),
        ("0.2,0,0,0,0,0", r"row 4: 6 values; expected 7"),
        ("0.2,0,0,nan,0,0,0", r"row 4: column 4 is not a decimal number"),
        ("0.2,0,0,inf,0,0,0", r"row 4: column 4 is not a decimal number"),
        ("2_0,0,0,0,0,0,0", r"row 4: column 1 is not a decimal number"),
        ("0.2,0,0,0x10,0,0,0", r"row 4: column 4 is not a decimal number"),
        ("0.2,0,0,1e999,0,0,0", r"row 4: a value is too large"),
        ("0.1,0,0,0,0,0,0", r"row 4 \(t = 0.1 s\): time does not rise"),
    ],
)
def test_a_bad_row_is_refused_with_its_row_and_reason(row, why):
    text = f"{LEG_HEADER}\n0.0,0,0,0,0,0,0\n0.1,0,0,0,0,0,0\n{row}\n"
    with pytest.raises(MotionFileError, match=why):
        parse_text(text, DT, "m.csv")


def test_a_file_with_one_row_is_refused():
    with pytest.raises(MotionFileError, match="1 data row"):
        parse_text(_legs([(0, 0)]), DT)


def test_a_leg_that_moves_too_fast_is_refused_at_the_row_where_it_starts(sim_config):
    rows = [(k * 0.01, 0.0 if k < 410 else 0.00131 * (k - 410)) for k in range(450)]
    result = check(sim_config, parse_text(_legs(rows), DT, "motion.csv"))
    assert not result.ok
    assert result.problems[0] == (
        "motion.csv: row 413 (t = 4.11 s): leg 3 asks 0.131 m/s, above "
        "motion.extend_speed_max_m_s 0.100"
    )


def test_a_leg_beyond_the_soft_stroke_is_refused(sim_config):
    rows = [(0.0, 0.0), (2.0, 0.135), (4.0, 0.135)]
    result = check(sim_config, parse_text(_legs(rows), DT, "m.csv"))
    assert result.problems == ("m.csv: row 3 (t = 2 s): leg 3 asks +135.0 mm, outside "
                               "stroke.soft_limit_m ±130 mm",)  # fmt: skip


def test_a_pose_near_a_singularity_is_refused(sim_config):
    # Yawed by 89°: the legs lean over until they can hardly turn the platform any more.
    text = f"{POSE_HEADER}\n0,0,0,2.0,0,0,0\n30,0,0,2.0,0,0,{math.radians(89)}\n"
    result = check(sim_config, parse_text(text, DT, "m.csv"))
    assert "row 3 (t = 30 s): Jacobian condition number" in result.problems[-1]


def test_a_feasible_file_passes_and_load_checked_returns_it(sim_config, tmp_path):
    path = tmp_path / "ok.csv"
    t = np.linspace(0.0, 4.0, 81)
    z = sim_config.geometry.home.position_m[2] + 0.01 * np.sin(np.pi * t / 2) ** 2
    path.write_text(
        POSE_HEADER + "\n" + "\n".join(f"{a},0,0,{b},0,0,0" for a, b in zip(t, z, strict=True))
    )
    assert load_checked(sim_config, path).samples.shape == (4001, 6)


def test_check_motion_prints_the_refusal_and_exits_1_for_an_infeasible_file(tmp_path, capsys):
    path = tmp_path / "fast.csv"
    path.write_text(_legs([(0.0, 0.0), (0.1, 0.05)]))
    assert main(["check-motion", str(path)]) == 1
    assert "leg 3 asks 0.500 m/s" in capsys.readouterr().err


def test_check_motion_exits_2_for_a_file_it_cannot_read(tmp_path, capsys):
    assert main(["check-motion", str(tmp_path / "missing.csv")]) == 2
    assert "missing.csv: cannot read" in capsys.readouterr().err
