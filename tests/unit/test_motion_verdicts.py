"""The built-in motions' verdicts are computed off the companion's process (issue 30 §1), and
kept on disk under a key of the rig's effective configuration and the judging code (issue 26
§6): a daemon of a rig already judged reads them, any other rig or code is judged anew."""

from __future__ import annotations

import dataclasses
import json
import shutil
import sys
import time
from pathlib import Path

import pytest

from controller.companion import verdict_cache, verdicts
from controller.companion.verdicts import MotionVerdicts
from controller.config.load import derive
from controller.rig.motions import all_motions

NO_CHILD = [sys.executable, "-c", "import sys; sys.exit('the child was started')"]


def fake_child(ok: bool, *, code: str | None = None, exit_code: int = 0) -> list[str]:
    """A stand-in child: every built-in motion ``ok`` (cheap), then the code line."""
    script = f"""
import json, sys
from controller.rig.motions import MOTION_NAMES
for name in MOTION_NAMES:
    print(json.dumps({{"name": name, "ok": {ok}, "report": "stand-in"}}))
print(json.dumps({{"code": {code!r} or __import__("controller.companion.verdict_cache",
      fromlist=["x"]).code_digest(fresh=True)}}))
sys.exit({exit_code})
"""
    return [sys.executable, "-c", script]


def judged(config, cache: Path, timeout_s: float = 600.0) -> MotionVerdicts:
    v = MotionVerdicts(config, cache_dir=cache)
    assert v.wait(timeout_s)
    return v


