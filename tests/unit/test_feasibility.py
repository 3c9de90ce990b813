"""Feasibility of poses and trajectories: stroke, leg speed, singularity, with reasons."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controller.config.load import load
from controller.rig.dynamics import LoadModel, check_load, leg_forces, valve_opening_v
from controller.rig.feasibility import SetpointCheck, check_motion, check_pose, check_trajectory
from controller.rig.motions import make_motion
from hal.kinematics import Kinematics
from hal.sim.hydraulics import Hydraulics


def test_home_pose_is_feasible(sim_config) -> None:
    assert check_pose(sim_config, sim_config.geometry.home.as_tuple()).ok


def test_pose_beyond_soft_stroke_names_each_leg_and_the_excess(sim_config) -> None:
    pose = list(sim_config.geometry.home.as_tuple())
    pose[2] += 0.16
    result = check_pose(sim_config, pose)
    assert [v.leg for v in result.violations] == [1, 2, 3, 4, 5, 6]
    message = result.violations[0].message()
    assert message == (
        "leg 1 at t = 0.000 s: stroke +136.2 mm is outside the soft limit ±130.0 mm by 6.2 mm"
    )


def test_leg_speed_over_the_valve_limit_is_refused_with_time_and_excess(sim_config) -> None:
    t = np.arange(0.0, 2.0, 1e-3)
    legs = np.zeros((len(t), 6))
    legs[:, 2] = 0.02 * np.sin(2 * np.pi * 2.0 * t)  # 0.251 m/s peak
    result = check_trajectory(sim_config, t, legs, "legs")
    kinds = {(v.kind, v.leg) for v in result.violations}
    assert kinds == {("speed", 3)}
    extending = next(v for v in result.violations if v.value > 0)
    assert extending.time_s % 0.5 < 0.01  # a zero crossing of the sine
    assert "extending at 0.251 m/s" in extending.message()


def test_retracting_may_go_faster_than_extending(sim_config) -> None:
    t = np.arange(0.0, 1.0, 1e-3)
    legs = np.zeros((len(t), 6))
    legs[:] = -0.15 * t[:, None] * 0.5  # 0.075 m/s retracting, all six (heave): fine
    assert check_trajectory(sim_config, t, legs, "legs").ok


def test_paper_yaw_motion_fits_the_upright_legs() -> None:
    upright = load("config/sim-upright.yaml")
    result = check_motion(upright, make_motion("yaw_20deg_0.5hz", upright))
    assert result.ok, result.report()


def test_paper_yaw_motion_is_too_fast_for_the_docking_legs(sim_config) -> None:
    """±20° of yaw is 130 mm of a docking leg's stroke: at 0.5 Hz 0.35 m/s."""
    result = check_motion(sim_config, make_motion("yaw_20deg_0.5hz", sim_config))
    assert {v.kind for v in result.violations} == {"speed"}


def test_paper_50mm_sine_on_all_legs_fits_the_default_rig(sim_config) -> None:
    result = check_motion(sim_config, make_motion("sine_50mm_0.25hz", sim_config))
    assert result.ok, result.report()


def test_demo_motion_fits_the_default_rig(sim_config) -> None:
    assert check_motion(sim_config, make_motion("demo", sim_config)).ok


def test_raw_10mm_at_2hz_is_refused_because_it_saturates_the_valve(sim_config) -> None:
    motion = make_motion("leg1_sine_10mm_2hz", sim_config)
    t = np.arange(0.0, motion.duration_s, 1e-3)
    result = check_trajectory(sim_config, t, motion.sample_batch(t), "legs")
    assert {(v.kind, v.leg) for v in result.violations} == {("speed", 1)}
    assert "extending at 0.126 m/s" in result.violations[0].message()


