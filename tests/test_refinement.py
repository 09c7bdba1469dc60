"""Landmark refinement: spread vertices, pairs re-estimated from a fit, and the refit in the pipeline."""

import numpy as np
import pytest
import trimesh

from workbench import WorkbenchError
from workbench.model import Landmarks, Mesh, SurfacePoint
from workbench.stages.refinement import Refinement, RefinementParams, refined_landmarks, spread_vertices


def _sphere(subdivisions: int = 3) -> Mesh:
    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    return Mesh(np.asarray(s.vertices, dtype=np.float64), np.asarray(s.faces, dtype=np.int64))


def _vertex_pairs(source: Mesh, target: Mesh, ids, weights=None) -> Landmarks:
    return Landmarks(tuple(SurfacePoint.at_vertex(source, int(i)) for i in ids),
                     tuple(SurfacePoint.at_vertex(target, int(i)) for i in ids), weights=weights)


# ------------------------------------------------------------------ spread vertices
def test_spread_vertices_are_distinct_and_each_farthest_from_the_earlier_ones():
    V = _sphere().V
    idx = spread_vertices(V, 30)
    assert len(np.unique(idx)) == 30
    for t in range(1, 30):
        chosen = V[idx[:t]]
        d = np.linalg.norm(V[:, None] - chosen[None], axis=2).min(axis=1)
        assert d[idx[t]] == pytest.approx(d.max())
    assert np.array_equal(spread_vertices(V, 30), idx)              # no random state


def test_spread_vertices_start_away_from_given_points():
    V = _sphere().V
    start = V[[0, 5, 9]]
    idx = spread_vertices(V, 40, start=start)
    assert not np.isin(idx, [0, 5, 9]).any()
    d_start = np.linalg.norm(V[idx[0]] - start, axis=1).min()
    assert d_start == pytest.approx(np.linalg.norm(V[:, None] - start[None], axis=2).min(axis=1).max())


def test_spread_vertices_refuses_bad_input():
    V = _sphere(1).V
    with pytest.raises(WorkbenchError, match=r"\(n, 3\)"):
        spread_vertices(V[:, :2], 3)
    with pytest.raises(WorkbenchError, match="k must be"):
        spread_vertices(V, len(V) + 1)
    assert len(spread_vertices(V, len(V))) == len(V)


# ------------------------------------------------------------------ refined pairs
def test_refined_pairs_keep_the_source_points_and_weights_and_take_the_fit_images():
    src = _sphere()
    tgt = src.with_vertices(src.V * [1.2, 0.9, 1.0] + [0.3, 0, 0])     # an affine copy: images are exact
    ids = [0, 7, 30, 61, 100]
    lm = _vertex_pairs(src, src, ids, weights=np.array([1.0, 2, 3, 4, 10]))   # deliberately wrong targets
    r = refined_landmarks(lm, src, tgt, tgt, points=25)
    assert len(r) == len(ids) + 25
    assert r.source[:5] == lm.source
    assert np.array_equal(r.pair_weights(), np.r_[lm.weights, np.ones(25)])
    P_s, P_t = r.positions(src, tgt)
    truth = P_s * [1.2, 0.9, 1.0] + [0.3, 0, 0]
    assert np.abs(P_t - truth).max() < 1e-9                          # the images, on the target
    r.check_on(src, tgt)
    assert len(np.unique(np.round(P_s, 12), axis=0)) == len(r)       # no point twice


def test_refined_pairs_drop_an_image_that_repeats_another():
    src = _sphere(2)
    lm = _vertex_pairs(src, src, [0, 10, 20, 30])
    V = src.V.copy()
    V[30] = V[20]                                                    # the fit put two landmarks on one point
    r = refined_landmarks(lm, src, src.with_vertices(V), src, points=0)
    assert len(r) == 3
    assert np.allclose(r.positions(src, src)[1], src.V[[0, 10, 20]])


def test_refined_pairs_refuse_bad_input():
    src = _sphere(2)
    lm = _vertex_pairs(src, src, [0, 10, 20])
    with pytest.raises(WorkbenchError, match="topology"):
        refined_landmarks(lm, src, _sphere(1), src)
    V = src.V.copy()
    V[3] = np.nan
    with pytest.raises(WorkbenchError, match="non-finite"):
        refined_landmarks(lm, src, src.with_vertices(V), src)
    with pytest.raises(WorkbenchError, match="non-negative integer"):
        refined_landmarks(lm, src, src, src, points=-1)
    with pytest.raises(WorkbenchError, match="expected Landmarks"):
        refined_landmarks("pairs", src, src, src)
    for bad in (dict(refine_passes=-1), dict(refine_points=1.5), dict(refine_mu3=0.0), dict(refine_passes=True),
                dict(refine_where="sometimes")):
        with pytest.raises(WorkbenchError, match="RefinementParams"):
            RefinementParams(**bad)


