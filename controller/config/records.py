"""The rig configuration's typed, frozen records: one :class:`RigConfig` per rig file.

All units are SI (m, s, V, N, rad, Hz). Channels are numbered 1–6 in YAML and in messages
(as in the paper) and 0–5 in arrays. Bounds are declared at each field
(:mod:`hal.schema`); rules that span fields raise :class:`CrossFieldError` from
``__post_init__``. Only :func:`controller.config.load.load` builds a :class:`RigConfig`.
"""

from __future__ import annotations

import ipaddress
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from controller.config.fuzzy_records import FuzzyTables
from hal.schema import (
    ABSENT,
    N_CHANNELS,
    CrossFieldError,
    SchemaError,
    Six,
    Vec3,
    num,
    parse,
    per_channel,
    vectors,
)


class ConfigError(Exception):
    """A configuration could not be used; ``lines`` holds one message per problem."""

    def __init__(self, lines: list[str]) -> None:
        super().__init__("\n".join(lines))
        self.lines = lines


PARK_TIMEOUT_MAX_S = 40.0  # systemd/stewartd.service TimeoutStopSec=45s minus 5 s


@dataclass(frozen=True)
class Pose:
    """Platform pose in the base frame: position r (m) and angles (θx, θy, θz) (rad).

    R = Rz(θz)·Ry(θy)·Rx(θx) (PAPER §2).
    """

    position_m: Vec3 = num()
    orientation_rad: Vec3 = (0.0, 0.0, 0.0)

    def as_tuple(self) -> tuple[float, ...]:
        return (*self.position_m, *self.orientation_rad)


@dataclass(frozen=True)
class Geometry:
    """Joint positions: b_n in the base frame, a'_n in the platform frame (m)."""

    base_joints_m: tuple[Vec3, ...] = vectors(N_CHANNELS, unit="m")
    platform_joints_m: tuple[Vec3, ...] = vectors(N_CHANNELS, unit="m")
    mid_stroke_length_m: Six = per_channel(gt=0.0, unit="m", doc="l_n0, leg length at p_n = 0")
    home: Pose = field(default_factory=lambda: Pose((0.0, 0.0, 1.0)))
    mid_stroke_tolerance_m: float = num(5e-5, gt=0.0, le=1e-3, unit="m")

    def __post_init__(self) -> None:
        problems = []
        for name in ("base_joints_m", "platform_joints_m"):
            joints = getattr(self, name)
            for i in range(N_CHANNELS):
                for j in range(i):
                    if math.dist(joints[i], joints[j]) < 1e-3:
                        allowed = f"joints must be distinct (joint {i + 1} equals joint {j + 1})"
                        problems.append((f"{name}[{i}]", list(joints[i]), allowed))
        if problems:
            raise CrossFieldError(*problems)


@dataclass(frozen=True)
class Stroke:
    """Leg stroke about mid-stroke (m). Hard = end stops; soft = what is ever commanded."""

    hard_limit_m: float = num(0.140, gt=0.0, le=1.0, unit="m")
    soft_limit_m: float = num(0.130, gt=0.0, unit="m")
    park_m: float = num(-0.120, unit="m", doc="leg output at the park position")

    def __post_init__(self) -> None:
        if self.soft_limit_m >= self.hard_limit_m:
            allowed = f"must be < hard_limit_m ({self.hard_limit_m:g} m)"
            raise CrossFieldError(("soft_limit_m", self.soft_limit_m, allowed))
        if abs(self.park_m) > self.soft_limit_m:
            allowed = f"must be within ±soft_limit_m ({self.soft_limit_m:g} m)"
            raise CrossFieldError(("park_m", self.park_m, allowed))


@dataclass(frozen=True)
class SensorCalibration:
    """Leg position sensors: stroke_m = gain_m_per_v · volts + offset_m, per channel.

    Default: 0–10 V over −140…+140 mm.
    """

    gain_m_per_v: Six = per_channel(0.028, unit="m/V")
    offset_m: Six = per_channel(-0.140, unit="m")
    full_scale_v: tuple[float, float] = (0.0, 10.0)

    def __post_init__(self) -> None:
        problems = [
            (f"gain_m_per_v[{i}]", g, "must be non-zero")
            for i, g in enumerate(self.gain_m_per_v)
            if g == 0.0
        ]
        lo, hi = self.full_scale_v
        if not lo < hi:
            problems.append(("full_scale_v", [lo, hi], "expected [low, high] with low < high"))
        if problems:
            raise CrossFieldError(*problems)


