"""``stewartd``: the command line. User mistakes print a message and exit 2, never a traceback.

A reader that closes our output early (``stewartd check-config rig.yaml | head -1``) ends any
command quietly with exit 141 (128 + SIGPIPE, what a shell tool killed by SIGPIPE reports);
the daemon's own log lines survive a closed stdout (:mod:`controller.companion.logs`).
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import secrets
import sys
import textwrap
from collections.abc import Sequence
from pathlib import Path

from controller.commission import args as commission_args
from controller.commission.patch import is_patch, load_patched
from controller.companion import daemon, logs
from controller.companion.paths import INSTALLED_UNIT, candidate_paths, daemon_socket_path
from controller.config.checks import workspace_condition
from controller.config.load import load
from controller.config.records import ConfigError, RigConfig, is_loopback
from controller.ipc.protocol import kernels_line
from controller.law.registry import law_names
from controller.rig.feasibility import check_motion
from controller.rig.motion_file import MotionFileError, is_motion_file
from controller.rig.motion_file import check as check_file
from controller.rig.motion_file import parse as parse_file
from controller.rig.motions import MOTION_NAMES, make_motion
from controller.rig.workspace import error_gains, reach, worst_error_gains
from hal.kinematics import Kinematics
from hal.registry import load_target

DEFAULT_CONFIG = "config/sim.yaml"
EXIT_USAGE = 2
EXIT_BROKEN_PIPE = 141
SUMMARY_WIDTH = 100  # check-config's lines, at most (a gain list wraps)

BENCHES = {
    "kinematics": "controller.bench.kinematics",
    "control": "controller.bench.control",
    "plant": "controller.bench.plant",
    "paper": "controller.bench.paper",
    "robustness": "controller.bench.robustness",
    "soak": "controller.bench.soak",
    "timing": "controller.bench.timing",
    "stream": "controller.bench.stream",
    "backends": "controller.bench.backends",
    "can-kill": "controller.bench.can_kill",
    "console": "controller.console.bench",
    "estop": "controller.bench.estop",
    "motion-check": "controller.bench.motion_check",
    "commission": "controller.bench.commission",
}

# The commands whose modules pull heavy libraries (aiohttp; python-can and canopen; the
# closed-loop harness; commissioning's lockstep engine; the DAQ backend for the unit's
# device check), imported when run as the benches are: every other command, and each daemon
# start, is spared about 1 s of CPU of imports.
LAZY = {
    "serve": "controller.console.process:serve",
    "Settings": "controller.console.server:Settings",
    "served_names": "controller.console.access:served_names",
    "plot_recording": "controller.bench.plots:plot_recording",
    "replay": "controller.bench.replay:replay",
    "can_map": "controller.can_map:run",
    "commission": "controller.commission.cli:run",
    "kernel_forms": "controller.loop.cycle:kernel_forms",
    "service_problems": "controller.companion.unit_check:service_problems",
}

EMULATORS = {
    "daq": "controller.emulate.daq",
    "can": "controller.emulate.can",
    "canopen": "controller.emulate.canopen_peer",
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``stewartd`` console script."""
    try:
        code = _main(argv)
        sys.stdout.flush()  # inside the try: a closed pipe shows here, not at exit
        sys.stderr.flush()
        return code
    except BrokenPipeError:
        _drop_closed_output()
        return EXIT_BROKEN_PIPE


