"""A dense target's decimated working copy (workbench.stages.decimation) and the final model on the dense target."""

import logging

import igl
import numpy as np
import pytest

from workbench import WorkbenchError
from workbench.assets.synthetic import tube_mesh
from workbench.geometry.closest import ClosestPointQuery
from workbench.model import Mesh
from workbench.stages.correspondence import FinalModel
from workbench.stages.decimation import (MAX_TARGET_VERTICES, MIN_ANGLE, Decimation, DecimationParams, decimate_to,
                                         min_angles)


def _dense(mesh: Mesh, times: int = 1) -> Mesh:
    V, F = mesh.V, mesh.F
    for _ in range(times):
        V, F = igl.upsample(V, F)
    return Mesh(np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64), name=f"{mesh.name}-dense")


def test_decimation_reaches_the_vertex_count_and_keeps_the_surface():
    tube = tube_mesh(rings=40, segments=24)
    dense = _dense(tube, 2)
    out = decimate_to(dense, 1500)
    assert out.n_vertices == 1500 and out.F.max() == out.n_vertices - 1
    size = float(np.ptp(dense.V, axis=0).max())
    off = np.sqrt(ClosestPointQuery(dense.V, dense.F).query(out.V).sqr_distance)
    back = np.sqrt(ClosestPointQuery(out.V, out.F).query(dense.V).sqr_distance)
    assert off.max() < 1e-3 * size and back.max() < 0.02 * size
    assert decimate_to(dense, dense.n_vertices) is dense


def test_slivers_of_the_quadric_error_copy_are_relaxed_on_the_surface(caplog):
    """Subdivided flat, a tube leaves qslim's collapses free: its copy gets angles near 0, which would make
    the fairing's cotangent operators singular; their vertices are moved until none is left."""
    dense = _dense(tube_mesh(rings=40, segments=24), 2)
    V, F = igl.qslim(dense.V, dense.F, dense.n_faces - 2 * (dense.n_vertices - 1000))[-4:-2]
    assert min_angles(V, F).min() < 1e-3
    with caplog.at_level(logging.INFO, logger="workbench.stages.decimation"):
        out = decimate_to(dense, 1000)
    assert out.name.endswith("qslim1000") and "collapsing" not in caplog.text
    assert out.n_vertices == 1000 and min_angles(out.V, out.F).min() >= MIN_ANGLE
    assert np.sqrt(ClosestPointQuery(dense.V, dense.F).query(out.V).sqr_distance).max() < 1e-6
    moved = np.linalg.norm(out.V - np.asarray(V)[np.unique(F)], axis=1)
    assert 0 < (moved > 0).sum() < 0.2 * out.n_vertices                 # only around the slivers


def test_slivers_left_after_relaxing_make_it_collapse_the_shortest_edges_instead(caplog, monkeypatch):
    import workbench.stages.decimation as decimation

    monkeypatch.setattr(decimation, "RELAX_ROUNDS", 0)
    dense = _dense(tube_mesh(rings=40, segments=24), 2)
    with caplog.at_level(logging.INFO, logger="workbench.stages.decimation"):
        out = decimate_to(dense, 1000)
    assert "collapsing the shortest edges instead" in caplog.text and out.name.endswith("decimate1000")
    assert out.n_vertices == 1000 and min_angles(out.V, out.F).min() >= MIN_ANGLE


def test_a_target_that_no_copy_keeps_well_shaped_is_used_as_it_is(caplog, monkeypatch):
    import workbench.stages.decimation as decimation

    monkeypatch.setattr(decimation, "MIN_ANGLE", 80.0)         # no triangulation of a tube has that
    tube = tube_mesh(rings=40, segments=24)
    with caplog.at_level(logging.INFO, logger="workbench.stages.decimation"):
        res = Decimation(max_target_vertices=500, cache=False).run(tube)
    assert res.mesh is tube and not res.decimated
    assert "no copy of" in caplog.text and "it is used as it is (962 vertices)" in caplog.text


