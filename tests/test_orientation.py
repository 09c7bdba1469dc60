"""Joint orientation (thesis Algorithm 4.1) and the transferred skeleton."""

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.spatial.transform import Rotation

from workbench import WorkbenchError
from workbench.assets.synthetic import synthetic_character, tube_mesh
from workbench.model import Skeleton
from workbench.skinning import joint_positions, rest_world_transforms
from workbench.stages.joints import JointPlacement
from workbench.stages.orientation import Orientation, OrientationParams, rotation_angles, transferred_skeleton

Q = Rotation.from_rotvec(np.radians(50.0) * np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])).as_matrix()
Q_ANGLE = 50.0


@pytest.fixture(scope="module")
def tube():
    return synthetic_character()


def _moved(mesh, s=1.3, t=(2.0, -1.0, 0.5)):
    return mesh.with_vertices(s * mesh.V @ Q.T + np.asarray(t))


def test_a_rotated_source_gives_that_rotation_for_every_joint(tube):
    c = tube
    new = _moved(c.mesh)
    positions = JointPlacement(cache=False).run(c.mesh, c.skeleton, c.skin.weights, new).positions
    r = Orientation(cache=False).run(c.mesh, c.skeleton, c.skin.weights, new, positions)
    J = c.skeleton.n_joints
    assert r.corrections.shape == (J, 3, 3)
    assert np.abs(r.corrections - Q).max() < 1e-10                     # end site too (inherits)
    assert np.allclose(r.angles, Q_ANGLE, atol=1e-6)
    # relative corrections: the root turns by Q, every child by nothing more
    assert np.abs(r.relative[0] - Q).max() < 1e-10
    assert np.abs(r.relative[1:] - np.eye(3)).max() < 1e-10
    assert np.allclose(joint_positions(r.skeleton), positions, atol=1e-12)


def test_the_correction_follows_each_limb(tube):
    """With a rigid skin (one joint a vertex), turning only ``upper``'s vertices changes only its correction."""
    c = tube
    dense = c.skin.dense()
    owner = np.argmax(dense, axis=1)
    n = len(owner)
    W = sp.csr_matrix((np.ones(n), (np.arange(n), owner)), shape=dense.shape)
    top = owner == 3
    P = np.array([0.0, 2.9, 0.0])
    Rz = Rotation.from_euler("z", 35, degrees=True).as_matrix()
    V = c.mesh.V.copy()
    V[top] = (V[top] - P) @ Rz.T + P
    r = Orientation(cache=False).run(c.mesh, c.skeleton, W, c.mesh.with_vertices(V), joint_positions(c.skeleton))
    assert np.abs(r.corrections[:3] - np.eye(3)).max() < 1e-12
    assert np.abs(r.corrections[3] - Rz).max() < 1e-10
    assert np.abs(r.corrections[4] - Rz).max() < 1e-10        # the end site inherits its parent's
    assert np.abs(r.relative[4] - np.eye(3)).max() < 1e-12
    assert np.allclose(r.angles, [0, 0, 0, 35, 35], atol=1e-5)     # arccos of the trace: ~1e-6 deg at 0
    # the target frame of upper is turned: its rest world rotation is Rz (the source's is identity)
    assert np.allclose(rest_world_transforms(r.skeleton)[3, :3, :3], Rz, atol=1e-10)


def test_mode_none_gives_identity(tube):
    c = tube
    new = _moved(c.mesh)
    positions = joint_positions(c.skeleton) @ Q.T
    r = Orientation(cache=False, mode="none").run(c.mesh, c.skeleton, c.skin.weights, new, positions)
    assert np.array_equal(r.corrections, np.tile(np.eye(3), (c.skeleton.n_joints, 1, 1)))
    assert np.array_equal(r.relative, r.corrections)
    assert np.allclose(r.angles, 0.0)
    assert np.allclose(rest_world_transforms(r.skeleton)[:, :3, :3], np.eye(3), atol=1e-12)
    assert np.allclose(joint_positions(r.skeleton), positions, atol=1e-12)


def test_bad_input_and_params_are_refused(tube):
    c = tube
    P = joint_positions(c.skeleton)
    stage = Orientation(cache=False)
    with pytest.raises(WorkbenchError, match="vertices"):
        stage.run(c.mesh, c.skeleton, c.skin.weights, tube_mesh(rings=9), P)
    with pytest.raises(WorkbenchError, match="sparse weights"):
        stage.run(c.mesh, c.skeleton, c.skin.weights.toarray(), c.mesh, P)
    with pytest.raises(WorkbenchError, match="sparse weights"):
        stage.run(c.mesh, c.skeleton, c.skin.weights[:, :3], c.mesh, P)
    with pytest.raises(WorkbenchError, match="positions"):
        stage.run(c.mesh, c.skeleton, c.skin.weights, c.mesh, P[:3])
    for bad in (dict(mode="x"), dict(min_weight=-0.1), dict(min_weight=1.0)):
        with pytest.raises(WorkbenchError):
            OrientationParams(**bad)


