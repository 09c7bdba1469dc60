"""Skin transfer (workbench.stages.skin): limit, closest-point blend, thesis filtering, inpainting, stage."""

import doctest

import numpy as np
import pytest
import scipy.sparse as sp

import workbench.stages.skin as skin
from workbench.assets.synthetic import synthetic_character, tube_mesh
from workbench.errors import WorkbenchError
from workbench.experiments.datasets import decimate
from workbench.geometry.operators import vertex_areas
from workbench.model import Mesh
from workbench.stages.skin import (SkinTransfer, SkinTransferParams, closest_point_weights, inpaint_weights,
                                   inpainting_operator, inpainting_weights, limit_influences, match_vertices,
                                   thesis_weights, transfer_matrix)


@pytest.fixture(scope="module")
def tube():
    c = synthetic_character(n_frames=1)
    return c.mesh, c.skin.weights


@pytest.fixture(scope="module")
def coarse_tube(tube):
    mesh, _ = tube
    target, _ = decimate(mesh, 0.3)
    return target


def check_valid(W, m, J, k):
    assert W.shape == (m, J)
    assert W.data.min() >= 0 and W.data.max() <= 1 + 1e-12
    assert np.allclose(np.asarray(W.sum(axis=1)).ravel(), 1.0, atol=1e-12)
    assert np.diff(W.indptr).max() <= k


def naive_limit(W, k):
    W = W.toarray()
    out = np.zeros_like(W)
    for i, row in enumerate(W):
        keep = np.argsort(-row, kind="stable")[:k]
        keep = keep[row[keep] > 0]
        out[i, keep] = row[keep] / row[keep].sum()
    return out


# ------------------------------------------------------------------ limit_influences
@pytest.mark.parametrize("k", [1, 2, 4, 7])
def test_limit_keeps_k_largest_and_renormalises(k):
    rng = np.random.default_rng(k)
    W = sp.random(300, 25, density=0.3, format="csr", random_state=rng)
    W = W + sp.csr_matrix((np.full(300, 0.01), (np.arange(300), rng.integers(0, 25, 300))), shape=W.shape)
    got = limit_influences(W, k)
    assert isinstance(got, sp.csr_matrix)
    assert np.diff(got.indptr).max() <= k
    np.testing.assert_allclose(got.toarray(), naive_limit(W, k), atol=1e-15)


def test_limit_breaks_ties_by_lower_joint_and_ignores_explicit_zeros():
    W = sp.csr_matrix((np.array([0.0, 0.25, 0.25, 0.5]), np.array([0, 1, 2, 3]), np.array([0, 4])), shape=(1, 4))
    assert W.nnz == 4
    np.testing.assert_allclose(limit_influences(W, 2).toarray(), [[0, 1 / 3, 0, 2 / 3]])
    np.testing.assert_allclose(limit_influences(W, 4).toarray(), [[0, 0.25, 0.25, 0.5]])


def test_limit_takes_weights_equal_to_rounding_as_a_tie():
    # a vertex's weights, and the same blended with 1e-15 of a neighbour's that breaks their tie
    w = np.array([0.4, 0.2, 0.2, 0.1, 0.1])
    nb = np.array([0.0, 0.0, 0.0, 0.0, 1.0])
    W = sp.csr_matrix(np.vstack([w, (1 - 1e-15) * w + 1e-15 * nb, (1 - 1e-15) * w + 1e-15 * nb[::-1]]))
    got = limit_influences(W, 4).toarray()
    assert np.flatnonzero(got[0]).tolist() == [0, 1, 2, 3]          # the tie at 0.1 keeps joint 3
    np.testing.assert_allclose(got[1:], np.tile(got[0], (2, 1)), atol=1e-14)
    from workbench.model import Skin
    s = Skin(W, np.tile(np.eye(4), (5, 1, 1)), max_influences=5).limited(4)
    np.testing.assert_allclose(s.weights.toarray(), got, atol=1e-14)
    # a real difference is no tie
    assert np.flatnonzero(limit_influences(sp.csr_matrix([[0.4, 0.2, 0.2, 0.1, 0.1 + 1e-9]]), 4).toarray()[0]).tolist() \
        == [0, 1, 2, 4]


def test_limit_rejects_empty_rows_and_bad_k():
    W = sp.csr_matrix(np.array([[1.0, 0], [0, 0], [0, 0], [0.3, 0.7]]))
    with pytest.raises(WorkbenchError, match="row 1 has no weight.*2 rows are empty"):
        limit_influences(W, 2)
    with pytest.raises(WorkbenchError, match="k"):
        limit_influences(sp.csr_matrix(np.eye(2)), 0)
    with pytest.raises(WorkbenchError, match="row 0"):
        limit_influences(sp.csr_matrix(np.array([[-0.5, 1.5]])), 2)


