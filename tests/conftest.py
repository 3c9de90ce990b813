"""Shared fixtures: the default rig file, as text, as data and as a validated config."""

from __future__ import annotations

import copy
import gc
import os
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, settings

from controller.config.load import load
from controller.config.records import RigConfig

ROOT = Path(__file__).resolve().parents[1]
SIM_YAML = ROOT / "config" / "sim.yaml"

# Hypothesis judges its own speed (a deadline per example, too_slow on generation): on a busy
# 2-core machine both fail correct tests (too_slow: "1 valid input after 37 s" at load 15);
# each test still chooses its number of examples.
settings.register_profile("stewartd", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("stewartd")


# The directories of long tests first: make test hands whole modules to the xdist workers in
# this order (--dist loadscope --no-loadscope-reorder, one module at a time as a worker runs
# dry), so the last modules handed out are tests/unit's short ones and the workers end
# together. A stable sort: each file's tests stay in their order.
LONG_FIRST = ("process", "commission", "closed_loop")


@pytest.hookimpl(trylast=True)
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    def rank(item: pytest.Item) -> int:
        parts = item.path.relative_to(ROOT / "tests").parts
        return LONG_FIRST.index(parts[0]) if parts[0] in LONG_FIRST else len(LONG_FIRST)

    items.sort(key=rank)


def pytest_collection_finish(session: pytest.Session) -> None:
    """What collection left alive (every module, every test item: the bulk of a worker's heap)
    is moved out of the collector's reach (``gc.freeze``) once collected: each full
    collection during the tests then walks only what the tests made, not all of it again.
    Refcounting still frees the frozen objects; only cycles among them stay."""
    gc.collect()
    gc.freeze()


@pytest.fixture(scope="session", autouse=True)
def _private_runtime_dir(tmp_path_factory: pytest.TempPathFactory):
    """Rig locks and the default command socket in directories of this test session only: two
    test runs on one machine (or a daemon running beside them) never see each other's locks,
    nor refuse to start because the other serves /tmp/stewartd-<uid>/control.sock."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("STEWARTD_RUNTIME_DIR", str(tmp_path_factory.mktemp("runtime")))
        mp.setenv("XDG_RUNTIME_DIR", str(tmp_path_factory.mktemp("xdg_runtime")))
        mp.delenv("RUNTIME_DIRECTORY", raising=False)
        yield


@pytest.fixture(autouse=True)
def _test_process_scheduling():
    """The test process leaves every test with the scheduling it had: an in-process command
    that makes itself real-time (``stewartd emulate daq``: SCHED_FIFO) must not pass that on
    to the processes later tests start (a lockstep loop at SCHED_FIFO never yields its CPU and
    starves everything of its priority and below, the test process included), nor a niceness
    (``bench estop`` in-process raises its own to -15: every daemon a later test of that worker
    started ran at -15, ahead of the other worker's)."""
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    cpus = os.sched_getaffinity(0)
    nice = os.getpriority(os.PRIO_PROCESS, 0)
    yield
    if (os.sched_getscheduler(0), os.sched_getparam(0)) != (policy, param):
        os.sched_setscheduler(0, policy, param)
    if os.sched_getaffinity(0) != cpus:
        os.sched_setaffinity(0, cpus)
    if os.getpriority(os.PRIO_PROCESS, 0) != nice:
        os.setpriority(os.PRIO_PROCESS, 0, nice)


@pytest.fixture(scope="session")
def sim_config() -> RigConfig:
    return load(SIM_YAML)


@pytest.fixture(scope="session")
def _sim_data() -> dict:
    return yaml.safe_load(SIM_YAML.read_text())


@pytest.fixture
def sim_data(_sim_data: dict) -> dict:
    """The default rig file as plain data, a fresh copy for each test to mutate."""
    return copy.deepcopy(_sim_data)


@pytest.fixture
def no_matplotlib(monkeypatch: pytest.MonkeyPatch) -> None:
    """Imports of matplotlib fail, as without the optional ``plot`` extra."""
    import builtins

    real = builtins.__import__

    def refuse(name, *args, **kwargs):
        if name.startswith("matplotlib"):
            raise ImportError(name)
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", refuse)
