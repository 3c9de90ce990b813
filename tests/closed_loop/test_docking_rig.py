"""The docking rig (config/sim.yaml, the default: docking geometry, nonlinear cylinders, dynamic
pressure feedback): the default law holds and tracks the paper's heave sine (short forms)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controller.bench import closed_loop as harness
from controller.bench import robustness as rb
from controller.config.backend import make_backend
from controller.config.load import derive, load
from controller.ipc.protocol import COL_R, COL_YM, Command, FaultCode, LoopState, SetpointMode
from controller.loop.clock import SimClock
from controller.loop.cycle import Loop
from controller.rig.motions import make_motion

CONFIG = load(Path(__file__).resolve().parents[2] / "config" / "sim.yaml")


def test_engaged_and_holding_the_closed_chambers_do_not_ring():
    loop = Loop(CONFIG, make_backend(CONFIG), SimClock(), telemetry_rows=1024)
    try:
        loop.request(Command.ENGAGE)
        assert loop.run_until(lambda: loop.state == LoopState.ENGAGED, 20.0)
        worst = 0.0
        for _ in range(200):
            loop.run_for(0.01)
            worst = max(worst, *map(abs, loop.supervisor.leg_force_n))
        assert loop.fault == FaultCode.NONE
        assert worst < 5000.0  # static 2.4 kN a leg
    finally:
        loop.close()


def test_without_pressure_feedback_the_same_gains_ring_into_the_leg_force_limit():
    config = replace(CONFIG, pressure=replace(CONFIG.pressure, feedback_v_per_n=0.0))
    loop = Loop(config, make_backend(config), SimClock(), telemetry_rows=1024)
    try:
        loop.request(Command.ENGAGE)
        assert loop.run_until(lambda: loop.fault != FaultCode.NONE, 5.0)
        assert loop.fault in (FaultCode.LEG_FORCE, FaultCode.OSCILLATION)
    finally:
        loop.close()


def test_six_legs_follow_the_50mm_sine_within_half_a_millimetre():
    motion = make_motion("sine_50mm_0.25hz", CONFIG)
    trace = harness.run(CONFIG, harness.motion_reference(motion), 4.0)
    assert float(np.max(np.abs(trace.y_m - trace.r_m))) < 0.5e-3


def _to_park(speed_m_s: float) -> harness.Reference:
    park = CONFIG.stroke.park_m

    def ref(t_s: float, out: list[float]) -> None:
        for n in range(6):
            out[n] = max(park, -speed_m_s * t_s)

    return ref


def test_the_legs_ramp_down_to_park_and_hold_there_without_a_limit_cycle():
    """Near the retracted end the cap chamber is a fifth of its mid-stroke volume and the oil
    three times as stiff: the pressure feedback's gain, scheduled by k(0)/k(y), keeps its own
    loop (valve lag, ~40 Hz) stable there (one gain everywhere latched OSCILLATION)."""
    seconds = -CONFIG.stroke.park_m / 0.05 + 0.6
    trace = harness.run(CONFIG, _to_park(0.05), seconds)
    assert not trace.fault
    holding = trace.t_s > seconds - 0.4
    assert float(np.max(np.std(trace.u_v[holding], axis=0))) < 0.3  # V: no ringing


def test_one_feedback_gain_everywhere_rings_on_the_parking_ramp():
    """The same ramp and hold as above with the mid-stroke gain everywhere: it rings at park
    (0.72 V RMS at 2.75e-4 V/N; at 0.02 m/s it latches LEG_FORCE 5.7 s down the ramp). The
    ramp as a stream or the ring gives it, through the prefilter's low-passes: played as a
    built-in motion (the law given its exact ṙ, r̈, ``motion.preview_s``) the ramp's end
    does not start the ring (0.15 V), but a stream's would."""
    config = replace(CONFIG, pressure=replace(CONFIG.pressure, feedback_dead_volume_m3=0.0))
    config = derive(config, {"motion": {"preview_s": None}})
    seconds = -CONFIG.stroke.park_m / 0.05 + 0.6
    trace = harness.run(config, _to_park(0.05), seconds)
    holding = trace.t_s > seconds - 0.4
    ripple = float(np.max(np.std(trace.u_v[holding], axis=0)))
    assert trace.fault.startswith(("OSCILLATION", "LEG_FORCE")) or ripple > 0.3


