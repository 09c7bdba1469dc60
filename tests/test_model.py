"""The data model validates its arrays and keeps them read-only."""

import numpy as np
import pytest
import scipy.sparse as sp

from workbench import WorkbenchError
from workbench.model import Character, Landmarks, Mesh, Motion, Skeleton, Skin, SurfacePoint
from workbench.assets.synthetic import synthetic_character

TRI = dict(V=[[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], F=[[0, 1, 2], [1, 3, 2]])


def test_mesh_coerces_types_and_freezes_arrays():
    m = Mesh(**TRI)
    assert m.V.dtype == np.float64 and m.F.dtype == np.int64
    with pytest.raises(ValueError):
        m.V[0, 0] = 5.0


@pytest.mark.parametrize("V,F,msg", [
    ([[0, 0, 0]], [[0, 1, 2]], "face 0 refers to vertex"),
    ([[0, 0]], [[0, 0, 0]], "expected shape"),
    ([[0, 0, np.nan]] * 3, [[0, 1, 2]], "non-finite"),
    ([[0, 0, 0]] * 3, np.zeros((0, 3)), "at least one face"),
    ([[0, 0, 0]] * 3, [[0.5, 1, 2]], "expected integers"),
])
def test_mesh_rejects_bad_arrays(V, F, msg):
    with pytest.raises(WorkbenchError, match=msg):
        Mesh(V, F)


def test_mesh_with_vertices_returns_new_mesh():
    m = Mesh(**TRI)
    m2 = m.with_vertices(m.V + 1)
    assert np.all(m2.V == m.V + 1) and m.V[0, 0] == 0
    with pytest.raises(WorkbenchError):
        m.with_vertices(m.V[:2])


def test_skeleton_checks_topological_order_and_names():
    with pytest.raises(WorkbenchError, match="expected -1 or an earlier joint"):
        Skeleton(["a", "b"], [1, -1], np.zeros((2, 3)))
    with pytest.raises(WorkbenchError, match="appears twice"):
        Skeleton(["a", "a"], [-1, 0], np.zeros((2, 3)))
    with pytest.raises(WorkbenchError, match="unknown channel"):
        Skeleton(["a"], [-1], np.zeros((1, 3)), channels=[("Wrotation",)])
    with pytest.raises(WorkbenchError, match="end site"):
        Skeleton(["a", "b", "c"], [-1, 0, 1], np.zeros((3, 3)), end_sites=[0, 1, 0])
    with pytest.raises(WorkbenchError, match="not a rotation"):
        Skeleton(["a"], [-1], np.zeros((1, 3)), rest_rotations=[np.diag([1, 1, -1])])


def test_skeleton_default_channels():
    s = Skeleton(["a", "b", "c"], [-1, 0, 1], np.zeros((3, 3)), end_sites=[0, 0, 1])
    assert len(s.channels[0]) == 6 and len(s.channels[1]) == 3 and s.channels[2] == ()
    assert s.n_channels == 9 and s.index("b") == 1 and s.children(0).tolist() == [1]
    with pytest.raises(WorkbenchError, match="no joint named"):
        s.index("zz")


def test_motion_validation():
    s = Skeleton(["a"], [-1], np.zeros((1, 3)))
    m = Motion.rest(s, n_frames=3)
    assert m.rotations.shape == (3, 1, 3, 3) and m.n_frames == 3
    with pytest.raises(WorkbenchError, match="positive"):
        Motion(0.0, m.rotations, m.translations)
    with pytest.raises(WorkbenchError, match="not a rotation"):
        Motion(0.1, m.rotations * 2, m.translations)
    with pytest.raises(WorkbenchError, match="expected shape"):
        Motion(0.1, m.rotations, m.translations[:2])
    assert m.frames([0, 2]).n_frames == 2


def test_skin_rows_must_sum_to_one_and_respect_influence_cap():
    IB = np.tile(np.eye(4), (3, 1, 1))
    with pytest.raises(WorkbenchError, match="sum to"):
        Skin(sp.csr_matrix(np.array([[0.5, 0.4, 0]])), IB)
    with pytest.raises(WorkbenchError, match="negative"):
        Skin(sp.csr_matrix(np.array([[1.5, -0.5, 0]])), IB)
    with pytest.raises(WorkbenchError, match="influences"):
        Skin(sp.csr_matrix(np.array([[0.2, 0.3, 0.5]])), IB, max_influences=2)
    s = Skin(sp.csr_matrix(np.array([[0.2, 0.3, 0.5]])), IB, max_influences=3).limited(2)
    assert s.influences().tolist() == [2]
    assert np.allclose(s.dense(), [[0, 0.375, 0.625]])
    assert not s.weights.data.flags.writeable


def test_character_checks_counts():
    c = synthetic_character()
    with pytest.raises(WorkbenchError, match="skin has"):
        Character(Mesh(**TRI), c.skeleton, c.skin)
    other = Skeleton(["a"], [-1], np.zeros((1, 3)))
    with pytest.raises(WorkbenchError, match="joints"):
        c.with_motion(Motion.rest(other))


def test_surface_points_and_landmarks():
    m = Mesh(**TRI)
    p = SurfacePoint(1, [0.25, 0.25, 0.5])
    assert np.allclose(p.position(m), 0.25 * m.V[1] + 0.25 * m.V[3] + 0.5 * m.V[2])
    v = SurfacePoint.at_vertex(m, 3)
    assert np.allclose(v.position(m), m.V[3])
    with pytest.raises(WorkbenchError, match=">= 0"):
        SurfacePoint(0, [1.2, -0.2, 0])
    with pytest.raises(WorkbenchError, match="summing to 1"):
        SurfacePoint(0, [0.2, 0.2, 0.2])
    with pytest.raises(WorkbenchError, match="non-negative integer"):
        SurfacePoint(-1, [1, 0, 0])
    lm = Landmarks([p, v], [v, SurfacePoint(7, [1, 0, 0])])
    with pytest.raises(WorkbenchError, match="pair 1: target: face 7 out of range"):
        lm.positions(m, m)
    with pytest.raises(WorkbenchError, match="2 source points but 1"):
        Landmarks([p, v], [v])


def test_landmark_weights_are_checked_read_only_and_kept_by_take():
    m = Mesh(**TRI)
    p, v = SurfacePoint(1, [0.25, 0.25, 0.5]), SurfacePoint.at_vertex(m, 3)
    assert Landmarks([p, v], [v, p]).pair_weights().tolist() == [1.0, 1.0]
    given = [2.0, 0.5]
    lm = Landmarks([p, v], [v, p], weights=given)
    given[0] = 99.0                                          # a copy is kept
    assert lm.weights.tolist() == [2.0, 0.5] and not lm.weights.flags.writeable
    assert lm.take([1, 0]).weights.tolist() == [0.5, 2.0] and lm.take([1]).source == (v,)
    assert Landmarks([p, v], [v, p]).take([0]).weights is None
    for bad, match in (([1.0], r"shape \(2,\)"), ([1.0, 0.0], "pair 1: weight must be a positive"),
                       ([float("nan"), 1.0], "pair 0: weight"), (["a", 1], "weights must be numbers")):
        with pytest.raises(WorkbenchError, match=match):
            Landmarks([p, v], [v, p], weights=bad)
    with pytest.raises(WorkbenchError, match="pair 2 out of range"):
        lm.take([2])


def test_docstring_examples_run():
    import doctest
    import workbench.model as model
    result = doctest.testmod(model)
    assert result.attempted >= 10 and result.failed == 0
