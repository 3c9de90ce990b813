"""What the loop process and its companion say to each other: the shared vocabulary.

States, fault codes, commands (companion → loop), events (loop → companion) with the meaning
of their fields, reject reasons, setpoint modes and the telemetry row's columns. The region
that carries them is :mod:`controller.ipc.region`; this module has no state and no I/O.
"""

from __future__ import annotations

from enum import IntEnum

from controller.config.records import ADAPTIVE_SLOTS_PER_LEG


class LoopState(IntEnum):
    OFF = 0
    READY = 1
    ENGAGING = 2
    ENGAGED = 3
    PARKING = 4
    FAULT = 5
    EXITED = 6
    COMMISSIONING = 7  # the daemon's, never published by the loop (companion/commissioning.py)


class LoopExit(IntEnum):
    """Exit codes of the loop process (also stored in the region's exit word)."""

    OK = 0  # shut down on request (parked, or already at rest / in FAULT), valves null
    ERROR = 1  # unexpected exception; valves nulled
    CONFIG = 2  # the configuration could not be used (bad fuzzy tables, law)
    BACKEND = 3  # the backend could not be opened or enabled
    PARK_TIMEOUT = 4  # park did not finish within safety.park_timeout_s; valves nulled
    REALTIME = 5  # loop.require_realtime and a real-time step was refused
    PARENT_DIED = 6  # the companion vanished; e-stopped (valves null at once) and left


PARENT_CHECK_S = 0.005
"""How often the loop looks for its companion (its parent and its pulse word,
:mod:`controller.loop.parent`): well inside the CAN output nodes' heartbeat consumer time
(30 ms by default), so a dead companion's valves are null before the devices' own guard
would have to act."""


class FaultCode(IntEnum):
    NONE = 0
    SENSOR_RANGE = 1  # sensor voltage outside safety.sensor_valid_v (wire break, short)
    SENSOR_JUMP = 2  # change per tick above safety.max_jump_m
    HARD_LIMIT = 3  # a leg beyond ±stroke.hard_limit_m
    TRACKING_ERROR = 4  # |tracked − y| above safety.tracking_error_max_m (y_m; r for pid)
    HAL_READ = 5
    HAL_WRITE = 6
    OVERRUN = 7  # behind the deadline schedule for loop.overrun_fault_ms (value: s)
    LOOP_DIED = 8  # reported by the companion
    ESTOP = 9  # operator e-stop
    KINEMATICS = 10  # setpoint pose not reachable / non-finite leg outputs
    SHUTDOWN_TIMEOUT = 11  # park did not finish within safety.park_timeout_s
    OSCILLATION = 12  # a leg's valve command oscillating longer than safety.oscillation_s
    LEG_FORCE = 13  # |A1·P1 − A2·P2| of a leg over safety.leg_force_max_n (pressure transducers)
    SENSOR_FOLLOWS = 14  # a leg's reading follows another's (value: that leg, 1-6): a broken wire
    COMPANION_SILENT = 15  # no pulse of the companion for loop.companion_timeout_ms (value: s)
    LEG_DRIFT = 16  # a leg heading for a stop with the valves null (value: its speed, m/s)


FAULT_MESSAGES: dict[int, str] = {
    FaultCode.NONE: "no fault",
    FaultCode.SENSOR_RANGE: "sensor voltage out of range (wire break or sensor fault)",
    FaultCode.SENSOR_JUMP: "implausible sensor jump between two ticks",
    FaultCode.HARD_LIMIT: "leg beyond the hard stroke limit",
    FaultCode.TRACKING_ERROR: "tracking error over its limit",
    FaultCode.HAL_READ: "HAL read failed",
    FaultCode.HAL_WRITE: "HAL write failed",
    FaultCode.OVERRUN: "behind the deadline schedule too long",
    FaultCode.LOOP_DIED: "loop process died",
    FaultCode.ESTOP: "operator e-stop",
    FaultCode.KINEMATICS: "inverse kinematics failed (setpoint unreachable or not finite)",
    FaultCode.SHUTDOWN_TIMEOUT: "park did not finish within the shutdown timeout",
    FaultCode.OSCILLATION: "sustained oscillation of a leg's valve command (a limit cycle)",
    FaultCode.LEG_FORCE: "a leg's force from its chamber pressures over its limit",
    FaultCode.SENSOR_FOLLOWS: (
        "a sensor reads what another channel reads while their legs are commanded apart "
        "(a broken wire following the multiplexer)"
    ),
    FaultCode.COMPANION_SILENT: (
        "the companion's pulse stopped (killed or stopped: nobody could e-stop); valves null"
    ),
    FaultCode.LEG_DRIFT: (
        "a leg runs towards a stop with the valves null (a drifted null, a stuck spool, a leak)"
    ),
}


