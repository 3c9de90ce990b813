"""Test helpers of the DAQ tests: the emulated card's library, a rig on it, a lockstep backend."""

from __future__ import annotations

import functools
import shutil
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import pytest

from controller.config.backend import rig_io
from controller.config.load import load
from controller.config.records import RigConfig
from controller.emulate.daq import EmulatedRig
from hal.daq import DaqBackend, DioLine
from hal.daq.emulator import (
    BOARD_MULTI,
    BOARD_PCI1710,
    BOARD_PCI1723,
    DEFAULT_LIBRARY,
    CardFile,
    build_library,
)

ROOT = Path(__file__).resolve().parents[1]
DAQ_EMULATED_YAML = ROOT / "config" / "daq-emulated.yaml"
PROBE_CHANNEL = 15
"""config/daq-emulated.yaml's open-wire probe: a bare card's test ties it to 0 V."""


@functools.cache
def emulator_library() -> Path:
    """The emulated card built from source (as ``make daq-emulator``); skip without gcc."""
    if shutil.which("gcc") is None:
        pytest.skip("gcc is not installed: the emulated DAQ card cannot be built")
    return build_library(ROOT / DEFAULT_LIBRARY).resolve()


@functools.cache
def _daq_emulated() -> RigConfig:
    """config/daq-emulated.yaml, loaded (and checked) once a process: ~20 ms of YAML and
    workspace checks that ~130 tests otherwise repeat. A frozen record every test derives
    from with ``replace`` (nothing in it is changed in place)."""
    return load(DAQ_EMULATED_YAML)


def daq_config(tmp_path: Path, **params: object) -> RigConfig:
    """config/daq-emulated.yaml with its card files in ``tmp_path``, the library built, and
    some ``hal.daq`` parameters replaced."""
    config = _daq_emulated()
    base = {
        "library": str(emulator_library()),
        "device": str(tmp_path / "pci1710"),
        "ao_device": str(tmp_path / "pci1723"),
    }
    daq = replace(config.hal.params, **{**base, **params})
    return replace(config, hal=replace(config.hal, params=daq))


def bare_cards(tmp_path: Path) -> Iterator[tuple[CardFile, CardFile]]:
    """A fixture's body: the PCI-1710 and PCI-1723 files of :func:`daq_config`, inputs at
    mid-range and the probe channel tied to AIGND; removed afterwards."""
    ai = CardFile.create(tmp_path / "pci1710", BOARD_PCI1710)
    ai.ai_v[PROBE_CHANNEL] = 0.0  # tied to AIGND
    ao = CardFile.create(tmp_path / "pci1723", BOARD_PCI1723)
    yield ai, ao
    ai.close(remove=True)
    ao.close(remove=True)


def opened_backends(tmp_path: Path) -> Iterator:
    """A fixture's body: ``build(**params)`` opens a DAQ backend on :func:`daq_config` with
    those ``hal.daq`` parameters replaced; every one is closed afterwards."""
    made: list[DaqBackend] = []

    def build(**params: object) -> DaqBackend:
        config = daq_config(tmp_path, **params)
        backend = DaqBackend(config.hal.params, rig_io(config))
        backend.open()
        made.append(backend)
        return backend

    yield build
    for backend in made:
        backend.close()


def combined_card(tmp_path: Path) -> Iterator[tuple[CardFile, DaqBackend]]:
    """A fixture's body: one emulated multifunction card (probe tied to AIGND) and a backend
    on it, opened and enabled with ``transfer: combined``; both closed afterwards."""
    card = CardFile.create(tmp_path / "multi", BOARD_MULTI)
    card.ai_v[PROBE_CHANNEL] = 0.0
    config = daq_config(
        tmp_path,
        device=str(card.path),
        ao_device=None,
        ao_subdevice=1,
        transfer="combined",
        safety_output=DioLine(subdevice=2, channel=0),
        heartbeat_output=DioLine(subdevice=2, channel=1),
    )
    backend = DaqBackend(config.hal.params, rig_io(config))
    backend.open()
    backend.enable()
    yield card, backend
    backend.close()
    card.close(remove=True)


class SteppedDaq(DaqBackend):
    """The DAQ backend with the emulated rig stepped after each write: lockstep."""

    def __init__(self, config: RigConfig, rig: EmulatedRig) -> None:
        super().__init__(config.hal.params, rig_io(config))
        self.emulated = rig

    def write(self, valve_v):  # type: ignore[override]
        status = super().write(valve_v)
        self.emulated.step()
        return status

    def write_null(self):  # type: ignore[override]
        status = super().write_null()
        if self._opened:
            self.emulated.step()
        return status
