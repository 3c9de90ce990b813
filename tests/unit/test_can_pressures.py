"""The CAN backend maps chamber pressure transducers when the rig file names them (issue 27
§1): ``hal.can.pressures``, twelve values in TPDOs of input nodes, read by
``read_pressures``; against the emulated nodes with the nonlinear plant behind them."""

from __future__ import annotations

import copy
import tracemalloc
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from controller.config.load import load_text
from controller.config.records import ConfigError
from hal.base import HalInitializationError, Status
from hal.can import CanBackend
from hal.can import eds as can_eds
from hal.can.events import K_SHORT
from hal.sim import SimParams

from canrig import (
    NULL_V,
    PRESSURE_RIG,
    PRESSURE_TPDOS,
    RIG,
    open_can_rig,
    pressure_map,
    pressure_params,
)

CAN_YAML = Path(__file__).resolve().parents[2] / "config" / "can.yaml"
BASE = yaml.safe_load(CAN_YAML.read_text())
COUNT_PA = 1.5e7 / 32767  # one count of the default scale (0-150 bar over 0...32767)
NONLINEAR = SimParams(fidelity="nonlinear")
MODULE = {"node_id": 3, "role": "input", "name": "pressure inputs"}


def _pressures(cob_ids=(0x183, 0x283, 0x383), count: int = 12) -> list[dict]:
    return [{"cob_id": cob_ids[k // 4], "offset": 2 * (k % 4), "index": 0x6401,
             "subindex": k + 1} for k in range(count)]  # fmt: skip


def _refused(**can: object) -> str:
    data = copy.deepcopy(BASE)
    data["hal"]["can"].update(nodes=[*BASE_NODES, MODULE], **can)
    with pytest.raises(ConfigError) as err:
        load_text(yaml.safe_dump(data), "rig.yaml")
    return "\n".join(err.value.lines)


BASE_NODES = [
    {"node_id": 1, "role": "input", "name": "analog inputs"},
    {"node_id": 2, "role": "output", "name": "analog outputs"},
]


def test_a_rig_file_maps_twelve_pressures_on_a_module_of_their_own():
    data = copy.deepcopy(BASE)
    data["hal"]["can"].update(nodes=[*BASE_NODES, MODULE], pressures=_pressures())
    params = load_text(yaml.safe_dump(data), "rig.yaml").hal.params
    assert [ch.cob_id for ch in params.pressures] == [0x183] * 4 + [0x283] * 4 + [0x383] * 4
    assert params.pressures[0].scale_pa == pytest.approx(COUNT_PA)


def test_eleven_pressures_are_refused_naming_the_key():
    text = _refused(pressures=_pressures(count=11))
    assert "hal.can.pressures: got 11; expected 12 channels: cap sides of legs 1-6" in text


def test_a_pressure_on_the_sensors_bytes_is_refused_naming_both():
    pressures = _pressures()
    pressures[0].update(cob_id=0x281, offset=2)
    text = _refused(pressures=pressures)
    assert "hal.can.pressures[0].offset: got 2; byte 2 of COB-ID 0x281 is also inputs[1]'s" in text


def test_a_pressure_in_an_output_node_s_pdo_is_refused():
    pressures = _pressures()
    pressures[5]["cob_id"] = 0x182  # TPDO1 of node 2, the output module
    text = _refused(pressures=pressures)
    assert (
        "hal.can.pressures[5].cob_id: got '0x182'; TPDO1 of node 2, which is not an input" in text
    )


def test_a_pressure_in_an_rpdo_is_refused():
    pressures = _pressures()
    pressures[11]["cob_id"] = 0x203  # RPDO1 of node 3
    text = _refused(pressures=pressures)
    assert "hal.can.pressures[11].cob_id: got '0x203'; is RPDO1 of node 3" in text


def test_the_backend_reads_the_chambers_the_transducer_module_carries():
    rig = open_can_rig(pressure_params(), rig=PRESSURE_RIG, sim_params=NONLINEAR)
    try:
        rig.ticks(5)
        out, truth = np.zeros(12), np.zeros(12)
        assert rig.backend.read(rig.volts) == Status.OK
        assert rig.backend.read_pressures(out) == Status.OK
        assert rig.sim.read_pressures(truth) == Status.OK
        # the TPDOs were sampled at the last SYNC, before the plant's step after it
        assert np.max(np.abs(out - truth)) <= 0.01 * np.max(np.abs(truth)) + COUNT_PA
        assert truth[6] > 1e6  # the rod side holds the platform's share of the supply
    finally:
        rig.close()


def test_a_rig_with_transducers_but_no_pressure_map_is_refused_at_open_naming_the_key():
    backend = CanBackend(pressure_params(pressures=None), PRESSURE_RIG)
    with pytest.raises(HalInitializationError, match=r"hal\.can\.pressures names none"):
        backend.open()


def test_without_a_map_read_pressures_fails():
    rig = open_can_rig()
    try:
        assert rig.backend.read_pressures(np.zeros(12)) == Status.READ_FAILED
    finally:
        rig.close()


def test_a_pressure_tpdo_lost_for_stale_ticks_is_a_timeout_of_both_reads():
    rig = open_can_rig(pressure_params(), rig=PRESSURE_RIG)
    try:
        rig.ticks(3)
        rig.emulator.drop(PRESSURE_TPDOS[1], 10)
        statuses = [rig.tick()[0] for _ in range(6)]
        out = np.zeros(12)
        assert rig.backend.read_pressures(out) == Status.TIMEOUT
        assert statuses[-1] & Status.TIMEOUT
        assert "TPDO2 0x283 of node 3 (pressure inputs (CiA 401)) missing" in " ".join(
            rig.backend.errors()
        )
    finally:
        rig.close()


def test_short_pressure_tpdos_are_dropped_as_events_and_time_out():
    rig = open_can_rig(pressure_params(), rig=PRESSURE_RIG)
    try:
        rig.ticks(3)
        rig.emulator.shorten(PRESSURE_TPDOS[2], 10)
        rig.ticks(6)
        assert rig.backend.read_pressures(np.zeros(12)) == Status.TIMEOUT
        events = [0] * 64
        n = rig.backend.take_events(events)
        kinds = {events[4 * k] for k in range(n)}
        assert K_SHORT in kinds
    finally:
        rig.close()


def test_a_map_without_transducers_in_the_rig_file_says_it_is_not_read():
    rig = open_can_rig(pressure_params(), rig=RIG)
    try:
        notes = [n.text for n in rig.backend.notes()]
        assert any("pressure.transducers is false" in n for n in notes), notes
    finally:
        rig.close()


def test_reading_the_pressures_keeps_no_memory():
    rig = open_can_rig(pressure_params(), rig=PRESSURE_RIG)
    out = np.zeros(12)

    def ticks(count: int) -> None:
        for _ in range(count):
            rig.backend.read(rig.volts)
            rig.backend.read_pressures(out)
            rig.backend.write(NULL_V)
            rig.peer.pump()

    try:
        ticks(300)
        tracemalloc.start()
        try:
            ticks(100)
            before, _ = tracemalloc.get_traced_memory()
            ticks(300)  # a float kept a tick would be 7 kB
            after, _ = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        assert after - before < 2048
    finally:
        rig.close()


def _ods() -> dict:
    eds = Path(__file__).resolve().parents[2] / "config" / "eds"
    return {1: can_eds.load_eds(eds / "cia401-ai8.eds", 1),
            2: can_eds.load_eds(eds / "cia401-ao8-do8.eds", 2),
            3: can_eds.load_eds(eds / "cia401-ai16.eds", 3)}  # fmt: skip


def test_the_pressure_map_fits_the_sixteen_input_module_s_eds():
    assert can_eds.check(pressure_params(), _ods()) == []


def test_can_map_names_a_pressure_the_module_s_eds_does_not_have():
    wrong = replace(pressure_map()[11], subindex=17)  # the module has inputs 1-16
    problems = can_eds.check(pressure_params(pressures=(*pressure_map()[:11], wrong)), _ods())
    assert len(problems) == 1
    assert problems[0].startswith("hal.can.pressures[11]: 0x6401:11 of node 3 "), problems


def test_check_config_refuses_transducers_without_a_pressure_map_in_one_line():
    data = copy.deepcopy(BASE)
    data["pressure"] = {"transducers": True}
    with pytest.raises(ConfigError) as err:
        load_text(yaml.safe_dump(data), "rig.yaml")
    assert err.value.lines == [
        "rig.yaml: hal.can.pressures: pressure.transducers is true: name the twelve chamber "
        "pressures (cap sides of legs 1-6, then rod sides; docs/can.md), or set "
        "pressure.transducers: false"
    ]
