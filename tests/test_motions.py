"""Generated motions: deterministic, long enough, humanoid-aware."""

import numpy as np
import pytest

from workbench import WorkbenchError, forward_kinematics
from workbench.assets.motions import MOTIONS, body_axes, find_roles, generate_motion
from workbench.model import Skeleton

NAMES = ["Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot", "Spine",
         "LeftArm", "LeftForeArm", "RightArm", "RightForeArm", "Head"]
PARENTS = [-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 7, 10, 7]
OFFSETS = [[0, 9, 0], [1, 0, 0], [0, -4, 0], [0, -4, 0], [-1, 0, 0], [0, -4, 0], [0, -4, 0], [0, 4, 0],
           [2, 1, 0], [2, 0, 0], [-2, 1, 0], [-2, 0, 0], [0, 2, 0]]
SK = Skeleton(NAMES, PARENTS, OFFSETS)


@pytest.mark.parametrize("name", MOTIONS)
def test_motions_are_deterministic_and_long(name):
    a, b = generate_motion(SK, name), generate_motion(SK, name)
    assert a.n_frames >= 60
    assert np.array_equal(a.rotations, b.rotations) and np.array_equal(a.translations, b.translations)


def test_axes_follow_the_skeleton():
    left, up, forward = body_axes(SK)
    assert np.allclose(left, [1, 0, 0]) and np.allclose(forward, [0, 0, 1])


def test_walk_swings_legs_in_antiphase_and_moves_forward():
    m = generate_motion(SK, "walk")
    P = forward_kinematics(SK, m)[..., :3, 3]
    lz, rz = P[:, 3, 2] - P[:, 0, 2], P[:, 6, 2] - P[:, 0, 2]      # feet ahead of the hips
    assert np.corrcoef(lz, rz)[0, 1] < -0.9
    assert P[-1, 0, 2] - P[0, 0, 2] > 5.0                           # walked forward (+z)


def test_squat_lowers_the_hips_and_keeps_feet_near_ground():
    m = generate_motion(SK, "squat")
    P = forward_kinematics(SK, m)[..., :3, 3]
    assert P[:, 0, 1].min() < 9 - 2.0
    assert np.abs(P[:, 3, 1] - P[0, 3, 1]).max() < 0.5


def test_wave_raises_right_hand_above_head():
    m = generate_motion(SK, "wave")
    P = forward_kinematics(SK, m)[..., :3, 3]
    assert P[-1, 11, 1] > P[-1, 12, 1]


def test_unknown_rig_and_motion():
    with pytest.raises(WorkbenchError, match="no joint for role"):
        find_roles(Skeleton(["a", "b"], [-1, 0], np.zeros((2, 3))))
    with pytest.raises(WorkbenchError, match="unknown motion"):
        generate_motion(SK, "dance")