@dataclass(frozen=True)
class ValveCalibration:
    """Valve outputs: volts_out = polarity · (command + null_offset_v), clamped to ±limit_v.

    A positive command extends the leg (after polarity).
    """

    polarity: tuple[int, int, int, int, int, int] = per_channel(1)
    null_offset_v: Six = per_channel(0.0, ge=-2.0, le=2.0, unit="V")
    limit_v: Six = per_channel(10.0, gt=0.0, le=10.0, unit="V")

    def __post_init__(self) -> None:
        problems = [
            (f"polarity[{i}]", p, "expected 1 or -1")
            for i, p in enumerate(self.polarity)
            if p not in (1, -1)
        ]
        if problems:
            raise CrossFieldError(*problems)


@dataclass(frozen=True)
class LoopConfig:
    """The cyclic loop: rate and real-time set-up of the loop process."""

    rate_hz: float = num(1000.0, ge=100.0, le=5000.0, unit="Hz")
    rt_priority: int = num(80, ge=1, le=99)
    cpu: int | None = num(
        None, ge=0, le=255,
        why="a CPU number of a rig PC, documented range 0-255; the loop process warns (or with "
        "require_realtime refuses) when this machine lacks it",
    )  # fmt: skip
    require_realtime: bool = False
    spin_s: float = num(300e-6, ge=0.0, le=1e-3, unit="s", doc="busy-wait before each deadline")
    overrun_fault_ms: float = num(10.0, gt=0.0, le=1000.0, unit="ms", doc="late this long: fault")
    companion_timeout_ms: float = num(
        20.0, ge=10.0, le=1000.0, unit="ms",
        doc="no pulse of the companion for this long (the loop's own ticks): COMPANION_SILENT",
        why="the companion's pulse beats every 2 ms, so under 10 ms one late beat would trip; "
        "over a second a killed companion's valves would move on for that long",
    )  # fmt: skip

    def __post_init__(self) -> None:
        # A spin of half the period or more leaves the loop no sleep: RT throttling stops it.
        half_s = 0.5 / self.rate_hz
        if self.spin_s > half_s:
            raise CrossFieldError(
                (
                    "spin_s",
                    self.spin_s,
                    f"at most half the period at {self.rate_hz:g} Hz: set loop.spin_s to "
                    f"{half_s:g} or less",
                )
            )

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class MotionLimits:
    """What a trajectory may ask of the legs (PAPER §2–3 feasibility)."""

    extend_speed_max_m_s: float = num(0.100, gt=0.0, le=1.0, unit="m/s")
    retract_speed_max_m_s: float = num(0.190, gt=0.0, le=1.0, unit="m/s")
    condition_max: float = num(
        60.0, gt=1.0, le=1000.0, doc="Jacobian condition number bound",
        why="beyond 1000 a micrometre of leg error is a millimetre of pose error: a rig that "
        "close to a singular pose cannot be controlled",
    )  # fmt: skip
    ramp_speed_m_s: float = num(0.020, gt=0.0, le=0.1, unit="m/s", doc="engage/park ramp")
    halt_decel_m_s2: float = num(
        1.0, gt=0.0, le=50.0, unit="m/s²", doc="peak deceleration of a smooth halt (ring)"
    )
    accel_max_m_s2: float = num(
        2.0, gt=0.0, le=50.0, unit="m/s²",
        doc="peak leg acceleration of the shaped reference (the setpoint slot: the stream)",
        why="the loop holds the reference's speed and acceleration to these limits whatever a "
        "setpoint asks, and it stops on a halted stream's last pose without overshoot",
    )  # fmt: skip
    approach_time_s: float = num(
        0.05, ge=0.0, le=1.0, unit="s",
        doc="time constant of the exponential last part of a shaped approach (0: time-optimal)",
        why="the law's prefilter leads y_m by filtered ṙ and r̈; a reference that stops with an "
        "acceleration step (time-optimal) makes y_m pass it by up to 1 mm from 77 mm/s; 50 ms "
        "keeps y_m from passing it, at 50 ms of lag while following",
    )  # fmt: skip
    preview_s: float | None = num(
        None, ge=0.0, le=0.5, unit="s",
        doc="a built-in motion reaches the law with its exact ṙ, r̈ and this window of preview "
        "(controller/loop/preview.py; null: the law differentiates r through its filters)",
        why="the lead is built over the window before the motion outruns the valve: beyond "
        "0.5 s it would start a leg moving half a second before its motion does",
    )  # fmt: skip
    preview_speed_ratio: float = num(
        0.9, gt=0.0, le=1.0,
        doc="the preview leads what a motion asks beyond this share of the speed limits: the "
        "speed a leg reaches at full valve under its load",
        why="a leg that reaches less than the limit lags where the motion asks more; counted "
        "from a lower speed, the lead grows with the share (docs/control.md, the sweep)",
    )  # fmt: skip