def test_refinement_stage_runs_by_default_only_for_automatic_landmarks():
    p = RefinementParams()
    assert p.passes(True) == 1 and p.passes(False) == 0
    assert RefinementParams(refine_passes=2).passes(False) == 2
    assert RefinementParams(refine_passes=0).passes(True) == 0
    # "posed": the refits only where the target's pose differs from the source's
    assert RefinementParams(refine_where="posed").passes(True) == 1
    assert RefinementParams(refine_where="posed").passes(True, differs=False) == 0
    assert RefinementParams(refine_where="posed", refine_passes=2).passes(False) == 2
    assert RefinementParams().passes(True, differs=False) == 1
    src = _sphere(2)
    lm = _vertex_pairs(src, src, [0, 10, 20])
    res = Refinement(cache=False, refine_points=5).run(lm, src, src, src)
    assert len(res.landmarks) == 8 and res.seconds > 0


# ------------------------------------------------------------------ in the pipeline
@pytest.mark.assets
def test_pipeline_refits_with_refined_pairs_and_reports_both_fits():
    from workbench.experiments.correspondence import truth_landmarks
    from workbench.experiments.datasets import correspondence_pair
    from workbench.metrics import correspondence_errors
    from workbench.pipeline import Pipeline, correspond

    p = correspondence_pair("child", remesh="decimate", fraction=0.25, seed=1)
    lm, _ = truth_landmarks(p, 60)
    # true landmarks blurred by 1 % of the height: an estimate the refit should improve on
    rng = np.random.default_rng(3)
    P_t = lm.positions(p.source, p.target)[1] + rng.normal(scale=0.01 * p.height, size=(len(lm), 3))
    from workbench.geometry.closest import closest_points
    cp = closest_points(P_t, p.target.V, p.target.F)
    noisy = Landmarks(lm.source, tuple(SurfacePoint(int(f), np.clip(b, 0, None) / np.clip(b, 0, None).sum())
                                       for f, b in zip(cp.faces, cp.barycentric)))
    res = correspond(p.source, p.target, noisy, cache=False, mu3=0.1, refine_passes=1)
    assert list(res.timings["stage"]) == ["landmarks", "alignment", "posing", "fairing", "fitting", "final model",
                                          "landmarks (refined)", "alignment (refit)", "posing (refit)",
                                          "fairing (refit)", "reference (refit)", "fitting (refit)",
                                          "final model (refit)"]
    assert res.landmarks is noisy and len(res.refined_landmarks) == len(noisy) + 200
    from workbench.pipeline import stage_seconds
    seconds = stage_seconds(res.timings)                     # the refit's rows added to their stage's
    # the first fit of provisional pairs keeps the aligned frames: the refit brings the reference row
    assert list(seconds) == ["landmarks", "alignment", "posing", "fairing", "fitting", "final model", "reference"]
    t = res.timings.set_index("stage")["seconds"]
    assert seconds["fitting"] == pytest.approx(t["fitting"] + t["fitting (refit)"])
    assert seconds["landmarks"] == pytest.approx(t["landmarks"] + t["landmarks (refined)"])
    first = correspondence_errors(res.first_fit.V, p.truth, p.height)["mean"]
    refit = correspondence_errors(res.new_source.V, p.truth, p.height)["mean"]
    assert refit < first
    # the refined pairs' targets are closer to the truth than the blurred ones were
    truth_mesh = p.source.with_vertices(p.truth)
    k = len(noisy)
    err = lambda L: np.linalg.norm(L.positions(p.source, p.target)[1][:k] -
                                   np.array([s.position(truth_mesh) for s in L.source[:k]]), axis=1).mean()
    assert err(res.refined_landmarks) < 0.5 * err(noisy)
    plain = Pipeline(cache=False).run(p.source, p.target, lm)
    assert plain.refined_landmarks is None and plain.first_fit is None
    assert "fitting (refit)" not in set(plain.timings["stage"])
    # refine_where="posed": this target is in the source's pose, so no refit follows, and the one fit is
    # the final one (with the landmark-shaped frames), as without refits
    posed_only = correspond(p.source, p.target, noisy, cache=False, mu3=0.1, refine_passes=1, refine_where="posed")
    assert not posed_only.posing.differs and posed_only.first_fit is None
    assert "fitting (refit)" not in set(posed_only.timings["stage"]) and "reference" in set(posed_only.timings["stage"])
    once = correspond(p.source, p.target, noisy, cache=False, mu3=0.1)
    np.testing.assert_array_equal(posed_only.new_source.V, once.new_source.V)


def test_docstring_examples_run():
    import doctest

    from workbench.stages import refinement
    result = doctest.testmod(refinement)
    assert result.attempted >= 4 and result.failed == 0