def _on_its_stops(config=CONFIG) -> Loop:
    """A loop of ``config`` whose legs came to rest on their bottom stops in READY (they start
    0.2 mm above them and sink through the cylinders' leakage, ~0.65 mm/s, valves null)."""
    params = replace(config.hal.params, initial_stroke_m=(-0.1398,) * 6)
    config = replace(config, hal=replace(config.hal, params=params))
    loop = Loop(config, make_backend(config), SimClock(), telemetry_rows=1024)
    loop.run_for(0.6)
    assert loop.state == LoopState.READY, loop.supervisor.describe()
    assert min(loop.y) < -CONFIG.stroke.hard_limit_m  # on the stop, a hair beyond the limit
    return loop


@pytest.mark.parametrize("law", ["fuzzy_mrac", "pid"])
def test_a_rig_resting_on_its_bottom_stops_can_be_engaged(law):
    """The legs read in range there (the sensors span ±150 mm, the stops are at ±140) and
    HARD_LIMIT latches only while the law drives, not on a leg it starts beyond midway to the
    hard limit (Supervisor.drive): the soft-stroke clamp lifts it inside, the ramp goes home.
    ``pid`` tracks r, which starts at the soft limit 10 mm from the stop: the tracking check
    allows such a leg its distance beyond the soft limit on top."""
    loop = _on_its_stops(replace(CONFIG, controller=replace(CONFIG.controller, law=law)))
    try:
        loop.request(Command.ENGAGE)
        assert loop.run_until(lambda: loop.state != LoopState.ENGAGING, 20.0)
        assert loop.state == LoopState.ENGAGED, loop.supervisor.describe()
        loop.run_for(0.2)
        assert loop.fault == FaultCode.NONE
        assert max(map(abs, loop.y)) < 0.5e-3  # home: mid-stroke on every leg
    finally:
        loop.close()


def test_engaging_from_the_stops_lifts_the_legs_off_without_a_step_of_the_valve_command():
    """The clamp's zone starts about each leg where it rests and its edge moves in at the ramp
    speed (Supervisor.drive): the command rises over tens of ticks, the leg force stays near
    the static load. (The zone about the soft limit drove 10 V inward at the first tick: leg
    force 6.5 kN; now 2.2 V, rising to 6.0 V at 56 ms, 4.5 kN.)"""
    loop = _on_its_stops()
    try:
        loop.request(Command.ENGAGE)
        step, force, before = 0.0, 0.0, [0.0] * 6
        for _ in range(300):
            loop.run(max_ticks=1)
            step = max(step, *(abs(u - b) for u, b in zip(loop.u, before, strict=True)))
            force = max(force, *map(abs, loop.supervisor.leg_force_n))
            before[:] = loop.u
        assert loop.state == LoopState.ENGAGING and loop.fault == FaultCode.NONE
        assert step < 4.0  # V in one tick
        assert force < 5500.0  # N; static 2.4 kN a leg
    finally:
        loop.close()


def test_a_rig_resting_on_its_bottom_stops_parks_from_there():
    loop = _on_its_stops()
    try:
        loop.request(Command.PARK)
        assert loop.run_until(lambda: loop.state == LoopState.PARKING, 0.1)
        assert loop.run_until(lambda: loop.state != LoopState.PARKING, 10.0)
        assert loop.state == LoopState.READY, loop.supervisor.describe()
        assert max(abs(y - CONFIG.stroke.park_m) for y in loop.y) < 2e-3
    finally:
        loop.close()


def test_a_leg_driven_onto_its_stop_after_engaging_from_the_stops_latches_hard_limit():
    """The exemption of a leg that the law starts beyond the hard limit ends once it is
    inside: a stuck valve that later drives it onto the stop latches HARD_LIMIT. (A tracking
    allowance of 30 mm, so that the stop, 15 mm from the reference, is reached first.)"""
    config = replace(
        CONFIG,
        safety=replace(CONFIG.safety, tracking_error_max_m=0.030),
        motion=replace(CONFIG.motion, ramp_speed_m_s=0.05),
    )
    loop = _on_its_stops(config)
    try:
        loop.request(Command.ENGAGE)
        assert loop.run_until(lambda: loop.state != LoopState.ENGAGING, 20.0)
        assert loop.state == LoopState.ENGAGED, loop.supervisor.describe()
        loop.set_setpoint(SetpointMode.LEGS, [-0.125] * 6)
        loop.run_for(3.0)
        assert loop.fault == FaultCode.NONE and abs(loop.y[0] + 0.125) < 0.5e-3
        loop.backend.faults.valve_stuck(1, -10.0)
        assert loop.run_until(lambda: loop.fault != FaultCode.NONE, 2.0)
        assert (loop.fault, loop.supervisor.channel) == (FaultCode.HARD_LIMIT, 1)
    finally:
        loop.close()