def test_motion_is_judged_by_what_the_reference_model_asks_of_the_legs(sim_config) -> None:
    """A 10 mm step is infinitely fast as a reference, but Gm turns it into 0.055 m/s."""
    result = check_motion(sim_config, make_motion("step_10mm", sim_config))
    assert result.ok
    assert max(result.peak_extend_speed_m_s) == pytest.approx(0.010 * 15 / np.e, rel=0.01)


def test_20mm_jump_of_the_square_wave_is_too_fast_even_through_the_model(sim_config) -> None:
    result = check_motion(sim_config, make_motion("leg1_square_10mm", sim_config))
    assert [(v.kind, v.leg) for v in result.violations] == [("speed", 1)]


def test_unreachable_leg_outputs_are_reported(sim_config) -> None:
    t = np.array([0.0])
    legs = np.array([[0.1, -0.1, 0.1, -0.1, 0.1, -0.1]]) * 9
    result = check_trajectory(sim_config, t, legs, "legs")
    assert any(v.kind == "unreachable" for v in result.violations)


def test_one_upright_leg_alone_cannot_carry_the_platform_it_drags() -> None:
    """A retraction on leg 1 alone: the nearly upright legs (config/sim-upright.yaml) make
    the platform's effective mass on one leg tens of tonnes, whose acceleration needs more
    pull than the rod side's 7 kN at 7 MPa."""
    upright = load("config/sim-upright.yaml")
    t = np.arange(0.0, 1.0, 1e-3)
    legs = np.zeros((len(t), 6))
    legs[:, 0] = -0.12 * t  # 0.12 m/s, within the rod side's 0.19 m/s
    result = check_trajectory(upright, t, legs, "legs")
    assert not result.violations  # kinematically fine
    first = result.load.breaches[0]  # the start: accelerating the platform it drags
    assert (first.kind, first.leg) == ("supply", 1)
    assert first.force_n < -7000.0  # more pull than the rod side's 7 kN
    assert "more than supply pressure gives (7.00 kN); it would fit" in first.message()


def with_payload(config, mass_kg: float):
    """``config`` with the simulated platform and payload weighing ``mass_kg``."""
    platform = replace(config.hal.params.platform, mass_kg=mass_kg)
    return replace(config, hal=replace(config.hal, params=replace(config.hal.params,
                                                                  platform=platform)))  # fmt: skip


def test_the_docking_geometry_carries_the_papers_single_leg_sines() -> None:
    config = load("config/sim.yaml")
    for name in ("leg1_sine_30mm_0.5hz", "leg1_sine_10mm_2hz", "sine_50mm_0.25hz"):
        result = check_motion(config, make_motion(name, config))
        assert result.ok, result.report()
        assert result.load.valve_share < 1.0


def test_the_load_check_names_the_valve_opening_a_fast_leg_needs_under_its_load() -> None:
    config = load("config/sim.yaml")
    result = check_motion(config, make_motion("leg1_square_10mm", config))
    config_fast = next(b for b in result.violations if b.kind == "speed")
    assert config_fast.leg == 1
    t = np.arange(0.0, 2.0, 1e-3)
    home = np.array(config.geometry.home.as_tuple())
    poses = np.tile(home, (len(t), 1))
    poses[:, 2] += 0.08 * np.sin(2 * np.pi * 0.2 * t)  # heave: 0.084 m/s of leg speed
    fine = check_trajectory(config, t, poses, "pose")
    assert fine.ok and 0.5 < fine.load.valve_share < 1.0
    heavy = with_payload(config, 4000.0)
    refused = check_trajectory(heavy, t, poses, "pose")
    kinds = {b.kind for b in refused.load.breaches}
    assert "valve" in kinds
    message = next(b for b in refused.load.breaches if b.kind == "valve").message()
    assert "V of valve opening, over the 10 V limit" in message
    assert "it would fit at ≤" in message


