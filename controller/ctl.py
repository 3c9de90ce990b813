"""``stewartctl``: the operator's client of the command socket (docs/protocol.md).

Human-readable output by default, ``--json`` prints the daemon's reply (one JSON object a
line) for scripts. Exit codes: 0 done; 1 the daemon refused (its message is printed);
2 bad arguments; 3 no daemon to talk to (socket missing, refused, timed out).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import math
import os
import socket
import struct
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import yaml

from controller.companion.paths import (
    SERVICE_USER,
    candidate_paths,
    estop_socket_path,
    trusted_server_uids,
)
from controller.companion.wire import PROTOCOL_VERSION, encode

EXIT_OK, EXIT_REFUSED, EXIT_USAGE, EXIT_UNREACHABLE = 0, 1, 2, 3
CLEAR = "\x1b[H\x1b[2J"
COMMISSION_START_S = 90.0  # commission start's reply: a process started and its verdict
ESTOP_REPLY_S = 2.0  # the e-stop socket answers within 50 ms; past this, the command socket


class UnreachableError(Exception):
    """No daemon answered on the socket."""


class Client:
    """One connection; :meth:`request` sends a command and returns its reply."""

    def __init__(self, path: Path, timeout_s: float = 10.0) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(timeout_s)
        try:
            self.sock.connect(str(path))
        except OSError as exc:
            self.sock.close()
            raise UnreachableError(f"cannot connect to {path}: {exc.strerror or exc}") from None
        uid = _server_uid(self.sock)
        if uid is not None and uid not in trusted_server_uids():
            self.sock.close()
            raise UnreachableError(
                f"refusing {path}: it is served by uid {uid}, not by root, you or the "
                f"{SERVICE_USER} user; another user may have planted it (issue 25)"
            )
        self._buf = b""
        self._next_id = 0

    def close(self) -> None:
        self.sock.close()

    def request(self, cmd: str, **args: Any) -> dict[str, Any]:
        self._next_id += 1
        self.sock.sendall(encode({"v": PROTOCOL_VERSION, "id": self._next_id, "cmd": cmd, **args}))
        while True:
            message = self.read()
            if "event" not in message:
                return message

    def read(self) -> dict[str, Any]:
        """The next line from the daemon (a reply or an event)."""
        while b"\n" not in self._buf:
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                raise UnreachableError(f"no reply from {self.path} in time") from None
            except OSError as exc:
                raise UnreachableError(f"{self.path}: {exc.strerror or exc}") from None
            if not data:
                raise UnreachableError(f"{self.path}: the daemon closed the connection")
            self._buf += data
        line, _, self._buf = self._buf.partition(b"\n")
        return json.loads(line)


def _server_uid(sock: socket.socket) -> int | None:
    """The uid of the process serving ``sock`` (SO_PEERCRED), or None where it is unknown."""
    option = getattr(socket, "SO_PEERCRED", None)
    if option is None:
        return None
    _pid, uid, _gid = struct.unpack("3i", sock.getsockopt(socket.SOL_SOCKET, option, 12))
    return uid


def find_socket(explicit: str | None, config: str | None) -> Path:
    """``--socket``, else $STEWARTD_SOCKET / the rig file's path, else the first that exists."""
    if explicit:
        return Path(explicit)
    configured = _configured_path(config) if config else None
    paths = candidate_paths(configured)
    for path in paths:
        if path.exists():
            return path
    raise UnreachableError(
        "no stewartd socket found (looked at " + ", ".join(map(str, paths)) + ")"
    )


def _configured_path(config: str) -> str | None:
    try:
        data = yaml.safe_load(Path(config).read_text(encoding="utf-8")) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise UnreachableError(f"{config}: cannot read: {exc}") from None
    operator = data.get("operator") if isinstance(data, dict) else None
    return operator.get("socket_path") if isinstance(operator, dict) else None


