"""``stewartd bench can-kill``: how fast the output nodes null the valves when the host dies.

The daemon runs on ``config/can-udp.yaml`` (python-can's ``udp_multicast``) against the canopen
peer (:mod:`controller.emulate.canopen_peer`: CiA 401 modules on the ``canopen`` library that
honour the heartbeat consumer, the RPDO deadline and the output error values), both in a
network namespace of their own (multicast on its ``lo``; needs root). Each round engages,
waits until the valves move, SIGKILLs the target and takes the time from the kill to the
peer's outputs at null with the enable low, as the peer saw it (``time.monotonic``, one clock
for both). Targets: ``loop`` (the loop process alone), ``daemon`` (every process of the
daemon, as a power loss of the host or systemd's kill), ``companion`` (the companion alone:
its pulse stops at once, and the loop e-stops ``loop.companion_timeout_ms`` later, long
before the kernel has torn the companion down). ``alternate`` (the default) cycles through
the three.

Floor: every kill nulls the valves within the rig file's heartbeat consumer time
(``hal.can.host_heartbeat_timeout_s``); NOT MET exits 1, and so does a round that never
reached motion in twice the kills asked for (the loaded machine's reason printed).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import queue
import re
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from controller.companion.lock import lock_key
from controller.config.backend import rig_io
from controller.config.load import load
from controller.config.records import RigConfig
from controller.ipc.region import remove_stale
from hal.can import CanBackend, setup

ROOT = Path(__file__).resolve().parents[2]
UDP_RIG = ROOT / "config" / "can-udp.yaml"
CLI = [sys.executable, "-c", "import sys; from controller.cli import main; sys.exit(main())"]
FAST_RAMP_M_S = 0.05
TARGETS = ("loop", "daemon", "companion")


def netns_problem() -> str:
    """Why a network namespace cannot be made here ('' if it can)."""
    if os.geteuid() != 0:
        return "needs root (ip netns add)"
    if shutil.which("ip") is None:
        return "needs iproute2's ip"
    return ""


@contextlib.contextmanager
def netns() -> Iterator[str]:
    """A fresh network namespace with ``lo`` up and multicast routed on it; deleted after."""
    name = f"stewartd-{uuid.uuid4().hex[:8]}"
    subprocess.run(["ip", "netns", "add", name], check=True)
    try:
        for cmd in (
            ["link", "set", "lo", "up", "multicast", "on"],
            ["route", "add", "224.0.0.0/4", "dev", "lo"],
        ):
            subprocess.run(["ip", "-n", name, *cmd], check=True)
        yield name
    finally:
        subprocess.run(["ip", "netns", "del", name], check=False)


def rig_copy(directory: Path, **can_keys: object) -> Path:
    """``config/can-udp.yaml`` with fast ramps, a multicast group of its own (the rig lock
    and the shared region are named after it: daemons of two copies do not meet) and
    ``can_keys`` added under ``hal.can``."""
    text = UDP_RIG.read_text().replace("ramp_speed_m_s: 0.020", f"ramp_speed_m_s: {FAST_RAMP_M_S}")
    group = f"239.74.{secrets.randbelow(250) + 1}.{secrets.randbelow(250) + 1}"
    text = text.replace("channel: 239.74.163.2 ", f"channel: {group} ")
    text = text.replace("eds: eds/", f"eds: {ROOT / 'config' / 'eds'}/")
    extra = "".join(f"    {k}: {str(v).lower() if isinstance(v, bool) else v}\n"
                    for k, v in can_keys.items())  # fmt: skip
    rig = directory / "can-udp.yaml"
    rig.write_text(text.rstrip("\n") + "\n" + extra)
    return rig


@dataclass(frozen=True)
class Outputs:
    """One ``outputs`` line of the peer."""

    t: float
    safe: bool
    state: int
    enable: bool
    volts: tuple[float, ...]


class Peer:
    """The canopen peer in namespace ``ns``; its stdout lines are read by a thread."""

    def __init__(self, ns: str, rig: Path, stats: int = 0, *args: str) -> None:
        config = load(rig)
        null = ",".join(f"{v:.6f}" for v in rig_io(config).valve_null_v)
        cmd = ["ip", "netns", "exec", ns, sys.executable, "-m", "controller.emulate.canopen_peer",
               "--config", str(rig), f"--null-v={null}", "--rt-priority", "40",
               "--stats", str(stats), *args]  # fmt: skip
        self.proc = subprocess.Popen(
            cmd, cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()
        if self.wait_for(lambda line: line == "ready", 30.0, self.alive) is None:
            self.close()
            raise RuntimeError(f"the canopen peer did not start (exit code {self.proc.poll()})")

    def alive(self) -> bool:
        return self.proc.poll() is None

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def wait_for(self, match: object, timeout_s: float, alive: object = None) -> str | None:
        """The next line for which ``match(line)`` is true, or None after ``timeout_s`` (or
        as soon as ``alive()``, where given, is false: the daemon it waits on ended)."""
        end = time.monotonic() + timeout_s
        while (left := end - time.monotonic()) > 0:
            try:
                line = self.lines.get(timeout=min(left, 0.5))
            except queue.Empty:
                if alive is not None and not alive():  # type: ignore[operator]
                    return None
                continue
            self.seen.append(line)
            if match(line):  # type: ignore[operator]
                return line
        return None

    def wait_outputs(self, want_safe: bool, timeout_s: float, enable: bool | None = None,
                     after: float = 0.0, alive: object = None) -> Outputs | None:  # fmt: skip
        """The next ``outputs`` line with SAFE ``want_safe`` (and ENABLE ``enable``) at or
        after ``after``."""

        def match(line: str) -> bool:
            o = parse_outputs(line)
            return (o is not None and o.safe == want_safe and o.t >= after
                    and (enable is None or o.enable == enable))  # fmt: skip

        line = self.wait_for(match, timeout_s, alive)
        return None if line is None else parse_outputs(line)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self.proc.stdin.close()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)


def parse_outputs(line: str) -> Outputs | None:
    words = line.split()
    if len(words) != 6 or words[0] != "outputs":
        return None
    volts = tuple(float(v) for v in words[5].split(","))
    return Outputs(float(words[1]), words[2] == "1", int(words[3]), words[4] == "1", volts)


def parse_stats(line: str) -> dict[str, dict[int, int]]:
    """``stats N TPDO=0x281:N,... RPDO=...`` → {"TPDO": {cob: frames}, "RPDO": {...}}."""
    out: dict[str, dict[int, int]] = {}
    for kind, items in re.findall(r"(TPDO|RPDO)=(\S*)", line):
        out[kind] = {int(c, 16): int(n) for c, n in (i.split(":") for i in items.split(",") if i)}
    return out


class Daemon:
    """``stewartd run`` in namespace ``ns`` in a session of its own (its process group)."""

    def __init__(self, ns: str, rig: Path, *args: str) -> None:
        cmd = ["ip", "netns", "exec", ns, *CLI, "run", "--config", str(rig), "--no-socket", *args]
        self.proc = subprocess.Popen(
            cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            start_new_session=True,
        )  # fmt: skip

    def alive(self) -> bool:
        return self.proc.poll() is None

    def companion_pid(self) -> int:
        """``ip netns exec`` execs the command: the session leader is the companion."""
        return self.proc.pid

    def loop_pid(self, timeout_s: float = 10.0) -> int | None:
        """The loop process: the companion's child (multiprocessing spawn)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for child in _children(self.proc.pid):
                cmdline = Path(f"/proc/{child}/cmdline").read_bytes()
                if b"spawn_main" in cmdline:
                    return child
            time.sleep(0.05)
        return None

    def kill(self, target: str, sig: int = signal.SIGKILL) -> float:
        """Signal ``target`` (``loop``, ``companion`` or ``daemon``; ``sig``, SIGKILL by
        default); the monotonic time."""
        pid = self.loop_pid() if target == "loop" else self.companion_pid()
        if pid is None:
            raise RuntimeError("no loop process found")
        t = time.monotonic()
        if target == "daemon":
            os.killpg(self.proc.pid, sig)
        else:
            os.kill(pid, sig)
        return t

    def close(self) -> str:
        """End whatever is left of it; its output."""
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, signal.SIGKILL)
        out, _ = self.proc.communicate(timeout=30)
        return out or ""

    def wait(self, timeout_s: float) -> tuple[int, str]:
        out, _ = self.proc.communicate(timeout=timeout_s)
        return self.proc.returncode, out


