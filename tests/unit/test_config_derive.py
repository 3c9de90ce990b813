"""One way to a changed configuration (issue 26 §3): every entry goes through the loader's
checks, so a gain out of its bounds is refused whichever way it comes in."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from controller.bench import closed_loop as cl
from controller.bench.paper import with_law
from controller.companion.gains import GainsEditor
from controller.config.load import config_data, derive, load, load_adaptation, load_text
from controller.config.records import ConfigError

ROOT = Path(__file__).resolve().parents[2]
SIM = ROOT / "config" / "sim.yaml"
CONFIG = load(SIM)
TOO_HIGH = "controller.fuzzy_mrac.kp_v_per_m: got 2000000.0; expected a number >= 0 and <= 1e+06"


@pytest.mark.parametrize("name", sorted(p.name for p in (ROOT / "config").glob("*.yaml")))
def test_a_config_derived_with_no_change_is_the_config_it_came_from(name: str):
    try:
        config = load(ROOT / "config" / name)
    except ConfigError:
        pytest.skip(f"{name} needs this machine's devices or files")
    assert derive(config, {}) == config


def _through_the_yaml() -> None:
    text = re.sub(r"kp_v_per_m: [0-9.e+-]+", "kp_v_per_m: 2.0e6", SIM.read_text(), count=1)
    assert text != SIM.read_text()
    load_text(text, str(SIM))


ENTRIES = {
    "the rig file": _through_the_yaml,
    "derive": lambda: derive(CONFIG, {"controller": {"fuzzy_mrac": {"kp_v_per_m": 2e6}}}),
    "with_gains (benches, tools)": lambda: cl.with_gains(CONFIG, "fuzzy_mrac", kp_v_per_m=2e6),
    "set_gains (GainsEditor)": lambda: GainsEditor(CONFIG).merged(None, {"kp_v_per_m": 2e6}),
    "a channel override": lambda: derive(
        CONFIG, {"controller": {"channel_overrides": {3: {"fuzzy_mrac": {"kp_v_per_m": 2e6}}}}}
    ),
}


@pytest.mark.parametrize("entry", ENTRIES)
def test_a_gain_out_of_its_bounds_is_refused_through_every_entry(entry: str):
    with pytest.raises(ConfigError) as refused:
        ENTRIES[entry]()
    text = "\n".join(refused.value.lines)
    assert str(SIM) in text and "kp_v_per_m: got 2000000.0" in text
    assert "1e6 V/m is 10 V for 10 µm of error" in text
    if entry != "a channel override":
        assert TOO_HIGH in text


def test_with_law_refuses_a_law_nobody_registered():
    with pytest.raises(ConfigError, match=r"controller\.law: got 'lqr'; expected one of"):
        with_law(CONFIG, "lqr")


def test_an_adaptation_seed_out_of_the_rig_bounds_is_refused_through_the_loader(tmp_path: Path):
    seed = {"kff_extend_v_s_per_m": 1000.0, "kff_retract_v_s_per_m": 48.0}
    path = tmp_path / "adapt.yaml"
    path.write_text(
        "law: fuzzy_mrac\nchannels:\n"
        + "".join(f"  {n}: {seed}\n".replace("'", "") for n in range(1, 7))
    )
    with pytest.raises(ConfigError) as refused:
        load_adaptation(path, CONFIG)
    assert (
        f"{path}: adaptation.channels.1.kff_extend_v_s_per_m: got 1000.0" in refused.value.lines[0]
    )


def test_a_derived_change_keeps_what_an_earlier_one_changed():
    first = derive(CONFIG, {"controller": {"fuzzy_mrac": {"kp_v_per_m": 3000.0}}})
    second = derive(first, {"controller": {"law": "pid"}})
    assert second.controller.law == "pid" and second.controller.fuzzy_mrac.kp_v_per_m == 3000.0
    assert config_data(second)["controller"]["fuzzy_mrac"]["kp_v_per_m"] == 3000.0


def test_none_in_a_change_removes_the_key_so_its_default_applies():
    with_override = derive(
        CONFIG, {"controller": {"channel_overrides": {2: {"pid": {"kp_v_per_m": 100.0}}}}}
    )
    assert with_override.controller.channel_gains["pid"][1].kp_v_per_m == 100.0
    cleared = derive(with_override, {"controller": {"channel_overrides": None}})
    assert cleared.controller.channel_overrides == {}
