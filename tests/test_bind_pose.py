"""skinning.bind_pose_character: moving a skeleton whose rest pose is not its bind pose to the bind pose."""

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from workbench import WorkbenchError
from workbench.assets.synthetic import synthetic_character
from workbench.model import Skin
from workbench.skinning import bind_pose_character, pose_mesh, rest_inverse_bind, rest_world_transforms


def _rigid(rotvec, t):
    M = np.eye(4)
    M[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    M[:3, 3] = t
    return M


BIND_SHAPE = _rigid([0.2, -0.4, 0.3], [0.5, -1.0, 2.0])


def _off_bind(bind_shape=BIND_SHAPE):
    """The synthetic tube bound as usual (inverse binds of its rest pose), whose skeleton's rest pose is then
    changed (other rest rotations and offsets), with a rigid bind shape; the mesh is stored so that the bind
    shape maps it onto the tube."""
    c = synthetic_character(n_frames=6)
    skel = c.skeleton
    J = skel.n_joints
    rest = Rotation.from_euler("xyz", np.random.default_rng(0).uniform(-40, 40, size=(J, 3)), degrees=True)
    offsets = np.array(skel.offsets) + np.random.default_rng(1).normal(scale=0.2, size=(J, 3))
    moved = dataclasses.replace(skel, offsets=offsets, rest_rotations=rest.as_matrix())
    V = (c.mesh.V - bind_shape[:3, 3]) @ bind_shape[:3, :3]          # inverse of the bind shape
    skin = dataclasses.replace(c.skin, bind_shape=bind_shape)         # inverse_bind kept
    return dataclasses.replace(c, mesh=c.mesh.with_vertices(V), skeleton=moved, skin=skin), c


def test_posed_vertices_are_unchanged_at_every_frame():
    orig, _ = _off_bind()
    out = bind_pose_character(orig)
    assert out is not orig
    before = pose_mesh(orig)
    after = pose_mesh(out)
    assert before.shape == (orig.motion.n_frames, orig.mesh.n_vertices, 3)
    assert np.abs(after - before).max() < 1e-10
    assert np.abs(before - before[0]).max() > 0.1                 # the frames really differ


def test_rest_pose_becomes_the_bind_pose():
    orig, tube = _off_bind()
    out = bind_pose_character(orig)
    bind = np.linalg.inv(orig.skin.inverse_bind)
    assert np.abs(rest_world_transforms(orig.skeleton) - bind).max() > 0.1      # it was not before
    assert np.abs(rest_world_transforms(out.skeleton) - bind).max() < 1e-12
    assert np.abs(out.skin.inverse_bind - orig.skin.inverse_bind).max() < 1e-12
    assert np.allclose(out.skin.inverse_bind, rest_inverse_bind(out.skeleton), atol=1e-12)
    # the bind shape is applied to the mesh and becomes the identity
    assert np.array_equal(out.skin.bind_shape, np.eye(4))
    expect = orig.mesh.V @ BIND_SHAPE[:3, :3].T + BIND_SHAPE[:3, 3]
    assert np.abs(out.mesh.V - expect).max() < 1e-12
    assert np.abs(out.mesh.V - tube.mesh.V).max() < 1e-12
    # in the rest pose the new character shows its bind mesh
    rest = pose_mesh(out, motion=_rest(out))
    assert np.abs(rest[0] - out.mesh.V).max() < 1e-12


def test_names_hierarchy_weights_and_topology_are_kept():
    orig, _ = _off_bind()
    out = bind_pose_character(orig)
    assert out.skeleton.names == orig.skeleton.names
    assert np.array_equal(out.skeleton.parents, orig.skeleton.parents)
    assert out.skeleton.channels == orig.skeleton.channels
    assert np.array_equal(out.skeleton.end_sites, orig.skeleton.end_sites)
    assert (out.skin.weights != orig.skin.weights).nnz == 0
    assert np.array_equal(out.mesh.F, orig.mesh.F)
    assert np.array_equal(out.motion.translations, orig.motion.translations)
    assert out.motion.n_frames == orig.motion.n_frames


def test_without_bind_shape_and_without_motion():
    orig, _ = _off_bind(np.eye(4))
    out = bind_pose_character(orig.with_motion(None))
    assert out.motion is None
    assert np.array_equal(out.mesh.V, orig.mesh.V)
    assert np.abs(rest_world_transforms(out.skeleton) - np.linalg.inv(orig.skin.inverse_bind)).max() < 1e-12
    assert np.abs(pose_mesh(out, motion=orig.motion) - pose_mesh(orig)).max() > 1e-3   # motion re-expression matters
    full = bind_pose_character(orig)
    assert np.abs(pose_mesh(full) - pose_mesh(orig)).max() < 1e-10


def test_only_a_bind_shape_is_also_moved():
    c = synthetic_character(n_frames=3)
    V = (c.mesh.V - BIND_SHAPE[:3, 3]) @ BIND_SHAPE[:3, :3]
    orig = dataclasses.replace(c, mesh=c.mesh.with_vertices(V),
                               skin=dataclasses.replace(c.skin, bind_shape=BIND_SHAPE))
    out = bind_pose_character(orig)
    assert out is not orig
    assert np.array_equal(out.skin.bind_shape, np.eye(4))
    assert np.abs(pose_mesh(out) - pose_mesh(orig)).max() < 1e-10


def test_a_character_in_bind_pose_is_returned_unchanged():
    c = synthetic_character(n_frames=3)
    assert bind_pose_character(c) is c
    # within the tolerance (relative to the mesh size) too
    IB = np.array(c.skin.inverse_bind)
    IB[2, :3, 3] += 1e-9
    nearly = dataclasses.replace(c, skin=dataclasses.replace(c.skin, inverse_bind=IB))
    assert bind_pose_character(nearly) is nearly


def test_a_non_rigid_bind_matrix_is_refused():
    orig, _ = _off_bind()
    for M in (np.diag([2.0, 2.0, 2.0, 1.0]), np.array([[1, 0.3, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])):
        IB = np.array(orig.skin.inverse_bind)
        IB[2] = M @ IB[2]
        bad = dataclasses.replace(orig, skin=Skin(orig.skin.weights, IB, orig.skin.bind_shape))
        with pytest.raises(WorkbenchError, match="'middle'.*not rigid"):
            bind_pose_character(bad)


def _rest(character):
    from workbench.model import Motion
    return Motion.rest(character.skeleton)