def _children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(x) for x in text.split()]


def consumer_time_s(rig: Path) -> float:
    """The output nodes' heartbeat consumer time the backend configures from ``rig``."""
    config = load(rig)
    return setup.consumer_time_ms(config.hal.params, config.loop.period_s) / 1000.0


class NotMovingError(RuntimeError):
    """The daemon never drove the valves (it faulted first: a loaded machine); no kill."""


@dataclass(frozen=True)
class Kill:
    """One kill: seconds from the SIGKILL to the peer's outputs null with the enable low, and
    for ``companion`` to the companion's exit (reaped by us: the kernel tears a SIGKILLed
    process down before its child sees it gone, 130-210 ms on this VM at load 10)."""

    null_s: float
    gone_s: float | None = None


def one_kill(
    ns: str,
    rig: Path,
    target: str,
    moving_timeout_s: float = 60.0,
    null_timeout_s: float = 60.0,
    sig: int = signal.SIGKILL,
    peer: Peer | None = None,
) -> Kill:
    """SIGKILL ``target`` while the valves move; how long until the peer's outputs were null.

    ``sig=SIGSTOP``: the target stops running but stays (what a SIGKILLed process is until the
    kernel has torn it down, held as long as one likes); it is killed with the daemon after.
    ``peer``: one already running on ``rig`` (left running), else a new one for this kill. A
    peer a killed host left is what a rig's nodes are after a crash: the next daemon's open puts
    every node pre-operational and configures it again."""
    own = peer is None
    if peer is None:
        peer = Peer(ns, rig)
    started = time.monotonic()
    daemon = Daemon(ns, rig, "--motion", "demo", "--duration", "600")
    try:
        moving = peer.wait_outputs(
            False, moving_timeout_s, enable=True, after=started, alive=daemon.alive
        )
        if moving is None or not daemon.alive():
            last = daemon.close().strip().splitlines()
            raise NotMovingError(last[-1] if last else "no output")
        t_kill = daemon.kill(target, sig)
        gone_s = None
        if target == "companion" and sig == signal.SIGKILL:
            with contextlib.suppress(subprocess.TimeoutExpired):
                daemon.proc.wait(null_timeout_s)
                gone_s = time.monotonic() - t_kill
        safe = peer.wait_outputs(True, null_timeout_s, after=t_kill)
        if safe is None:
            raise RuntimeError(f"outputs not null {null_timeout_s:g} s after the kill of {target}")
        return Kill(safe.t - t_kill, gone_s)
    finally:
        daemon.close()
        if own:
            peer.close()