def _loopback(address: str) -> bool:
    ip = ipaddress.ip_address(address)
    return ip.is_loopback or bool(getattr(ip, "ipv4_mapped", None) and ip.ipv4_mapped.is_loopback)


@dataclass(frozen=True)
class StreamConfig:
    """Setpoint streaming from a host simulator over UDP (docs/protocol.md).

    ``allow``: source addresses whose frames are taken (empty: any); ``timeout_s``: no valid
    frame for this long halts the stream; ``max_age_s``: a frame that spent longer than this
    in transit (beyond the fastest one seen) is stale. The speed limits default to
    ``motion.*_speed_max_m_s`` (null); lower ones make the stream gentler than motions.
    """

    bind_address: str = "127.0.0.1"
    port: int = num(7410, ge=0, le=65535, doc="UDP port (0: any free port, for tests)")
    allow: tuple[str, ...] = ()
    timeout_s: float = num(0.1, ge=0.005, le=10.0, unit="s")
    max_age_s: float = num(0.05, gt=0.0, le=10.0, unit="s")
    extend_speed_max_m_s: float | None = num(None, gt=0.0, le=1.0, unit="m/s")
    retract_speed_max_m_s: float | None = num(None, gt=0.0, le=1.0, unit="m/s")
    accel_max_m_s2: float | None = num(
        None, gt=0.0, le=50.0, unit="m/s²", doc="null: motion.accel_max_m_s2"
    )
    jitter_s: float = num(
        0.005, ge=0.0, le=1.0, unit="s",
        doc="receive-time jitter the speed check allows between two frames",
    )  # fmt: skip
    key_file: str | None = field(
        default=None,
        metadata={"doc": "HMAC-SHA256 key (hex), owned by the service user, mode 0600; "
                  "required unless bind_address is a loopback address"},
    )  # fmt: skip

    def __post_init__(self) -> None:
        problems = []
        for key, text in (("bind_address", self.bind_address),
                          *((f"allow[{i}]", a) for i, a in enumerate(self.allow))):  # fmt: skip
            try:
                ipaddress.ip_address(text)
            except ValueError:
                problems.append((key, text, "expected an IPv4 or IPv6 address, e.g. 127.0.0.1"))
        if not problems and self.key_file is None and not _loopback(self.bind_address):
            problems.append(("key_file", None,
                             f"a key file: stream.bind_address {self.bind_address} listens "
                             "beyond loopback, where anyone on the network could send "
                             "setpoints; set stream.key_file to a HMAC-SHA256 key "
                             "(openssl rand -hex 32 > FILE; chmod 600 FILE), or bind "
                             "127.0.0.1"))  # fmt: skip
        if self.key_file is not None and not self.key_file.strip():
            problems.append(("key_file", self.key_file, "a file path, or null"))
        if problems:
            raise CrossFieldError(*problems)


