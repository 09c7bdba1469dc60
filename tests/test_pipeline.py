"""The correspondence pipeline: stages, caching, L-BFGS against the direct reference, bad input."""

import numpy as np
import pytest

from workbench import WorkbenchError
from workbench.metrics import correspondence_errors
from workbench.pipeline import Pipeline, correspond
from workbench.stages.alignment import Alignment
from workbench.stages.fairing import Fairing, FairingParams
from workbench.stages.fitting import Fitting, FittingParams

pytestmark = pytest.mark.assets


@pytest.fixture(scope="module")
def pair():
    from workbench.experiments.correspondence import truth_landmarks
    from workbench.experiments.datasets import correspondence_pair
    p = correspondence_pair("child", remesh="decimate", fraction=0.25, seed=1)
    lm, _ = truth_landmarks(p, 60)
    return p, lm


def test_pipeline_improves_on_alignment_and_lands_on_target(pair):
    p, lm = pair
    res = correspond(p.source, p.target, lm, cache=False)
    aligned = correspondence_errors(res.aligned.V, p.truth, p.height)["mean"]
    new = correspondence_errors(res.new_source.V, p.truth, p.height)
    assert new["mean"] < 0.25 * aligned                      # alignment alone: 1.24 % on this pair
    assert new["mean"] < 0.25 and new["p95"] < 0.7          # measured 0.141 / 0.398
    assert res.new_source.n_vertices == p.source.n_vertices
    assert np.array_equal(res.new_source.F, p.source.F)
    assert list(res.timings["stage"]) == ["landmarks", "alignment", "posing", "fairing", "reference", "fitting",
                                          "final model"]
    assert np.all(np.isfinite(res.new_source.V))


def test_lbfgs_matches_direct_reference(pair):
    p, lm = pair
    al = Alignment(cache=False).run(p.source, p.target, lm)
    f_l = Fairing(cache=False, solver="lbfgs").run(al.aligned, p.target, lm)
    f_d = Fairing(cache=False, solver="direct").run(al.aligned, p.target, lm)
    assert np.allclose(f_l.energy, f_d.energy, rtol=1e-8)
    size = np.ptp(p.target.V, axis=0).max()
    assert np.abs(f_l.faired_source.V - f_d.faired_source.V).max() < 1e-6 * size
    g_l = Fitting(cache=False, solver="lbfgs").run(f_d.faired_source, f_d.faired_target, lm, al.aligned)
    g_d = Fitting(cache=False, solver="direct").run(f_d.faired_source, f_d.faired_target, lm, al.aligned)
    assert np.allclose(g_l.energy, g_d.energy, rtol=1e-6)
    assert np.abs(g_l.fitted.V - g_d.fitted.V).max() < 1e-5 * size


def test_thesis_laplacian_regularizer_is_kept_and_worse_here(pair):
    p, lm = pair
    default = correspond(p.source, p.target, lm, cache=False)
    thesis = correspond(p.source, p.target, lm, cache=False, regularizer="laplacian")
    e_default = correspondence_errors(default.new_source.V, p.truth, p.height)["mean"]
    e_thesis = correspondence_errors(thesis.new_source.V, p.truth, p.height)["mean"]
    assert e_default < e_thesis < 1.0


def test_thesis_form_runs_and_shrinks_less_than_collapse(pair):
    p, lm = pair
    al = Alignment(cache=False).run(p.source, p.target, lm)
    f = Fairing(cache=False, form="thesis", max_iterations=3).run(al.aligned, p.target, lm)
    ext_before = np.ptp(p.target.V, axis=0).max()
    ext_after = np.ptp(f.faired_target.V, axis=0).max()
    assert 0.5 * ext_before < ext_after <= 1.01 * ext_before
    assert f.iterations <= 3 and np.all(np.isfinite(f.energy))


