"""The alignment stage (workbench.stages.alignment): Horn's similarity, applied to the whole source."""

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from workbench import WorkbenchError
from workbench.model import Landmarks, Mesh, SurfacePoint
from workbench.stages.alignment import Alignment


def body(seed=0):
    """A lumpy ellipsoid (642 vertices) with no symmetry a similarity could confuse."""
    m = trimesh.creation.icosphere(subdivisions=3)
    V = np.asarray(m.vertices) * [1.0, 2.0, 0.5]
    V = V * (1 + 0.05 * np.random.default_rng(seed).standard_normal(len(V)))[:, None]
    return Mesh(V, np.asarray(m.faces, dtype=np.int64), name="lumpy")


def moved(mesh, s, R, t):
    return mesh.with_vertices(s * mesh.V @ R.T + t)


def pairs(source, target, idx):
    return Landmarks([SurfacePoint.at_vertex(source, int(i)) for i in idx],
                     [SurfacePoint.at_vertex(target, int(i)) for i in idx])


def test_recovers_the_similarity_and_moves_every_vertex():
    src = body()
    s, R, t = 0.37, Rotation.from_euler("zyx", [2.0, 0.4, -0.9]).as_matrix(), np.array([10.0, -3.0, 0.5])
    tgt = moved(src, s, R, t)
    idx = np.random.default_rng(1).choice(src.n_vertices, 8, replace=False)
    res = Alignment(cache=False).run(src, tgt, pairs(src, tgt, idx))
    assert abs(res.transform.s - s) < 1e-10 and np.abs(res.transform.R - R).max() < 1e-10
    assert np.abs(res.aligned.V - tgt.V).max() < 1e-9          # all vertices, not only the landmarks
    assert res.residual.max() < 1e-9 < res.residual_before.min()
    assert np.array_equal(res.aligned.F, src.F) and res.aligned.name == "aligned(lumpy)"


def test_residual_is_reported_per_pair_for_noisy_landmarks():
    src = body()
    tgt = moved(src, 2.0, np.eye(3), np.zeros(3))
    idx = np.arange(0, 600, 50)
    noisy = tgt.with_vertices(tgt.V + 0.01 * np.random.default_rng(2).standard_normal(tgt.V.shape))
    res = Alignment(cache=False).run(src, noisy, pairs(src, noisy, idx))
    rs, rt = pairs(src, noisy, idx).positions(src, noisy)
    assert res.residual.shape == (len(idx),)
    assert np.allclose(res.residual, np.linalg.norm(res.transform.apply(rs) - rt, axis=1))
    assert 0 < res.residual.mean() < 0.05


def test_a_mirrored_target_is_fitted_only_when_reflections_are_allowed():
    src = body()
    mirror = np.diag([-1.0, 1.0, 1.0])
    tgt = moved(src, 1.0, mirror, np.zeros(3))
    lm = pairs(src, tgt, np.arange(0, 640, 40))
    proper = Alignment(cache=False).run(src, tgt, lm)
    assert np.linalg.det(proper.transform.R) == pytest.approx(1.0) and proper.residual.max() > 0.1
    allowed = Alignment(cache=False, reflection=True).run(src, tgt, lm)
    assert np.linalg.det(allowed.transform.R) == pytest.approx(-1.0) and allowed.residual.max() < 1e-9


def test_switches_keep_what_is_not_fitted():
    src = body()
    tgt = moved(src, 3.0, Rotation.from_euler("x", 0.5).as_matrix(), np.array([1.0, 2.0, 3.0]))
    lm = pairs(src, tgt, np.arange(0, 640, 40))
    no_scale = Alignment(cache=False, scale=False).run(src, tgt, lm)
    assert no_scale.transform.s == 1.0
    fixed = Alignment(cache=False, rotation=False, scale=False).run(src, tgt, lm)
    assert np.array_equal(fixed.transform.R, np.eye(3))


def test_collinear_landmarks_still_align_them():
    src = body()
    tgt = moved(src, 1.5, Rotation.from_euler("y", 0.3).as_matrix(), np.array([0.0, 1.0, 0.0]))
    V = src.V
    line = np.argsort(np.abs(V[:, 0]) + np.abs(V[:, 2]))[:3]       # three vertices near the y axis
    on_line = src.with_vertices(np.where(np.isin(np.arange(len(V)), line)[:, None], V * [0, 1, 0], V))
    tgt_line = moved(on_line, 1.5, Rotation.from_euler("y", 0.3).as_matrix(), np.array([0.0, 1.0, 0.0]))
    res = Alignment(cache=False).run(on_line, tgt_line, pairs(on_line, tgt_line, line))
    assert res.transform.rank == 1 and res.residual.max() < 1e-9
    assert np.all(np.isfinite(res.aligned.V))


def test_bad_landmarks_are_refused():
    src = body()
    tgt = moved(src, 2.0, np.eye(3), np.ones(3))
    with pytest.raises(WorkbenchError, match="at least 3"):
        Alignment(cache=False).run(src, tgt, pairs(src, tgt, [1, 2]))
    far = Landmarks([SurfacePoint(src.n_faces, [1, 0, 0])] * 3, [SurfacePoint(0, [1, 0, 0])] * 3)
    with pytest.raises(WorkbenchError, match="pair 0"):
        Alignment(cache=False).run(src, tgt, far)


def test_pair_weights_weigh_the_fit():
    src = body()
    tgt = moved(src, 2.0, Rotation.from_euler("z", 0.7).as_matrix(), np.array([1.0, 0.0, 0.0]))
    lm = pairs(src, tgt, np.arange(0, 640, 40))
    wrong = Landmarks(list(lm.source), list(lm.target[:-1]) + [SurfacePoint.at_vertex(tgt, 3)])   # one bad pair
    even = Alignment(cache=False).run(src, tgt, wrong)
    w = np.ones(len(lm))
    w[-1] = 1e-9
    trusted = Alignment(cache=False).run(src, tgt, Landmarks(wrong.source, wrong.target, weights=w))
    assert np.abs(trusted.aligned.V - tgt.V).max() < 1e-6 < np.abs(even.aligned.V - tgt.V).max()