@dataclass(frozen=True)
class SafetyConfig:
    """Thresholds of the safety supervisor (faults latch)."""

    sensor_valid_v: tuple[float, float] = field(
        default=(0.05, 9.95),
        metadata={"unit": "V", "doc": "strictly inside sensors.full_scale_v (checked at load)"},
    )
    max_jump_m: float = num(
        0.002, gt=0.0, le=0.02, unit="m",
        doc="largest plausible change per loop period (after a stall or a lost CAN frame, "
        "per period since the channel's last sample)",
        why="20 mm in one tick is 2 m/s even at 100 Hz, ten times what a valve delivers; a "
        "larger bound would let a sensor glitch pass",
    )  # fmt: skip
    tracking_error_max_m: float = num(
        0.010, gt=0.0, le=0.05, unit="m",
        why="a leg that runs away must fault within a fifth of its ±140 mm stroke, before the "
        "end stop",
    )  # fmt: skip
    follow_tolerance_v: float = num(
        0.01, gt=0.0, le=0.5, unit="V",
        doc="two sensor readings this close read the same conversion (a wire following "
        "another channel, controller/loop/follow.py)",
        why="a floating input reads the multiplexer's previous channel within a few counts "
        "(2.4 mV a count on the 12-bit card over 10 V); wider, two working sensors at rest "
        "would coincide more often",
    )  # fmt: skip
    follow_separation_m: float = num(
        0.003, gt=0.0, le=0.05, unit="m",
        doc="two legs commanded this far apart that read alike latch SENSOR_FOLLOWS",
        why="a working pair reads that far apart less its tracking errors (under 1 mm in the "
        "demo on the emulated cards); under tracking_error_max_m (checked at load), so a "
        "follower is named before its blind leg's error latches TRACKING_ERROR",
    )  # fmt: skip
    follow_travel_m: float = num(
        0.0015, gt=0.0, le=0.05, unit="m",
        doc="how far the two readings must move together before SENSOR_FOLLOWS latches",
        why="a moving leg crossing a still (jammed) one reads alike for at most twice "
        "follow_tolerance_v of travel (0.56 mm on the example rigs): this must exceed it",
    )  # fmt: skip
    hold_bias_max_v: float = num(
        1.0, gt=0.0, le=10.0, unit="V",
        doc="mean valve command while holding that warns (drifting null, leaking seal)",
    )  # fmt: skip
    hold_bias_time_s: float = num(2.0, ge=0.1, le=60.0, unit="s", doc="averaging time")
    leg_force_max_n: float = num(
        12000.0, gt=0.0, le=1e6, unit="N",
        doc="a leg's |A1·P1 − A2·P2| from its pressure transducers over this latches LEG_FORCE",
        why="the legs' structural load: under the 13.7 kN stall force, so a leg pushing on a "
        "jam, a stop or a docking contact beyond its rating is caught; the docking rig's "
        "static leg load is 2.4 kN",
    )  # fmt: skip
    oscillation_s: float = num(
        0.75, ge=0.05, le=10.0, unit="s",
        doc="a leg's valve command oscillating in the band this long latches OSCILLATION",
        why="a limit cycle hammers the valve and the structure; the 9.5 Hz one of issue 28 must "
        "latch within 1 s, while a step's ring (under 0.3 s) must not, nor a cycle the law's "
        "margin back-off quenches (fuzzy_mrac.margin_*)",
    )  # fmt: skip
    oscillation_band_hz: float = num(
        5.0, ge=0.5, le=100.0, unit="Hz",
        doc="the supervisor's high-pass on the valve command: what is faster is not motion",
        why="the built-in motions reach 2 Hz; the valve and delay limit cycles are 8-15 Hz",
    )  # fmt: skip
    oscillation_amplitude_v: float = num(
        2.0, gt=0.0, le=20.0, unit="V",
        doc="a sign change of the band's valve command counts past ±this (noise dither does not)",
    )  # fmt: skip
    oscillation_rms_v: float = num(
        4.0, gt=0.0, le=20.0, unit="V", doc="the band's valve RMS (over 0.1 s) that is oscillating"
    )  # fmt: skip
    drift_speed_m_s: float = num(
        0.002, gt=0.0, le=0.1, unit="m/s",
        doc="a leg moving away from its bottom stop faster than this with the valves null, "
        "for drift_time_s, is reported (LEG_DRIFT event: a drifted null, a stuck spool)",
        why="with the valves null nothing should lift a leg: 2 mm/s is a null shift of ~0.3 V "
        "against the docking rig's load; at rest the sensor noise reads 0.17 mm/s at most "
        "(0.42 on 12-bit cards, 0.81 at 5x the noise), and never for drift_time_s",
    )  # fmt: skip
    drift_sink_speed_m_s: float = num(
        0.005, gt=0.0, le=0.1, unit="m/s",
        doc="the same towards the bottom stop (the side stroke.park_m is on): a rig sinks "
        "there under its load through the cylinders' leakage, which is not reported",
        why="the docking rig sinks 0.65-0.84 mm/s onto its bottom stops (config/sim.yaml); "
        "six times that is a leak or a valve, not the seals",
    )  # fmt: skip
    drift_fault_speed_m_s: float = num(
        0.02, gt=0.0, le=1.0, unit="m/s",
        doc="a leg heading for a stop faster than this with the valves null, for "
        "drift_time_s, latches LEG_DRIFT (valves already null; acknowledged at rest)",
        why="a fifth of full valve speed (~2 V of null shift or a stuck spool): the leg "
        "reaches its stop at speed within seconds, and nothing should engage before the "
        "operator has looked; over drift_speed_m_s and drift_sink_speed_m_s (checked at load)",
    )  # fmt: skip
    drift_time_s: float = num(
        0.5, ge=0.05, le=10.0, unit="s",
        doc="how long a leg must stay over a drift speed to be reported (or to latch)",
        why="an e-stop at 150 mm/s leaves the legs over 2 mm/s for 0.25 s as they stop "
        "(config/sim.yaml), which must not be reported",
    )  # fmt: skip
    park_timeout_s: float = num(
        30.0, gt=0.0, lt=PARK_TIMEOUT_MAX_S, unit="s",
        why="the unit's TimeoutStopSec=45s must exceed it by 5 s, or systemd kills the loop "
        "mid-park",
    )  # fmt: skip


