"""Mesh defect checks and the unreferenced-vertex repair (workbench.geometry.checks)."""

import logging

import igl
import numpy as np
import pytest

from workbench.assets.synthetic import tube_mesh
from workbench.errors import WorkbenchError
from workbench.geometry.checks import check_mesh, clean_mesh, drop_degenerate_faces
from workbench.model import Mesh


def test_a_clean_closed_mesh_has_no_findings():
    report = check_mesh(tube_mesh())
    assert report.ok and report.fatal == [] and report.notes == []
    assert report.n_components == 1 and report.n_boundary_edges == 0 and report.n_inconsistent_edges == 0
    assert "no defects" in report.summary()


def test_zero_area_faces_are_refused_with_count_and_first_face():
    tube = tube_mesh(rings=3, segments=4)
    n = tube.n_vertices
    V = np.vstack([tube.V, [[5, 0, 0], [6, 0, 0], [7, 0, 0]]])
    F = np.vstack([tube.F, [[n, n + 1, n + 2], [n, n, n + 1]]])          # collinear, repeated vertex
    mesh = Mesh(V, F)
    with pytest.raises(WorkbenchError, match=rf"target: 2 zero-area faces \(the first is face 24 \[{n}, {n + 1}, {n + 2}\]\)"):
        check_mesh(mesh, what="target")
    report = check_mesh(mesh, strict=False)
    assert report.zero_area_faces.tolist() == [24, 25] and not report.ok


def test_non_manifold_edges_and_duplicate_faces_are_refused():
    V = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]]
    fin = Mesh(V, [[0, 1, 2], [1, 0, 3], [0, 1, 4]])                    # three faces on edge 0-1
    with pytest.raises(WorkbenchError, match=r"1 non-manifold edges .* the first is edge \[0, 1\]"):
        check_mesh(fin)
    dup = Mesh(V[:4], [[0, 1, 2], [1, 0, 3], [2, 0, 1]])
    report = check_mesh(dup, strict=False)
    assert report.duplicate_faces.tolist() == [2]
    assert report.non_manifold_edges.tolist() == [[0, 1]]
    with pytest.raises(WorkbenchError, match=r"1 duplicate faces \(the first is face 2 \[2, 0, 1\]\)"):
        report.raise_if_fatal()


def test_components_boundaries_orientation_and_unreferenced_vertices_are_only_reported():
    a, b = tube_mesh(rings=3, segments=5), tube_mesh(rings=4, segments=6)
    F_b = b.F + a.n_vertices
    F_b = np.vstack([F_b[:-1], F_b[-1, ::-1]])                           # one face flipped
    V = np.vstack([a.V, b.V + 5, [[9, 9, 9]]])                          # + an unreferenced vertex
    F = np.vstack([a.F[2:], F_b])                                        # two faces removed: a hole
    report = check_mesh(Mesh(V, F))
    assert report.ok
    assert report.n_components == 2 and report.component_sizes.tolist() == [b.n_vertices, a.n_vertices]
    assert report.unreferenced_vertices.tolist() == [len(V) - 1]
    assert report.n_boundary_edges == 4
    assert report.n_inconsistent_edges == 3
    text = report.summary()
    for words in ("2 connected components", "1 unreferenced vertices", "4 boundary edges",
                  "3 inconsistently oriented edges"):
        assert words in text


def test_clean_mesh_drops_unreferenced_vertices_with_a_map_back(caplog):
    tube = tube_mesh(rings=3, segments=4)
    V = np.vstack([[[7, 7, 7]], tube.V[:5], [[8, 8, 8]], tube.V[5:]])
    remap = np.r_[np.arange(1, 6), np.arange(7, len(V))]                # old index of each tube vertex
    F = remap[tube.F]
    mesh = Mesh(V, F, name="padded", groups={"all": np.arange(len(F))},
                vertex_map=np.arange(100, 100 + len(V)))
    with caplog.at_level(logging.INFO, logger="workbench.geometry.checks"):
        cleaned, back = clean_mesh(mesh)
    assert "padded: dropped 2 unreferenced vertices (the first is vertex 0)" in caplog.text
    assert np.array_equal(back, remap)
    assert np.array_equal(cleaned.V, tube.V) and np.array_equal(cleaned.F, tube.F)
    assert np.array_equal(cleaned.vertex_map, 100 + remap)
    assert np.array_equal(cleaned.groups["all"], mesh.groups["all"]) and cleaned.name == "padded"
    assert np.array_equal(cleaned.V[np.arange(cleaned.n_vertices)], mesh.V[back])
    assert check_mesh(cleaned).unreferenced_vertices.size == 0
    same, identity = clean_mesh(tube)
    assert same is tube and np.array_equal(identity, np.arange(tube.n_vertices))


