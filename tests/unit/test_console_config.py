"""The rig file's console section, the ``stewartd console`` refusals and the decimation."""

from __future__ import annotations

import itertools
import math

import pytest
import yaml

from controller.cli import main
from controller.config.load import load_text
from controller.config.records import ConfigError
from controller.console.hub import Decimator, Hub

TOKEN = "0123456789abcdef"


def test_the_console_listens_on_loopback_by_default(sim_config) -> None:
    assert (sim_config.console.host, sim_config.console.port) == ("127.0.0.1", 8140)
    assert sim_config.console.token is None


def test_a_non_loopback_host_without_a_token_is_refused_naming_the_key(sim_data) -> None:
    sim_data["console"] = {"host": "0.0.0.0"}
    with pytest.raises(ConfigError) as error:
        load_text(yaml.safe_dump(sim_data), "rig.yaml")
    assert "rig.yaml: console.host: got '0.0.0.0'" in str(error.value)
    assert "console.token" in str(error.value)


def test_a_non_loopback_host_with_a_token_is_accepted(sim_data) -> None:
    sim_data["console"] = {"host": "0.0.0.0", "port": 9000, "token": TOKEN}
    console = load_text(yaml.safe_dump(sim_data)).console
    assert (console.host, console.port, console.token) == ("0.0.0.0", 9000, TOKEN)


def test_a_short_token_is_refused_without_showing_it(sim_data) -> None:
    sim_data["console"] = {"token": "hunter2"}
    with pytest.raises(ConfigError) as error:
        load_text(yaml.safe_dump(sim_data), "rig.yaml")
    assert "console.token" in str(error.value) and "hunter2" not in str(error.value)


def test_the_command_refuses_a_non_loopback_host_without_a_token(capsys) -> None:
    assert main(["console", "--host", "0.0.0.0"]) == 2
    assert "set console.token" in capsys.readouterr().err


def test_decimation_keeps_about_30_rows_a_second_of_a_1_khz_stream() -> None:
    rows = [{"t_s": i / 1000} for i in range(10_000)]
    kept = Decimator(30.0).keep(rows)
    assert 299 <= len(kept) <= 301
    gaps = [b["t_s"] - a["t_s"] for a, b in itertools.pairwise(kept)]
    assert max(gaps) < 0.035


def test_decimation_keeps_every_row_of_the_daemons_own_60_hz_buckets() -> None:
    """The daemon sends the first tick of each 1/60 s: rows 16 or 17 ms apart."""
    rows = [{"t_s": math.ceil(k * 1000 / 60) / 1000} for k in range(600)]
    assert Decimator(60.0).keep(rows) == rows


def test_decimation_restarts_when_the_daemon_clock_starts_again() -> None:
    decimator = Decimator(30.0)
    decimator.keep([{"t_s": 100.0}])
    assert decimator.keep([{"t_s": 0.0}]) == [{"t_s": 0.0}]


def test_a_stalled_page_loses_its_oldest_messages_not_the_newest() -> None:
    hub = Hub(30.0)
    page = hub.join()
    for n in range(200):
        hub.telemetry([{"t_s": n / 30}])
    assert page.dropped > 0
    last = None
    while not page.queue.empty():
        last = page.queue.get_nowait()
    assert last["rows"][-1]["t_s"] == pytest.approx(199 / 30)
