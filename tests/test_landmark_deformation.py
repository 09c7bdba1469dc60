"""Smooth deformations carrying landmarks to their targets (the fitting's landmark-shaped rest frames)."""

import numpy as np
import pytest
import scipy.sparse as sp

from workbench import WorkbenchError
from workbench.assets.synthetic import tube_mesh
from workbench.geometry.landmark_deformation import (biharmonic_offsets, face_scales, scaled_poisson,
                                                     smooth_gradient_fit)
from workbench.geometry.operators import face_areas


@pytest.fixture(scope="module")
def tube():
    return tube_mesh(rings=13, segments=12, height=4.0)


def _rows(n, idx):
    return sp.identity(n, format="csr")[idx]


def test_an_affine_map_of_the_landmarks_is_the_affine_map_of_the_mesh(tube):
    rng = np.random.default_rng(0)
    A = np.eye(3) + 0.3 * rng.standard_normal((3, 3))
    S = _rows(tube.n_vertices, np.arange(0, tube.n_vertices, 9))
    X = smooth_gradient_fit(tube.V, tube.F, S, S @ tube.V @ A.T + [1.0, -2.0, 0.5])
    assert np.allclose(X, tube.V @ A.T + [1.0, -2.0, 0.5], atol=1e-6)


def test_the_smooth_fit_grows_a_part_whose_landmarks_spread_and_reaches_them(tube):
    V = tube.V.copy()
    top = V[:, 1] > 2.0
    T = V.copy()
    T[top] = (V[top] - [0.0, 2.0, 0.0]) * 1.3 + [0.0, 2.0, 0.0]      # the upper half 30 % larger
    idx = np.arange(0, tube.n_vertices, 7)
    S = _rows(tube.n_vertices, idx)
    X = smooth_gradient_fit(V, tube.F, S, T[idx], weight=1000.0)
    assert np.abs(X[idx] - T[idx]).max() < 0.02 * np.ptp(V[:, 1])
    # far closer to the grown tube than the rest shape is, and the upper faces grew
    assert np.linalg.norm(X - T, axis=1).mean() < 0.2 * np.linalg.norm(V - T, axis=1).mean()
    upper = np.all(top[tube.F], axis=1)
    assert np.median(face_scales(V, X, tube.F)[upper]) > 1.2
    assert np.median(face_scales(V, X, tube.F)[~np.any(top[tube.F], axis=1)]) < 1.1


def test_smooth_fit_leaves_its_inputs_alone_and_refuses_bad_ones(tube):
    V0 = tube.V.copy()
    S = _rows(tube.n_vertices, [0, 50, 100])
    P = S @ tube.V
    smooth_gradient_fit(tube.V, tube.F, S, P)
    assert np.array_equal(tube.V, V0)
    with pytest.raises(WorkbenchError, match="expected"):
        smooth_gradient_fit(tube.V, tube.F, S, P[:2])
    with pytest.raises(WorkbenchError, match="weight"):
        smooth_gradient_fit(tube.V, tube.F, S, P, weight=0.0)
    with pytest.raises(WorkbenchError, match="V"):
        smooth_gradient_fit(np.full_like(tube.V, np.nan), tube.F, S, P)


def test_face_scales_of_a_scaled_copy_are_its_factor(tube):
    assert np.allclose(face_scales(tube.V, 1.7 * tube.V + 3.0, tube.F), 1.7)
    with pytest.raises(WorkbenchError, match="shape"):
        face_scales(tube.V, tube.V[:-1], tube.F[:5])


def test_scaled_poisson_scales_about_the_centroid_and_grows_the_faces_asked(tube):
    X = scaled_poisson(tube.V, tube.F, np.full(tube.n_faces, 0.5))
    assert np.allclose(X - X.mean(axis=0), 0.5 * (tube.V - tube.V.mean(axis=0)), atol=1e-3)
    upper = np.all(tube.V[tube.F][:, :, 1] > 2.0, axis=1)
    s = np.where(upper, 1.5, 1.0)
    X = scaled_poisson(tube.V, tube.F, s)
    grown = np.sqrt(face_areas(X, tube.F) / face_areas(tube.V, tube.F))
    assert np.median(grown[upper]) > 1.35 and abs(np.median(grown[~upper]) - 1.0) < 0.1
    with pytest.raises(WorkbenchError, match="positive"):
        scaled_poisson(tube.V, tube.F, -s)
    with pytest.raises(WorkbenchError, match="positive"):
        scaled_poisson(tube.V, tube.F, s[:-1])


def test_biharmonic_offsets_take_their_values_at_the_handles(tube):
    rng = np.random.default_rng(1)
    b = np.array([0, 40, 80, 120, 155])
    D = 0.1 * rng.standard_normal((5, 3))
    out = biharmonic_offsets(tube.V, tube.F, b, D)
    assert np.allclose(out[b], D)
    assert np.allclose(biharmonic_offsets(tube.V, tube.F, b, np.tile([0.0, 0.3, 0.0], (5, 1))), [0.0, 0.3, 0.0])
    with pytest.raises(WorkbenchError, match="distinct"):
        biharmonic_offsets(tube.V, tube.F, np.array([0, 0, 3]), D[:3])
    with pytest.raises(WorkbenchError, match="offsets"):
        biharmonic_offsets(tube.V, tube.F, b, np.full((5, 3), np.nan))