@dataclass(frozen=True)
class ReferenceModel:
    """Gm(s) = ωn² / (s² + 2ζωn·s + ωn²) (PAPER §4)."""

    wn_rad_s: float = num(15.0, gt=0.0, le=1000.0, unit="rad/s")
    zeta: float = num(1.0, gt=0.0, le=10.0)


ADAPTIVE_SLOTS_PER_LEG = 7
"""Adaptive parameters a leg that the telemetry carries (a law may use fewer: zeros)."""
N_ADAPTIVE = ADAPTIVE_SLOTS_PER_LEG * N_CHANNELS


@dataclass(frozen=True)
class ControllerConfig:
    """Which law runs and the gains of every registered law (``controller.law.registry``).

    ``gains``: law name → one channel's gains record (the law's own ``Params``), as the rig
    file's ``controller.<name>`` gives them; ``channel_overrides``: channel (1–6) → law name
    → keys replaced for that channel; ``channel_gains``: law name → the six resolved records.
    ``config.controller.<name>`` reads a law's gains as the rig file spells them.
    ``adaptation``: six legs' seeds of law ``adaptation_law``'s adaptive parameters (an
    adaptation file, ``stewartd run --load-adaptation``; None: the gains' own seeds).
    Built by :func:`controller.config.load.load`, which knows the laws.
    """

    law: str = "fuzzy_mrac"
    reference_model: ReferenceModel = field(default_factory=ReferenceModel)
    gains: Mapping[str, Any] = field(default_factory=dict)
    channel_overrides: Mapping[int, Mapping[str, Mapping[str, Any]]] = field(default_factory=dict)
    fuzzy_tables: str | None = None
    adaptation_law: str | None = None
    adaptation: tuple[Any, ...] | None = None
    channel_gains: Mapping[str, tuple[Any, ...]] = field(init=False)

    def __post_init__(self) -> None:
        problems: list[tuple[str, Any, str]] = []
        if self.law not in self.gains:
            allowed = "expected one of " + ", ".join(map(repr, self.gains))
            problems.append(("law", self.law, allowed))
        for ch, over in self.channel_overrides.items():
            if ch not in range(1, N_CHANNELS + 1):
                problems.append((f"channel_overrides.{ch}", ch, "channel numbers are 1 to 6"))
            for name in over:
                if name not in self.gains:
                    allowed = "unknown law; allowed: " + ", ".join(self.gains)
                    problems.append((f"channel_overrides.{ch}.{name}", ABSENT, allowed))
        resolved = {
            name: tuple(
                _override(base, self.channel_overrides.get(ch, {}).get(name, {}),
                          f"channel_overrides.{ch}.{name}", problems)
                for ch in range(1, N_CHANNELS + 1)
            )
            for name, base in self.gains.items()
        }  # fmt: skip
        if problems:
            raise CrossFieldError(*problems)
        object.__setattr__(self, "channel_gains", resolved)

    def __getattr__(self, name: str) -> Any:
        gains = self.__dict__.get("gains", {})
        if name in gains:
            return gains[name]
        raise AttributeError(name)


def _override(base: Any, extra: Mapping[str, Any], path: str, problems: list) -> Any:
    """``base`` with the keys of ``extra`` replaced, validated as the same schema."""
    if not extra:
        return base
    try:
        return parse(type(base), {**base.__dict__, **extra}, path)
    except SchemaError as exc:
        problems.extend((p.path, p.value, p.allowed) for p in exc.problems)
        return base


