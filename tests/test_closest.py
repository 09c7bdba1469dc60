"""Closest points on a mesh and (face, barycentric) evaluation (workbench.geometry.closest)."""

import igl
import numpy as np
import pytest

from workbench.assets.synthetic import tube_mesh
from workbench.errors import WorkbenchError
from workbench.geometry.closest import (ClosestPointQuery, barycentric_on_faces, canonical_faces,
                                        closest_points, evaluate)
from workbench.model import Mesh


def brute_force_distance(P, V, F):
    """Squared distance to the mesh by projecting onto planes, edges and corners."""
    return per_face_distance(P, V, F).min(axis=1)


def per_face_distance(P, V, F):
    """``(k, m)``: squared distance from every point to every triangle."""
    out = []
    for tri in V[F]:
        a, b, c = tri
        n = np.cross(b - a, c - a)
        n /= np.linalg.norm(n)
        cand = [P - ((P - a) @ n)[:, None] * n]                       # plane projection
        inside = igl.barycentric_coordinates(cand[0], np.tile(a, (len(P), 1)), np.tile(b, (len(P), 1)),
                                             np.tile(c, (len(P), 1))).min(axis=1) >= 0
        d = np.where(inside, np.sum((P - cand[0]) ** 2, axis=1), np.inf)
        for p, q in ((a, b), (b, c), (c, a)):
            t = np.clip((P - p) @ (q - p) / ((q - p) @ (q - p)), 0, 1)
            d = np.minimum(d, np.sum((p + t[:, None] * (q - p) - P) ** 2, axis=1))
        out.append(d)
    return np.stack(out, axis=1)


def test_matches_brute_force_and_barycentrics_reproduce_points():
    mesh = tube_mesh(rings=5, segments=8)
    rng = np.random.default_rng(0)
    P = rng.uniform(-1, 1, size=(300, 3)) * [1, 3, 1] + [0, 2, 0]
    hit = closest_points(P, mesh.V, mesh.F)
    assert hit.sqr_distance.shape == (300,) and hit.faces.dtype == np.int64
    assert hit.points.shape == (300, 3) and hit.barycentric.shape == (300, 3)
    assert np.allclose(hit.sqr_distance, brute_force_distance(P, mesh.V, mesh.F), atol=1e-12)
    assert np.allclose(np.sum((hit.points - P) ** 2, axis=1), hit.sqr_distance, atol=1e-12)
    assert hit.barycentric.min() >= 0 and np.allclose(hit.barycentric.sum(axis=1), 1, atol=1e-15)
    assert np.allclose(evaluate(mesh, hit.faces, hit.barycentric), hit.points, atol=1e-12)
    assert np.allclose(hit.distance ** 2, hit.sqr_distance)


def test_canonical_faces_name_each_point_on_an_edge_or_vertex_by_its_lowest_face():
    mesh = tube_mesh(rings=5, segments=8)
    rng = np.random.default_rng(1)
    P = rng.uniform(-1, 1, size=(400, 3)) * [1.5, 3, 1.5] + [0, 2, 0]      # many outside convex edges
    hit = closest_points(P, mesh.V, mesh.F)
    faces, bary = canonical_faces(mesh.F, hit.faces, hit.barycentric)
    zeros = (hit.barycentric <= 1e-12).sum(axis=1)
    assert (zeros == 1).sum() > 50 and (zeros == 2).sum() > 5 and (zeros == 0).sum() > 50
    assert np.allclose(evaluate(mesh, faces, bary), hit.points, atol=1e-12)        # the same points
    assert bary.min() >= 0 and np.allclose(bary.sum(axis=1), 1)
    inside = zeros == 0
    assert np.array_equal(faces[inside], hit.faces[inside]) and np.array_equal(bary[inside], hit.barycentric[inside])
    # the lowest of the faces the point lies on: those as close as the closest (to rounding)
    d = per_face_distance(P, mesh.V, mesh.F)
    lowest = np.argmax(d <= d.min(axis=1, keepdims=True) + 1e-12, axis=1)
    assert np.array_equal(faces, np.where(inside, hit.faces, lowest))
    with pytest.raises(WorkbenchError, match="canonical_faces"):
        canonical_faces(mesh.F, [mesh.n_faces], [[1.0, 0.0, 0.0]])


def test_nearest_gives_the_positions_of_query():
    mesh = tube_mesh(rings=5, segments=8)
    P = np.random.default_rng(3).normal(size=(200, 3)) + [0, 2, 0]
    query = ClosestPointQuery(mesh.V, mesh.F)
    hit = query.query(P)
    d2, C = query.nearest(P)
    assert np.array_equal(d2, hit.sqr_distance) and np.array_equal(C, hit.points)
    assert d2.shape == (200,) and C.shape == (200, 3) and C.dtype == np.float64
    assert query.nearest(np.zeros((0, 3)))[1].shape == (0, 3)
    with pytest.raises(WorkbenchError, match="closest points: P"):
        query.nearest(np.zeros((4, 2)))


