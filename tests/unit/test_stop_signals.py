"""A SIGTERM that arrives while the companion starts a child is kept for its handler, and the
child does not die of one meant for the companion.

While a child starts, the spawning thread blocks SIGINT/SIGTERM (the child inherits them
blocked and ignores them itself); the kernel hands a process's signal to any thread that does
not block it. The companion used to ignore them as well while the child started, and one
handed to another thread then was discarded: a Python thread (fixed first by start_thread),
then numpy's OpenBLAS thread, which ``import numpy`` starts with the main thread's mask. The
bench's daemon, sent SIGTERM a few milliseconds into its start-up, ran on for 60 s until it
was killed.
"""

from __future__ import annotations

import json
import os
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

# The loop's and the commissioning process's entries, spawned as the companion spawns them,
# from a process with numpy's native thread; a SIGTERM to us inside each start, and a SIGTERM
# and a SIGINT to the child just after (a ^C reaches the whole group).
SPAWNS = """
import json, multiprocessing, os, signal, sys
sys.path.insert(0, sys.argv[1])
import numpy  # noqa: F401  (its OpenBLAS thread does not block SIGTERM)
from controller.companion.commissioning import _child_entry
from controller.companion.signals import STOP_SIGNALS, SignalPipe, children_ignore_stop_signals
from controller.loop.entry import loop_entry
tasks = len(os.listdir("/proc/self/task"))
ctx = multiprocessing.get_context("spawn")
received, exits, children = [], [], []
with SignalPipe() as pipe:
    for i, kind in enumerate(("loop", "commission") * int(sys.argv[2])):
        out = os.path.join(sys.argv[1], f"{i}.json")
        if kind == "loop":
            proc = ctx.Process(target=loop_entry,
                               args=("probe:loop", None, out, False, None, STOP_SIGNALS))
        else:
            proc = ctx.Process(target=_child_entry, args=("probe:commission", None, out, None, {}))
        with children_ignore_stop_signals():
            os.kill(os.getpid(), signal.SIGTERM)
            proc.start()
        os.kill(proc.pid, signal.SIGTERM)
        os.kill(proc.pid, signal.SIGINT)
        proc.join(60)
        exits.append(proc.exitcode)
        received += pipe.read()
        if os.path.exists(out):
            with open(out) as f:
                children.append(json.load(f))
print(json.dumps({"tasks": tasks, "received": received, "exits": exits, "children": children}))
"""

PROBE = """
import json

def _status(out):
    with open("/proc/self/status") as f:
        fields = dict(line.split(":", 1) for line in f)
    with open(out, "w") as f:
        json.dump({k: int(fields[k], 16) for k in ("SigBlk", "SigIgn", "SigPnd", "ShdPnd")}, f)
    return 0

def loop(config, out, lockstep):
    return _status(out)

def commission(config, out, conn, request):
    return _status(out)
"""


def _received(start: str) -> str:
    done = subprocess.run([sys.executable, "-c", SCRIPT, start], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)  # fmt: skip
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


def test_a_sigterm_while_a_child_starts_reaches_the_handler_beside_a_companion_thread():
    assert _received("start_thread") == f"[{int(signal.SIGTERM)}]"


def test_a_sigterm_while_a_child_starts_reaches_the_handler_beside_a_thread_started_plainly():
    """Any thread a library starts: the kernel gives it the signal, and our handler runs."""
    assert _received("plain") == f"[{int(signal.SIGTERM)}]"


def test_the_loop_and_commissioning_children_start_beside_numpy_keep_our_sigterm_and_ignore_theirs(
    tmp_path: Path,
):
    (tmp_path / "probe.py").write_text(PROBE)
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "2"}
    done = subprocess.run([sys.executable, "-c", SPAWNS, str(tmp_path), "2"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    got = json.loads(done.stdout)
    assert got["tasks"] >= 2, "numpy started no native thread: the test proves nothing"
    assert got["received"] == [int(signal.SIGTERM)] * 4, "a SIGTERM to the companion was lost"
    assert got["exits"] == [0] * 4, "a child died of a signal meant for the companion"
    assert len(got["children"]) == 4
    ours = (1 << (signal.SIGTERM - 1)) | (1 << (signal.SIGINT - 1))
    for child in got["children"]:
        assert child["SigIgn"] & ours == ours, child
        assert child["SigBlk"] & ours == 0, child
        assert (child["SigPnd"] | child["ShdPnd"]) & ours == 0, child
