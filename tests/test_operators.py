"""Laplacian, vertex areas, bi-Laplacian and normalisation (workbench.geometry.operators)."""

import igl
import numpy as np
import pytest
import scipy.sparse as sp

from workbench.assets.synthetic import tube_mesh
from workbench.errors import WorkbenchError
from workbench.geometry import operators as ops


def sphere(subdivisions=3, *, bumpy=0.0, seed=0):
    V, F = igl.icosahedron()
    V, F = igl.upsample(V, F, subdivisions)
    V = V / np.linalg.norm(V, axis=1, keepdims=True)
    if bumpy:
        V = V * (1 + bumpy * np.random.default_rng(seed).uniform(-1, 1, size=(len(V), 1)))
    return V, F


@pytest.mark.parametrize("preset", ops.PRESETS)
def test_laplacian_is_symmetric_negative_semidefinite_with_zero_row_sums(preset):
    V, F = sphere(2, bumpy=0.1)
    L = ops.laplacian(V, F, preset=preset)
    assert sp.isspmatrix_csr(L) and L.dtype == np.float64 and L.shape == (len(V), len(V))
    assert abs(L - L.T).max() < 1e-14
    assert abs(L @ np.ones(len(V))).max() < 1e-12
    eig = np.linalg.eigvalsh(L.toarray())
    assert eig.max() < 1e-10 and eig.min() < -1e-3


def test_cotangent_laplacian_is_libigls_and_graph_laplacian_counts_edges():
    V, F = sphere(1)
    assert abs(ops.laplacian(V, F) - igl.cotmatrix(V, F)).max() == 0
    G = ops.laplacian(V, F, preset="thesis")
    edges = igl.edges(F)
    assert G.nnz == len(V) + 2 * len(edges)
    off = G - sp.diags(G.diagonal())
    assert set(off.data.tolist()) == {1.0}
    assert np.array_equal(-G.diagonal(), np.bincount(edges.ravel(), minlength=len(V)))


def test_cotangent_laplacian_of_linear_function_vanishes_inside_flat_patch():
    x, y = np.meshgrid(np.linspace(0, 1, 6), np.linspace(0, 1, 6))
    V = np.c_[x.ravel(), y.ravel(), np.zeros(36)]
    F = []
    for i in range(5):
        for j in range(5):
            a = 6 * i + j
            F += [[a, a + 1, a + 7], [a, a + 7, a + 6]]
    L = ops.laplacian(V, F)
    interior = [6 * i + j for i in range(1, 5) for j in range(1, 5)]
    f = 2 * V[:, 0] - 3 * V[:, 1]
    assert abs((L @ f)[interior]).max() < 1e-12


@pytest.mark.parametrize("preset", ops.PRESETS)
def test_vertex_areas_sum_to_surface_area(preset):
    V, F = sphere(2, bumpy=0.2)
    areas = ops.vertex_areas(V, F, preset=preset)
    assert areas.shape == (len(V),) and areas.dtype == np.float64 and areas.min() > 0
    assert areas.sum() == pytest.approx(ops.face_areas(V, F).sum(), rel=1e-12)


def test_thesis_areas_are_a_third_of_incident_triangles_and_elastiface_are_libigls_voronoi():
    V, F = sphere(1, bumpy=0.2)
    third = np.bincount(F.ravel(), weights=np.repeat(ops.face_areas(V, F) / 3, 3), minlength=len(V))
    assert np.allclose(ops.vertex_areas(V, F, preset="thesis"), third, rtol=1e-13)
    voronoi = igl.massmatrix(V, F, igl.MASSMATRIX_TYPE_VORONOI).diagonal()
    assert np.array_equal(ops.vertex_areas(V, F), voronoi)
    assert np.array_equal(ops.mass_matrix(V, F).diagonal(), voronoi)


@pytest.mark.parametrize("preset", ops.PRESETS)
def test_bilaplacian_is_the_area_weighted_sum_of_squared_laplacians(preset):
    V, F = sphere(2, bumpy=0.1)
    X = np.random.default_rng(1).normal(size=V.shape)
    Q = ops.bilaplacian(V, F, preset=preset)
    areas = ops.vertex_areas(V, F, preset=preset)
    lap = ops.laplace_beltrami(V, F, preset=preset) @ X
    assert abs(Q - Q.T).max() == 0
    assert np.trace(X.T @ (Q @ X)) == pytest.approx(np.sum(areas[:, None] * lap ** 2), rel=1e-12)
    assert abs(Q @ np.ones(len(V))).max() < 1e-9 * abs(Q).max()


