"""``stewartd can-map``: the shipped rig files' CAN maps against the emulated nodes' EDS files
(read through canopen), the misfits it names, and the map it writes for CiA 401/406/408."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import subprocess
from pathlib import Path

import pytest

from controller.cli import main
from controller.config.load import load
from hal.can import CanParams, PdoChannel
from hal.can import eds as can_eds

ROOT = Path(__file__).resolve().parents[2]
EDS = ROOT / "config" / "eds"
AI, AO = EDS / "cia401-ai8.eds", EDS / "cia401-ao8-do8.eds"


def _cia401_ods() -> dict:
    return {1: can_eds.load_eds(AI, 1), 2: can_eds.load_eds(AO, 2)}


def _cia408_406_ods() -> dict:
    ods = {0x10 + n: can_eds.load_eds(EDS / "cia408-valve.eds", 0x10 + n) for n in range(1, 7)}
    ods |= {0x20 + n: can_eds.load_eds(EDS / "cia406-linear.eds", 0x20 + n) for n in range(1, 7)}
    return ods


def _can_map(*args: str) -> subprocess.CompletedProcess:
    """``stewartd can-map ARGS`` from the repository's root, through the console script's
    entry in this process (it reads files and prints, nothing more: no Python of its own,
    ~0.25 CPU-s each of imports)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.chdir(ROOT), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(["can-map", *args])
        except SystemExit as exc:  # argparse's refusals
            code = exc.code if isinstance(exc.code, int) else 2
    return subprocess.CompletedProcess(["can-map", *args], code, out.getvalue(), err.getvalue())


@pytest.mark.parametrize("rig", ["can.yaml", "can-emulated.yaml"])
def test_the_shipped_cia401_rig_files_fit_the_emulated_modules_eds(rig):
    result = _can_map("--config", f"config/{rig}", "--eds", f"1={AI}", "--eds", f"2={AO}")
    assert result.returncode == 0, result.stdout + result.stderr
    assert "the map fits node 1" in result.stdout


def test_the_udp_rig_file_names_its_nodes_eds_files_and_fits_them():
    result = _can_map("--config", "config/can-udp.yaml")
    assert result.returncode == 0, result.stdout + result.stderr
    assert "node 2 (config/eds/cia401-ao8-do8.eds)" in result.stdout


def test_the_cia408_406_preset_fits_the_emulated_valves_and_sensors_eds():
    assert can_eds.check(CanParams(preset="cia408_406"), _cia408_406_ods()) == []


def _with_input(**changes: object) -> CanParams:
    p = CanParams()
    inputs = list(p.inputs)
    inputs[0] = dataclasses.replace(inputs[0], **changes)
    return CanParams(inputs=tuple(inputs))


def test_a_mapped_object_the_node_does_not_have_is_named():
    problems = can_eds.check(_with_input(index=0x6402), _cia401_ods())
    assert problems == ["hal.can.inputs[0]: 0x6402:01 of node 1: no such object in its EDS"]


def test_a_wrong_length_is_named():
    problems = can_eds.check(_with_input(size=1), _cia401_ods())
    assert problems == ["hal.can.inputs[0]: 0x6401:01 of node 1 (Analogue input 1): 16 bits in "
                        "its EDS, the map says size 1 (8 bits)"]  # fmt: skip


def test_a_wrong_signedness_is_named():
    problems = can_eds.check(_with_input(signed=False), _cia401_ods())
    assert problems == ["hal.can.inputs[0]: 0x6401:01 of node 1 (Analogue input 1): signed in "
                        "its EDS, the map says signed: false"]  # fmt: skip


def test_an_object_that_cannot_be_mapped_is_named():
    p = CanParams()
    outputs = list(p.outputs)
    outputs[5] = PdoChannel(cob_id=0x402, offset=2, size=4, index=0x6444, subindex=6,
                            scale_v=10.0 / 32767 / 65536)  # fmt: skip
    problems = can_eds.check(CanParams(outputs=tuple(outputs)), _cia401_ods())
    assert any("0x6444:06 of node 2 (Error value output 6): not PDO-mappable" in x
               for x in problems), problems  # fmt: skip


def test_an_identity_the_eds_contradicts_is_named():
    p = load(ROOT / "config" / "can-udp.yaml").hal.params
    nodes = (p.nodes[0], dataclasses.replace(p.nodes[1], product_code=0x1234))
    problems = can_eds.check(dataclasses.replace(p, nodes=nodes), _cia401_ods())
    assert problems == ["hal.can.nodes[1].product_code: 0x00001234; node 2's EDS says 0x00040102"]


def test_the_map_written_for_two_cia401_modules_is_the_cia401_preset_s():
    section = can_eds.map_section(_cia401_ods())
    preset = CanParams()
    assert tuple(PdoChannel(**ch) for ch in section["inputs"]) == preset.inputs
    assert tuple(PdoChannel(**ch) for ch in section["outputs"]) == preset.outputs
    assert section["safety_output"]["cob_id"] == 0x202


def test_can_map_write_prints_a_section_that_loads_and_fits_its_eds(tmp_path):
    result = _can_map("--eds", "0x11-0x16=config/eds/cia408-valve.eds",
                      "--eds", "0x21-0x26=config/eds/cia406-linear.eds", "--write")  # fmt: skip
    assert result.returncode == 0, result.stderr
    rig = tmp_path / "rig.yaml"
    base = (ROOT / "config" / "can-udp.yaml").read_text()
    head = base[: base.index("    preset: cia401")]
    rig.write_text(head + "    preset: none\n    safety_output: null\n"
                   + result.stdout.replace("    safety_output: null\n", ""))  # fmt: skip
    p = load(rig).hal.params
    assert [n.node_id for n in p.nodes] == [*range(0x11, 0x17), *range(0x21, 0x27)]
    assert can_eds.check(p, _cia408_406_ods()) == []


def test_a_bad_eds_argument_is_refused_naming_it():
    result = _can_map("--config", "config/can.yaml", "--eds", "0x99=config/eds/cia401-ai8.eds")
    assert result.returncode == 2
    assert "'0x99': node ids are 1-127" in result.stderr
