"""The fitting's landmark-shaped rest frames: what they are, and that they lower the error where it slid."""

import numpy as np
import pytest

from workbench import WorkbenchError
from workbench.assets.synthetic import tube_mesh
from workbench.model import Landmarks, SurfacePoint
from workbench.stages.reference import Reference, ReferenceParams


def _grown_tube():
    """A tube and its copy with the upper half 30 % larger about mid-height; pairs at every 7th vertex."""
    source = tube_mesh(rings=17, segments=12, height=4.0)
    V = source.V.copy()
    top = V[:, 1] > 2.0
    V[top] = (V[top] - [0.0, 2.0, 0.0]) * 1.3 + [0.0, 2.0, 0.0]
    target = source.with_vertices(V)
    idx = np.arange(0, source.n_vertices, 7)
    lm = Landmarks([SurfacePoint.at_vertex(source, int(i)) for i in idx],
                   [SurfacePoint.at_vertex(target, int(i)) for i in idx])
    return source, target, lm


def test_both_frames_take_the_shape_the_landmarks_show():
    source, target, lm = _grown_tube()
    res = Reference(cache=False).run(source, target, lm)
    before = np.linalg.norm(source.V - target.V, axis=1).mean()
    for mesh in (res.stiff, res.late):
        assert np.array_equal(mesh.F, source.F) and np.all(np.isfinite(mesh.V))
        assert np.linalg.norm(mesh.V - target.V, axis=1).mean() < 0.25 * before
    assert res.stiff.name.startswith("reference(") and res.late.name.startswith("smooth(")
    assert res.seconds > 0


def test_aligned_frames_are_the_source_itself_and_bad_input_is_refused():
    source, target, lm = _grown_tube()
    res = Reference(cache=False, rest_frames="aligned").run(source, target, lm)
    assert res.stiff is source and res.late is source
    with pytest.raises(WorkbenchError, match="rest_frames"):
        ReferenceParams(rest_frames="posed")
    with pytest.raises(WorkbenchError, match="rest_weight"):
        ReferenceParams(rest_weight=float("nan"))
    with pytest.raises(WorkbenchError, match="at least 3"):
        Reference(cache=False).run(source, target, Landmarks(lm.source[:2], lm.target[:2]))


def test_automatic_landmarks_keep_the_aligned_frames():
    from workbench.pipeline import Pipeline, automatic_params

    assert Pipeline(cache=False).reference.params.rest_frames == "landmarks"
    assert Pipeline(cache=False, **automatic_params()).reference.params.rest_frames == "aligned"


def test_the_fast_preset_keeps_the_aligned_frames_and_refits_only_a_differing_pose_and_given_keys_win():
    from workbench.pipeline import Pipeline, automatic_params, fast_params

    fast = Pipeline(cache=False, **fast_params())
    assert fast.reference.params.rest_frames == "aligned"
    # automatic landmarks are refitted only where the pose differs; given ones never
    refine = fast.refinement.params
    assert (refine.passes(True), refine.passes(True, differs=False), refine.passes(False)) == (1, 0, 0)
    both = Pipeline(cache=False, **{**automatic_params(), **fast_params()})    # found beforehand, passed as pairs
    refine = both.refinement.params
    assert (refine.passes(False), refine.passes(False, differs=False)) == (1, 0)
    assert both.fitting.params.mu3 == automatic_params()["mu3"]
    assert Pipeline(cache=False, **{**fast_params(), "refine_where": "always"}).refinement.params.passes(
        True, differs=False) == 1
    assert Pipeline(cache=False, **{**fast_params(), "refine_passes": 0}).refinement.params.passes(True) == 0


@pytest.mark.assets
def test_landmark_frames_undo_the_slides_on_the_resampled_tall_heavy_man():
    # the correspondence benchmark's pair whose p95 failed with the aligned frames: its left arm slid
    from workbench.experiments.correspondence import _split, truth_landmarks
    from workbench.experiments.datasets import correspondence_pair
    from workbench.metrics import correspondence_errors
    from workbench.pipeline import correspond

    p = correspondence_pair("tall_heavy_man", remesh="resample", seed=1)      # as in the benchmark
    lm, _ = _split(truth_landmarks(p, 72)[0], 6)
    errors = {}
    for frames in ("aligned", "landmarks"):
        res = correspond(p.source, p.target, lm, cache=False, rest_frames=frames)
        assert (res.reference is None) == (frames == "aligned")
        errors[frames] = correspondence_errors(res.new_source.V, p.truth, p.height)
    # measured 0.107 / 0.352 -> 0.094 / 0.301 % of the height
    assert errors["landmarks"]["mean"] < 0.93 * errors["aligned"]["mean"]
    assert errors["landmarks"]["p95"] < 0.9 * errors["aligned"]["p95"]