# ------------------------------------------------------------------ closest point (eq. 5.1)
def test_closest_point_on_identical_mesh_reproduces_weights(tube):
    mesh, W = tube
    got = closest_point_weights(mesh, W, mesh)
    np.testing.assert_allclose(got.toarray(), W.toarray(), atol=1e-12)
    T, filtered = thesis_weights(mesh, W, mesh)             # equal areas: nothing to filter
    assert not filtered.any()
    np.testing.assert_allclose(T.toarray(), W.toarray(), atol=1e-12)


def test_closest_point_blends_face_corners():
    tri = Mesh([[0, 0, 0], [2, 0, 0], [0, 2, 0]], [[0, 1, 2]])
    W = sp.csr_matrix(np.eye(3))
    probe = Mesh([[0.5, 0.5, 3.0], [0, 0, 0], [2, 0, 0]], [[0, 1, 2]])
    np.testing.assert_allclose(closest_point_weights(tri, W, probe, max_influences=3).toarray()[0],
                               [0.5, 0.25, 0.25], atol=1e-12)
    np.testing.assert_allclose(closest_point_weights(tri, W, probe, max_influences=1).toarray()[0],
                               [1.0, 0, 0])


@pytest.mark.parametrize("method", ["closest", "thesis", "inpainting"])
@pytest.mark.parametrize("k", [1, 2, 4])
def test_coarse_target_rows_sum_to_one_with_at_most_k(tube, coarse_tube, method, k):
    mesh, W = tube
    r = SkinTransfer(method=method, max_influences=k, cache=False).run(mesh, W, coarse_tube)
    check_valid(r.weights, coarse_tube.n_vertices, W.shape[1], k)
    assert r.filtered.shape == (coarse_tube.n_vertices,) and r.filtered.dtype == bool
    assert (r.matched is None) == (method != "inpainting")
    if method == "thesis":
        assert r.filtered.mean() > 0.5                      # the target is coarser: most vertices are filtered
    if method == "closest":
        assert not r.filtered.any()


# ------------------------------------------------------------------ filtering (Algorithm 5.1)
def band_skin(mesh, rings, segments, band_ring):
    """Joint 0 everywhere, joint 1 only on one ring of the tube (a thin influence)."""
    W = np.zeros((mesh.n_vertices, 2))
    W[:, 0] = 1.0
    band = np.arange(band_ring * segments, (band_ring + 1) * segments)
    W[band] = [0.0, 1.0]
    return sp.csr_matrix(W)


def test_filtering_keeps_a_thin_influence_the_blend_misses():
    # fine tube: rings every 1/12 in height; coarse tube: every 8/12, every other column, so its
    # vertices sit on fine vertices of rings 0, 8, 16, 24, ... The joint lives on fine ring 26 only.
    fine = tube_mesh(rings=49, segments=16)
    coarse = tube_mesh(rings=7, segments=8)
    W = band_skin(fine, 49, 16, band_ring=26)
    plain = closest_point_weights(fine, W, coarse)
    filt, filtered = thesis_weights(fine, W, coarse)
    check_valid(filt, coarse.n_vertices, 2, 4)
    assert plain[:, 1].nnz == 0                              # the blend never touches ring 26
    assert filtered[: 7 * 8].all()                           # every ring vertex stands for more area
    got = filt[:, 1].toarray().ravel()
    near = np.arange(3 * 8, 4 * 8)                           # coarse ring 3 = fine ring 24
    assert np.all(got[near] > 0.01)
    assert set(np.flatnonzero(got > 0)) <= set(near) | set(range(4 * 8, 5 * 8))
    # without filtering the stage gives the blend
    r = SkinTransfer(method="thesis", filtering=False, cache=False).run(fine, W, coarse)
    np.testing.assert_allclose(r.weights.toarray(), plain.toarray())
    assert not r.filtered.any()