@pytest.fixture(scope="module")
def _real_cache(sim_config, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """The real child's verdicts on config/sim.yaml, computed once into a cache directory."""
    cache = tmp_path_factory.mktemp("verdicts") / "cache"
    cpu_before = time.process_time()
    v = judged(sim_config, cache)
    cpu_s = time.process_time() - cpu_before
    names = [m.name for m in all_motions(sim_config)]
    return cache, {"verdicts": {n: v.get(n) for n in names}, "cpu_s": cpu_s, "v": v}


@pytest.fixture
def real_cache(_real_cache, tmp_path: Path) -> tuple[Path, dict]:
    cache, found = _real_cache
    shutil.copytree(cache, tmp_path / "cache")
    return tmp_path / "cache", found


def test_nothing_is_checked_until_a_verdict_is_asked_for(sim_config, tmp_path: Path) -> None:
    v = MotionVerdicts(sim_config, cache_dir=tmp_path)
    assert v._thread.ident is None


def test_every_built_in_motion_gets_a_verdict_computed_in_another_process(_real_cache) -> None:
    _, found = _real_cache
    assert found["v"].from_cache is False
    assert all(ok is not None for ok, _ in found["verdicts"].values())
    assert any(ok for ok, _ in found["verdicts"].values())
    assert not all(ok for ok, _ in found["verdicts"].values())  # some are beyond this rig
    # The checks take seconds of CPU; in a thread of this process they held its GIL.
    assert found["cpu_s"] < 1.0


def test_a_rig_judged_once_is_read_from_the_cache_without_starting_the_child(
    sim_config, real_cache, monkeypatch: pytest.MonkeyPatch
) -> None:
    cache, found = real_cache
    monkeypatch.setattr(verdicts, "CHILD", NO_CHILD)
    v = judged(sim_config, cache, timeout_s=30.0)
    assert v.from_cache is True
    assert {n: v.get(n) for n in found["verdicts"]} == found["verdicts"]


def test_the_same_rig_under_another_name_and_file_shares_the_cached_verdicts(
    sim_config, real_cache, monkeypatch: pytest.MonkeyPatch
) -> None:
    cache, _ = real_cache
    monkeypatch.setattr(verdicts, "CHILD", NO_CHILD)
    renamed = derive(sim_config, {"name": "another rig"})
    renamed = dataclasses.replace(renamed, source="/elsewhere/rig.yaml")
    assert judged(renamed, cache, timeout_s=30.0).from_cache is True


def test_a_rig_with_a_lower_speed_limit_is_judged_anew_and_refuses_what_the_cache_passed(
    sim_config, real_cache
) -> None:
    cache, found = real_cache
    passed = [n for n, (ok, _) in found["verdicts"].items() if ok]
    slow = derive(sim_config, {"motion": {"extend_speed_max_m_s": 0.021,
                                          "retract_speed_max_m_s": 0.021},
                          "commission": {"speed_max_m_s": 0.02}})  # fmt: skip
    v = judged(slow, cache)
    assert v.from_cache is False
    refused = [n for n in passed if v.get(n)[0] is False]
    assert refused, f"every motion passed at 21 mm/s: {[v.get(n) for n in passed]}"
    assert "over the valve's 0.021 m/s" in v.get(refused[0])[1]


def test_changed_judging_code_is_a_miss_and_runs_the_child(
    sim_config, real_cache, monkeypatch: pytest.MonkeyPatch
) -> None:
    cache, _ = real_cache
    monkeypatch.setattr(verdict_cache, "code_digest", lambda fresh=False: "other code")
    monkeypatch.setattr(verdicts, "CHILD", fake_child(True, code="other code"))
    v = judged(sim_config, cache)
    assert v.from_cache is False
    assert v.get("demo") == (True, "stand-in")


def test_verdicts_of_a_child_that_failed_or_judged_other_code_are_not_kept(
    sim_config, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    for child in (fake_child(True, exit_code=1), fake_child(True, code="edited meanwhile")):
        monkeypatch.setattr(verdicts, "CHILD", child)
        assert judged(sim_config, tmp_path).from_cache is False
        assert not list(tmp_path.glob("*.json"))
    monkeypatch.setattr(verdicts, "CHILD", fake_child(True))
    judged(sim_config, tmp_path)
    assert len(list(tmp_path.glob("*.json"))) == 1


def _forged(cache: Path, config) -> tuple[Path, str, list[str]]:
    """An entry under the right key saying every motion is feasible."""
    names = [m.name for m in all_motions(config)]
    key = verdict_cache.verdict_key(config, verdict_cache.code_digest())
    verdict_cache.write(cache, key, {n: (True, "forged") for n in names})
    return cache / f"{key}.json", key, names


@pytest.mark.parametrize("how", ["group_writable", "world_writable", "not_ours", "corrupt",
                                 "another_key", "a_motion_missing", "symlink", "dir_writable",
                                 "dir_symlink"])  # fmt: skip
def test_a_cache_entry_that_is_not_private_or_not_whole_is_not_used(
    sim_config, tmp_path: Path, how: str
) -> None:
    path, key, names = _forged(tmp_path / "cache", sim_config)
    assert verdict_cache.read(path.parent, key, names) is not None  # the forgery as written
    entry = json.loads(path.read_text())
    if how == "group_writable":
        path.chmod(0o620)
    elif how == "world_writable":
        path.chmod(0o602)
    elif how == "not_ours":
        shutil.chown(path, user=65534)
    elif how == "corrupt":
        path.write_text(path.read_text()[:-5])
    elif how == "another_key":
        path.write_text(json.dumps({**entry, "key": "0" * 64}))
    elif how == "a_motion_missing":
        del entry["verdicts"][names[0]]
        path.write_text(json.dumps(entry))
    elif how == "symlink":
        target = tmp_path / "elsewhere.json"
        path.rename(target)
        path.symlink_to(target)
    elif how == "dir_writable":
        path.parent.chmod(0o777)
    elif how == "dir_symlink":
        (tmp_path / "link").symlink_to(path.parent)
        path = tmp_path / "link" / path.name
    assert verdict_cache.read(path.parent, key, names) is None


def test_the_cache_keeps_at_most_its_number_of_entries(tmp_path: Path) -> None:
    for n in range(verdict_cache.MAX_ENTRIES + 5):
        verdict_cache.write(tmp_path, f"{n:064x}", {"demo": (True, "x")})
    assert len(list(tmp_path.glob("*.json"))) == verdict_cache.MAX_ENTRIES
