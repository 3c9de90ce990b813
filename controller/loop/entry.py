"""The loop process's first function: what the companion's supervisor spawns, kept apart.

multiprocessing's "spawn" starts a fresh interpreter that imports the module of its target
before anything else, so the target lives here, beside nothing: the loop process then imports
the loop's modules (its ``loop_main``) and not the companion's (the supervisor, its commands,
events and logs: ~0.05 s of CPU at every loop start). Not real-time.
"""

from __future__ import annotations

import importlib
import inspect
import signal
import sys
from typing import Any

__all__ = ["loop_entry"]


def loop_entry(
    loop_main: str, config: Any, shared_name: str, lockstep: bool, gate: Any, ignored: tuple
) -> None:
    """Body of the loop process: the ``ignored`` signals (the companion's SIGINT/SIGTERM)
    stay ignored: the companion owns them.

    (They arrive blocked from the parent and are ignored before they are unblocked, so one
    sent meanwhile is discarded; a terminal's Ctrl-C reaches the whole process group.)
    ``loop_main`` is ``module:function``; ``gate`` goes to an entry point that takes one
    (lockstep: :mod:`.gate`).
    """
    for signum in ignored:
        signal.signal(signum, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, ignored)
    module_name, _, attr = loop_main.partition(":")
    entry = getattr(importlib.import_module(module_name), attr)
    if gate is not None and "gate" in inspect.signature(entry).parameters:
        sys.exit(entry(config, shared_name, lockstep, gate=gate))
    sys.exit(entry(config, shared_name, lockstep))
