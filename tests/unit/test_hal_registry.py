"""The backend registry and the HAL's error hierarchy."""

from __future__ import annotations

import os
import sys
from importlib.metadata import entry_points

import numpy as np
import pytest

from controller.config.backend import make_backend, open_backend
from controller.config.load import load
from hal import registry
from hal.base import Backend, HalError, HalInitializationError, HalOperationError, Status
from hal.sim import SimBackend, SimParams

CONFIG = load("config/sim.yaml")


def test_sim_is_a_built_in_backend_and_an_entry_point():
    assert registry.available_backends()["sim"] == "hal.sim:SimBackend"
    names = {ep.name for ep in entry_points(group=registry.ENTRY_POINT_GROUP)}
    assert "sim" in names


def test_backend_class_and_params_of_sim():
    assert registry.backend_class("sim") is SimBackend
    assert registry.params_type("sim") is SimParams
    assert issubclass(SimBackend, Backend)


def test_unknown_backend_names_every_available_one():
    with pytest.raises(registry.UnknownBackendError) as err:
        registry.backend_class("simulator")
    message = str(err.value)
    assert "'simulator'" in message
    for name in ("sim", "daq", "can"):
        assert name in message


def test_daq_is_a_built_in_backend_and_an_entry_point():
    assert registry.available_backends()["daq"] == "hal.daq:DaqBackend"
    assert "daq" in {ep.name for ep in entry_points(group=registry.ENTRY_POINT_GROUP)}


def test_a_backend_module_that_fails_to_import_is_an_initialisation_error(monkeypatch):
    monkeypatch.setitem(registry.BUILTIN_BACKENDS, "broken", "hal.no_such_module:Backend")
    with pytest.raises(HalInitializationError, match=r"cannot import hal\.no_such_module"):
        registry.backend_class("broken")


def test_backend_module_is_imported_only_when_chosen(monkeypatch):
    monkeypatch.setitem(registry.BUILTIN_BACKENDS, "lazy", "hal.sim_lazy_probe:Backend")
    monkeypatch.delitem(sys.modules, "hal.sim_lazy_probe", raising=False)
    registry.available_backends()
    assert "hal.sim_lazy_probe" not in sys.modules


def test_errors_form_one_hierarchy():
    assert issubclass(HalInitializationError, HalError)
    assert issubclass(HalOperationError, HalError)
    assert issubclass(registry.UnknownBackendError, HalInitializationError)


def test_open_backend_returns_an_opened_backend_that_reads():
    backend = open_backend(CONFIG)
    out = np.zeros(6)
    assert backend.read(out) == Status.OK and np.all(out > 0.0)
    backend.close()


def test_context_manager_opens_and_closes():
    with make_backend(CONFIG) as backend:
        assert backend.read(np.zeros(6)) == Status.OK
    assert backend.read(np.zeros(6)) == Status.READ_FAILED


def test_status_ok_is_falsy_and_flags_combine():
    flags = Status.READ_FAILED | Status.TIMEOUT
    assert not Status.OK and flags
    assert Status.TIMEOUT in flags and Status.WRITE_FAILED not in flags


def test_opening_an_open_backend_is_an_initialisation_error():
    backend = open_backend(CONFIG)
    with pytest.raises(HalInitializationError, match="already open"):
        backend.open()
    backend.close()


def test_the_installed_entry_points_are_read_once_while_nothing_is_installed(monkeypatch):
    """Six lookups a rig file loaded scanned every distribution's metadata (~1.2 ms each)."""
    scans = []

    def counted(**kwargs):
        scans.append(kwargs)
        return entry_points(**kwargs)

    monkeypatch.setattr(registry, "entry_points", counted)
    monkeypatch.setattr(registry, "_INSTALLED", {})
    for _ in range(3):
        assert registry.available_backends()["sim"] == "hal.sim:SimBackend"
    assert scans == [{"group": registry.ENTRY_POINT_GROUP}]


def test_a_backend_installed_on_the_path_is_found_at_the_next_lookup(monkeypatch, tmp_path):
    monkeypatch.syspath_prepend(str(tmp_path))
    os.utime(tmp_path, ns=(0, 0))  # an old directory: the install below changes its mtime
    assert "acme" not in registry.available_backends()
    info = tmp_path / "acme_rig-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: acme-rig\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[stewartd.backends]\nacme = acme_rig:AcmeBackend\n")
    assert registry.available_backends()["acme"] == "acme_rig:AcmeBackend"