def test_drop_degenerate_faces_keeps_the_surface_and_maps_faces_back(caplog):
    tube = tube_mesh(rings=3, segments=4)
    V = np.vstack([tube.V, 0.5 * (tube.V[0] + tube.V[1])])               # a point between two vertices
    k = len(tube.V)
    F = np.vstack([tube.F[:3], [[0, k, 1]], tube.F[3:], tube.F[[2]][:, ::-1], [[4, 4, 5]]])
    # faces 3 (its corners on one line) and the last (a repeated vertex) have no
    # area; the one before repeats face 2 in the other orientation
    mesh = Mesh(V, F, name="worn", groups={"some": np.array([0, 3, 4, len(F) - 1])}, vertex_map=np.arange(len(V)) + 7)
    with caplog.at_level(logging.WARNING, logger="workbench.geometry.checks"):
        repaired, kept = drop_degenerate_faces(mesh)
    assert f"worn: dropped 2 zero-area and 1 duplicate faces (the first is face 3 [0, {k}, 1])" in caplog.text
    assert np.array_equal(kept, np.r_[np.arange(3), np.arange(4, len(tube.F) + 1)])
    assert np.array_equal(repaired.F, tube.F) and np.array_equal(repaired.F, F[kept])
    assert np.array_equal(repaired.V, V) and np.array_equal(repaired.vertex_map, mesh.vertex_map)
    assert repaired.groups["some"].tolist() == [0, 3]                   # faces 0 and 4 of the input
    assert np.allclose(igl.doublearea(V, F[[3, len(F) - 1]]), 0)       # the surface lost nothing but a copy
    report = check_mesh(repaired)                                        # the new vertex is on no face now
    assert report.ok and report.unreferenced_vertices.tolist() == [k]
    same, identity = drop_degenerate_faces(tube)
    assert same is tube and np.array_equal(identity, np.arange(tube.n_faces))
    with pytest.raises(WorkbenchError, match="every face is zero-area or a duplicate"):
        drop_degenerate_faces(Mesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]]))
    with pytest.raises(WorkbenchError, match="expected a Mesh"):
        drop_degenerate_faces("mesh.obj")


def test_finds_single_defects_on_a_large_mesh():
    # 163842 vertices (3x the largest body of the timing ladder): the checks are vectorised, so a
    # mesh this size is checked in the test suite; how long it takes is not asserted here (shared,
    # noisy machines), only that one defect among 327680 faces is found and named
    V, F = igl.icosahedron()
    V, F = igl.upsample(V, F, 7)
    report = check_mesh(Mesh(V, F))
    assert report.ok and report.n_components == 1 and report.n_boundary_edges == 0
    k = len(F) // 2
    worn = Mesh(V, np.vstack([F, F[k][[1, 2, 0]]]))                    # one face again, rotated
    with pytest.raises(WorkbenchError, match=f"1 duplicate faces \\(the first is face {len(F)} "):
        check_mesh(worn)
    report = check_mesh(worn, strict=False)
    assert report.duplicate_faces.tolist() == [len(F)] and len(report.non_manifold_edges) == 3
    assert report.zero_area_faces.size == 0 and report.n_components == 1


def test_bad_input():
    with pytest.raises(WorkbenchError, match="expected a Mesh"):
        check_mesh("mesh.obj")
    with pytest.raises(WorkbenchError, match="expected a Mesh"):
        clean_mesh(None)