@dataclass(frozen=True)
class ConsoleConfig:
    """The browser console (``stewartd console``): where it listens and who may use it.

    It binds to a loopback address unless a ``token`` is given; with a token, every HTTP and
    WebSocket request must carry it.
    """

    host: str = "127.0.0.1"
    port: int = num(8140, ge=1, le=65535)
    token: str | None = None

    def __post_init__(self) -> None:
        if self.token is not None and len(self.token) < 16:
            allowed = "expected at least 16 characters (e.g. `openssl rand -hex 16`)"
            raise CrossFieldError(("token", "<hidden>", allowed))
        if self.token is None and not is_loopback(self.host):
            allowed = "a non-loopback host needs console.token (required on every request)"
            raise CrossFieldError(("host", self.host, allowed))


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and any loopback IP address (127.0.0.0/8, ::1)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class OperatorConfig:
    """The operator's interfaces of the companion: the command socket and recordings.

    ``socket_path`` None: ``/run/stewartd/control.sock`` under systemd, else
    ``$XDG_RUNTIME_DIR/stewartd/control.sock`` or ``/tmp/stewartd-$UID/control.sock``
    (:mod:`controller.companion.paths`). ``socket_mode`` is the file mode (YAML 1.1 octal ``0660``,
    or the decimal 432). Peers must be root, the daemon's own user, or in ``socket_group``; when
    that group does not exist only root and the daemon's user may connect. ``motion_dir`` and
    ``record_dir`` (None: under the state directory, :mod:`controller.companion.files`) are the
    only places a socket client's ``play`` and ``record start`` may name.
    """

    socket_path: str | None = None
    socket_mode: int = num(0o660, ge=0, le=0o777, doc="permission bits of the socket file")
    socket_group: str = "stewartd"
    max_clients: int = num(32, ge=1, le=1024, doc="connections served at once; more: busy")
    max_line_bytes: int = num(65536, ge=1024, le=1 << 20, unit="B", doc="longest request")
    subscribe_rate_max_hz: float = num(100.0, gt=0.0, le=1000.0, unit="Hz")
    max_clients_per_uid: int = num(8, ge=1, le=1024, doc="connections of one user at once")
    idle_timeout_s: float = num(300.0, gt=0.0, le=86400.0, unit="s", doc="silent client: closed")
    motion_dir: str | None = None
    record_dir: str | None = None


@dataclass(frozen=True)
class HalConfig:
    """Which backend drives the rig; its parameters live under a key of the same name."""

    backend: str = "sim"
    params: Any = None


@dataclass(frozen=True)
class PressureSensors:
    """Chamber pressure transducers (``pressure``): none unless ``transducers`` is true.

    With them each tick reads 12 pressures (Pa, gauge: the cap side of legs 1–6, then the
    rod side) and the supervisor computes each leg's force A1·P1 − A2·P2 (N, > 0 extends)
    against ``safety.leg_force_max_n``. The backend maps its own channels (the simulated rig
    reports its chambers)."""

    transducers: bool = False
    cap_area_m2: float = num(1.96e-3, gt=0.0, le=1.0, unit="m²", doc="piston area A1")
    rod_area_m2: float = num(1.00e-3, gt=0.0, le=1.0, unit="m²", doc="annulus area A2")
    feedback_v_per_n: float = num(
        0.0, ge=0.0, le=0.1, unit="V/N",
        doc="dynamic pressure feedback into every law's command (controller/law/"
        "pressure_feedback.py; 0: none; needs transducers)",
    )  # fmt: skip
    feedback_highpass_hz: float = num(
        1.0, gt=0.0, le=100.0, unit="Hz", doc="the feedback's high-pass: static loads pass by"
    )
    feedback_dead_volume_m3: float = num(
        0.0, ge=0.0, le=0.1, unit="m³",
        doc="each chamber's volume at its stop: > 0 schedules the feedback gain with stroke "
        "by the oil stiffness, k(0)/k(y) (0: one gain everywhere)",
    )  # fmt: skip

    def __post_init__(self) -> None:
        if self.feedback_v_per_n > 0.0 and not self.transducers:
            raise CrossFieldError(("feedback_v_per_n", self.feedback_v_per_n,
                                   "pressure feedback needs transducers: true"))  # fmt: skip


