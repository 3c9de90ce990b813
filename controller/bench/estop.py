"""``stewartd bench estop``: does the e-stop get through every attack of issue 25, within 50 ms?

Starts a live ``stewartd run --service`` on the simulated rig in real time (its socket and
state directory in a temporary directory), attaches to its shared region, and for each row
runs one attack while it sends ``estop`` the way ``stewartctl estop`` does (a new connection
to the e-stop socket, one line; ``--via control``: the command socket, through the
companion's poll) and times the request to the tick in which the loop latched ESTOP, the
tick that writes the valves null (the region's state word, polled every 0.2 ms by a thread
at SCHED_FIFO where allowed, so that the bench's own wait for the CPU is not timed). Then
``ack`` (with the attack lifted where it would keep the ack out) and, for rows whose attack
needs it, ``engage`` again. Rows: the quiet baseline; 40 idle connections on each socket;
``play`` of a FIFO and of ``/dev/zero`` by a client in a loop (ENGAGED); a 10^6-row motion
file being checked; a flood of bad UDP frames from another user (uid 65534) at the stream
port; e-stops during ``set_gains`` restarts (the valves are null in READY: the row times the
reply and checks that the restarted loop comes up latched); recording on a machine made busy
by two CPU hogs per core; the companion's main thread given no CPU at all (SCHED_IDLE beside
a busy process on its core: whatever could delay its poll, at its worst). Floor per row: p99
<= 50 ms, max <= 100 ms; NOT MET exits 1.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from controller.companion.paths import estop_socket_path
from controller.ipc.protocol import FaultCode, LoopState
from controller.ipc.region import Shared, shm_dir

__all__ = ["run"]

P99_FLOOR_S, MAX_FLOOR_S = 0.050, 0.100
POLL_S = 0.0002
BENCH_RT_PRIORITY = 1  # where allowed (root): the timing side ahead of all time-shared work
CLI = [sys.executable, "-m", "controller.cli"]
ROWS = ("quiet", "idle", "fifo", "zero", "bigfile", "flood", "restart", "busy", "starved")


class Daemon:
    """A real-time service-mode daemon on the simulated rig, and a control connection."""

    def __init__(self, tmp: Path, config: str, via: str = "estop") -> None:
        self.tmp, self.socket = tmp, tmp / "control.sock"
        self.estop_path = estop_socket_path(self.socket) if via == "estop" else self.socket
        self.state_dir = tmp / "state"
        rig = tmp / "rig.yaml"
        rig.write_text(Path(config).read_text() + "\nstream: {port: 0}\n")
        # its lock in its own runtime directory: a simulator run elsewhere on the machine
        # (same rig name) must not refuse it, nor it them
        env = {**os.environ, "STEWARTD_SOCKET": str(self.socket),
               "STATE_DIRECTORY": str(self.state_dir),
               "STEWARTD_RUNTIME_DIR": str(tmp)}  # fmt: skip
        self.log_path = tmp / "daemon.log"
        with self.log_path.open("w") as log:
            self.proc = subprocess.Popen([*CLI, "run", "--service", "--config", str(rig)],
                                         env=env, stdout=log, stderr=subprocess.STDOUT)  # fmt: skip
        self.refaults: dict[str, int] = {}  # faults the machine latched after an ack, by name
        # an attack the bench lifts while it acknowledges (its own ack must get in), put back
        # before the next e-stop: what is timed is only the e-stop's
        self.lifted: Callable[[], contextlib.AbstractContextManager[None]] = contextlib.nullcontext
        try:
            self._until_ready()
        except BaseException:  # a daemon that never came up must not outlive the bench
            self.proc.send_signal(signal.SIGTERM)  # its loop too: a SIGKILL would orphan it
            try:
                self.proc.wait(60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
            raise

    def _until_ready(self) -> None:
        deadline = time.monotonic() + 60
        while not self.socket.exists():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"no daemon: {self.log_path.read_text()[-2000:]}")
            time.sleep(0.05)
        self.shared = Shared.attach(self._region())
        try:
            self.wait(lambda s: s == LoopState.READY, 60)
        except BaseException:
            self.shared.close()
            raise

    def _region(self) -> str:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            found = sorted(shm_dir().glob(f"stewartd.*.{self.proc.pid}.*"))
            if found:
                return str(found[0])
            time.sleep(0.05)
        raise RuntimeError("the daemon's shared region was not found")

    def stream_port(self) -> int:
        for line in self.log_path.read_text().splitlines():
            with contextlib.suppress(ValueError):
                record = json.loads(line)
                if record.get("event") == "stream_listening":
                    return int(record["port"])
        raise RuntimeError("the daemon logged no stream_listening")

    def ask(
        self, cmd: str, timeout_s: float = 30.0, path: Path | None = None, **args: Any
    ) -> dict[str, Any]:
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(timeout_s)
            s.connect(str(path or self.socket))
            s.sendall(json.dumps({"v": 1, "cmd": cmd, **args}).encode() + b"\n")
            return json.loads(_line(s))

    def state(self) -> int:
        return self.shared.state()[0]

    def wait(self, done: Callable[[int], bool], timeout_s: float, after: str = "") -> None:
        deadline = time.monotonic() + timeout_s
        while not done(self.state()):
            if time.monotonic() > deadline:
                raise RuntimeError(f"state {LoopState(self.state()).name} {timeout_s:g} s after "
                                   f"{after or 'asking'}; the daemon's last lines: "
                                   f"{self.log_tail()}")  # fmt: skip
            time.sleep(0.01)

    def log_tail(self, lines: int = 6) -> str:
        return " | ".join(self.log_path.read_text().splitlines()[-lines:])

    def command(self, cmd: str) -> dict[str, Any]:
        """A loop command that must be taken: its refusal is an error naming the reply (a
        ``busy`` or ``wrong_state`` is asked again for 10 s: after an attack is lifted the
        companion may not have seen the closed connections or the loop's FAULT yet)."""
        deadline = time.monotonic() + 10
        reply = self.ask(cmd)
        while (reply.get("error", {}).get("code") in ("busy", "wrong_state")
               and time.monotonic() < deadline):  # fmt: skip
            time.sleep(0.05)
            reply = self.ask(cmd)
        if not reply.get("ok"):
            raise RuntimeError(f"{cmd} refused in {LoopState(self.state()).name}: {reply}")
        return reply

    def engage(self) -> None:
        self.settle()
        reply = self.command("engage")
        self.wait(lambda s: s in (LoopState.ENGAGED, LoopState.FAULT), 60, f"engage ({reply})")
        if self.state() == LoopState.FAULT:  # e.g. OVERRUN on a stalled VM: once more
            self.settle()
            reply = self.command("engage")
            self.wait(lambda s: s == LoopState.ENGAGED, 60, f"engage ({reply})")

    def settle(self) -> None:
        """Back to READY from a fault the machine caused (an OVERRUN when the VM stalls)."""
        if self.state() == LoopState.FAULT:
            self.recover()

    def estop_latency_s(self) -> float:
        """Request (a new connection, one line) → the loop's FAULT ESTOP; then ack to READY."""
        if self.state() != LoopState.ENGAGED:
            self.settle()
        t0 = time.perf_counter()
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.settimeout(10)
        s.connect(str(self.estop_path))
        s.sendall(b'{"v":1,"cmd":"estop"}\n')
        deadline = t0 + 10
        while self.shared.state()[0] != LoopState.FAULT:  # valves null from that tick
            if time.perf_counter() > deadline:
                s.close()
                return float("inf")
            time.sleep(POLL_S)
        latency = time.perf_counter() - t0
        with contextlib.suppress(OSError):
            _line(s)
        s.close()
        with self.lifted():
            self.recover()
        return latency

    def recover(self, tries: int = 5) -> None:
        """ack to READY. A fault the machine latches again right after (OVERRUN beside the
        hogs: a run of late ticks over ``loop.overrun_fault_ms``) is acknowledged again and
        counted in ``refaults``: it is not the e-stop's to judge; past ``tries``, an error
        naming the fault."""
        for _ in range(tries):
            self.command("ack")
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline:
                state, fault = self.shared.state()
                if state == LoopState.READY:
                    return
                if state == LoopState.FAULT and fault != FaultCode.ESTOP:
                    break  # latched again by the machine, not by us
                time.sleep(0.01)
            else:
                raise RuntimeError(f"not READY 30 s after ack: {self.log_tail()}")
            self.refaults[FaultCode(fault).name] = self.refaults.get(FaultCode(fault).name, 0) + 1
            time.sleep(0.05)  # the FAULT reaches the companion's view before the next ack
        raise RuntimeError(f"latched {FaultCode(fault).name} again after {tries} acks")

    def close(self) -> None:
        with contextlib.suppress(OSError, ValueError):
            self.ask("estop", timeout_s=5)
        self.shared.close()
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def _line(s: socket.socket) -> bytes:
    data = b""
    while not data.endswith(b"\n"):
        chunk = s.recv(65536)
        if not chunk:
            break
        data += chunk
    return data


@contextlib.contextmanager
def _idle_connections(d: Daemon, n: int = 40) -> Iterator[None]:
    """``n`` connections that send nothing, on the command socket and on the e-stop socket."""
    paths = dict.fromkeys([d.socket, d.estop_path])
    held: list[socket.socket] = []

    def hold() -> None:
        for path in paths:
            for _ in range(n):
                s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                s.connect(str(path))
                held.append(s)

    def release() -> None:
        for s in held:
            s.close()
        held.clear()

    with _lifted_for_ack(d, hold, release):
        yield


@contextlib.contextmanager
def _lifted_for_ack(
    d: Daemon, start: Callable[[], None], stop: Callable[[], None]
) -> Iterator[None]:
    """An attack started, stopped while the bench acknowledges, started again; stopped."""

    @contextlib.contextmanager
    def lifted() -> Iterator[None]:
        stop()
        try:
            yield
        finally:
            start()

    start()
    d.lifted = lifted
    try:
        yield
    finally:
        d.lifted = contextlib.nullcontext
        stop()


@contextlib.contextmanager
def _starved_companion(d: Daemon) -> Iterator[None]:
    """The companion's main thread gets no CPU: SCHED_IDLE, pinned to one core beside a
    busy process (its other threads keep their scheduling). Root only."""
    core = min(os.sched_getaffinity(0))
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    os.sched_setaffinity(hog.pid, {core})
    pid, affinity = d.proc.pid, os.sched_getaffinity(d.proc.pid)
    policy, param = os.sched_getscheduler(pid), os.sched_getparam(pid)

    def starve() -> None:
        os.sched_setaffinity(pid, {core})
        os.sched_setscheduler(pid, os.SCHED_IDLE, os.sched_param(0))

    def feed() -> None:
        with contextlib.suppress(ProcessLookupError):
            os.sched_setscheduler(pid, policy, param)
            os.sched_setaffinity(pid, affinity)

    try:
        with _lifted_for_ack(d, starve, feed):
            yield
    finally:
        hog.kill()
        hog.wait()


@contextlib.contextmanager
def _repeating_play(d: Daemon, motion: str) -> Iterator[None]:
    """A client asking to play ``motion`` again and again (as fast as it is answered)."""
    stop = threading.Event()

    def attack() -> None:
        _time_shared()  # a thread inherits the bench's SCHED_FIFO: an attacker must not have it
        while not stop.is_set():
            with contextlib.suppress(OSError, ValueError):
                d.ask("play", timeout_s=5, motion=motion)

    thread = threading.Thread(target=attack, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(10)


@contextlib.contextmanager
def _checking_big_file(d: Daemon, rows: int) -> Iterator[None]:
    path = d.state_dir / "motions" / "big.csv"
    t = np.arange(rows) * 0.001
    z = 0.002 * np.sin(2 * np.pi * 0.05 * t)
    with path.open("w") as f:
        f.write("t_s,leg1_m,leg2_m,leg3_m,leg4_m,leg5_m,leg6_m\n")
        for a, b in zip(t.tolist(), z.tolist(), strict=True):
            f.write(f"{a:.3f},{b:.6f},{b:.6f},{b:.6f},{b:.6f},{b:.6f},{b:.6f}\n")
    player = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    player.connect(str(d.socket))
    player.sendall(b'{"v":1,"cmd":"play","motion":"big.csv"}\n')
    try:
        yield
    finally:
        player.close()


@contextlib.contextmanager
def _udp_flood(d: Daemon) -> Iterator[None]:
    """Bad 76-byte frames as fast as one process of another user sends them."""
    port = d.stream_port()
    code = (
        "import os, socket\nos.setpriority(os.PRIO_PROCESS, 0, 0)\n"
        "s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\n"
        "frame = b'SWSP' + bytes(72)\n"
        f"while True:\n    s.sendto(frame, ('127.0.0.1', {port}))\n"
    )
    root = os.getuid() == 0  # then as nobody, with the system's python (the venv may be in /root)
    python = shutil.which("python3", path="/usr/bin:/bin") if root else sys.executable
    proc = subprocess.Popen([python or sys.executable, "-c", code], user=65534 if root else None)
    time.sleep(0.5)
    try:
        yield
    finally:
        proc.kill()
        proc.wait()


@contextlib.contextmanager
def _busy_recording(d: Daemon) -> Iterator[None]:
    reply = d.ask("record", action="start", file="bench.csv")
    if not reply.get("ok"):
        raise RuntimeError(f"record start: {reply}")
    hog = [sys.executable, "-c", "import os; os.setpriority(os.PRIO_PROCESS, 0, 0)\nwhile 1: pass"]
    hogs = [subprocess.Popen(hog) for _ in range(2 * (os.cpu_count() or 1))]
    try:
        yield
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
        with contextlib.suppress(OSError):  # beside the hogs the writer may take its time
            d.ask("record", action="stop", timeout_s=90)


def _wait_for_restart(d: Daemon) -> None:
    """Until the loop is down or respawning (the set_gains was validated and taken)."""
    deadline = time.monotonic() + 30
    while d.state() == LoopState.READY and time.monotonic() < deadline:
        time.sleep(0.002)


def _restart_latencies(d: Daemon, samples: int) -> list[float]:
    """E-stop while set_gains respawns the loop: request → reply; the new loop must latch."""
    out = []
    for k in range(samples):
        setter = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        setter.settimeout(60)
        setter.connect(str(d.socket))
        request = {"v": 1, "cmd": "set_gains", "gains": {"kp_v_per_m": 4000.0 + k}}
        setter.sendall(json.dumps(request).encode() + b"\n")
        _wait_for_restart(d)
        t0 = time.perf_counter()
        reply = d.ask("estop", timeout_s=10, path=d.estop_path)
        latency = time.perf_counter() - t0
        with contextlib.suppress(OSError):
            _line(setter)
        setter.close()
        d.wait(lambda s: s == LoopState.FAULT, 60)
        if not reply.get("ok"):
            latency = float("inf")
        d.recover()
        out.append(latency)
    return out


def _row(d: Daemon, name: str, samples: int, big_rows: int) -> list[float]:
    engaged = name in ("fifo", "zero")
    attacks: dict[str, Callable[[], contextlib.AbstractContextManager[None]]] = {
        "quiet": contextlib.nullcontext,
        "idle": lambda: _idle_connections(d),
        "fifo": lambda: _repeating_play(d, "pipe.csv"),
        "zero": lambda: _repeating_play(d, "/dev/zero"),
        "bigfile": lambda: _checking_big_file(d, big_rows),
        "flood": lambda: _udp_flood(d),
        "busy": lambda: _busy_recording(d),
        "starved": lambda: _starved_companion(d),
    }
    if name == "restart":
        return _restart_latencies(d, samples)
    if name == "fifo" and not (d.state_dir / "motions" / "pipe.csv").exists():
        os.mkfifo(d.state_dir / "motions" / "pipe.csv")
    out = []
    if name == "bigfile":
        d.engage()  # the file is checked (it would play) only in ENGAGED
    with attacks[name]():
        for _ in range(samples):
            if engaged:
                d.engage()
            out.append(d.estop_latency_s())
    return out


LABELS = {
    "quiet": "quiet baseline",
    "idle": "40 idle connections per socket",
    "fifo": "play of a FIFO, repeated",
    "zero": "play /dev/zero, repeated",
    "bigfile": "a long motion file being checked",
    "flood": "bad UDP frames from uid 65534",
    "restart": "during set_gains restarts (reply)",
    "busy": "recording, 2 CPU hogs per core",
    "starved": "the companion gets no CPU",
}


def _time_shared() -> None:
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def _timing_priority() -> str:
    """The bench's own thread at SCHED_FIFO (its children reset to time-shared) where allowed,
    so that what it times is the daemon, not its own wait for the CPU; what it got."""
    try:
        policy = os.SCHED_FIFO | os.SCHED_RESET_ON_FORK
        os.sched_setscheduler(0, policy, os.sched_param(BENCH_RT_PRIORITY))
    except (OSError, AttributeError) as exc:
        return f"time-shared ({getattr(exc, 'strerror', None) or type(exc).__name__})"
    return f"SCHED_FIFO {BENCH_RT_PRIORITY}"


def measure(
    config: str, rows: tuple[str, ...], samples: int, big_rows: int, progress: bool = False,
    via: str = "estop",
) -> list[dict]:  # fmt: skip
    """Each row's latencies (s) on one live daemon (``progress``: print each row when done,
    so that a row that breaks the daemon does not take the others' figures with it);
    ``via``: ``estop`` (the e-stop socket, as ``stewartctl estop``) or ``control``."""
    results = []
    with tempfile.TemporaryDirectory(prefix="stewartd-bench-estop-") as tmp:
        d = Daemon(Path(tmp), config, via)
        scheduled = os.sched_getparam(0), os.sched_getscheduler(0)
        setup = _timing_priority()
        if progress:
            print(f"the bench's timing thread: {setup}", flush=True)
        try:
            for name in rows:
                before = dict(d.refaults)
                try:
                    latencies = np.array(_row(d, name, samples, big_rows))
                except (RuntimeError, OSError) as exc:  # a row the daemon was not brought to
                    results.append({"row": name, "error": f"{type(exc).__name__}: {exc}"})
                else:
                    refaults = {k: v - before.get(k, 0) for k, v in d.refaults.items()
                                if v != before.get(k, 0)}  # fmt: skip
                    results.append({"row": name, "latencies_s": latencies,
                                    "refaults": refaults})  # fmt: skip
                if progress:
                    print_row(results[-1], results)
        finally:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, scheduled[1], scheduled[0])
            d.close()
    return results


HEADER = (f"{'row':<36} {'n':>3} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} {'p50/quiet':>9}  "
          "floor")  # fmt: skip


def _quiet(results: list[dict]) -> float | None:
    return next((float(np.median(r["latencies_s"])) for r in results
                 if r["row"] == "quiet" and "error" not in r), None)  # fmt: skip


def print_row(r: dict, results: list[dict]) -> bool:
    """One row of the table; whether it meets the floor."""
    if "error" in r:
        print(f"{LABELS[r['row']]:<36} not measured ({r['error']})  NOT MET", flush=True)
        return False
    base = _quiet(results)
    lat = r["latencies_s"] * 1e3
    p50, p99, worst = np.percentile(lat, 50), np.percentile(lat, 99), lat.max()
    met = bool(p99 <= P99_FLOOR_S * 1e3 and worst <= MAX_FLOOR_S * 1e3)
    ratio = f"{p50 / (base * 1e3):9.2f}" if base else f"{'':>9}"
    again = "".join(f"; {n} latched again after ack x{k}" for n, k in r.get("refaults", {}).items())
    print(f"{LABELS[r['row']]:<36} {len(lat):>3} {p50:8.2f} {p99:8.2f} {worst:8.2f} {ratio}  "
          f"{'met' if met else 'NOT MET'}{again}", flush=True)  # fmt: skip
    return met


def report(results: list[dict]) -> bool:
    """Print the table; True when every row meets the floor."""
    print(HEADER)
    ok = all([print_row(r, results) for r in results])
    print(f"floor: p99 <= {P99_FLOOR_S * 1e3:g} ms and max <= {MAX_FLOOR_S * 1e3:g} ms in every "
          f"row: {'met' if ok else 'NOT MET'}")  # fmt: skip
    return ok


def run(config_path: str, argv: list[str]) -> int:
    """CLI entry: ``stewartd bench estop [--samples N] [--rows a,b] [--file-rows N]``."""
    parser = argparse.ArgumentParser(
        prog="stewartd bench estop",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--samples", type=int, default=20, help="e-stops per row")
    parser.add_argument("--rows", default=",".join(ROWS), help=f"rows, of {','.join(ROWS)}")
    parser.add_argument("--file-rows", type=int, default=1_000_000, help="the long file's rows")
    parser.add_argument("--via", choices=("estop", "control"), default="estop",
                        help="the e-stop socket (stewartctl estop's way, default) or the "
                        "command socket's estop (through the companion's poll)")  # fmt: skip
    args = parser.parse_args(argv)
    rows = tuple(r for r in args.rows.split(",") if r)
    unknown = [r for r in rows if r not in ROWS]
    if unknown or args.samples < 1:
        print(f"stewartd bench estop: rows {unknown} unknown (known: {', '.join(ROWS)}) "
              "or --samples < 1", file=sys.stderr)  # fmt: skip
        return 2
    print(f"bench estop: {args.samples} e-stops per row via the {args.via} socket, request → "
          f"loop latched ESTOP (valves null in that tick), simulated rig in real time, "
          f"{config_path}")  # fmt: skip
    print(f"load average {os.getloadavg()[0]:.1f}; each row as measured:\n{HEADER}", flush=True)
    results = measure(config_path, rows, args.samples, args.file_rows, progress=True, via=args.via)
    print(f"load average {os.getloadavg()[0]:.1f}; the whole table:")
    return 0 if report(results) else 1