def test_with_half_the_bulk_modulus_the_10mm_step_down_settles_without_latching():
    # the softer oil column: its modes 28-42 Hz, in the spool's band (docs/results.md)
    cylinder = replace(CONFIG.hal.params.cylinder, beta_pa=0.5 * CONFIG.hal.params.cylinder.beta_pa)
    config = replace(
        CONFIG, hal=replace(CONFIG.hal, params=replace(CONFIG.hal.params, cylinder=cylinder))
    )
    trace = harness.run(config, harness.step_reference(0.1, 0.0, -0.010), 2.1)
    assert trace.fault == ""
    assert float(np.max(np.abs(trace.stroke_m[-500:] + 0.010))) < 0.2e-3


def _leg1_error_at_2hz(law: str) -> float:
    """max |y − r| of leg 1's 10 mm at 2 Hz (the others locked), 2.5 s of its 5 s: three
    cycles at full amplitude; the true stroke, as bench paper judges it."""
    config = derive(CONFIG, {"controller": {"law": law}})
    trace = harness.run(config, make_motion("leg1_sine_10mm_2hz", config), 2.5)
    assert not trace.fault
    return float(np.max(np.abs(trace.stroke_m[:, 0] - trace.r_m[:, 0])))


def test_leg_1_follows_10mm_at_2hz_within_2_5mm_and_better_than_pid():
    """The sine outruns the valve extending (0.126 m/s against ~0.1): the preview leads half
    that excess in before it (controller/loop/preview.py). 1.18 mm against pid's 4.19 mm;
    3.77 mm before the preview."""
    fuzzy = _leg1_error_at_2hz("fuzzy_mrac")
    assert fuzzy <= 2.5e-3
    assert fuzzy < _leg1_error_at_2hz("pid")


def _ring_model_error(config) -> float:
    """max |y_m − r| on leg 1 over 1.5 s of an 8 mm, 2 Hz sine (0.1 m/s, within the limits)
    played from the trajectory ring, after its blend in."""
    loop = Loop(config, make_backend(config), SimClock(), telemetry_rows=4096)
    try:
        loop.request(Command.ENGAGE)
        assert loop.run_until(lambda: loop.state == LoopState.ENGAGED, 20.0)
        t = np.arange(3000) * config.loop.period_s
        rows = np.tile(loop.seq.home_legs, (len(t), 1))
        rows[:, 0] += 0.008 * np.sin(2.0 * np.pi * 2.0 * t)
        start = loop.shared.trajectory_open(SetpointMode.LEGS)
        assert loop.shared.trajectory_write(rows, last=True) == len(t)
        loop.telemetry()
        loop.request(Command.PLAY_BUFFER, start)
        loop.run_for(2.2)
        got = loop.telemetry()[700:]  # the blend is 0.5 s
        assert loop.fault == FaultCode.NONE
        return float(np.max(np.abs(got[:, COL_YM] - got[:, COL_R])))
    finally:
        loop.close()


def test_a_ring_trajectory_reaches_the_law_with_its_exact_derivatives():
    """The ring's next sample is written ahead: the law takes ṙ, r̈ from it, not from its
    low-passes (which lag: y_m 1.2 mm off r on this sine)."""
    assert _ring_model_error(CONFIG) < 1e-4


def test_after_the_valves_lose_40_percent_mid_sine_the_law_is_back_within_0_18mm_in_2s():
    """Issue 9's adaptation row on the docking rig (bench robustness: 0.2 mm; 0.245 mm when
    the friction term took what k⁺ should learn, 0.158 mm with k_c± learning at ρ_c)."""
    check = rb.adaptation_recovery(CONFIG)
    assert check.value < 0.18, check.line()