def test_filtering_collects_exactly_the_missing_area():
    fine = tube_mesh(rings=33, segments=16)
    coarse = tube_mesh(rings=9, segments=8)
    a_s = vertex_areas(fine.V, fine.F)
    a_t = vertex_areas(coarse.V, coarse.F)
    from workbench.geometry.closest import ClosestPointQuery
    cp = ClosestPointQuery(fine.V, fine.F).query(coarse.V)
    B = skin.barycentric_matrix(cp.faces, cp.barycentric, fine.F, fine.n_vertices)
    need = a_t - B @ a_s
    rows = np.flatnonzero(need > 0)
    C, rings = skin._rings(skin._adjacency(fine.F, fine.n_vertices), a_s, fine.F[cp.faces[rows]], need[rows])
    np.testing.assert_allclose(np.asarray(C.sum(axis=1)).ravel(), need[rows], rtol=1e-9)
    assert C.data.min() > 0 and rings.min() >= 1
    T, filtered = transfer_matrix(fine, coarse)
    assert np.array_equal(np.flatnonzero(filtered), rows)
    assert T.data.min() >= 0
    np.testing.assert_allclose(np.asarray(T.sum(axis=1)).ravel(), 1.0, atol=1e-12)


# ------------------------------------------------------------------ inpainting (Abdrashitov et al. 2023)
@pytest.fixture(scope="module")
def pushed():
    """A regular tube of another resolution with a band of vertices pushed 0.6 outwards: far from the source.

    (Not a qslim-decimated tube: on a cylinder qslim makes slivers spanning the height, whose
    cotangent weights turn negative, and the inpainting overshoots far out of [0, 1] there.)
    """
    target = tube_mesh(rings=13, segments=12)
    V = np.array(target.V)
    band = (V[:, 1] > 1.6) & (V[:, 1] < 2.4) & (np.hypot(V[:, 0], V[:, 2]) > 0.1)
    V[band, 0] *= 2.5
    V[band, 2] *= 2.5
    return target.with_vertices(V), band


def test_inpainting_matched_rows_equal_the_blend(tube, pushed):
    mesh, W = tube
    target, band = pushed
    r = SkinTransfer(method="inpainting", filtering=False, cache=False).run(mesh, W, target)
    assert not r.matched[band].any() and r.matched.sum() > target.n_vertices // 2
    blend = closest_point_weights(mesh, W, target)
    m = r.matched
    np.testing.assert_allclose(r.weights[m].toarray(), blend[m].toarray(), atol=1e-12)
    check_valid(r.weights, target.n_vertices, W.shape[1], 4)
    assert not np.allclose(r.weights[~m].toarray(), blend[~m].toarray(), atol=1e-3)


def test_inpainting_solve_is_the_constrained_minimum(tube, pushed):
    mesh, W = tube
    target, band = pushed
    blend = skin.transfer_matrix(mesh, target, filtering=False)[0] @ W
    matched = match_vertices(mesh, target)
    X = inpaint_weights(target, blend, matched)
    Q = inpainting_operator(target)
    u = ~matched
    Xd = X.toarray()
    np.testing.assert_allclose(Xd[matched], blend[matched].toarray())
    residual = (Q @ Xd)[u]                                   # Q_uu W_u + Q_uk W_k
    scale = abs(Q).max() * abs(Xd).max()
    assert np.abs(residual).max() < 1e-9 * scale
    np.testing.assert_allclose(Xd.sum(axis=1), 1.0, atol=1e-9)   # Q 1 = 0: rows still sum to 1
    assert Xd[u].min() > -0.2 and Xd[u].max() < 1.2                # smooth: barely overshoots
    # the energy is lower than for the blend itself on the unmatched rows
    E = lambda Y: np.einsum("ij,ij->", Y, Q @ Y)
    assert E(Xd) < E(blend.toarray())
    # Q: symmetric positive semi-definite, constants in its null space
    assert abs(Q - Q.T).max() < 1e-9 * abs(Q).max()
    assert np.abs(Q @ np.ones(target.n_vertices)).max() < 1e-9 * abs(Q).max()


def test_inpainting_all_matched_does_not_solve(tube, monkeypatch):
    mesh, W = tube

    def no_solve(*args, **kwargs):
        raise AssertionError("factorize called although every vertex matched")

    monkeypatch.setattr(skin, "factorize", no_solve)
    out, matched, _ = inpainting_weights(mesh, W, mesh)
    assert matched.all()
    np.testing.assert_allclose(out.toarray(), W.toarray(), atol=1e-12)


def test_inpainting_without_any_match_raises(tube):
    mesh, W = tube
    far = mesh.with_vertices(mesh.V + [50.0, 0, 0])
    with pytest.raises(WorkbenchError, match="no target vertex has a match"):
        SkinTransfer(method="inpainting", cache=False).run(mesh, W, far)