class Command(IntEnum):
    NONE = 0
    ENGAGE = 1
    PARK = 2
    ESTOP = 3
    ACK = 4
    PLAY = 5  # arg: index into controller.rig.motions.MOTION_NAMES
    STOP_MOTION = 6
    SHUTDOWN = 7  # park, null, exit
    PLAY_BUFFER = 8  # arg: ring index of the first sample (the trajectory ring, ipc.region)
    HOME = 9  # ENGAGED: blend to home from wherever the reference is (a motion: as STOP_MOTION)


class EventCode(IntEnum):
    STATE = 1  # a = new LoopState, b = previous LoopState
    FAULT = 2  # a = FaultCode, b = channel 1–6 or 0, value = offending value (SI)
    OVERRUN = 3  # a = consecutive overruns, b = deadlines skipped, value = lateness (s)
    MOTION_DONE = 4  # a = motion index (BUFFER_MOTION: the ring, HOME_MOTION), b = BufferEnd
    MOTION_STARTED = 5  # a = motion index, value = duration (s; the ring: blend-in time)
    REJECTED = 6  # a = Command, b = Reject reason, value = command arg
    FAULT_CLEARED = 7  # a = FaultCode that was acknowledged
    LOOP_STARTED = 8  # a = 1 if real-time set-up complete, value = period (s)
    LOOP_EXIT = 9  # a = exit code
    SHUTDOWN_TIMEOUT = 10  # value = seconds spent parking
    BUFFER_HALT = 11  # ring playback halting: a = BufferEnd, b = samples played, value = halt (s)
    VALVE_BIAS = 12  # warning, not a fault: a = leg 1–6, b = 1 raised / 0 cleared, value = mean (V)
    LEG_DRIFT = 13  # warning, valves null: a = leg 1–6, b = where (µm), value = speed (m/s)
    LEG_DRIFT_ENDED = 14  # stopped, or the law drives: a = leg, b = where (µm), value = travel (m)


class BufferEnd(IntEnum):
    """Why a motion ended (EventCode.MOTION_DONE's b): built-in, ring playback or home."""

    END = 0  # played to its end (a built-in motion at home, a file at rest, home reached)
    STOPPED = 1  # STOP_MOTION or HOME: blended to home
    STARVED = 2  # the ring ran dry before the end: decelerated to rest
    ABORTED = 3  # PARK or SHUTDOWN took over
    FAULT = 4  # a fault latched (valves null)


BUFFER_MOTION = 1000  # the motion index (event a, telemetry column) of ring playback
HOME_MOTION = 1001  # the motion index of the blend to home (HOME, or STOP from the stream)


class Reject(IntEnum):
    WRONG_STATE = 1  # command not allowed in the current state
    CAUSE_PRESENT = 2  # ACK refused: the fault's cause is still there
    BAD_ARG = 3  # e.g. unknown motion index