@dataclass(frozen=True)
class CommissionConfig:
    """``commission:``: the reduced limits and the test set-up of ``stewartd commission``.

    While commissioning, one leg moves at a time with these limits in place of the rig's
    (the valve limit, the stroke window as the soft limit, the speed); the others hold at
    home. ``confirm_positions_m``: the two strokes at which the sensors' scale and offset
    are checked against a length the operator measures (a gauge or a tape at the leg);
    ``gauge_resolution_m``: what that measurement resolves. ``valve_bandwidth_hz`` and
    ``valve_damping``: the valve's data-sheet small-signal response (the −90° frequency),
    which the I/O delay is separated from; ``area_ratio``: the cylinder's, which the valve's
    null is separated from the seal friction with.
    """

    valve_limit_v: float = num(
        8.0, gt=0.0, le=10.0, unit="V", doc="valve command limit while commissioning",
        why="enough to overcome twice the default seal friction on the rod side and reach "
        "the test speeds against the held legs' friction, little enough that a wrong "
        "polarity stays slow",
    )  # fmt: skip
    stroke_window_m: float = num(
        0.100, gt=0.0, le=1.0, unit="m", doc="±stroke about mid-stroke a test may use",
        why="the gain test's levels run from rest at one end for 16 s at 4-9 mm/s: on a leg "
        "that drags the platform through its leakage (a 3 s lag retracting) the speed is "
        "steady to 1 % only after ~10 s",
    )  # fmt: skip
    speed_max_m_s: float = num(0.060, gt=0.0, le=1.0, unit="m/s", doc="fastest test motion")
    move_speed_m_s: float = num(
        0.010, gt=0.0, le=0.1, unit="m/s", doc="moves between tests, under the law"
    )
    confirm_positions_m: tuple[float, float] = (-0.020, 0.020)
    gauge_resolution_m: float = num(1e-5, gt=0.0, le=1e-3, unit="m")
    valve_bandwidth_hz: float = num(40.0, gt=0.0, le=1000.0, unit="Hz", doc="data sheet")
    valve_damping: float = num(0.7, gt=0.0, le=5.0, doc="data sheet")
    area_ratio: float = num(
        0.5102, gt=0.0, le=1.0, doc="rod-side over cap-side piston area (cylinder data sheet)",
        why="seal friction costs each direction's command in this ratio: with it the two ramps "
        "separate the valve's null from the friction",
    )  # fmt: skip

    def __post_init__(self) -> None:
        problems = []
        lo, hi = self.confirm_positions_m
        if not hi - lo >= 0.010:
            problems.append(("confirm_positions_m", [lo, hi],
                             "expected [low, high] at least 10 mm apart"))  # fmt: skip
        if max(abs(lo), abs(hi)) > self.stroke_window_m:
            allowed = f"must lie within ±stroke_window_m ({self.stroke_window_m:g} m)"
            problems.append(("confirm_positions_m", [lo, hi], allowed))
        if problems:
            raise CrossFieldError(*problems)


@dataclass(frozen=True)
class RigConfig:
    """Everything that describes one rig. Built only by :func:`load`."""

    name: str
    geometry: Geometry
    stroke: Stroke
    sensors: SensorCalibration
    valves: ValveCalibration
    loop: LoopConfig
    motion: MotionLimits
    safety: SafetyConfig
    controller: ControllerConfig
    hal: HalConfig
    fuzzy_tables: FuzzyTables
    console: ConsoleConfig = field(default_factory=ConsoleConfig)
    operator: OperatorConfig = field(default_factory=OperatorConfig)
    source: str = "<string>"
    stream: StreamConfig = field(default_factory=StreamConfig)
    pressure: PressureSensors = field(default_factory=PressureSensors)
    commission: CommissionConfig = field(default_factory=CommissionConfig)


@dataclass(frozen=True)
class _RigFile:
    geometry: Geometry
    name: str = "unnamed rig"
    stroke: Stroke = field(default_factory=Stroke)
    sensors: SensorCalibration = field(default_factory=SensorCalibration)
    valves: ValveCalibration = field(default_factory=ValveCalibration)
    loop: LoopConfig = field(default_factory=LoopConfig)
    motion: MotionLimits = field(default_factory=MotionLimits)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    console: ConsoleConfig = field(default_factory=ConsoleConfig)
    operator: OperatorConfig = field(default_factory=OperatorConfig)
    stream: StreamConfig = field(default_factory=StreamConfig)
    pressure: PressureSensors = field(default_factory=PressureSensors)
    commission: CommissionConfig = field(default_factory=CommissionConfig)
