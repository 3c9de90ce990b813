"""``stewartd check-config --service``: may the systemd unit's daemon open the rig's devices?

The unit's ``DevicePolicy=closed`` lets the service open only the device nodes its
``DeviceAllow=`` lines name (paths, or ``char-GROUP`` for every node of a driver listed in
``/proc/devices``); anything else fails with EPERM, in ``ExecStopPost=stewartd safe-outputs``
too. This check resolves each device of the rig file (``hal.daq.device``, ``ao_device``; the
udev rule's names are symlinks) and compares the node's major/minor with what the unit
allows. It runs as the unit's ``ExecStartPre``, where it also opens each node: inside the
sandbox that proves the policy, not only the text. A regular file is an emulated card, which
no device policy governs. Not real-time.
"""

from __future__ import annotations

import errno
import fnmatch
import os
import stat
from dataclasses import dataclass
from pathlib import Path

from controller.companion.paths import INSTALLED_UNIT
from controller.config.records import RigConfig
from hal.daq import DaqParams

__all__ = ["INSTALLED_UNIT", "rig_devices", "service_problems"]

PROC_DEVICES = Path("/proc/devices")


@dataclass(frozen=True)
class Allowed:
    """One ``DeviceAllow=`` entry: a path or ``char-``/``block-`` group, and its access."""

    spec: str
    access: str


def rig_devices(config: RigConfig) -> list[tuple[str, str]]:
    """(key, path) of every device node the rig file names."""
    p = config.hal.params
    if not isinstance(p, DaqParams):
        return []
    found = [("hal.daq.device", p.device)]
    if p.output_device != p.device:
        found.append(("hal.daq.ao_device", p.output_device))
    return found


def device_allow(unit_text: str) -> tuple[str, list[Allowed]]:
    """The unit's ``DevicePolicy=`` (default "auto") and its ``DeviceAllow=`` entries."""
    policy, allowed, section = "auto", [], ""
    for raw in unit_text.splitlines():
        line = raw.strip()
        if line.startswith("["):
            section = line
            continue
        if section != "[Service]" or "=" not in line or line.startswith(("#", ";")):
            continue
        key, _, value = (x.strip() for x in line.partition("="))
        if key == "DevicePolicy":
            policy = value
        elif key == "DeviceAllow" and value:
            spec, _, access = value.partition(" ")
            allowed.append(Allowed(spec, access.strip() or "rwm"))
        elif key == "DeviceAllow":
            allowed.clear()
    return policy, allowed


def char_groups(proc_devices: str) -> dict[int, str]:
    """Character-device majors of ``/proc/devices`` and their driver group names."""
    groups, in_char = {}, False
    for line in proc_devices.splitlines():
        if line.strip().endswith("devices:"):
            in_char = line.startswith("Character")
            continue
        parts = line.split()
        if in_char and len(parts) == 2 and parts[0].isdigit():
            groups[int(parts[0])] = parts[1]
    return groups


def _permits(entry: Allowed, st: os.stat_result, groups: dict[int, str]) -> bool:
    if "r" not in entry.access or "w" not in entry.access:
        return False
    if entry.spec.startswith("char-"):
        name = groups.get(os.major(st.st_rdev), "")
        return stat.S_ISCHR(st.st_mode) and fnmatch.fnmatch(name, entry.spec[5:])
    try:
        other = os.stat(entry.spec)
    except OSError:
        return False
    return other.st_rdev == st.st_rdev and stat.S_IFMT(other.st_mode) == stat.S_IFMT(st.st_mode)


def check_device(
    key: str, path: str, policy: str, allowed: list[Allowed], groups: dict[int, str], unit: str
) -> str | None:
    """What keeps the service from opening ``path`` (None: nothing)."""
    try:
        st = os.stat(path)
    except OSError as exc:
        return f"{key}: {path}: {exc.strerror} (is the card's driver loaded? ls -l /dev/stewartd/)"
    if stat.S_ISREG(st.st_mode):
        return None  # an emulated card: a file, no device policy applies
    if not stat.S_ISCHR(st.st_mode):
        return f"{key}: {path} is neither a character device nor an emulated card's file"
    node = f"char {os.major(st.st_rdev)}:{os.minor(st.st_rdev)}"
    if policy == "auto" and not allowed:
        return None
    if any(_permits(a, st, groups) for a in allowed):
        return None
    listed = ", ".join(f"{a.spec} {a.access}" for a in allowed) or "nothing"
    return (
        f"{key}: {path} ({node}, driver {groups.get(os.major(st.st_rdev), '?')}) is not allowed "
        f"by {unit}: DevicePolicy={policy}, DeviceAllow= {listed}; the service could not open "
        "it, nor could ExecStopPost null the valves. Add DeviceAllow=char-comedi rw "
        "(systemd/stewartd.service)"
    )


def _open_check(key: str, path: str) -> str | None:
    """Open the node read-write and close it: inside the unit's sandbox, the policy itself."""
    try:
        fd = os.open(path, os.O_RDWR | os.O_CLOEXEC)
    except OSError as exc:
        if exc.errno == errno.EPERM:
            return f"{key}: {path}: the open was refused by the device policy (EPERM)"
        if exc.errno == errno.EACCES:
            return f"{key}: {path}: no permission (the udev rule's GROUP=stewartd, MODE=0660?)"
        return f"{key}: {path}: cannot open: {exc.strerror}"
    os.close(fd)
    return None


def service_problems(
    config: RigConfig, unit: Path = INSTALLED_UNIT, proc_devices: Path = PROC_DEVICES
) -> list[str]:
    """Every reason the unit would keep the daemon from the rig's devices; [] when none."""
    devices = rig_devices(config)
    if not devices:
        return []
    try:
        unit_text = unit.read_text()
    except OSError as exc:
        return [f"{unit}: cannot read the unit ({exc.strerror}); name it with --unit"]
    try:
        groups = char_groups(proc_devices.read_text())
    except OSError:
        groups = {}
    policy, allowed = device_allow(unit_text)
    problems = []
    for key, path in devices:
        problem = check_device(key, path, policy, allowed, groups, str(unit))
        if problem is None and os.path.exists(path):
            problem = _open_check(key, path)
        if problem:
            problems.append(problem)
    return problems