def test_bilaplacian_is_scale_invariant_as_a_sum_of_area_weighted_squares():
    V, F = sphere(2, bumpy=0.1)
    X = np.random.default_rng(2).normal(size=V.shape)
    e1 = np.trace(X.T @ (ops.bilaplacian(V, F) @ X))
    e2 = np.trace((7 * X).T @ (ops.bilaplacian(7 * V, F) @ (7 * X)))
    assert e2 == pytest.approx(e1, rel=1e-10)


def test_zero_area_faces_and_vertices_are_errors_not_nans():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [3, 0, 0]], float)
    F = np.array([[0, 1, 2], [1, 3, 4]])                      # face 1 is a segment
    with pytest.raises(WorkbenchError, match=r"1 zero-area faces, the first is face 1 \[1, 3, 4\]"):
        ops.laplacian(V, F)
    assert np.all(np.isfinite(ops.laplacian(V, F, preset="thesis").data))
    V2, F2 = tube_mesh().V, tube_mesh().F
    V2 = np.vstack([V2, [[9, 9, 9]]])                          # an unreferenced vertex
    with pytest.raises(WorkbenchError, match="vertex 274"):
        ops.bilaplacian(V2, F2)


def test_bad_input_is_refused():
    V, F = sphere(0)
    with pytest.raises(WorkbenchError, match="unknown operator preset 'cot'"):
        ops.laplacian(V, F, preset="cot")
    with pytest.raises(WorkbenchError, match=r"expected indices in \[0, 12\)"):
        ops.vertex_areas(V, F + 1)
    with pytest.raises(WorkbenchError, match="non-finite"):
        ops.laplacian(np.where(np.arange(12)[:, None] == 3, np.nan, V), F)
    with pytest.raises(WorkbenchError, match=r"expected shape \(n, 3\)"):
        ops.vertex_areas(V[:, :2], F)


def test_inputs_are_not_modified():
    V, F = sphere(1)
    V0, F0 = V.copy(), F.copy()
    for preset in ops.PRESETS:
        ops.bilaplacian(V, F, preset=preset)
    ops.normalization(V, F).apply(V)
    assert np.array_equal(V, V0) and np.array_equal(F, F0)


@pytest.mark.parametrize("mode", ops.NORMALIZATION_MODES)
def test_normalization_brings_any_scale_to_unit_size_and_undoes(mode):
    V, F = sphere(2, bumpy=0.2)
    for s, shift in ((1.0, 0.0), (250.0, [10, -3, 7]), (1e-3, [1, 1, 1])):
        W = s * V + shift
        norm = ops.normalization(W, F, mode=mode)
        centre, scale = norm                                 # unpacks as a pair
        U = norm.apply(W)
        if mode == "area":
            assert ops.face_areas(U, F).sum() == pytest.approx(1.0, rel=1e-12)
            assert np.allclose((ops.face_areas(U, F)[:, None] * U[F].mean(axis=1)).sum(axis=0), 0, atol=1e-12)
        else:
            assert np.linalg.norm(U.max(axis=0) - U.min(axis=0)) == pytest.approx(1.0, rel=1e-12)
        assert np.allclose(norm.undo(U), W, rtol=1e-13, atol=1e-12 * s)
    with pytest.raises(WorkbenchError, match="unknown mode 'box'"):
        ops.normalization(V, F, mode="box")
    with pytest.raises(WorkbenchError, match="zero total area"):
        ops.normalization(np.zeros_like(V), F)


def test_vertex_areas_leave_out_zero_area_faces():
    # a projected mesh may put two vertices on one point: that face adds no area and no NaN
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [1, 1, 0.0]])
    F = np.array([[0, 1, 2], [1, 3, 2], [1, 4, 3]])
    for preset in ("elastiface", "thesis"):
        a = ops.vertex_areas(V, F, preset=preset)
        assert np.all(np.isfinite(a)) and a.sum() == pytest.approx(1.0) and a[4] == 0