@pytest.mark.parametrize(
    ("command_v", "force_n"), [(10.0, 2590.0), (10.0, 9000.0), (-10.0, -2000.0), (5.0, 5000.0)]
)
def test_the_load_check_asks_the_valve_opening_the_simulated_leg_takes_at_that_speed_and_load(
    command_v: float, force_n: float
) -> None:
    config = load("config/sim.yaml")
    p, model = config.hal.params, LoadModel.of(config)
    legs = Hydraulics(p.cylinder, p.hydraulics, 1e-3, config.stroke.hard_limit_m)
    legs.reset([0.0] * 6, [force_n] * 6)
    for _ in range(250):  # steady speed: the spool, the mass and the chambers settle
        legs.step([command_v] * 6, [force_n] * 6)
    v = legs.v_m_s[0]
    cylinder_force = force_n + model.damping_n_s_per_m * v  # B·v is inside the cylinder model
    opening = valve_opening_v(model, np.array([v]), np.array([cylinder_force]))
    assert opening[0] == pytest.approx(abs(command_v), rel=5e-3)


def test_unloaded_leg_speed_costs_the_papers_volts_per_metre_per_second() -> None:
    config = load("config/sim.yaml")
    kin = Kinematics(config.geometry)
    model = LoadModel(mass_kg=1e-6, inertia_kg_m2=(1e-9,) * 3, gravity_m_s2=0.0, laminar_pa=1e-6)
    t = np.arange(0.0, 1.0, 5e-3)
    home = np.array(config.geometry.home.as_tuple())
    poses = np.tile(home, (len(t), 1))
    poses[:, 2] += 0.05 * t  # uniform heave
    result = check_load(kin, model, t, poses)
    _, _, speeds = leg_forces(kin, model, t, poses)
    assert result.peak_opening_v[0] == pytest.approx(max(speeds[:, 0]) / 1.0714e-2, rel=1e-3)


def test_static_leg_forces_carry_the_weight() -> None:
    config = load("config/sim.yaml")
    kin = Kinematics(config.geometry)
    model = LoadModel.of(config)
    home = np.array(config.geometry.home.as_tuple())
    f, f0, _ = leg_forces(kin, model, np.arange(3) * 1e-2, np.tile(home, (3, 1)))
    units = kin.jacobian(tuple(home))[:, :3]
    assert float(units[:, 2] @ f0[1]) == pytest.approx(model.mass_kg * model.gravity_m_s2)
    assert f[1] == pytest.approx(f0[1])


def _stream(config, amplitude_m: float, seconds: float = 2.0) -> list[str]:
    check = SetpointCheck(config)
    home = np.array(config.geometry.home.as_tuple())
    reasons = []
    for k in range(int(seconds * 250)):
        t = k / 250.0
        pose = home.copy()
        pose[2] += amplitude_m * np.sin(2 * np.pi * 0.2 * t)
        reason = check.check(t, tuple(pose))
        if reason is None:
            check.accept(t)
        else:
            reasons.append(reason)
    return reasons


def test_a_streamed_reference_the_valves_cannot_carry_is_refused_by_the_load_check() -> None:
    config = load("config/sim.yaml")
    assert _stream(config, 0.08) == []
    heavy = with_payload(config, 4000.0)
    reasons = _stream(heavy, 0.08)
    assert reasons and reasons[0].startswith("load: leg ")
    assert "V of valve opening" in reasons[0]


def with_valve_gains(config, gains: tuple[float, ...]):
    """``config`` with the simulated legs' valve gains (``hal.sim.valve_gain``) ``gains``."""
    params = replace(config.hal.params, valve_gain=gains)
    return replace(config, hal=replace(config.hal, params=params))


def test_the_load_check_judges_a_motion_by_the_weakest_legs_valve() -> None:
    config = load("config/sim.yaml")
    motion = make_motion("sine_50mm_0.25hz", config)
    assert check_motion(config, motion).ok
    weak = with_valve_gains(config, (1.0, 1.0, 0.6, 1.0, 1.0, 1.0))
    result = check_motion(weak, motion)
    assert not result.ok and "V of valve opening" in result.report()
