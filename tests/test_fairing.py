"""Joint fairing (workbench.stages.fairing) on spheres: what the flow removes, what it keeps."""

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from workbench import WorkbenchError
from workbench.model import Landmarks, Mesh, SurfacePoint
from workbench.stages.fairing import Fairing, FairingParams


def sphere(radius=1.0, *, noise=0.0, seed=0, subdivisions=3):
    """An icosphere (642 vertices), each vertex moved radially by `noise` x radius x N(0, 1)."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    V = np.asarray(m.vertices, dtype=np.float64)
    r = radius * (1.0 + noise * np.random.default_rng(seed).standard_normal(len(V)))
    return Mesh(V * r[:, None], np.asarray(m.faces, dtype=np.int64))


def vertex_landmarks(source, target, k=12, seed=0):
    """`k` pairs on the same vertex numbers of two meshes with one vertex numbering."""
    idx = np.random.default_rng(seed).choice(source.n_vertices, k, replace=False)
    return Landmarks([SurfacePoint.at_vertex(source, int(i)) for i in idx],
                     [SurfacePoint.at_vertex(target, int(i)) for i in idx])


def radial_noise(V):
    """``(mean radius, std of radius / mean radius)`` about the centroid."""
    r = np.linalg.norm(V - V.mean(axis=0), axis=1)
    return r.mean(), r.std() / r.mean()


def area(mesh):
    return trimesh.Trimesh(mesh.V, mesh.F, process=False).area


def test_flow_removes_detail_below_the_wavelength_and_keeps_the_body():
    src, tgt = sphere(noise=0.02, seed=1), sphere(1.2, noise=0.02, seed=2)
    lm = vertex_landmarks(src, tgt)
    # edges are ~0.035 sqrt(area) long here, so per-vertex noise has wavelengths of ~0.07 and up;
    # a 0.2 wavelength is about 6 edges, the sphere's own curvature ~1.7
    res = Fairing(cache=False, wavelength=0.2).run(src, tgt, lm)
    for before, after in ((src, res.faired_source), (tgt, res.faired_target)):
        r0, noise0 = radial_noise(before.V)
        r1, noise1 = radial_noise(after.V)
        assert noise1 < 0.3 * noise0                     # the detail is gone (measured 0.23-0.24x)
        assert abs(r1 / r0 - 1) < 0.01                   # the body is kept (no collapse; 0.3 %)
    assert np.array_equal(res.faired_source.F, src.F) and np.array_equal(res.faired_target.F, tgt.F)


def test_a_shorter_wavelength_keeps_more_detail():
    src, tgt = sphere(noise=0.02, seed=1), sphere(noise=0.02, seed=2)
    lm = vertex_landmarks(src, tgt)
    noise = [radial_noise(Fairing(cache=False, wavelength=w).run(src, tgt, lm).faired_source.V)[1]
             for w in (0.005, 0.1, 0.2)]
    assert noise[0] > 0.99 * radial_noise(src.V)[1]      # below the mesh's resolution: nothing to remove
    assert noise[0] > noise[1] > noise[2]


def test_the_thesis_form_minimised_long_collapses_and_the_flow_does_not():
    src, tgt = sphere(noise=0.01, seed=1), sphere(noise=0.01, seed=2)
    lm = vertex_landmarks(src, tgt)
    thesis = Fairing(cache=False, form="thesis", thesis_lbfgs_iterations=300, tol=0.0).run(src, tgt, lm)
    flow = Fairing(cache=False, form="flow", wavelength=0.2).run(src, tgt, lm)
    assert area(thesis.faired_source) < 0.5 * area(src)      # E_fair alone has no term that keeps the shape
    assert abs(area(flow.faired_source) / area(src) - 1) < 0.05


def test_result_follows_a_similarity_of_the_inputs():
    src, tgt = sphere(noise=0.02, seed=1), sphere(1.2, noise=0.02, seed=2)
    lm = vertex_landmarks(src, tgt)
    s, R, t = 7.5, Rotation.from_euler("xyz", [0.3, -1.1, 2.0]).as_matrix(), np.array([4.0, -2.0, 30.0])
    move = lambda m: m.with_vertices(s * m.V @ R.T + t)
    base = Fairing(cache=False, wavelength=0.2).run(src, tgt, lm)
    moved = Fairing(cache=False, wavelength=0.2).run(move(src), move(tgt), lm)
    for a, b in ((base.faired_source, moved.faired_source), (base.faired_target, moved.faired_target)):
        assert np.abs(s * a.V @ R.T + t - b.V).max() < 1e-6 * s
    assert np.allclose(base.energy, moved.energy, rtol=1e-6)         # the energy lives in the normalised frame


def test_landmarks_are_pulled_together_and_the_loop_stops_when_they_stop_moving():
    src, tgt = sphere(noise=0.01, seed=1), sphere(noise=0.01, seed=2)
    tgt = tgt.with_vertices(tgt.V + [0.3, 0.0, 0.0])
    lm = vertex_landmarks(src, tgt)
    gap0 = np.sqrt(np.mean(np.sum(np.subtract(*lm.positions(src, tgt)) ** 2, axis=1))) / np.sqrt(area(tgt))
    thesis = Fairing(cache=False, form="thesis", max_iterations=30, tol=1e-4).run(src, tgt, lm)
    assert thesis.landmark_gap[-1] < 0.3 * gap0                     # measured 0.19x
    flow = Fairing(cache=False, wavelength=0.1, max_iterations=30, tol=1e-4).run(src, tgt, lm)
    assert flow.iterations == len(flow.energy) == len(flow.landmark_motion) == len(flow.landmark_gap)
    assert flow.iterations < 30 and flow.landmark_motion[-1] < 1e-4   # stopped by the tolerance (6)
    assert np.all(np.diff(flow.landmark_gap) < 0)                     # each step closes the gap a little
    capped = Fairing(cache=False, wavelength=0.1, max_iterations=2, tol=0.0).run(src, tgt, lm)
    assert capped.iterations == 2 and len(capped.solver_info) == 2
    assert np.all(np.isfinite(flow.energy))


@pytest.mark.parametrize("kwargs, match", [
    (dict(lambda1=-1.0), "lambda1"), (dict(wavelength=float("nan")), "wavelength"),
    (dict(form="euler"), "form"), (dict(solver="cg"), "solver"), (dict(max_iterations=0), "max_iterations"),
    (dict(wavelength=0.0), "wavelength"), (dict(lambda1=0.0), "lambda1"),
    (dict(form="thesis", thesis_lbfgs_iterations=0), "thesis_lbfgs_iterations"),
])
def test_bad_parameters_are_refused(kwargs, match):
    with pytest.raises(WorkbenchError, match=match):
        FairingParams(**kwargs)


def test_too_few_or_foreign_landmarks_are_refused():
    src, tgt = sphere(), sphere()
    lm = vertex_landmarks(src, tgt, k=2)
    with pytest.raises(WorkbenchError, match="at least 3"):
        Fairing(cache=False).run(src, tgt, lm)
    far = Landmarks([SurfacePoint(src.n_faces + 5, [1, 0, 0])] * 3, [SurfacePoint(0, [1, 0, 0])] * 3)
    with pytest.raises(WorkbenchError, match="pair 0"):
        Fairing(cache=False).run(src, tgt, far)


def test_pair_weights_scale_the_landmark_terms():
    src, tgt = sphere(noise=0.01, seed=1), sphere(noise=0.01, seed=2)
    tgt = tgt.with_vertices(tgt.V + [0.3, 0.0, 0.0])
    lm = vertex_landmarks(src, tgt)
    doubled = Landmarks(lm.source, lm.target, weights=np.full(len(lm), 2.0))
    a = Fairing(cache=False, form="thesis", max_iterations=3).run(src, tgt, doubled)
    b = Fairing(cache=False, form="thesis", max_iterations=3, lambda2=200.0, lambda3=2.0).run(src, tgt, lm)
    assert np.abs(a.faired_source.V - b.faired_source.V).max() < 1e-9