def test_the_stage_leaves_a_target_within_the_limit_as_it_is_and_logs_a_decimation(caplog):
    tube = tube_mesh(rings=40, segments=24)
    same = Decimation(cache=False).run(tube)
    assert same.mesh is tube and not same.decimated and MAX_TARGET_VERTICES == 100_000
    with caplog.at_level(logging.INFO, logger="workbench.stages.decimation"):
        res = Decimation(max_target_vertices=500, cache=False).run(tube)
    assert res.decimated and res.mesh.n_vertices == 500
    assert "962 vertices are more than max_target_vertices=500" in caplog.text


def _bowtie(mesh: Mesh) -> Mesh:
    """`mesh` less two faces that share only one vertex: two holes meet there (a non-manifold vertex)."""
    F = mesh.F
    v = F[len(F) // 2, 0]
    around = np.flatnonzero((F == v).any(1))
    f0 = around[0]
    f1 = next(f for f in around[1:] if len(set(F[f]) & set(F[f0])) == 1)
    keep = np.ones(len(F), dtype=bool)
    keep[[f0, f1]] = False
    return Mesh(mesh.V, F[keep], name="bowtie")


def _consistent(F) -> bool:
    H = np.stack([F, np.roll(F, -1, axis=1)], axis=2).reshape(-1, 2)
    return len(np.unique(H, axis=0)) == len(H)


def test_a_turned_over_face_is_oriented_before_the_collapses():
    """One reversed face made libigl's qslim and decimate allocate until the process was killed; the
    copy is made from the faces oriented the way most of them were (here in a process whose memory is
    capped, so that the old behaviour fails instead of taking the machine)."""
    import subprocess
    import sys
    import textwrap

    script = textwrap.dedent("""
        import resource
        resource.setrlimit(resource.RLIMIT_AS, (3 * 2**30, 3 * 2**30))
        import numpy as np
        from workbench.assets.synthetic import tube_mesh
        from workbench.model import Mesh
        from workbench.stages.decimation import decimate_to
        tube = tube_mesh(rings=40, segments=24)
        F = tube.F.copy()
        F[100] = F[100][::-1]
        out = decimate_to(Mesh(tube.V, F, name="flipped"), 400)
        print(out.n_vertices, out.name)
    """)
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.split() == ["400", "flipped-qslim400"]

    from workbench.stages.decimation import _oriented
    tube = tube_mesh(rings=40, segments=24)
    F = tube.F.copy()
    F[[100, 300]] = F[[100, 300], ::-1]
    assert not _consistent(F)
    G = _oriented(F)
    assert _consistent(G) and np.array_equal(G, tube.F)            # the two faces turned back, the rest kept
    assert _oriented(tube.F) is tube.F


def test_a_vertex_where_two_holes_meet_is_split_for_the_copy():
    """qslim and decimate returned nothing for a target with a bowtie vertex; the copy is made with
    that vertex split into one per fan of faces, and still lies on the target."""
    from workbench.stages.decimation import _edge_pairs, _split_fans

    dense = _bowtie(_dense(tube_mesh(rings=40, segments=24), 1))
    pairs, manifold = _edge_pairs(dense.F)
    V, F = _split_fans(dense.V, dense.F, pairs)
    assert manifold and len(V) == dense.n_vertices + 1 and np.all(igl.is_vertex_manifold(F))
    assert np.array_equal(V[F], dense.V[dense.F])                   # the same triangles
    out = decimate_to(dense, 1000)
    assert out is not dense and 990 <= out.n_vertices <= 1001
    assert np.sqrt(ClosestPointQuery(dense.V, dense.F).query(out.V).sqr_distance).max() < 1e-6
    tube = tube_mesh(rings=40, segments=24)
    same = _split_fans(tube.V, tube.F, _edge_pairs(tube.F)[0])
    assert same[0] is tube.V and same[1] is tube.F                  # a manifold mesh is left as it is


def test_a_target_with_an_edge_on_three_faces_is_used_as_it_is(caplog):
    tube = tube_mesh(rings=40, segments=24)
    a, b = tube.F[0, :2]
    fin = Mesh(np.vstack([tube.V, tube.V[[a, b]].mean(0) + [0.0, 0.0, 0.5]]),
               np.vstack([tube.F, [[a, b, tube.n_vertices]]]), name="fin")
    with caplog.at_level(logging.WARNING, logger="workbench.stages.decimation"):
        out = decimate_to(fin, 400)
    assert out is fin and "edge on more than two faces" in caplog.text


@pytest.mark.parametrize("bad", [50, 1.5e5, True, "100000", -1])
def test_the_limit_is_checked(bad):
    with pytest.raises(WorkbenchError, match="max_target_vertices must be an integer >= 100 or None"):
        DecimationParams(max_target_vertices=bad)
    assert DecimationParams(max_target_vertices=None).max_target_vertices is None


def test_the_final_model_ends_on_the_dense_surface():
    """B_t and its target are the decimated copy; the new source is snapped onto the dense target."""
    tube = tube_mesh(rings=30, segments=20)
    dense = _dense(tube, 1)
    rng = np.random.default_rng(0)
    dense = dense.with_vertices(dense.V + 0.002 * rng.normal(size=dense.V.shape))   # detail the copy lacks
    work = decimate_to(dense, 400)
    fitted = tube.with_vertices(tube.V * 1.01)
    plain = FinalModel(cache=False).run(fitted, work, work)
    onto = FinalModel(cache=False).run(fitted, work, work, dense)
    free = ~onto.kept
    on_dense = ClosestPointQuery(dense.V, dense.F).query(onto.new_source.V[free])
    assert np.sqrt(on_dense.sqr_distance).max() < 1e-12
    assert onto.faces.max() < dense.n_faces and plain.faces.max() < work.n_faces
    assert np.allclose(onto.new_source.V[free], (dense.V[dense.F[onto.faces]]
                                                 * onto.barycentric[..., None]).sum(1)[free])
    assert np.array_equal(onto.residual, plain.residual)            # the fit's distance to B_t
    moved = np.linalg.norm(onto.new_source.V - plain.new_source.V, axis=1)
    assert 0 < moved.max() < 0.05                                    # about the noise and the decimation


@pytest.mark.assets
@pytest.mark.parametrize("kind", ["truth", "auto"])
def test_a_dense_target_is_fitted_through_a_decimated_copy(kind):
    from workbench.experiments.correspondence import truth_landmarks
    from workbench.experiments.datasets import correspondence_pair
    from workbench.metrics import correspondence_errors
    from workbench.pipeline import _targets_onto, correspond
    from workbench.stages.landmarks import validate_landmarks

    p = correspondence_pair("child", remesh="decimate", fraction=0.25, seed=1)
    dense = _dense(p.target)                                         # 4x the faces, the same surface
    lm, _ = truth_landmarks(p, 60)
    given = _targets_onto(lm, p.target, dense) if kind == "truth" else "auto"
    limit = p.target.n_vertices
    whole = correspond(p.source, dense, given, cache=False)
    res = correspond(p.source, dense, given, cache=False, max_target_vertices=limit)
    assert whole.fit_target is None and "decimation" not in list(whole.timings["stage"])
    assert res.fit_target.n_vertices == limit < dense.n_vertices
    assert list(res.timings["stage"])[0] == "decimation"
    assert res.faired_target.n_vertices == limit and res.final.faces.max() < dense.n_faces
    free = ~res.final.kept
    off = np.sqrt(ClosestPointQuery(dense.V, dense.F).query(res.new_source.V[free]).sqr_distance)
    assert off.max() < 1e-9 * p.height
    validate_landmarks(res.landmarks, p.source, dense)              # on the target as given
    if kind == "truth":
        assert res.landmarks is given or all(a.face == b.face for a, b in zip(res.landmarks.target, given.target))
    e_whole = correspondence_errors(whole.new_source.V, p.truth, p.height)
    e_res = correspondence_errors(res.new_source.V, p.truth, p.height)
    assert e_res["mean"] < 1.2 * e_whole["mean"] and e_res["mean"] < (0.25 if kind == "truth" else 0.4)