def test_cache_returns_stored_result_and_reruns_only_changed_stages(pair, tmp_path):
    p, lm = pair
    pipe = Pipeline(cache=tmp_path)
    first = pipe.run(p.source, p.target, lm)
    assert not first.timings["cached"].any()
    second = Pipeline(cache=tmp_path).run(p.source, p.target, lm)
    assert second.timings.set_index("stage").loc[["alignment", "posing", "fairing", "reference", "fitting",
                                                  "final model"], "cached"].all()
    assert np.array_equal(second.new_source.V, first.new_source.V)
    changed = Pipeline(cache=tmp_path, mu1=2.0).run(p.source, p.target, lm).timings.set_index("stage")["cached"]
    assert changed["alignment"] and changed["posing"] and changed["fairing"] and changed["reference"]
    assert not changed["fitting"] and not changed["final model"]
    # a same-pose pair: its posing steps are pose_same_iterations
    reposed = Pipeline(cache=tmp_path, pose_same_iterations=5).run(p.source, p.target, lm)
    reposed = reposed.timings.set_index("stage")["cached"]
    assert reposed["alignment"] and not reposed["posing"] and not reposed["fairing"] and not reposed["fitting"]


def test_parameter_routing_and_errors(pair):
    p, lm = pair
    pipe = Pipeline(cache=False, lambda1=0.2, mu1=3.0, preset="thesis", fitting={"mu2": 2.0})
    assert pipe.fairing.params.lambda1 == 0.2 and pipe.fairing.params.preset == "thesis"
    assert pipe.fitting.params.mu1 == 3.0 and pipe.fitting.params.mu2 == 2.0 and pipe.fitting.params.preset == "thesis"
    with pytest.raises(WorkbenchError, match="unknown parameter"):
        Pipeline(cache=False, lambda9=1)
    with pytest.raises(WorkbenchError, match="form"):
        FairingParams(form="implicit")
    with pytest.raises(WorkbenchError, match="anneal"):
        FittingParams(anneal=(1.0, -1.0))
    with pytest.raises(WorkbenchError, match="landmarks must be"):
        correspond(p.source, p.target, 42, cache=False)
    from workbench.model import Landmarks
    few = Landmarks(lm.source[:2], lm.target[:2])
    with pytest.raises(WorkbenchError, match="at least 3"):
        correspond(p.source, p.target, few, cache=False)


def test_bad_meshes_are_refused_or_cleaned(pair):
    from workbench.model import Mesh
    p, lm = pair
    S = p.source.F
    fin = Mesh(p.source.V, np.vstack([S, [[S[0, 1], S[0, 0], int(np.setdiff1d(S[900], S[0])[0])]]]))
    with pytest.raises(WorkbenchError, match="source mesh: 1 non-manifold edges"):
        correspond(fin, p.target, lm, cache=False)
    F = p.target.F
    far = int(np.setdiff1d(F[500], F[0])[0])
    non_manifold = Mesh(p.target.V, np.vstack([F, [[F[0, 0], F[0, 1], far]]]))   # edge (F[0,0], F[0,1]) on 3 faces
    with pytest.raises(WorkbenchError, match="target mesh: 1 non-manifold edges"):
        correspond(p.source, non_manifold, lm, cache=False)
    extra = Mesh(np.vstack([p.target.V, [[1e3, 1e3, 1e3]]]), p.target.F)   # an unreferenced vertex
    res = correspond(p.source, extra, lm, cache=False)
    assert np.all(np.isfinite(res.new_source.V))
    assert np.linalg.norm(res.new_source.V - 1e3, axis=1).min() > 100