ADAPTIVE_COLUMNS = (
    "kff_extend", "kff_retract", "bias1", "bias2", "bias3", "friction_ext", "friction_ret"
)  # fmt: skip
"""The telemetry's adaptive slots of a leg, named as the default law's (``fuzzy_mrac``)
parameters: recordings keep one header whichever law ran; a law's own names are the status
reply's ``adaptive`` keys (:attr:`controller.law.base.Law.adaptive_names`)."""
TELEMETRY_COLUMNS: tuple[str, ...] = (
    "t_s",  # loop time since start (s; simulated time in lockstep)
    "tick",
    "state",  # LoopState
    "fault",  # FaultCode
    "motion",  # motion index playing, or -1
    "wake_latency_s",
    "compute_s",  # tick compute, excluding the plant model
    *(f"r_m{n}" for n in range(1, 7)),  # leg reference after soft-stroke limiting (m)
    *(f"y_m{n}" for n in range(1, 7)),  # measured leg output (m)
    *(f"ym_m{n}" for n in range(1, 7)),  # reference-model output (m)
    *(f"u_v{n}" for n in range(1, 7)),  # valve command after the safety clamp (V)
    # the law's adaptive parameters per leg (0 for paper and pid), named as the default law's
    *(f"{name}_{n}" for n in range(1, 7) for name in ADAPTIVE_COLUMNS),
    # Simulated rig only (NaN on hardware): the plant's true stroke and load force.
    *(f"true_stroke_m{n}" for n in range(1, 7)),  # y without sensor noise/quantisation (m)
    *(f"load_force_n{n}" for n in range(1, 7)),  # load force F_l on each leg (N)
)
N_COLUMNS = len(TELEMETRY_COLUMNS)
COL_T, COL_TICK, COL_STATE, COL_FAULT, COL_MOTION, COL_WAKE, COL_COMPUTE = range(7)
COL_R, COL_Y, COL_YM, COL_U, COL_ADAPT = 7, 13, 19, 25, 31
N_ADAPT_PER_LEG = ADAPTIVE_SLOTS_PER_LEG
COL_TRUE_STROKE = TELEMETRY_COLUMNS.index("true_stroke_m1")
COL_LOAD_FORCE = TELEMETRY_COLUMNS.index("load_force_n1")


class SetpointMode(IntEnum):
    NONE = -1
    POSE = 1
    LEGS = 2


HAL_NOTE_LEVELS = ("info", "warning")


def hal_note_line(level: str, text: str) -> str:
    """A backend's note (``Backend.notes``) as one line of the region's message area."""
    return f"hal {level}: {text}"


KERNELS_PREFIX = "loop kernels: "


def kernels_line(forms: dict[str, str]) -> str:
    """The form each loop kernel runs (``{"checks": "compiled", ...}``) as one message line."""
    return KERNELS_PREFIX + ", ".join(f"{name} {form}" for name, form in forms.items())


def parse_kernels(line: str) -> dict[str, str] | None:
    """The forms of a line made by :func:`kernels_line`, else None."""
    if not line.startswith(KERNELS_PREFIX):
        return None
    pairs = (item.rpartition(" ") for item in line.removeprefix(KERNELS_PREFIX).split(", "))
    return {name: form for name, _, form in pairs}


def parse_hal_note(line: str) -> tuple[str, str] | None:
    """(level, text) of a line made by :func:`hal_note_line`, else None."""
    head, sep, text = line.partition(": ")
    kind, _, level = head.partition(" ")
    if sep and kind == "hal" and level in HAL_NOTE_LEVELS:
        return level, text
    return None


def fault_message(code: int) -> str:
    """Human text for a FaultCode number (unknown codes are named, not raised)."""
    return FAULT_MESSAGES.get(code, f"unknown fault code {code}")


__all__ = [
    "BUFFER_MOTION",
    "COL_ADAPT",
    "COL_COMPUTE",
    "COL_FAULT",
    "COL_LOAD_FORCE",
    "COL_MOTION",
    "COL_R",
    "COL_STATE",
    "COL_T",
    "COL_TICK",
    "COL_TRUE_STROKE",
    "COL_U",
    "COL_WAKE",
    "COL_Y",
    "COL_YM",
    "FAULT_MESSAGES",
    "HOME_MOTION",
    "KERNELS_PREFIX",
    "N_ADAPT_PER_LEG",
    "N_COLUMNS",
    "PARENT_CHECK_S",
    "TELEMETRY_COLUMNS",
    "BufferEnd",
    "Command",
    "EventCode",
    "FaultCode",
    "LoopExit",
    "LoopState",
    "Reject",
    "SetpointMode",
    "fault_message",
    "hal_note_line",
    "kernels_line",
    "parse_hal_note",
    "parse_kernels",
]
