"""Each built-in motion's feasibility on the loaded rig, checked once by a child process.

``check_motion`` takes one to three seconds a motion (it samples the whole motion at the loop
rate and runs the load check). Run by a thread of the companion it held the GIL for ~13 s
after start-up, and the companion's poll (which serves the e-stop) and its stream thread with
it. So a child process (``python -m controller.companion.verdicts``, ``NICE_STEP`` below
the companion: at the motion check's absolute 0 it starved for minutes behind lockstep loops
at -10) does the work and prints one JSON line a motion; a daemon thread of the companion only
waits on that pipe. The child starts at the first question (``motions``, a ``play`` of a
built-in), not with the daemon: a daemon nobody asks spends nothing on it. Until a motion's
verdict is in, it reads ``None`` (checking), and ``play`` lets it through (the loop's own
limits still hold). Verdicts are kept on disk by :mod:`.verdict_cache`, keyed by the rig's
effective configuration and the judging code: a daemon of a rig already judged by this code
reads them instead of starting the child. Not real-time; never in the loop process.
"""

from __future__ import annotations

import contextlib
import json
import os
import pickle
import subprocess
import sys
import threading
from typing import TYPE_CHECKING

from controller.companion import verdict_cache
from controller.companion.signals import start_thread
from controller.rig.feasibility import check_motion
from controller.rig.motions import all_motions

if TYPE_CHECKING:
    from pathlib import Path

    from controller.config.records import RigConfig

__all__ = ["MotionVerdicts"]

NICE_STEP = 5  # below the companion (its poll serves the e-stop), yet not starved
CHILD = [sys.executable, "-m", "controller.companion.verdicts"]
FAILED = "the feasibility check failed"


class MotionVerdicts:
    """name → (feasible, the check's report), read from a child by a thread of this class."""

    def __init__(self, config: RigConfig, cache_dir: Path | None = None) -> None:
        self._config = config
        self._cache_dir = verdict_cache.cache_dir() if cache_dir is None else cache_dir
        self._verdicts: dict[str, tuple[bool, str]] = {}
        self.from_cache: bool | None = None  # None until known
        self._thread = threading.Thread(target=self._collect, name="motion-verdicts", daemon=True)

    def _start(self) -> None:
        if self._thread.ident is None:
            start_thread(self._thread)

    def _collect(self) -> None:
        names = [m.name for m in all_motions(self._config)]
        code = verdict_cache.code_digest()
        key = verdict_cache.verdict_key(self._config, code)
        cached = verdict_cache.read(self._cache_dir, key, names)
        self.from_cache = cached is not None
        if cached is not None:
            self._verdicts.update(cached)
            return
        child_code = self._run_child(names)
        computed = {name: self._verdicts[name] for name in names if name in self._verdicts}
        if (
            child_code == code
            and len(computed) == len(names)
            and not any(report.startswith(FAILED) for _, report in computed.values())
        ):
            verdict_cache.write(self._cache_dir, key, computed)

    def _run_child(self, names: list[str]) -> str | None:
        """The check in a child process; the digest of the code it judged with (None: no
        complete run)."""
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
        code = None
        try:
            proc = subprocess.Popen(
                CHILD,
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                env=env,
            )  # fmt: skip
        except OSError as exc:
            for name in names:
                self._verdicts[name] = (False, f"the feasibility check could not start: {exc}")
            return None
        with contextlib.suppress(OSError):
            proc.stdin.write(pickle.dumps(verdict_cache.judged_config(self._config)))
            proc.stdin.close()
        for line in proc.stdout:
            with contextlib.suppress(ValueError, KeyError, TypeError):
                row = json.loads(line)
                if "code" in row:
                    code = str(row["code"])
                    continue
                self._verdicts[str(row["name"])] = (bool(row["ok"]), str(row["report"]))
        proc.wait()
        for name in names:
            self._verdicts.setdefault(
                name, (False, f"the feasibility check gave no verdict (exit {proc.returncode})")
            )
        return code if proc.returncode == 0 else None

    def get(self, name: str) -> tuple[bool | None, str]:
        """(feasible, report); (None, "checking") while the child has not reached it."""
        self._start()
        return self._verdicts.get(name, (None, "checking"))

    def wait(self, timeout_s: float) -> bool:
        """Whether every verdict is in within ``timeout_s`` (tests, the console bench)."""
        self._start()
        self._thread.join(timeout_s)
        return not self._thread.is_alive()


def main() -> int:
    """The child: the pickled config on stdin; one JSON line a built-in motion on stdout."""
    os.nice(NICE_STEP)
    config = pickle.loads(sys.stdin.buffer.read())
    for motion in all_motions(config):
        try:
            result = check_motion(config, motion)
            ok, report = result.ok, result.report()
        except Exception as exc:  # a broken check must not end the others
            ok, report = False, f"{FAILED}: {exc}"
        sys.stdout.write(json.dumps({"name": motion.name, "ok": ok, "report": report}) + "\n")
        sys.stdout.flush()
    # The code the checks ran, as on disk after they ran: the companion caches the verdicts
    # only if that is the code it keyed them by (no file changed in between).
    sys.stdout.write(json.dumps({"code": verdict_cache.code_digest(fresh=True)}) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
