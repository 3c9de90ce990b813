"""The loop process begins in controller/loop/entry.py: a spawned interpreter imports its
target's module first, and this one brings none of the companion's."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from controller.companion import supervisor
from controller.loop import entry

ROOT = Path(__file__).resolve().parents[2]
PROBE = """
import sys
import controller.loop.entry, controller.loop.process
print(sorted(m for m in sys.modules if m.startswith("controller.companion") or m == "structlog"))
"""


def test_the_supervisor_spawns_the_loop_at_a_target_outside_the_companion() -> None:
    assert supervisor.loop_entry is entry.loop_entry
    assert entry.loop_entry.__module__ == "controller.loop.entry"


def test_the_loop_process_imports_no_module_of_the_companion_nor_its_logging() -> None:
    """Its supervisor, commands, events and structlog cost ~0.04 s of CPU a loop start."""
    run = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True,
                         cwd=ROOT, timeout=120)  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "[]"