def test_inpainting_flipped_normals(tube):
    mesh, W = tube
    flipped = Mesh(mesh.V, mesh.F[:, ::-1])
    assert not match_vertices(mesh, flipped).any()
    assert match_vertices(mesh, flipped, allow_flipped=True).all()


def test_inpainting_part_without_match_keeps_the_blend(tube):
    mesh, W = tube
    away = mesh.V + [0.0, 0, 1.5]                             # a second tube, 1.5 away: unmatched
    both = Mesh(np.r_[mesh.V, away], np.r_[mesh.F, mesh.F + mesh.n_vertices])
    out, matched, _ = inpainting_weights(mesh, W, both)
    n = mesh.n_vertices
    assert matched[:n].all() and not matched[n:].any()
    blend = closest_point_weights(mesh, W, both)
    np.testing.assert_allclose(out.toarray(), blend.toarray(), atol=1e-12)
    with pytest.raises(WorkbenchError, match="no known vertex"):
        inpaint_weights(both, blend, matched)


# ------------------------------------------------------------------ validation
@pytest.mark.parametrize("change, message", [
    (lambda W: sp.vstack([W, W[:1]]).tocsr(), "expected 274 rows"),
    (lambda W: sp.csr_matrix(np.where(np.arange(274)[:, None] == 3, [1.5, -0.5, 0, 0, 0], W.toarray())),
     "row 3 has a negative"),
    (lambda W: W * 0.5, "row 0 sums to 0.5"),
    (lambda W: sp.csr_matrix(np.where(np.arange(274)[:, None] == 7, np.nan, W.toarray())), "row 7 has a non-finite"),
    (lambda W: W.toarray()[:, :, None], "expected shape"),
])
def test_bad_weights_raise(tube, change, message):
    mesh, W = tube
    with pytest.raises(WorkbenchError, match=message):
        SkinTransfer(cache=False).run(mesh, change(W), mesh)


def test_rows_not_summing_name_the_first_bad_row(tube):
    mesh, W = tube
    D = W.toarray()
    D[[12, 40]] *= 1.1
    with pytest.raises(WorkbenchError, match="row 12 sums to 1.1, expected 1 \\(2 rows are off\\)"):
        SkinTransfer(cache=False).run(mesh, sp.csr_matrix(D), mesh)


def test_bad_meshes_and_params_raise(tube):
    mesh, W = tube
    with pytest.raises(WorkbenchError, match="new_source: expected a Mesh"):
        SkinTransfer(cache=False).run(mesh.V, W, mesh)
    with pytest.raises(WorkbenchError, match="target: expected a Mesh"):
        SkinTransfer(cache=False).run(mesh, W, "mesh")
    for bad in (dict(method="nearest"), dict(max_influences=0), dict(max_influences=2.5),
                dict(preset="uniform"), dict(distance_threshold=-1.0), dict(distance_threshold=np.nan),
                dict(angle_threshold=0.0), dict(angle_threshold=200.0), dict(filtering="yes")):
        with pytest.raises(WorkbenchError, match="SkinTransferParams"):
            SkinTransferParams(**bad)
    with pytest.raises(WorkbenchError, match="distance_threshold: expected a finite number > 0, got inf"):
        SkinTransferParams(distance_threshold=np.inf)


def test_non_finite_output_is_caught(tube, monkeypatch):
    mesh, W = tube

    def broken(*args, **kwargs):
        out = sp.csr_matrix(W, copy=True)
        out.data[5] = np.nan
        return out, np.zeros(W.shape[0], bool)

    monkeypatch.setattr(skin, "thesis_weights", broken)
    with pytest.raises(WorkbenchError, match="skin transfer: non-finite weight at target vertex"):
        SkinTransfer(cache=False).run(mesh, W, mesh)


# ------------------------------------------------------------------ stage
def test_stage_caches(tube, coarse_tube, tmp_path):
    mesh, W = tube
    stage = SkinTransfer(cache=tmp_path)
    assert stage.name == "skin_transfer" and stage.params == SkinTransferParams()
    assert not stage.is_cached(mesh, W, coarse_tube)
    first = stage.run(mesh, W, coarse_tube)
    assert stage.is_cached(mesh, W, coarse_tube)
    again = stage.run(mesh, W, coarse_tube)
    assert first.seconds > 0 and again.seconds == first.seconds      # the stored result
    np.testing.assert_array_equal(again.weights.toarray(), first.weights.toarray())
    assert not SkinTransfer(cache=tmp_path, method="closest").is_cached(mesh, W, coarse_tube)


def test_docstring_examples():
    result = doctest.testmod(skin, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 10 and result.failed == 0
