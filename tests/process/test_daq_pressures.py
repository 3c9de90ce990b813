"""The DAQ backend maps chamber pressure transducers when the rig file names them (issue 27
§1): ``hal.daq.pressure_channels`` on a card of their own, read by ``read_pressures``; against
the emulated cards with the nonlinear plant behind them."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from controller.config.backend import rig_io
from controller.config.load import load_text
from controller.config.records import ConfigError
from controller.emulate.daq import EmulatedRig
from hal.base import HalInitializationError, Status
from hal.daq import DaqBackend
from hal.daq.params import DaqParams
from hal.schema import CrossFieldError
from hal.sim import SimParams

from daqrig import daq_config

CHANNELS = tuple(range(12))
DAQ_YAML = Path(__file__).resolve().parents[2] / "config" / "daq.yaml"


def _transducer_rig(tmp_path, **params):
    config = daq_config(tmp_path, **params)
    return replace(config, pressure=replace(config.pressure, transducers=True))


def test_the_backend_reads_the_chambers_the_transducer_card_carries(tmp_path) -> None:
    config = _transducer_rig(tmp_path, pressure_channels=CHANNELS,
                             pressure_device=str(tmp_path / "pci1710-p"))  # fmt: skip
    rig = EmulatedRig(config, SimParams(fidelity="nonlinear"))
    backend = DaqBackend(config.hal.params, rig_io(config))
    try:
        backend.open()
        out, truth = np.zeros(12), np.zeros(12)
        assert backend.read_pressures(out) == Status.OK
        assert rig.sim.read_pressures(truth) == Status.OK
        count_pa = 10.0 / 4095 * config.hal.params.pressure_pa_per_v  # 12 bits of 0–10 V
        assert np.max(np.abs(out - truth)) <= count_pa
        assert truth[6] > 1e6  # the rod side holds the platform's share of the supply
    finally:
        backend.close()
        rig.close()


def test_a_rig_with_transducers_but_no_channels_is_refused_at_open_naming_the_key(tmp_path):
    config = _transducer_rig(tmp_path)
    rig = EmulatedRig(config)
    backend = DaqBackend(config.hal.params, rig_io(config))
    try:
        with pytest.raises(HalInitializationError, match=r"hal\.daq\.pressure_channels names none"):
            backend.open()
    finally:
        rig.close()


def test_transducer_channels_on_the_sensors_card_may_not_be_a_sensors() -> None:
    with pytest.raises(CrossFieldError, match="pressure_channels"):
        DaqParams(pressure_channels=(5, *range(6, 17)))


def test_check_config_refuses_transducers_without_channels_naming_the_key():
    data = yaml.safe_load(DAQ_YAML.read_text())
    data["pressure"] = {"transducers": True}
    with pytest.raises(ConfigError, match=r"^rig\.yaml: hal\.daq\.pressure_channels: pressure"):
        load_text(yaml.safe_dump(data), "rig.yaml")
