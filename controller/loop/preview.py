"""A built-in motion seen ahead: the law's reference with its exact derivatives, and a preview.

A built-in motion (:mod:`controller.rig.motions`, a bench's reference) is a function of time,
so the law need not differentiate it through low-passes, which lag (a 10 Hz low-pass on r̈ is
11° late at 2 Hz: y_m swung ±11.6 mm for r's ±10 mm): :class:`MotionPreview` samples it ahead
of the loop, in leg space (a pose motion through the inverse kinematics), and gives the law,
per tick k (T the period, r_j the motion at tick j):

    r*_k = clip±soft(r_k + λ_k),   λ_k = κ·T·Σ_{j=k+1}^{k+W} x_j   (the preview's lead)
    ṙ*_k = (r*_{k+1} − r*_{k−1}) / 2T,   r̈*_k = (r*_{k+1} − 2·r*_k + r*_{k−1}) / T²

with x_j the excess of the motion's speed s_j = (r_j − r_{j−1})/T over what a leg reaches at
full valve: s_j − v_ext above v_ext, s_j + v_ret below −v_ret, 0 between, with v_ext, v_ret
``motion.preview_speed_ratio`` times ``motion.extend_speed_max_m_s``,
``retract_speed_max_m_s`` (under the payload a leg reaches less than the limit a motion may
ask: the docking rig's legs 0.0955 m/s at 10 V in the yaw, against 0.100); and 0 beyond twice
the limits (a jump: a step motion is a step, not a motion, as the law's clip₂ has it).
W = ``motion.preview_s``/T ticks, κ = :data:`SHARE`.

Why the lead: where a motion outruns the valve, a leg at full valve falls behind by the area
E = T·Σx of the excess, whatever a causal law does. Led by half of it (κ = ½) before, over
the W ticks ahead, the leg is E/2 ahead when the stretch starts and E/2 behind when it ends:
the lag is split before and after. Where the motion stays within the valve, x = 0 and r* = r
exactly: the preview changes nothing there (the slow sines, the yaw, the steps). With W = 0
the law gets the motion and its central differences only (exact to O(T²)).

The loop's reference (``Sequencer.r``: the supervisor's checks, the telemetry, ``pid``) stays
r_k; only a law with ``known_reference`` (``fuzzy_mrac``) takes r*. Its y_m follows r*, and
the supervisor's tracking check judges |y − y_m|, what the law tracks.

Cost: one sample (and one IK) a tick, as without it, two a tick while the window fills after
a start; a tick that is not the one after the last (a start, or a skipped deadline) starts the
window again from there (three samples). Real-time safe: lists preallocated at construction.
The trajectory ring (file motions) is written ahead by the companion: :class:`Differences`
gives the law its r with ṙ, r̈ from the next sample, read without taking it (no lead: how far
ahead the ring is written is the companion's fill). The setpoint stream has no preview: its
future is not known (docs/control.md).
"""

from __future__ import annotations

from collections.abc import MutableSequence, Sequence
from typing import TYPE_CHECKING

from hal.schema import N_CHANNELS

if TYPE_CHECKING:
    from controller.rig.motions import Motion
    from hal.kinematics import Kinematics

__all__ = ["SHARE", "Differences", "MotionPreview"]

SHARE = 0.5
"""κ: the share of the motion's excess over the valve that is led in before it (½: the lag
split evenly before and after)."""
CATCH_UP = 2
"""Samples at most a tick while the window fills."""
JUMP_RATIO = 2.0
"""A speed beyond this many times the valve's is a jump, not a motion (the law's clip₂,
``FRAME_TICKS``): no lead for it."""
_CHANNELS = range(N_CHANNELS)