def run(config_path: str | None, argv: list[str]) -> int:
    """``stewartd bench can-kill [--kills N] [--target loop|daemon|companion|alternate]``
    (the rig file is ``config/can-udp.yaml``'s, with fast ramps; ``--config`` is ignored)."""
    parser = argparse.ArgumentParser(
        prog="stewartd bench can-kill", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--kills", type=int, default=20)
    parser.add_argument("--target", choices=(*TARGETS, "alternate"), default="alternate")
    args = parser.parse_args(argv)
    problem = netns_problem()
    if problem:
        print(f"bench can-kill: {problem}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp, netns() as ns:
        rig = rig_copy(Path(tmp))
        limit_s = consumer_time_s(rig)
        config = load(rig)
        try:
            return _rounds(args, ns, rig, config, limit_s)
        finally:  # the last killed daemon's region (the next daemon of the rig would remove it)
            remove_stale(lock_key(config))


def _rounds(args: argparse.Namespace, ns: str, rig: Path, config: RigConfig, limit_s: float) -> int:
    """The bench's kills and its verdict (:func:`run`'s body inside the namespace)."""
    deadline = setup.rpdo_deadline_ms(config.hal.params, config.loop.period_s)
    print(f"bench can-kill: {args.kills} kills, {CanBackend.__name__} on udp_multicast "
          f"against the canopen peer; RPDO deadline {deadline} ms, heartbeat consumer "
          f"{1000 * limit_s:.0f} ms", flush=True)  # fmt: skip
    times: list[float] = []
    by_target: dict[str, list[float]] = {}
    attempts = 0
    while len(times) < args.kills and attempts < 2 * args.kills:
        attempts += 1
        k = len(times)
        target = args.target if args.target != "alternate" else TARGETS[k % len(TARGETS)]
        try:
            kill = one_kill(ns, rig, target)
        except NotMovingError as exc:
            print(f"  attempt {attempts}: not moving, no kill ({exc})", flush=True)
            continue
        except RuntimeError as exc:  # the outputs never went null: the worst case
            print(f"  kill {k + 1:2d} ({target:9s}): {exc}", flush=True)
            times.append(math.inf)
            by_target.setdefault(target, []).append(math.inf)
            continue
        dt = kill.null_s
        times.append(dt)
        by_target.setdefault(target, []).append(dt)
        gone = (
            ""
            if kill.gone_s is None
            else f" (the companion gone after {1000 * kill.gone_s:.1f} ms)"
        )
        print(f"  kill {k + 1:2d} ({target:9s}): outputs null, enable low after "
              f"{1000 * dt:6.1f} ms{gone}", flush=True)  # fmt: skip
    if len(times) < args.kills:
        print(f"bench can-kill: only {len(times)} of {args.kills} rounds reached motion in "
              f"{attempts} attempts: NOT met")  # fmt: skip
        return 1
    times.sort()
    worst = times[-1]
    median = times[len(times) // 2]
    met = worst <= limit_s
    for target, dts in by_target.items():
        print(f"  {target:9s}: {len(dts)} kills, max {1000 * max(dts):.1f} ms")
    print(f"time to null: median {1000 * median:.1f} ms, max {1000 * worst:.1f} ms "
          f"(floor: max <= the consumer time {1000 * limit_s:.0f} ms: "
          f"{'met' if met else 'NOT MET'})")  # fmt: skip
    return 0 if met else 1


__all__ = ["Daemon", "Kill", "Peer", "netns", "netns_problem", "one_kill", "rig_copy", "run"]