# ---- commands ---------------------------------------------------------------------------


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``stewartctl`` console script."""
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        request = _request_of(args)
    except ValueError as exc:
        print(f"stewartctl: {exc}", file=sys.stderr)
        return EXIT_USAGE
    starting = args.command == "commission" and args.action == "start"
    if starting and not _commission_confirmed(args, request):
        return EXIT_USAGE
    if starting:  # the reply waits for the commissioning process's check of the tests
        args.timeout = max(args.timeout, COMMISSION_START_S)
    try:
        if args.command == "estop":
            return _estop(args)
        with _connect(args) as client:
            if args.command == "status" and args.watch:
                return _watch(client, args)
            if args.command == "subscribe":
                return _subscribe(client, args, request)
            reply = client.request(request.pop("cmd"), **request)
            code = _show(reply, args)
            if code == EXIT_OK and getattr(args, "wait", False):
                code = _wait_for(client, args)
            return code
    except UnreachableError as exc:
        print(f"stewartctl: {exc}", file=sys.stderr)
        return EXIT_UNREACHABLE
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `stewartctl status | head`
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK


def _global_options(parser: argparse.ArgumentParser, defaults: bool) -> None:
    """--socket, --config, --json, --timeout: before the command or after it (as git, kubectl).

    After the command they have no defaults of their own (SUPPRESS), so one given before it
    is not undone by the subcommand's parser.
    """

    def default(value: Any) -> Any:
        return value if defaults else argparse.SUPPRESS

    parser.add_argument("--socket", metavar="PATH", default=default(None),
                        help="socket of the daemon (default: found)")  # fmt: skip
    parser.add_argument("--config", metavar="FILE", default=default(None),
                        help="rig file whose operator.socket_path to use")  # fmt: skip
    parser.add_argument("--json", action="store_true", default=default(False),
                        help="print the daemon's JSON replies")  # fmt: skip
    parser.add_argument("--timeout", type=float, default=default(10.0), metavar="S",
                        help="reply timeout")  # fmt: skip


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="stewartctl", description=__doc__.splitlines()[0])
    _global_options(p, defaults=True)
    after = argparse.ArgumentParser(add_help=False)
    _global_options(after, defaults=False)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    sub.add_parser = functools.partial(sub.add_parser, parents=[after])  # type: ignore[method-assign]
    status = sub.add_parser("status", help="state, faults, legs, loop statistics")
    status.add_argument("--watch", action="store_true", help="refresh in place until Ctrl-C")
    status.add_argument("--interval", type=float, default=0.5, metavar="S")
    for name, text in (("engage", "ramp to home and track"), ("park", "ramp to park"),
                       ("stop", "stop the motion, file or stream and blend back to home"),
                       ("home", "blend to home from wherever the platform is (ENGAGED)"),
                       ("estop", "e-stop: valves null now, whatever the state"),
                       ("ack", "acknowledge a latched fault")):  # fmt: skip
        cmd = sub.add_parser(name, help=text)
        if name in ("engage", "park", "stop", "home"):
            until = {"engage": "ENGAGED", "park": "READY"}.get(name, "home")
            cmd.add_argument("--wait", action="store_true", help=f"until {until}")
    play = sub.add_parser("play", help="play a built-in motion or a CSV motion file")
    play.add_argument("motion")
    play.add_argument("--wait", action="store_true", help="until the motion is done")
    sub.add_parser("motions", help="list the motions")
    sub.add_parser("gains", help="the law and its gains")
    gains = sub.add_parser("set-gains", help="change gains (READY only): KEY=VALUE ...")
    gains.add_argument(
        "--law", metavar="NAME", help="a law the daemon registered (gains lists them)"
    )
    gains.add_argument("values", nargs="+", metavar="KEY=VALUE")
    stream = sub.add_parser("stream", help="UDP setpoint streaming on/off (ENGAGED only)")
    stream.add_argument("switch", choices=("on", "off"))
    stream.add_argument(
        "--source",
        metavar="ADDR:PORT",
        help="take frames only from this sender (default: the first)",
    )
    stream.add_argument(
        "--new-clock",
        action="store_true",
        help="the host's clock restarted (it rebooted): frames are not judged by the clock "
        "earlier sessions showed (which refuses replays of old frames as 'replayed')",
    )
    record = sub.add_parser("record", help="record every tick: start FILE | stop | list")
    record.add_argument("action", choices=("start", "stop", "list"))
    record.add_argument("file", nargs="?")
    subscribe = sub.add_parser("subscribe", help="print telemetry and log lines (JSON)")
    subscribe.add_argument("--rate", type=float, default=10.0, metavar="HZ")
    _commission_parser(sub)
    return p


def _commission_parser(sub: Any) -> None:
    """``commission start|status|confirm|abort|stop`` (docs/commissioning.md)."""
    c = sub.add_parser("commission", help="identify the legs (start in READY): start | "
                       "status | confirm LEG STROKE_MM | abort | stop")  # fmt: skip
    c.add_argument("action", choices=("start", "status", "confirm", "abort", "stop"))
    c.add_argument("values", nargs="*", metavar="LEG STROKE_MM",
                   help="confirm: the leg (1-6), its stroke from mid-stroke (mm)")  # fmt: skip
    c.add_argument("--legs", default=None, metavar="1,3", help="start: legs (default all six)")
    c.add_argument("--tests", default=None, metavar="all|quick|null,gain,...",
                   help="start: the tests (default all)")  # fmt: skip
    c.add_argument("--out", default=None, metavar="DIR",
                   help="start: the report's new directory in the daemon's record_dir")  # fmt: skip
    c.add_argument("--quick", action="store_true", help="start: the short form of each test")
    c.add_argument("--yes", action="store_true",
                   help="start: do not ask (the rig moves, one leg at a time)")  # fmt: skip
    c.add_argument("--wait", action="store_true",
                   help="start, abort: until it ended and the daemon is READY again")  # fmt: skip


def _request_of(args: argparse.Namespace) -> dict[str, Any]:
    cmd = args.command
    if cmd == "set-gains":
        gains = {}
        for item in args.values:
            key, sep, value = item.partition("=")
            try:
                gains[key] = float(value)
            except ValueError:
                sep = ""
            if not sep or not key:
                raise ValueError(f"set-gains: expected KEY=NUMBER, got {item!r}")
        return {"cmd": "set_gains", "gains": gains, **({"law": args.law} if args.law else {})}
    if cmd == "play":
        return {"cmd": "play", "motion": args.motion}  # a file: relative to operator.motion_dir
    if cmd == "stream":
        source = {"source": args.source} if args.switch == "on" and args.source else {}
        fresh = {"new_clock": True} if args.switch == "on" and args.new_clock else {}
        return {"cmd": "stream", "enable": args.switch == "on", **source, **fresh}
    if cmd == "record":
        if args.action == "start":
            if not args.file:
                raise ValueError("record start: give the FILE to record to")
            return {"cmd": "record", "action": "start", "file": args.file}  # in record_dir
        return {"cmd": "record", "action": args.action}
    if cmd == "subscribe":
        return {"cmd": "subscribe", "rate_hz": args.rate}
    if cmd == "commission":
        return _commission_request(args)
    return {"cmd": cmd}


def _commission_request(args: argparse.Namespace) -> dict[str, Any]:
    action = args.action
    given = [n for n in ("legs", "tests", "out") if getattr(args, n) is not None]
    given += ["quick"] if args.quick else []
    if action != "start" and given:
        raise ValueError(f"commission {action}: --{given[0]} is for start only")
    if action != "confirm" and args.values:
        raise ValueError(f"commission {action}: takes no values ({' '.join(args.values)})")
    if action == "confirm":
        return {"cmd": "commission", "action": "confirm", **_confirmed(args.values)}
    if action != "start":
        return {"cmd": "commission", "action": action}
    request: dict[str, Any] = {"cmd": "commission", "action": "start"}
    if args.legs is not None:
        legs = [x.strip() for x in args.legs.split(",") if x.strip()]
        if not legs or not all(x.isdigit() and 1 <= int(x) <= 6 for x in legs):
            raise ValueError(f"commission start: --legs {args.legs!r}: expected leg numbers "
                             "1-6, e.g. 1,3")  # fmt: skip
        request["legs"] = sorted({int(x) for x in legs})
    if args.tests is not None:
        request["tests"] = args.tests
    if args.out is not None:
        request["out"] = args.out
    if args.quick:
        request["quick"] = True
    return request


def _confirmed(values: list[str]) -> dict[str, Any]:
    """``LEG STROKE_MM`` of ``commission confirm``."""
    usage = "commission confirm: expected LEG (1-6) and STROKE_MM (a number)"
    if len(values) != 2:
        raise ValueError(f"{usage}, got {' '.join(values) or 'nothing'}")
    leg, stroke = values
    try:
        number = float(stroke)
    except ValueError:
        raise ValueError(f"{usage}, got {stroke!r} for STROKE_MM") from None
    if not leg.isdigit() or not 1 <= int(leg) <= 6 or not math.isfinite(number):
        raise ValueError(f"{usage}, got {leg} {stroke}")
    return {"leg": int(leg), "stroke_mm": number}


def _commission_confirmed(args: argparse.Namespace, request: dict[str, Any]) -> bool:
    """``commission start`` asks the operator first (``--yes``: already asked)."""
    if args.yes:
        return True
    legs = ",".join(str(n) for n in request.get("legs", range(1, 7)))
    what = f"legs {legs}, tests {request.get('tests', 'all')}"
    if not sys.stdin.isatty():
        print(f"stewartctl: commission start ({what}) moves the rig: confirm with --yes",
              file=sys.stderr)  # fmt: skip
        return False
    answer = input(f"Commission {what}: each leg in turn moves in the commissioning window "
                   "while the others hold; the e-stop stays armed. Start? [y/N] ")  # fmt: skip
    return answer.strip().lower() in ("y", "yes")


@contextlib.contextmanager
def _connect(args: argparse.Namespace) -> Iterator[Client]:
    client = Client(find_socket(args.socket, args.config), args.timeout)
    try:
        yield client
    finally:
        client.close()


def _estop(args: argparse.Namespace) -> int:
    """The e-stop socket first (its own process: no wait behind the companion's poll); the
    command socket, said on stderr, when the e-stop socket cannot be reached or gives no
    reply within :data:`ESTOP_REPLY_S` (an older daemon, its listener gone). A second
    request is harmless: an e-stop of an e-stopped rig changes nothing."""
    control = find_socket(args.socket, args.config)
    path = estop_socket_path(control)
    try:
        client = Client(path, min(args.timeout, ESTOP_REPLY_S))
        try:
            return _show(client.request("estop"), args)
        finally:
            client.close()
    except UnreachableError as exc:
        print(f"stewartctl: the e-stop socket: {exc}; sending estop on the command socket "
              f"{control}", file=sys.stderr)  # fmt: skip
    client = Client(control, args.timeout)
    try:
        return _show(client.request("estop"), args)
    finally:
        client.close()


def _show(reply: dict[str, Any], args: argparse.Namespace) -> int:
    if args.json:
        print(json.dumps(reply))
    if not reply.get("ok"):
        error = reply.get("error", {})
        if not args.json:
            print(f"stewartctl: {error.get('code')}: {error.get('message')}", file=sys.stderr)
        return EXIT_REFUSED
    if not args.json:
        print(render(args.command, reply["result"]))
    return EXIT_OK


def _wait_for(client: Client, args: argparse.Namespace) -> int:
    """--wait: poll status until the command's end state (or a fault)."""
    if args.command == "commission":
        return _wait_commission(client, args)
    target = {"engage": "ENGAGED", "park": "READY"}.get(args.command)
    while True:
        status = client.request("status")["result"]
        if status["state"] == "FAULT":
            fault = status["fault"]
            detail = f": {fault['detail']}" if fault.get("detail") else ""
            print(f"stewartctl: FAULT: {fault['message']}{detail}", file=sys.stderr)
            return EXIT_REFUSED
        done = status["state"] == target if target else status["motion"] is None
        if done:
            if not args.json:
                print(f"{args.command}: done ({status['state']})")
            return EXIT_OK
        time.sleep(0.1)


def _wait_commission(client: Client, args: argparse.Namespace) -> int:
    """commission --wait: until the daemon is READY with no commissioning running; its end."""
    shown = None
    while True:
        status = client.request("status")["result"]
        c = status.get("commission") or {}
        line = render_commission(c)
        if line != shown and not args.json:
            print(line, flush=True)
            shown = line
        if not c.get("active") and status["state"] in ("READY", "FAULT"):
            last = c.get("last") or {}
            return EXIT_OK if last.get("outcome") == "done" else EXIT_REFUSED
        time.sleep(0.2)


def _watch(client: Client, args: argparse.Namespace) -> int:
    while True:
        reply = client.request("status")
        if args.json:
            print(json.dumps(reply), flush=True)
        elif reply.get("ok"):
            sys.stdout.write(CLEAR + render_status(reply["result"]) + "\n")
            sys.stdout.flush()
        else:
            return _show(reply, args)
        time.sleep(max(0.05, args.interval))


def _subscribe(client: Client, args: argparse.Namespace, request: dict[str, Any]) -> int:
    reply = client.request(request.pop("cmd"), **request)
    if not reply.get("ok"):
        return _show(reply, args)
    client.sock.settimeout(None)
    while True:
        print(json.dumps(client.read()), flush=True)


# ---- human output -----------------------------------------------------------------------


def render(command: str, result: dict[str, Any]) -> str:
    if command == "status":
        return render_status(result)
    if command == "motions":
        lines = [_motion_line(m) for m in result["motions"]]
        if "files" in result:
            lines.append(f"files in {result.get('motion_dir')}:" if result["files"]
                         else f"no motion files in {result.get('motion_dir')}")  # fmt: skip
            lines += [_file_line(f) for f in result["files"]]
        return "\n".join(lines)
    if command in ("gains", "set-gains"):
        law = result["law"]
        lines = [f"law {law}" + (f" (state {result['state']})" if "state" in result else "")]
        for section in ("reference_model", law):
            lines += [f"  {section}.{k} = {_value(v)}" for k, v in result[section].items()]
        for channel, keys in (result.get("channel_overrides") or {}).items():
            lines += [f"  channel {channel}: {k} = {_value(v)}" for k, v in keys.items()]
        return "\n".join(lines)
    if command == "stream":
        return render_stream(result)
    if command == "commission":
        return f"state {result.get('state')}\n" + render_commission(result.get("commission"))
    if command == "record":
        if "file" in result:
            return f"recording {result['file']}: {result['rows']} rows, {result['lost']} lost"
        current = result.get("recording")
        lines = [f"recording now: {current['file']}" if current else "not recording"]
        lines += [f"  {r['file']}: {r['rows']} rows, {r['lost']} lost" for r in result["done"]]
        return "\n".join(lines)
    extra = f" ({result['motion']})" if result.get("motion") else ""
    pending = result.get("pending")
    later = "; no loop ticked since: it latches at its next tick" if pending else ""
    return f"{command}{extra}: accepted; state {result.get('state')}{later}"


def render_commission(c: dict[str, Any] | None) -> str:
    """The commissioning's status: phase, test, leg, progress; or how the last one ended."""
    if not c:
        return "commissioning: none since the daemon started"
    last = c.get("last")
    ended = ""
    if last:
        floors = last.get("floors")
        met = f"; floors {floors['met']}/{floors['of']} met" if floors else ""
        ended = f"last commissioning: {last['outcome']}: {last['detail']}{met}"
    if not c.get("active"):
        return ended
    legs = ",".join(str(n) for n in c.get("legs") or []) or "?"
    lines = [f"commissioning ({c['phase']}): legs {legs}, tests {', '.join(c.get('tests') or [])}",
             f"  now: {c.get('test') or '-'}" + (f" on leg {c['leg']}" if c.get("leg") else "")
             + f", step {c.get('steps', 0)}, {c.get('loop_time_s', 0.0):.1f} s of loop time,"
             f" {c.get('elapsed_s', 0.0):.0f} s since start",
             f"  report: {c.get('out')}"]  # fmt: skip
    asked = c.get("waiting_for_confirm")
    if asked:
        lines.append(f"  WAITING: measure leg {asked['leg']}'s stroke from mid-stroke (about "
                     f"{asked['near_mm']:+.1f} mm) and run: stewartctl commission confirm "
                     f"{asked['leg']} STROKE_MM")  # fmt: skip
    return "\n".join(lines + ([ended] if ended else []))


def _motion_line(m: dict[str, Any]) -> str:
    """One motion: name, space, length, its verdict on the loaded rig, what it is."""
    verdict = {True: "feasible", False: "NOT FEASIBLE"}.get(m.get("feasible"), "checking")
    line = f"{m['name']:<22} {m['space']:<5} {m['duration_s']:6.1f} s  {verdict:<12}  "
    line += m["description"]
    if m.get("feasible") is False and m.get("verdict"):
        line += "\n    " + m["verdict"].replace("\n", "\n    ")
    return line


def _file_line(f: dict[str, Any]) -> str:
    """One motion file of motion_dir: name, size, its verdict on the loaded rig."""
    verdict = {True: "feasible", False: "NOT FEASIBLE"}.get(f.get("feasible"), "checking")
    line = f"{f['name']:<28} {f['bytes']:>10} B  {verdict:<12}"
    if f.get("feasible") is not None and f.get("verdict"):
        line += "\n    " + str(f["verdict"]).replace("\n", "\n    ")
    return line


def _value(value: Any) -> str:
    """A gain as the rig file writes it: numbers with %g, lists in brackets, null, true/false."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, int | float):
        return f"{value:g}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_value(v)}" for k, v in value.items()) + "}"
    return str(value)


def render_stream(stream: dict[str, Any]) -> str:
    """The stream's switch and its counters, one line (``stream on|off`` and ``status``)."""
    if stream.get("halted"):
        switch = "halted (no valid frame in time; enable it again to go on)"
    else:
        switch = "on" if stream.get("enabled") else "off"
    skip = ("enabled", "halted", "available", "last_reason", "address")
    counts = ", ".join(f"{k} {_value(v)}" for k, v in stream.items() if k not in skip)
    where = f" at {stream['address']}" if stream.get("address") else ""
    reason = f"; last refusal: {stream['last_reason']}" if stream.get("last_reason") else ""
    return f"stream {switch}{where}: {counts}{reason}"


def _mm(value: Any) -> str:
    return "      —" if value is None or not math.isfinite(value) else f"{value * 1e3:+8.3f}"


def render_status(s: dict[str, Any]) -> str:
    """The status reply as a screen: state, fault, legs, pose, loop, stream, recording."""
    engaged = f"   engaged {s['since_engage_s']:.1f} s" if s.get("since_engage_s") else ""
    lines = [f"stewartd  {s['state']}   rig {s['rig']!r}, law {s['law']}{engaged}"]
    fault = s.get("fault")
    if fault:
        leg = f" (leg {fault['leg']})" if fault.get("leg") else ""
        detail = f": {fault['detail']}" if fault.get("detail") else ""
        lines.append(
            f"fault     {fault['name']}{leg}: {fault['message']}{detail}  → stewartctl ack"
        )
    motion = s.get("motion")
    if motion:
        lines.append(
            f"motion    {motion['name']}  {motion['t_s']:.1f} / {motion['duration_s']:.1f} s"
        )
    elif s.get("last_motion"):
        last = s["last_motion"]
        lines.append(f"motion    none (last: {last['motion']}, {last['reason']})")
    lines.append("leg       y mm     r mm   y−r mm  y−y_m mm   valve V")
    for leg in s["legs"]:
        u = leg["u_v"]
        volts = "     —" if u is None or not math.isfinite(u) else f"{u:+7.3f}"
        lines.append(
            f"  {leg['leg']}  {_mm(leg['y_m'])} {_mm(leg['r_m'])} {_mm(leg['y_minus_r_m'])}"
            f"  {_mm(leg['y_minus_ym_m'])}   {volts}"
        )
    pose = s.get("pose")
    if pose:
        xyz = " ".join(f"{v * 1e3:+.2f}" for v in pose[:3])
        rpy = " ".join(f"{math.degrees(v):+.3f}" for v in pose[3:])
        lines.append(f"pose      x y z {xyz} mm   roll pitch yaw {rpy}°")
    error = s.get("pose_error")
    if error:
        lines.append(
            f"pose err  {error['mm']:.3f} mm, {error['mrad']:.3f} mrad from the commanded pose"
        )
    loop = s["loop"]
    timing = (
        f"wake p50/p99 {_us(loop['wake_p50_us'])}/{_us(loop['wake_p99_us'])} µs, "
        if not loop.get("lockstep")
        else "lockstep, "
    )
    lines.append(
        f"loop      {loop['ticks']} ticks, {loop['overruns']} overruns, {loop['misses']} misses, "
        f"{timing}compute p50/p99 {_us(loop['compute_p50_us'])}/{_us(loop['compute_p99_us'])} µs, "
        f"{loop['telemetry_dropped']} rows dropped"
    )
    stream = s.get("stream") or {}
    if stream.get("enabled") or stream.get("halted"):
        lines.append("stream    " + render_stream(stream).removeprefix("stream "))
    rec = s.get("recording")
    if rec:
        lines.append(f"recording {rec['file']}: {rec['rows']} rows, {rec['lost']} lost")
    lines += [f"warning   {w}" for w in s.get("warnings", [])]
    lines += [f"hal       tick {e['tick']}: {e['text']}" for e in s.get("hal_events", [])[-3:]]
    lines.append("accepts   " + ", ".join(s.get("accepts", [])))
    return "\n".join(lines)


def _us(value: Any) -> str:
    return "—" if value is None or not math.isfinite(value) else f"{value:g}"


if __name__ == "__main__":
    sys.exit(main())