class MotionPreview:
    """One built-in motion sampled ahead of the loop (see the module doc)."""

    def __init__(
        self,
        period_s: float,
        window_s: float,
        speed_max_m_s: tuple[float, float],
        speed_ratio: float,
        soft_limit_m: float,
        kinematics: Kinematics,
    ) -> None:
        self.dt = period_s
        self.inv_dt = 1.0 / period_s
        self.half_inv_dt = 0.5 / period_s
        self.inv_dt2 = 1.0 / (period_s * period_s)
        self.share_dt = SHARE * period_s
        self.window = round(window_s / period_s)
        self.size = self.window + 3
        extend, retract = speed_max_m_s
        self.v_ext, self.v_ret = speed_ratio * extend, speed_ratio * retract
        self.jump_ext, self.jump_ret = JUMP_RATIO * extend, -JUMP_RATIO * retract
        self.soft = soft_limit_m
        self.kin = kinematics
        self.rows = [[0.0] * N_CHANNELS for _ in range(self.size)]
        """r_j in ``rows[j % size]``: the motion at tick j, leg space (m)."""
        self.excess = [[0.0] * N_CHANNELS for _ in range(self.size)]
        """κ·T·x_j in ``excess[j % size]`` (m)."""
        self.lead = [0.0] * N_CHANNELS
        """Σ κ·T·x_j over the window of r*_{k+1}: j in (k+1, hi]."""
        self.nonzero = [0] * N_CHANNELS
        """Per leg, how many of that window's x_j are not 0 (none: the lead is exactly 0)."""
        self.r = [0.0] * N_CHANNELS
        """r*_k (m): the law's reference this tick."""
        self.v = [0.0] * N_CHANNELS
        """ṙ*_k (m/s)."""
        self.a = [0.0] * N_CHANNELS
        """r̈*_k (m/s²)."""
        self._before = [0.0] * N_CHANNELS  # r*_{k−1}
        self._next = [0.0] * N_CHANNELS  # r*_{k+1}
        self._pose = [0.0] * N_CHANNELS
        self.motion: Motion | None = None
        self.k = -2
        self.hi = -2

    def start(self, motion: Motion) -> None:
        """Play ``motion`` from its tick 0 on (the window starts with the next :meth:`step`)."""
        self.motion = motion
        self.k = -2

    def step(self, k: int, out_r: MutableSequence[float]) -> None:
        """Tick ``k`` of the motion: r_k into ``out_r``, r*, ṙ*, r̈* into :attr:`r`, :attr:`v`,
        :attr:`a`. RT safe."""
        if k != self.k + 1:
            self._restart(k)
        else:
            self._advance(k)
        self.k = k
        row = self.rows[k % self.size]
        before, r, after, v, a = self._before, self.r, self._next, self.v, self.a
        hdt, idt2 = self.half_inv_dt, self.inv_dt2
        for n in _CHANNELS:
            out_r[n] = row[n]
            v[n] = (after[n] - before[n]) * hdt
            a[n] = (after[n] - 2.0 * r[n] + before[n]) * idt2

    def _sample(self, j: int) -> None:
        """r_j into its row (a pose motion through the IK), and κ·T·x_j."""
        motion, size = self.motion, self.size
        row = self.rows[j % size]
        if motion.space == "pose":
            motion.sample_into(j * self.dt, self._pose)
            self.kin.leg_outputs_into(self._pose, row)
        else:
            motion.sample_into(j * self.dt, row)
        prev, x = self.rows[(j - 1) % size], self.excess[j % size]
        inv_dt, v_ext, v_ret, share = self.inv_dt, self.v_ext, self.v_ret, self.share_dt
        jump_ext, jump_ret = self.jump_ext, self.jump_ret
        for n in _CHANNELS:
            s = (row[n] - prev[n]) * inv_dt
            if v_ext < s <= jump_ext:
                x[n] = share * (s - v_ext)
            elif jump_ret <= s < -v_ret:
                x[n] = share * (s + v_ret)
            else:
                x[n] = 0.0

    def _restart(self, k: int) -> None:
        """The window from tick ``k``: r_{k−1}, r_k, r_{k+1} sampled, no lead yet."""
        self._sample(k - 1)
        self._sample(k)
        self._sample(k + 1)
        self.hi = k + 1
        size = self.size
        self._before[:] = self.rows[(k - 1) % size]
        self.r[:] = self.rows[k % size]
        self._next[:] = self.rows[(k + 1) % size]
        for n in _CHANNELS:
            self.lead[n] = 0.0
            self.nonzero[n] = 0

    def _advance(self, k: int) -> None:
        """From tick k − 1 to k: sample ahead (at least r_{k+1}), move the window, r*_{k+1}."""
        lead, nonzero, size, excess = self.lead, self.nonzero, self.size, self.excess
        taken = 0
        while self.hi < k + 1 + self.window and (taken < CATCH_UP or self.hi < k + 1):
            self.hi += 1
            self._sample(self.hi)
            x = excess[self.hi % size]
            for n in _CHANNELS:
                if x[n] != 0.0:
                    lead[n] += x[n]
                    nonzero[n] += 1
            taken += 1
        x = excess[(k + 1) % size]  # leaves r*_{k+1}'s window
        row = self.rows[(k + 1) % size]
        before, r, after, soft = self._before, self.r, self._next, self.soft
        for n in _CHANNELS:
            if x[n] != 0.0:
                lead[n] -= x[n]
                nonzero[n] -= 1
                if nonzero[n] == 0:
                    lead[n] = 0.0
            before[n] = r[n]
            r[n] = after[n]
            value = row[n] + lead[n]
            after[n] = soft if value > soft else (-soft if value < -soft else value)


class Differences:
    """One tick's r, ṙ, r̈ from the references one tick before, at and one tick after it
    (central differences, exact to O(T²)): the trajectory ring's, whose next sample is
    written ahead (the sequencer reads it without taking it). RT safe."""

    def __init__(self, period_s: float) -> None:
        self.half_inv_dt = 0.5 / period_s
        self.inv_dt2 = 1.0 / (period_s * period_s)
        self.r = [0.0] * N_CHANNELS
        self.v = [0.0] * N_CHANNELS
        self.a = [0.0] * N_CHANNELS
        self.next = [0.0] * N_CHANNELS
        """The next tick's reference, written by the caller before :meth:`take`."""
        self.raw = [0.0] * N_CHANNELS
        """The next ring sample as written (a pose or six legs), for the caller."""

    def take(self, before: Sequence[float], now: Sequence[float]) -> None:
        """r = ``now``, ṙ and r̈ from ``before``, ``now`` and :attr:`next`."""
        after, r, v, a = self.next, self.r, self.v, self.a
        hdt, idt2 = self.half_inv_dt, self.inv_dt2
        for n in _CHANNELS:
            r[n] = now[n]
            v[n] = (after[n] - before[n]) * hdt
            a[n] = (after[n] - 2.0 * now[n] + before[n]) * idt2