def test_points_on_the_surface_are_found_exactly():
    mesh = tube_mesh()
    rng = np.random.default_rng(1)
    f = rng.integers(0, mesh.n_faces, size=100)
    b = rng.dirichlet([1, 1, 1], size=100)
    P = evaluate(mesh, f, b)
    hit = ClosestPointQuery(mesh.V, mesh.F).query(P)
    assert hit.sqr_distance.max() < 1e-24
    assert np.allclose(evaluate(mesh, hit.faces, hit.barycentric), P, atol=1e-12)


def test_query_is_reusable_and_keeps_its_own_copy():
    mesh = tube_mesh(rings=4, segments=6)
    V = np.array(mesh.V)
    query = ClosestPointQuery(V, mesh.F)
    P = np.random.default_rng(2).normal(size=(50, 3))
    first = query.query(P)
    V += 10.0                                                   # the caller's array changes
    again = query.query(P)
    assert np.array_equal(first.faces, again.faces) and np.array_equal(first.points, again.points)
    assert not first.points.flags.writeable
    assert len(query.query(np.zeros((0, 3)))) == 0


def test_evaluate_carries_surface_points_to_a_mesh_of_the_same_topology():
    mesh = tube_mesh(rings=4, segments=6)
    moved = mesh.with_vertices(mesh.V * 2 + 1)
    hit = closest_points(mesh.V[:10] * 1.01, mesh.V, mesh.F)
    on_moved = evaluate((moved.V, moved.F), hit.faces, hit.barycentric)
    assert np.allclose(on_moved, hit.points * 2 + 1)


def test_zero_area_faces_get_well_defined_barycentrics():
    V = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 0, 0]], float)
    b = barycentric_on_faces(V, [[0, 1, 2], [0, 3, 0]], [0, 1], [[1.5, 0, 0], [0, 0, 0]])
    assert np.all(np.isfinite(b)) and np.allclose(b.sum(axis=1), 1)
    assert np.allclose(evaluate((V, [[0, 1, 2], [0, 3, 0]]), [0, 1], b), [[1.5, 0, 0], [0, 0, 0]])
    mesh = Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [3, 0, 0], [4, 0, 0]], [[0, 1, 2], [1, 3, 4]])
    hit = closest_points([[3.5, 1.0, 0.0]], mesh.V, mesh.F)
    assert np.all(np.isfinite(hit.barycentric))
    assert np.allclose(evaluate(mesh, hit.faces, hit.barycentric), hit.points)


def test_bad_input_is_refused():
    mesh = tube_mesh(rings=3, segments=4)
    with pytest.raises(WorkbenchError, match=r"P: expected shape \(n, 3\)"):
        closest_points(np.zeros((4, 2)), mesh.V, mesh.F)
    with pytest.raises(WorkbenchError, match="non-finite"):
        closest_points([[np.nan, 0, 0]], mesh.V, mesh.F)
    with pytest.raises(WorkbenchError, match=r"point 1 is on face 99, expected a face index in \[0, 24\)"):
        evaluate(mesh, [0, 99], np.full((2, 3), 1 / 3))
    with pytest.raises(WorkbenchError, match="expected a Mesh or a pair"):
        evaluate(42, [0], [[1, 0, 0]])
    with pytest.raises(WorkbenchError, match="expected indices"):
        ClosestPointQuery(mesh.V, mesh.F + 100)


@pytest.mark.assets
def test_agrees_with_trimesh_on_the_makehuman_body():
    trimesh = pytest.importorskip("trimesh")
    pytest.importorskip("rtree")
    import trimesh.proximity

    from workbench.assets.makehuman import load_body_mesh

    body = load_body_mesh()
    rng = np.random.default_rng(3)
    P = body.V[rng.choice(body.n_vertices, 500, replace=False)] + rng.normal(scale=0.1, size=(500, 3))
    hit = ClosestPointQuery(body.V, body.F).query(P)
    _, distance, _ = trimesh.proximity.closest_point(trimesh.Trimesh(body.V, body.F, process=False), P)
    assert np.allclose(np.sqrt(hit.sqr_distance), distance, atol=1e-5)


def test_mesh_query_is_built_once_per_mesh_and_let_go_with_it():
    import gc
    import weakref

    from workbench.geometry.closest import mesh_query

    V, F = [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]]
    m = Mesh(V, F)
    q = mesh_query(m)
    assert mesh_query(m) is q and mesh_query(Mesh(V, F)) is not q      # per object, not per content
    assert q.query([[0.25, 0.25, 1.0]]).faces.tolist() == [0]
    gone = weakref.ref(q)
    del m, q
    gc.collect()
    assert gone() is None
    with pytest.raises(WorkbenchError, match="mesh_query: expected a Mesh"):
        mesh_query((V, F))
