"""A SIGTERM that arrives while the companion starts a child is kept for its handler.

While a child starts, the main thread blocks SIGINT/SIGTERM and ignores them (the child
inherits that); the kernel hands a process's signal to any thread that does not block it, and
one handed to a helper thread then was discarded as ignored. The bench's daemon, sent SIGTERM
a few milliseconds into its start-up, ran on for 60 s until it was killed.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

SCRIPT = """
import os, signal, sys, threading, time
from controller.companion.signals import SignalPipe, children_ignore_stop_signals, start_thread
quit = threading.Event()
helper = threading.Thread(target=quit.wait, daemon=True)
start_thread(helper) if sys.argv[1] == "start_thread" else helper.start()
with SignalPipe() as pipe:
    with children_ignore_stop_signals():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.05)
    time.sleep(0.05)
    print(pipe.read())
quit.set()
"""


def _received(start: str) -> str:
    done = subprocess.run([sys.executable, "-c", SCRIPT, start], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)  # fmt: skip
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


def test_a_sigterm_while_a_child_starts_reaches_the_handler_beside_a_companion_thread():
    assert _received("start_thread") == f"[{int(signal.SIGTERM)}]"


def test_beside_a_thread_started_plainly_the_same_sigterm_is_lost():
    """The cause, kept visible: without start_thread the kernel gives it to the helper."""
    assert _received("plain") == "[]"
