"""The rig file's YAML reader: libyaml's events under PyYAML's composer, the Python reference's
verdicts (controller/config/safe_yaml.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from controller.config import safe_yaml

ROOT = Path(__file__).resolve().parents[2]
FILES = sorted([*ROOT.glob("config/*.yaml"), *ROOT.glob("tests/data/**/*.yaml")])


def _read(loader: type, text: str) -> tuple[object, str | None]:
    try:
        return yaml.load(text, Loader=loader), None
    except Exception as exc:  # the test compares what either raises
        return None, type(exc).__name__


def test_every_rig_file_and_bad_rig_reads_the_same_through_libyaml_as_in_python() -> None:
    assert len(FILES) > 20
    for path in FILES:
        text = path.read_text(encoding="utf-8", errors="replace")
        fast, fast_error = _read(safe_yaml._FastLoader, text)
        reference, reference_error = _read(safe_yaml._BoundedLoader, text)
        assert fast == reference, path
        assert (fast_error is None) == (reference_error is None), (path, fast_error)


def test_a_refusal_is_worded_by_the_python_reference_not_by_libyaml() -> None:
    with pytest.raises(yaml.YAMLError) as info:
        safe_yaml.parse_yaml("a: 1\nb: [1, 2\n")
    # libyaml's own words would be "did not find expected ',' or ']'"
    assert info.value.problem == "expected ',' or ']', but got '<stream end>'"
    assert (info.value.problem_mark.line, info.value.problem_mark.column) == (2, 0)
