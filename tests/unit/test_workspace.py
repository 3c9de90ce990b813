"""A geometry's reach and accuracy (controller/rig/workspace.py) on the two shipped geometries."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.config.checks import workspace_condition
from controller.config.load import load
from controller.rig.workspace import error_gains, reach, worst_error_gains
from hal.kinematics import Kinematics

DOCKING = load("config/sim.yaml")
UPRIGHT = load("config/sim-upright.yaml")


def test_the_docking_geometry_is_well_conditioned_everywhere_in_its_soft_stroke():
    kin = Kinematics(DOCKING.geometry)
    assert kin.condition_number(DOCKING.geometry.home.as_tuple()) <= 4.0
    assert workspace_condition(DOCKING, kin)[0] <= 6.0


def test_on_the_docking_geometry_a_leg_error_moves_the_platform_at_most_1_5_mm_and_2_mrad_per_mm():
    translation, rotation = worst_error_gains(DOCKING)
    assert translation <= 1.5
    assert rotation <= 2.0  # rad/m = mrad/mm


def test_the_upright_legs_turn_a_tenth_of_a_millimetre_of_leg_error_into_0_75_mm():
    kin = Kinematics(UPRIGHT.geometry)
    translation, rotation = error_gains(kin, UPRIGHT.geometry.home.as_tuple())
    assert 0.1 * translation == pytest.approx(0.75, abs=0.01)
    assert 0.1 * rotation == pytest.approx(0.88, abs=0.01)


def test_error_gains_bound_the_pose_error_of_any_leg_error():
    kin = Kinematics(DOCKING.geometry)
    home = DOCKING.geometry.home.as_tuple()
    translation, rotation = error_gains(kin, home)
    inverse = np.linalg.inv(kin.jacobian(home))
    rng = np.random.default_rng(1)
    for _ in range(200):
        legs = rng.normal(size=6)
        legs /= np.linalg.norm(legs)
        dpose = inverse @ legs
        assert np.linalg.norm(dpose[:3]) <= translation + 1e-12
        assert np.linalg.norm(dpose[3:]) <= rotation + 1e-12


def test_reach_ends_where_the_first_leg_reaches_the_soft_stroke():
    kin = Kinematics(DOCKING.geometry)
    home = np.array(DOCKING.geometry.home.as_tuple())
    soft = DOCKING.stroke.soft_limit_m
    found = reach(DOCKING, kin)
    for axis in range(6):
        for sign, extent in ((1.0, found.plus[axis]), (-1.0, found.minus[axis])):
            pose = home.copy()
            pose[axis] += sign * extent
            assert max(abs(p) for p in kin.leg_outputs(tuple(pose))) == pytest.approx(
                soft, abs=1e-6
            )
    assert found.plus[5] == pytest.approx(found.minus[5])  # symmetric about z
    assert math.degrees(found.plus[5]) > 15.0
