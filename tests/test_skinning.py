"""Forward kinematics and linear blend skinning."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from workbench import WorkbenchError, forward_kinematics, pose_mesh
from workbench.assets.synthetic import synthetic_character
from workbench.model import Motion, Skeleton
from workbench.skinning import (bake_rest_rotations, joint_positions, linear_blend_skinning,
                                rest_world_transforms)


def _fk_loop(skeleton, motion):
    """Reference: a per-frame, per-joint loop."""
    out = np.zeros((motion.n_frames, skeleton.n_joints, 4, 4))
    for f in range(motion.n_frames):
        for j, p in enumerate(skeleton.parents):
            L = np.eye(4)
            L[:3, :3] = skeleton.rest_rotations[j] @ motion.rotations[f, j]
            L[:3, 3] = motion.translations[f, j]
            out[f, j] = L if p < 0 else out[f, p] @ L
    return out


def _random_rig(seed, J=7, frames=5, rest=True):
    rng = np.random.default_rng(seed)
    parents = [-1] + [int(rng.integers(0, j)) for j in range(1, J)]
    R0 = Rotation.random(J, random_state=seed).as_matrix() if rest else None
    s = Skeleton([f"j{i}" for i in range(J)], parents, rng.normal(size=(J, 3)), rest_rotations=R0)
    R = Rotation.random(frames * J, random_state=seed + 1).as_matrix().reshape(frames, J, 3, 3)
    T = np.broadcast_to(s.offsets, (frames, J, 3)) + 0.1 * rng.normal(size=(frames, J, 3))
    return s, Motion(1 / 24, R, T)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_forward_kinematics_matches_loop(seed):
    s, m = _random_rig(seed)
    assert np.allclose(forward_kinematics(s, m), _fk_loop(s, m), atol=1e-12)


def test_rest_pose_reproduces_rest_mesh():
    c = synthetic_character()
    rest = pose_mesh(c, motion=Motion.rest(c.skeleton, n_frames=2))
    assert np.abs(rest - c.mesh.V).max() < 1e-12


def test_rigid_joint_moves_its_vertices_rigidly():
    c = synthetic_character()
    G = forward_kinematics(c.skeleton, c.motion)
    P = linear_blend_skinning(c.mesh.V, c.skin, G)
    W = c.skin.dense()
    only3 = np.flatnonzero(np.isclose(W[:, 3], 1.0))
    M = G[:, 3] @ c.skin.inverse_bind[3]
    expect = np.einsum("fab,nb->fna", M[:, :3, :3], c.mesh.V[only3]) + M[:, None, :3, 3]
    assert np.allclose(P[:, only3], expect, atol=1e-12)


def test_pose_mesh_selects_frames_and_needs_motion():
    c = synthetic_character()
    P = pose_mesh(c)
    assert P.shape == (30, c.mesh.n_vertices, 3)
    assert np.allclose(pose_mesh(c, frames=[3, 5]), P[[3, 5]])
    with pytest.raises(WorkbenchError, match="no motion"):
        pose_mesh(c.with_motion(None))


def test_bake_rest_rotations_keeps_world_positions_and_relative_rotations():
    s, m = _random_rig(5)
    s2, m2 = bake_rest_rotations(s, m)
    assert np.allclose(s2.rest_rotations, np.eye(3))
    G, G2 = forward_kinematics(s, m), forward_kinematics(s2, m2)
    assert np.allclose(G[..., :3, 3], G2[..., :3, 3], atol=1e-12)
    Rw = rest_world_transforms(s)[:, :3, :3]
    assert np.allclose(G[..., :3, :3] @ np.swapaxes(Rw, -1, -2), G2[..., :3, :3], atol=1e-12)
    assert np.allclose(joint_positions(s), joint_positions(s2), atol=1e-12)


def test_skinning_rejects_wrong_shapes():
    c = synthetic_character()
    G = forward_kinematics(c.skeleton, c.motion)
    with pytest.raises(WorkbenchError, match="expected V"):
        linear_blend_skinning(c.mesh.V[:5], c.skin, G)
    with pytest.raises(WorkbenchError, match="expected G"):
        linear_blend_skinning(c.mesh.V, c.skin, G[:, :2])