def _main(argv: Sequence[str] | None) -> int:
    args = _parser().parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except ConfigError as exc:
        for line in exc.lines:
            print(line, file=sys.stderr)
        print("configuration refused; nothing was started", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130


def _drop_closed_output() -> None:
    """Point stdout/stderr that lead to a closed pipe at /dev/null, so the exit flush is quiet."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (BrokenPipeError, ValueError):
            os.dup2(devnull, stream.fileno())
    os.close(devnull)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="stewartd", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    check = sub.add_parser(
        "check-config", help="validate a rig file (or a commissioning patch) and print its summary"
    )
    check.add_argument("file")
    check.add_argument("--service", action="store_true",
                       help="also refuse devices the systemd unit would not let the daemon open "
                       "(the unit's ExecStartPre); and build the loop's compiled kernels into "
                       "the cache the daemon will load them from, saying which form each will "
                       "run (compiled, or the Python fallback)")  # fmt: skip
    check.add_argument("--unit", type=Path, default=INSTALLED_UNIT, metavar="FILE",
                       help=f"the unit --service checks against (default "
                       f"{INSTALLED_UNIT})")  # fmt: skip
    check.set_defaults(handler=_check_config)

    motion = sub.add_parser(
        "check-motion", help="feasibility of a named motion or a motion file (CSV) on a rig"
    )
    motion.add_argument("name", nargs="?", default="demo", help="built-in name or FILE.csv")
    _config_option(motion)
    motion.set_defaults(handler=_check_motion)

    reach = sub.add_parser(
        "workspace", help="a rig's reach from home along and about each axis, and its accuracy"
    )
    _config_option(reach)
    reach.set_defaults(handler=_workspace)

    run = sub.add_parser("run", help="run the controller daemon")
    _config_option(run)
    run.add_argument(
        "--motion", default="demo", help="motion to play after engaging ('none': hold)"
    )
    run.add_argument("--duration", type=float, default=None, metavar="S",
                     help="seconds to play the motion (default: its length)")  # fmt: skip
    run.add_argument("--service", action="store_true",
                     help="service mode: stay up and wait for commands and signals")  # fmt: skip
    run.add_argument("--lockstep", action="store_true", help="simulated clock, as fast as possible")
    run.add_argument("--record", metavar="FILE", help="record every tick to FILE (CSV; .gz: gzip)")
    run.add_argument("--log-format", choices=logs.FORMATS, default="auto",
                     help="auto: lines on a terminal, JSON under systemd or in a pipe")  # fmt: skip
    run.add_argument("--no-socket", action="store_true", help="do not serve the command socket")
    run.add_argument("--load-adaptation", metavar="FILE", default=None,
                     help="seed fuzzy_mrac's adaptive parameters from FILE")  # fmt: skip
    run.add_argument("--save-adaptation", metavar="FILE", default=None,
                     help="write fuzzy_mrac's adaptive parameters to FILE at the end")  # fmt: skip
    run.set_defaults(handler=_run)

    console = sub.add_parser("console", help="the operator console in the browser")
    _config_option(console)
    console.add_argument("--socket", default=None, metavar="PATH",
                         help="the daemon's command socket (default: the daemon's)")  # fmt: skip
    console.add_argument("--host", default=None, help="address to bind (default: console.host)")
    console.add_argument("--port", type=int, default=None, help="port (default: console.port)")
    console.set_defaults(handler=_console)

    plot = sub.add_parser("plot", help="PNGs of a recording: reference, output, errors, valves")
    plot.add_argument("file")
    plot.add_argument("--out", default=".", metavar="DIR", help="directory for the PNGs")
    plot.add_argument("--config", default=None, metavar="FILE",
                      help="rig file for the pose (default: the recording's own)")  # fmt: skip
    plot.set_defaults(handler=_plot)

    replay = sub.add_parser("replay", help="rerun a recording's reference through other gains")
    replay.add_argument("file")
    replay.add_argument("--law", choices=law_names(), default=None)
    _config_option(replay)
    replay.set_defaults(handler=_replay)

    can_map = sub.add_parser("can-map", help="the CAN map against its nodes' EDS files, or a map")
    can_map.add_argument("--config", default=None, metavar="RIG", help="the rig file to check")
    can_map.add_argument("--eds", action="append", default=[], metavar="NODES=FILE",
                         help="a node's EDS: 2=FILE, 0x11-0x16=FILE; repeatable")  # fmt: skip
    can_map.add_argument("--write", action="store_true", help="print a map for the EDS files")
    can_map.set_defaults(handler=_can_map)

    safe = sub.add_parser("safe-outputs", help="write the null valve command once (ExecStopPost)")
    _config_option(safe)
    safe.set_defaults(handler=_safe_outputs)

    bench = sub.add_parser("bench", help="benchmarks: " + ", ".join(BENCHES))
    bench.add_argument("which", choices=sorted(BENCHES))
    _config_option(bench)
    bench.add_argument("rest", nargs=argparse.REMAINDER, help="options of that benchmark")
    bench.set_defaults(handler=_bench)

    commission_args.add_parser(sub, _commission)

    emulate = sub.add_parser("emulate", help="emulated hardware peers: " + ", ".join(EMULATORS))
    emulate.add_argument("which", choices=sorted(EMULATORS))
    emulate.add_argument("--config", default=None, metavar="FILE",
                         help="rig file (default: the emulator's own example)")  # fmt: skip
    emulate.add_argument("rest", nargs=argparse.REMAINDER, help="options of that emulator")
    emulate.set_defaults(handler=_emulate)
    return parser


def _config_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default=DEFAULT_CONFIG, metavar="FILE",
                        help=f"rig file (default {DEFAULT_CONFIG})")  # fmt: skip


def _check_config(args: argparse.Namespace) -> int:
    if is_patch(args.file):
        config, base = load_patched(args.file)
        print(f"OK: {args.file} applies to {base}")
    else:
        config = load(args.file)
    problems = load_target(LAZY["service_problems"])(config, args.unit) if args.service else []
    if problems:
        lines = "\n".join(f"  {line}" for line in problems)
        print(f"{args.file}: refused for the service:\n{lines}", file=sys.stderr)
        return EXIT_USAGE
    print("OK")
    print(summary(config))
    if args.service:
        forms = load_target(LAZY["kernel_forms"])(config)
        slow = ", ".join(name for name, form in forms.items() if form != "compiled")
        print(kernels_line(forms).removeprefix("loop ") + (
            f" (the Python fallback for {slow}: no gcc or Python headers, or no private "
            "cache; the tick costs more)" if slow else ""))  # fmt: skip
    return 0


def _check_motion(args: argparse.Namespace) -> int:

    config = load(args.config)
    if is_motion_file(args.name):
        try:
            result = check_file(config, parse_file(args.name, config.loop.period_s))
        except MotionFileError as exc:
            print(exc, file=sys.stderr)
            return EXIT_USAGE
        print(result.report(), file=sys.stdout if result.ok else sys.stderr)
        return 0 if result.ok else 1
    if args.name not in MOTION_NAMES:
        print(f"unknown motion {args.name!r}; known: {', '.join(MOTION_NAMES)}", file=sys.stderr)
        return EXIT_USAGE
    motion = make_motion(args.name, config)
    result = check_motion(config, motion)
    print(f"{motion.name} ({motion.description}, {motion.duration_s:g} s): {result.report()}")
    return 0 if result.ok else 1


def _workspace(args: argparse.Namespace) -> int:
    config = load(args.config)
    kin = Kinematics(config.geometry)
    print(
        f"{config.name} ({config.source}): reach from home within the soft stroke "
        f"±{config.stroke.soft_limit_m * 1e3:g} mm, one axis at a time:"
    )
    print("\n".join(reach(config, kin).lines()))
    worst, _ = workspace_condition(config, kin)
    print(f"condition number {kin.condition_number(config.geometry.home.as_tuple()):.2f} at home, "
          f"≤ {worst:.2f} over the soft stroke")  # fmt: skip
    print("platform error per " + _accuracy_line(config, kin).removeprefix("accuracy   1 "))
    return 0


def _run(args: argparse.Namespace) -> int:

    return daemon.run(
        args.config,
        motion=None if args.motion == "none" else args.motion,
        duration_s=args.duration,
        lockstep=args.lockstep,
        service=args.service,
        record=args.record,
        log_format=args.log_format,
        serve=not args.no_socket,
        load_adaptation=args.load_adaptation,
        save_adaptation_to=args.save_adaptation,
    )


def _console(args: argparse.Namespace) -> int:
    """Serve the console; a non-loopback address only with a token from the rig file."""
    config = load(args.config)
    host = args.host or config.console.host
    port = config.console.port if args.port is None else args.port
    token = config.console.token
    if token is None and not is_loopback(host):
        print(f"stewartd console: --host {host} is not a loopback address; set console.token "
              f"in {config.source} first (it is then required on every request)",
              file=sys.stderr)  # fmt: skip
        return EXIT_USAGE
    if not 0 < port < 65536:
        print(f"stewartd console: --port {port}: expected 1 to 65535", file=sys.stderr)
        return EXIT_USAGE
    shown = token is None  # generated: printed with the address, as Jupyter does
    settings = load_target(LAZY["Settings"])(
        socket_path=_console_socket(args, config),
        token=token or secrets.token_urlsafe(24),
        names=load_target(LAZY["served_names"])(host, is_loopback(host)),
    )
    return load_target(LAZY["serve"])(host, port, settings, show_token=shown)


def _console_socket(args: argparse.Namespace, config: RigConfig) -> Path:
    """--socket, else where stewartctl would look, else where the daemon will bind."""
    if args.socket:
        return Path(args.socket)
    configured = config.operator.socket_path
    found = [p for p in candidate_paths(configured) if p.exists()]
    return found[0] if found else daemon_socket_path(configured)


def _plot(args: argparse.Namespace) -> int:
    return load_target(LAZY["plot_recording"])(args.file, args.out, args.config)


def _replay(args: argparse.Namespace) -> int:
    return load_target(LAZY["replay"])(args.file, args.config, args.law)


def _safe_outputs(args: argparse.Namespace) -> int:

    return daemon.safe_outputs(args.config)


def _can_map(args: argparse.Namespace) -> int:
    return load_target(LAZY["can_map"])(args.config, args.eds, args.write)


def _commission(args: argparse.Namespace) -> int:
    return load_target(LAZY["commission"])(args)


def _bench(args: argparse.Namespace) -> int:
    """Run one benchmark; ``--config`` may also follow the benchmark's name."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--config", default=args.config)
    known, rest = pre.parse_known_args(args.rest)
    module = importlib.import_module(BENCHES[args.which])
    return module.run(known.config, rest)


def _emulate(args: argparse.Namespace) -> int:
    """Run one emulated peer; ``--config`` may also follow the emulator's name."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--config", default=args.config)
    known, rest = pre.parse_known_args(args.rest)
    module = importlib.import_module(EMULATORS[args.which])
    return module.run(known.config or module.DEFAULT_CONFIG, rest)


def summary(config: RigConfig) -> str:
    """A one-screen description of a validated rig."""

    kin = Kinematics(config.geometry)
    home = config.geometry.home
    g = config.controller
    law = getattr(g, g.law)
    gains = ", ".join(f"{k}={_gain(v)}" for k, v in law.__dict__.items())
    overrides = ", ".join(str(ch) for ch in sorted(g.channel_overrides)) or "none"
    lo, hi = config.safety.sensor_valid_v
    lines = [
        f"rig        {config.name}  ({config.source})",
        f"backend    {config.hal.backend}",
        f"loop       {config.loop.rate_hz:g} Hz, SCHED_FIFO priority {config.loop.rt_priority}"
        f"{', real time required' if config.loop.require_realtime else ''}",
        f"home       r = {_vec(home.position_m, 1e3)} mm, θ = "
        f"{_vec(home.orientation_rad, 180 / math.pi)}°",
        f"legs       l0 = {_vec(config.geometry.mid_stroke_length_m, 1e3)} mm, "
        f"cond(J) at home = {kin.condition_number(home.as_tuple()):.1f}, "
        f"≤ {workspace_condition(config, kin)[0]:.1f} over the soft stroke "
        f"(limit {config.motion.condition_max:g})",
        _accuracy_line(config, kin),
        f"stroke     hard ±{config.stroke.hard_limit_m * 1e3:g} mm, soft "
        f"±{config.stroke.soft_limit_m * 1e3:g} mm, park {config.stroke.park_m * 1e3:+g} mm",
        f"speeds     extend ≤ {config.motion.extend_speed_max_m_s:g} m/s, retract ≤ "
        f"{config.motion.retract_speed_max_m_s:g} m/s, ramps {config.motion.ramp_speed_m_s:g} m/s",
        f"sensors    gain {_vec(config.sensors.gain_m_per_v, 1e3)} mm/V, offset "
        f"{_vec(config.sensors.offset_m, 1e3)} mm, valid {lo:g}–{hi:g} V",
        _stops_line(config),
        f"valves     polarity {list(config.valves.polarity)}, null "
        f"{_vec(config.valves.null_offset_v, 1)} V, limit {_vec(config.valves.limit_v, 1)} V",
        f"safety     tracking ≤ {config.safety.tracking_error_max_m * 1e3:g} mm, jump ≤ "
        f"{config.safety.max_jump_m * 1e3:g} mm a period since the channel's last sample,",
        f"           OVERRUN after {config.loop.overrun_fault_ms:g} ms behind schedule",
        f"controller {g.law}, per-channel overrides: {overrides}",
        *textwrap.wrap(
            gains, SUMMARY_WIDTH, initial_indent=" " * 11, subsequent_indent=" " * 11,
            break_long_words=False, break_on_hyphens=False,
        ),
    ]  # fmt: skip
    return "\n".join(lines)


def _stops_line(config: RigConfig) -> str:
    """What a leg resting on its stops reads, and whether that is inside the valid band."""
    hard, (lo, hi) = config.stroke.hard_limit_m, config.safety.sensor_valid_v
    pairs = zip(config.sensors.gain_m_per_v, config.sensors.offset_m, strict=True)
    volts = [(y - offset) / gain for gain, offset in pairs for y in (-hard, hard)]
    low, high = min(volts), max(volts)
    ok = lo <= low and high <= hi
    verdict = "in range, it engages from there" if ok else "out of range, SENSOR_RANGE there"
    where = f"on the stops (±{hard * 1e3:g} mm)"
    return f"           {where} a leg reads {low:.3g}–{high:.3g} V: {verdict}"


def _accuracy_line(config: RigConfig, kin: Kinematics) -> str:
    """Leg error to pose error: the worst direction, at home and over the soft stroke."""
    t_home, r_home = error_gains(kin, config.geometry.home.as_tuple())
    t_all, r_all = worst_error_gains(config, kin)
    return (
        f"accuracy   1 mm leg error → ≤ {t_home:.2f} mm, {r_home:.2f} mrad at home; "
        f"≤ {t_all:.2f} mm, {r_all:.2f} mrad in the soft stroke"
    )


def _gain(value: object) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, tuple):
        return "[" + ", ".join(f"{v:g}" for v in value) + "]"
    return f"{value:g}"


def _vec(values: Sequence[float], scale: float) -> str:
    if len(set(values)) == 1:
        return f"{values[0] * scale:g} (all)"
    return "[" + ", ".join(f"{v * scale:.4g}" for v in values) + "]"


if __name__ == "__main__":
    sys.exit(main())