def test_a_target_s_zero_area_and_duplicate_faces_are_dropped_and_its_landmarks_follow(pair, caplog):
    import logging

    from workbench.model import Landmarks, Mesh, SurfacePoint
    p, lm = pair
    F, k = p.target.F, lm.target[4].face                   # pair 4's face gets a flat neighbour
    V = np.vstack([p.target.V, 0.5 * (p.target.V[F[k, 0]] + p.target.V[F[k, 1]])])   # a vertex on its edge
    worn = Mesh(V, np.vstack([F[:k + 1], [[F[k, 0], len(V) - 1, F[k, 1]]], F[k + 1:], F[:2]]))  # + 2 duplicates
    # the pairs on the worn target (its faces after k are one further on), pair 4 on the flat face
    on_worn = [SurfacePoint(q.face + (q.face > k), q.barycentric) for q in lm.target]
    on_worn[4] = SurfacePoint(k + 1, [0.6, 0.4, 0.0])       # 0.8 F[k, 0] + 0.2 F[k, 1]
    with caplog.at_level(logging.WARNING, logger="workbench.geometry.checks"):
        res = correspond(p.source, worn, Landmarks(lm.source, on_worn, weights=lm.weights), cache=False)
    assert "target mesh: dropped 1 zero-area and 2 duplicate faces" in caplog.text
    assert np.array_equal(res.target_face_map, np.r_[np.arange(k + 1), np.arange(k + 2, len(F) + 1)])
    assert np.array_equal(worn.F[res.target_face_map], F)
    assert res.faired_target.n_vertices == p.target.n_vertices and res.final.faces.max() < len(F)
    # the other pairs back on their faces, pair 4 where it was
    assert [q.face for i, q in enumerate(res.landmarks.target) if i != 4] == [q.face for q in lm.target[:4] + lm.target[5:]]
    assert np.allclose(res.landmarks.target[4].position(p.target), SurfacePoint(k, [0.8, 0.2, 0.0]).position(p.target))
    # and the fit is the one on the target without the defects
    clean = correspond(p.source, p.target, res.landmarks, cache=False)
    assert clean.target_face_map is None
    assert np.array_equal(res.new_source.V, clean.new_source.V)


def test_symmetric_closest_points_beat_the_one_way_ones(pair):
    p, lm = pair
    default = correspond(p.source, p.target, lm, cache=False)
    one_way = correspond(p.source, p.target, lm, cache=False, symmetric=0.0)
    e = {k: correspondence_errors(r.new_source.V, p.truth, p.height)
         for k, r in (("default", default), ("one_way", one_way))}
    assert e["default"]["mean"] < e["one_way"]["mean"]          # measured 0.141 vs 0.158 %
    assert e["default"]["p95"] < e["one_way"]["p95"]            # 0.398 vs 0.467 %


def test_automatic_landmarks_are_trusted_less_unless_mu3_is_given():
    from workbench.pipeline import AUTO_LANDMARK_MU3
    pipe = Pipeline(cache=False)
    assert pipe.fitting.params.mu3 == 10.0 and pipe.fitting_auto.params.mu3 == AUTO_LANDMARK_MU3
    assert pipe.fitting_auto.params.anneal == pipe.fitting.params.anneal
    given = Pipeline(cache=False, mu3=3.0)
    assert given.fitting.params.mu3 == given.fitting_auto.params.mu3 == 3.0
    by_stage = Pipeline(cache=False, fitting={"mu3": 50.0})
    assert by_stage.fitting_auto.params.mu3 == 50.0


def test_automatic_landmarks_pull_back_less_in_both_fits_unless_symmetric_is_given():
    from workbench.pipeline import AUTO_SYMMETRIC, automatic_params
    pipe = Pipeline(cache=False)
    assert pipe.fitting.params.symmetric == 4.0 and pipe.fitting_refined.params.symmetric == 4.0
    assert pipe.fitting_auto.params.symmetric == pipe.fitting_refined_auto.params.symmetric == AUTO_SYMMETRIC == 2.0
    # the refit of automatic landmarks keeps its own landmark weight
    assert pipe.fitting_refined_auto.params.mu3 == pipe.fitting_refined.params.mu3 == 1.0
    # pairs found beforehand and passed with automatic_params() get the same fits as "auto"
    pre = Pipeline(cache=False, **automatic_params())
    assert pre.fitting.params.symmetric == pre.fitting_refined.params.symmetric == AUTO_SYMMETRIC
    given = Pipeline(cache=False, symmetric=1.0)
    assert {given.fitting.params.symmetric, given.fitting_auto.params.symmetric,
            given.fitting_refined.params.symmetric, given.fitting_refined_auto.params.symmetric} == {1.0}


def test_a_fairing_that_collapses_the_meshes_stops_the_pipeline_with_the_reason(pair):
    p, lm = pair
    # a wavelength far above the body's size minimises the literal E_fair: both meshes shrink to a point
    with pytest.raises(WorkbenchError, match=r"fairing: the faired source keeps .* of its area: the fairing collapsed"):
        correspond(p.source, p.target, lm, cache=False, wavelength=1e12)