# ------------------------------------------------------------------------- transferred skeleton
def _oriented_skeleton():
    rest = Rotation.from_euler("xyz", [[10, 20, 30], [0, -40, 5], [25, 0, 0], [0, 0, 0], [-5, 60, 10]],
                               degrees=True).as_matrix()
    return Skeleton(["hip", "spine", "arm", "hand", "hand_end"], [-1, 0, 1, 1, 3],
                    [[0.5, 1, 0], [0, 1, 0], [1, 0.2, 0], [0, 0.8, 0.1], [0, 0.3, 0]], rest_rotations=rest,
                    channels=[("Xposition", "Yposition", "Zposition", "Yrotation", "Xrotation", "Zrotation"),
                              ("Xrotation", "Zrotation", "Yrotation"), ("Zrotation",), ("Yrotation", "Xrotation"),
                              ()],
                    end_sites=[0, 0, 0, 0, 1])


def test_transferred_skeleton_puts_joints_and_frames_where_asked():
    skel = _oriented_skeleton()
    rng = np.random.default_rng(0)
    positions = rng.normal(size=(5, 3)) * 2
    C = Rotation.random(5, random_state=1).as_matrix()
    t = transferred_skeleton(skel, positions, C)
    assert np.allclose(joint_positions(t), positions, atol=1e-12)
    Rw = rest_world_transforms(skel)[:, :3, :3]
    assert np.allclose(rest_world_transforms(t)[:, :3, :3], C @ Rw, atol=1e-12)
    assert t.names == skel.names
    assert np.array_equal(t.parents, skel.parents)
    assert t.channels == skel.channels
    assert np.array_equal(t.end_sites, skel.end_sites)


def test_transferred_skeleton_without_corrections_keeps_the_rest_frames():
    skel = _oriented_skeleton()
    positions = joint_positions(skel) * 1.5 + 1.0
    t = transferred_skeleton(skel, positions)
    assert np.allclose(joint_positions(t), positions, atol=1e-12)
    assert np.allclose(rest_world_transforms(t)[:, :3, :3], rest_world_transforms(skel)[:, :3, :3], atol=1e-12)
    # world-aligned source and no correction: a world-aligned target, offsets = position differences
    plain = Skeleton(["a", "b", "c"], [-1, 0, 1], [[0, 0, 0], [0, 1, 0], [1, 0, 0]])
    P = np.array([[1.0, 0, 0], [1, 2, 0], [3, 2, 1]])
    tp = transferred_skeleton(plain, P)
    assert np.allclose(tp.rest_rotations, np.eye(3))
    assert np.allclose(tp.offsets, [[1, 0, 0], [0, 2, 0], [2, 0, 1]])


def test_transferred_skeleton_refuses_bad_positions():
    skel = _oriented_skeleton()
    with pytest.raises(WorkbenchError, match="positions"):
        transferred_skeleton(skel, np.zeros((4, 3)))
    P = np.zeros((5, 3))
    P[2, 1] = np.nan
    with pytest.raises(WorkbenchError, match="finite"):
        transferred_skeleton(skel, P)


def test_rotation_angles_of_known_rotations():
    axes = Rotation.random(6, random_state=3).apply([1.0, 0, 0])
    degrees = np.array([0.0, 1e-3, 30.0, 90.0, 150.0, 180.0])
    R = Rotation.from_rotvec(np.radians(degrees)[:, None] * axes).as_matrix()
    assert rotation_angles(R).shape == (6,)
    assert np.allclose(rotation_angles(R), degrees, atol=1e-5)
    assert rotation_angles(np.eye(3)) == pytest.approx(0.0)
    assert rotation_angles(R.reshape(2, 3, 3, 3)).shape == (2, 3)
    # a correction and its inverse turn by the same angle
    assert np.allclose(rotation_angles(np.swapaxes(R, -1, -2)), degrees, atol=1e-5)


def test_docstring_examples():
    import doctest

    from workbench.stages import orientation
    result = doctest.testmod(orientation)
    assert result.attempted > 0 and result.failed == 0
