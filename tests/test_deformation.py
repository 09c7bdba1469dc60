"""Deformation gradients: identity at rest, zero smoothness for affine maps, adjacency."""

import numpy as np
import pytest
import scipy.sparse as sp

from workbench import WorkbenchError
from workbench.assets.synthetic import tube_mesh
from workbench.geometry.deformation import deformation_gradient_operator, face_adjacency, fourth_vertices


@pytest.fixture(scope="module")
def tube():
    return tube_mesh()


def _gradients(G, Y):
    return (G @ Y).reshape(-1, 3, 3).transpose(0, 2, 1)        # T_f[c, k]


def test_rest_shape_has_identity_gradients(tube):
    G = deformation_gradient_operator(tube.V, tube.F)
    T = _gradients(G, np.vstack([tube.V, fourth_vertices(tube.V, tube.F)]))
    assert np.allclose(T, np.eye(3), atol=1e-10)


def test_affine_map_gives_its_matrix_everywhere(tube):
    rng = np.random.default_rng(0)
    A = rng.normal(size=(3, 3)) + 3 * np.eye(3)
    t = rng.normal(size=3)
    G = deformation_gradient_operator(tube.V, tube.F)
    Y = np.vstack([tube.V, fourth_vertices(tube.V, tube.F)]) @ A.T + t
    assert np.allclose(_gradients(G, Y), A, atol=1e-9)
    adj = face_adjacency(tube.F)
    D = sp.csr_matrix((np.r_[np.ones(len(adj)), -np.ones(len(adj))],
                       (np.r_[np.arange(len(adj)), np.arange(len(adj))], adj.T.ravel())), shape=(len(adj), tube.n_faces))
    assert np.abs(sp.kron(D, sp.identity(3)) @ (G @ Y)).max() < 1e-9


def test_adjacency_of_a_closed_mesh(tube):
    adj = face_adjacency(tube.F)
    assert len(adj) == 3 * tube.n_faces // 2                 # closed manifold: every edge has two faces
    assert np.all(adj[:, 0] != adj[:, 1])


def test_zero_area_face_is_refused():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    with pytest.raises(WorkbenchError, match="zero area"):
        fourth_vertices(V, np.array([[0, 1, 2]]))


def test_smoothness_energy_is_the_operator_norm_over_the_pairs_and_needs_a_pair():
    from workbench.geometry.deformation import gradient_difference_operator, smoothness_energy

    rng = np.random.default_rng(4)
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.2]])
    F = np.array([[0, 1, 2], [1, 3, 2]])
    D, p = gradient_difference_operator(V, F)
    Y = rng.normal(size=(len(V) + len(F), 3))
    assert np.isclose(smoothness_energy(V, F).value(Y), np.sum((D @ Y) ** 2) / p)
    with pytest.raises(WorkbenchError, match="no two faces sharing an edge"):
        smoothness_energy(V, F[:1])
