"""Posing: the aligned source bent into the target's pose by its landmarks, as rigidly as possible."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from workbench import WorkbenchError
from workbench.assets.synthetic import tube_mesh
from workbench.model import Landmarks, SurfacePoint
from workbench.stages.posing import Posing, PosingParams, edge_strain, handle_vertices


def _bent_tube(degrees: float):
    """A tube and the same tube with its upper half turned about a joint at mid-height (x axis)."""
    tube = tube_mesh(rings=25, segments=16, height=4.0)
    V = tube.V.copy()
    upper = V[:, 1] > 2.0
    R = Rotation.from_euler("x", degrees, degrees=True).as_matrix()
    joint = np.array([0.0, 2.0, 0.0])
    V[upper] = (V[upper] - joint) @ R.T + joint
    return tube, tube.with_vertices(V)


def _vertex_landmarks(mesh, idx):
    pts = [SurfacePoint.at_vertex(mesh, int(i)) for i in idx]
    return Landmarks(pts, pts)


def _edge_stretch(V0, V, F):
    E = np.unique(np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1), axis=0)
    l0 = np.linalg.norm(V0[E[:, 0]] - V0[E[:, 1]], axis=1)
    l1 = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    return np.abs(l1 / l0 - 1)


def test_the_bent_half_follows_its_landmarks_rigidly():
    source, target = _bent_tube(60.0)
    # a few vertices on each half: the bottom ring, mid-height and the top ring
    idx = np.r_[0:16:4, 12 * 16:12 * 16 + 16:4, 24 * 16:24 * 16 + 16:4]
    lm = _vertex_landmarks(source, idx)
    res = Posing(cache=False).run(source, target, lm)
    before = np.linalg.norm(source.V - target.V, axis=1)
    after = np.linalg.norm(res.posed.V - target.V, axis=1)
    top = source.V[:, 1] > 3.0
    assert after[top].mean() < 0.1 * before[top].mean()    # measured 0.077 of 1.61: the top turned with its handles
    assert after.mean() < 0.2 * before.mean()              # the sharp kink becomes a smooth bend (0.081 of 0.547)
    assert res.residual.max() < 1e-5 * 4.0                 # the handles are where their landmarks go
    assert res.residual_before.max() > 1.5
    # as rigid as possible: the local steps keep the edges' lengths better than the first, linear solve
    stretch = np.percentile(_edge_stretch(source.V, res.posed.V, source.F), 95)
    linear = Posing(cache=False, pose_coarse=0, pose_iterations=1).run(source, target, lm).posed.V
    assert stretch < 0.5 * np.percentile(_edge_stretch(source.V, linear, source.F), 95)
    assert np.array_equal(res.posed.F, source.F)
    assert np.array_equal(res.handles, np.unique(idx))


def test_unposed_and_already_posed_sources_are_kept():
    source, target = _bent_tube(45.0)
    lm = _vertex_landmarks(source, [0, 100, 200, 300, 390])
    none = Posing(cache=False, pose="none").run(source, target, lm)
    assert none.posed is source and np.array_equal(none.residual, none.residual_before)
    same = Posing(cache=False).run(source, source, lm)           # the target in the source's pose
    assert np.abs(same.posed.V - source.V).max() < 1e-5 * 4.0        # libigl's solve, to its precision


def test_handles_are_the_landmarks_nearest_corners_moved_by_the_offset():
    source, target = _bent_tube(30.0)
    p = SurfacePoint(10, np.array([0.1, 0.6, 0.3]))              # nearest corner: the second
    q = SurfacePoint(10, np.array([0.5, 0.3, 0.2]))              # the first
    r = SurfacePoint(10, np.array([0.2, 0.7, 0.1]))              # the second again: the first pair on it wins
    lm = Landmarks([p, q, r], [p, q, p])
    h, X = handle_vertices(lm, source, target)
    corners = source.F[10]
    assert sorted(h.tolist()) == sorted([int(corners[0]), int(corners[1])])
    rs, rt = lm.positions(source, target)
    for v, x in zip(h, X):
        pair = 0 if v == corners[1] else 1
        assert np.allclose(x, source.V[v] + rt[pair] - rs[pair])


def test_bad_parameters_and_too_few_pairs_are_refused():
    with pytest.raises(WorkbenchError, match="pose must be"):
        PosingParams(pose="skeleton")
    with pytest.raises(WorkbenchError, match="pose_iterations"):
        PosingParams(pose_iterations=-1)
    with pytest.raises(WorkbenchError, match="pose_same_iterations"):
        PosingParams(pose_same_iterations=0)
    with pytest.raises(WorkbenchError, match="no steps"):
        PosingParams(pose_coarse=0, pose_iterations=0)
    with pytest.raises(WorkbenchError, match="pose_coarse"):
        PosingParams(pose_coarse=50)
    with pytest.raises(WorkbenchError, match="pose_coarse_iterations"):
        PosingParams(pose_coarse_iterations=0)
    with pytest.raises(WorkbenchError, match="pose_differs"):
        PosingParams(pose_differs=float("nan"))
    source, target = _bent_tube(30.0)
    with pytest.raises(WorkbenchError, match="at least 3"):
        Posing(cache=False).run(source, target, _vertex_landmarks(source, [0, 5]))


@pytest.mark.assets
def test_a_t_posed_target_is_met_with_posing_and_missed_without(caplog):
    from workbench.experiments.datasets import correspondence_pair
    from workbench.metrics import correspondence_errors
    from workbench.pipeline import correspond

    # automatic landmarks, as a user would start: the arms are 50 deg apart after the alignment
    p = correspondence_pair("child", remesh="decimate", fraction=0.25, seed=1, pose="tpose")
    posed = correspond(p.source, p.target, "auto", cache=False)
    plain = correspond(p.source, p.target, "auto", cache=False, pose="none")
    e_posed = correspondence_errors(posed.new_source.V, p.truth, p.height)
    e_plain = correspondence_errors(plain.new_source.V, p.truth, p.height)
    assert "posing" in list(posed.timings["stage"]) and posed.posing.applied and not plain.posing.applied
    assert posed.posing.residual.mean() < 0.2 * posed.posing.residual_before.mean()
    assert e_posed["mean"] < 0.5 * e_plain["mean"] and e_posed["p95"] < 0.5 * e_plain["p95"]
    assert e_posed["mean"] < 0.4 and e_posed["p95"] < 1.5

    # the refit pays where the pose differs: the fast preset keeps it there (refine_where="posed"),
    # and going without it is said and costs
    import logging
    from workbench.pipeline import fast_params
    assert "skips the refit" not in caplog.text                   # the default refits
    with caplog.at_level(logging.WARNING, logger="workbench.pipeline"):
        fast = correspond(p.source, p.target, "auto", cache=False, **fast_params())
    assert fast.first_fit is not None and "skips the refit" not in caplog.text
    np.testing.assert_array_equal(fast.new_source.V, posed.new_source.V)
    with caplog.at_level(logging.WARNING, logger="workbench.pipeline"):
        none = correspond(p.source, p.target, "auto", cache=False, refine_passes=0)
    assert none.first_fit is None and "skips the refit" in caplog.text
    assert correspondence_errors(none.new_source.V, p.truth, p.height)["mean"] > e_posed["mean"]


@pytest.mark.assets
def test_estimated_landmarks_pose_only_a_clearly_different_pose():
    from workbench.experiments.datasets import correspondence_pair
    from workbench.pipeline import AUTO_POSE_THRESHOLD, Pipeline
    from workbench.stages.landmarks import auto_landmarks

    pipe = Pipeline(cache=False)
    assert pipe.posing.params.pose_threshold == 0 and pipe.posing_auto.params.pose_threshold == AUTO_POSE_THRESHOLD
    # each automatic value gives way only to its own key
    given = Pipeline(cache=False, pose_iterations=5).posing_auto.params
    assert given.pose_threshold == AUTO_POSE_THRESHOLD and given.pose_iterations == 5
    assert Pipeline(cache=False, pose_threshold=0.0).posing_auto.params.pose_threshold == 0
    other = Pipeline(cache=False, pose_coarse=2000).posing_auto.params
    assert other.pose_coarse == 2000 and other.pose_threshold == AUTO_POSE_THRESHOLD
    for pose, applied in (("rest", False), ("tpose", True)):
        p = correspondence_pair("tall_heavy_man", remesh="decimate", fraction=0.25, seed=2, pose=pose)
        lm = auto_landmarks(p.source, p.target, n=60)
        res = pipe.posing_auto.run(pipe.alignment.run(p.source, p.target, lm).aligned, p.target, lm)
        assert res.applied is applied


@pytest.mark.assets
def test_the_t_posed_variant_raises_the_arms_and_keeps_the_rest():
    from workbench.experiments.datasets import correspondence_pair, posed_variant
    from workbench.assets import makehuman as mh

    rest = mh.load_body_mesh(mh.Shape.parse("child"))
    posed = posed_variant("child", "tpose")
    assert np.array_equal(posed.F, rest.F)
    moved = np.linalg.norm(posed.V - rest.V, axis=1)
    legs = rest.V[:, 1] < rest.V[:, 1].min() + 0.3 * np.ptp(rest.V[:, 1])
    assert moved[legs].max() < 1e-9                                   # below the knees nothing moves
    # the hand tip (the widest vertex) rises by about the arm's length times sin 50 deg
    tip = np.argmax(rest.V[:, 0])
    assert posed.V[tip, 1] - rest.V[tip, 1] > 0.2 * np.ptp(rest.V[:, 1])     # measured 0.24
    assert np.array_equal(posed_variant("child", "rest").V, rest.V)
    with pytest.raises(WorkbenchError, match="pose must be"):
        posed_variant("child", "sitting")
    p = correspondence_pair("child", remesh="none", move=False, pose="tpose")
    assert p.name.endswith("/tpose") and np.allclose(p.truth, posed.V) and np.allclose(p.target.V, posed.V)


def test_the_steps_stop_when_five_of_them_move_little():
    source, target = _bent_tube(60.0)
    lm = _vertex_landmarks(source, np.r_[0:16:4, 24 * 16:24 * 16 + 16:4])
    loose = Posing(cache=False, pose_tol=1.0).run(source, target, lm)
    assert loose.iterations == 10 and len(loose.moved) == 2       # the first five move to the handles
    full = Posing(cache=False, pose_tol=0.0, pose_iterations=12, pose_coarse=0).run(source, target, lm)
    assert full.iterations == 12 and len(full.moved) == 3
    assert full.moved[0] > 10 * full.moved[1]
    # a source too small for a coarse level takes the coarse level's steps on itself
    default = Posing(cache=False).run(source, target, lm)
    assert default.coarse_vertices == 0 and default.coarse_iterations == 0
    assert 10 <= default.iterations <= 110 and (default.iterations == 110 or default.moved[-1] < 1e-3)


def test_a_coarse_level_first_gets_nearer_the_rigid_pose_in_the_same_fine_steps():
    # ARAP from the rest shape converges slowly when handles move far: the local rotations spread
    # a few rings per step. Solved first on a qslim decimation, the fine steps start near the end.
    tube = tube_mesh(rings=40, segments=24, height=4.0)                  # 962 vertices
    V = tube.V.copy()
    upper = V[:, 1] > 2.0
    joint = np.array([0.0, 2.0, 0.0])
    V[upper] = (V[upper] - joint) @ Rotation.from_euler("x", 90, degrees=True).as_matrix().T + joint
    target = tube.with_vertices(V)
    lm = _vertex_landmarks(tube, np.r_[0:24:4, 39 * 24:40 * 24:4])       # the end rings only
    two = Posing(cache=False, pose_coarse=200, pose_iterations=10).run(tube, target, lm)
    one = Posing(cache=False, pose_coarse=0, pose_iterations=10).run(tube, target, lm)
    ref = Posing(cache=False, pose_coarse=0, pose_iterations=600, pose_tol=0.0).run(tube, target, lm)
    assert 150 <= two.coarse_vertices <= 250 and two.coarse_iterations >= 10 and two.iterations == 10
    assert one.coarse_vertices == 0
    off_two = np.linalg.norm(two.posed.V - ref.posed.V, axis=1).mean()
    off_one = np.linalg.norm(one.posed.V - ref.posed.V, axis=1).mean()
    assert off_two < 0.4 * off_one                 # measured 0.056 against 0.270 (of a 4-long tube)
    assert two.residual.max() < 1e-5 * 4.0                           # the fine steps end on the handles
    assert two.differs and one.differs
    # by default (pose_iterations=0) the carried coarse pose is the result: no step on the tube itself
    carried = Posing(cache=False, pose_coarse=200).run(tube, target, lm)
    assert carried.iterations == 0 and carried.coarse_iterations == two.coarse_iterations
    assert carried.residual.max() < 0.1 * carried.residual_before.max()
    # nearer the converged pose than 10 steps from rest, if not as near as 10 more after it
    assert off_two < np.linalg.norm(carried.posed.V - ref.posed.V, axis=1).mean() < 0.6 * off_one  # 0.125


def test_automatic_landmarks_keep_the_fine_posing_steps():
    from workbench.pipeline import AUTO_POSE_ITERATIONS, Pipeline, automatic_params

    pipe = Pipeline(cache=False)
    assert pipe.posing.params.pose_iterations == 0 and pipe.posing_auto.params.pose_iterations == AUTO_POSE_ITERATIONS
    assert Pipeline(cache=False, **automatic_params()).posing.params.pose_iterations == AUTO_POSE_ITERATIONS
    assert Pipeline(cache=False, pose_iterations=3).posing_auto.params.pose_iterations == 3      # given: as given
    assert Pipeline(cache=False, pose_coarse=2000).posing_auto.params.pose_iterations == AUTO_POSE_ITERATIONS


def test_a_pose_that_does_not_differ_skips_the_coarse_level():
    tube = tube_mesh(rings=40, segments=24, height=4.0)                  # 962 vertices
    V = tube.V.copy()
    upper = V[:, 1] > 2.0
    joint = np.array([0.0, 2.0, 0.0])
    V[upper] = (V[upper] - joint) @ Rotation.from_euler("x", 2, degrees=True).as_matrix().T + joint
    lm = _vertex_landmarks(tube, np.r_[0:24:4, 39 * 24:40 * 24:4])
    # the top ring moves 0.07 of a 4.1 diagonal: 1.7 %, under pose_differs = 6 %
    same = Posing(cache=False, pose_coarse=200, pose_iterations=10).run(tube, tube.with_vertices(V), lm)
    assert same.applied and not same.differs
    # pose_same_iterations (3), not pose_iterations, caps the steps on the source itself
    assert same.coarse_vertices == 0 and same.coarse_iterations == 0 and same.iterations == 3
    assert same.residual.max() < 1e-5 * 4.0
    seven = Posing(cache=False, pose_coarse=200, pose_same_iterations=7).run(tube, tube.with_vertices(V), lm)
    assert seven.iterations == 7 and not seven.differs
    settled = np.linalg.norm(same.posed.V - seven.posed.V, axis=1).max()
    assert 0 < settled < 1e-3 * 4.0                  # the extra steps barely move it
    # the same bend with a lower bar takes the coarse level
    low = Posing(cache=False, pose_coarse=200, pose_iterations=10, pose_differs=0.005).run(
        tube, tube.with_vertices(V), lm)
    assert low.differs and 150 <= low.coarse_vertices <= 250


def test_strain_tells_a_bend_from_a_stretch():
    # a rigid bend of the tube's top keeps most edges (strain near the joint); handles that also
    # stretch it by half force a change of proportions into the posed mesh
    source, target = _bent_tube(60.0)
    lm = _vertex_landmarks(source, np.r_[0:16:4, 24 * 16:24 * 16 + 16:4])
    bent = Posing(cache=False).run(source, target, lm)
    stretched_V = target.V.copy()
    stretched_V[:, 1] *= 1.5
    stretched = Posing(cache=False).run(source, target.with_vertices(stretched_V), lm)
    assert bent.applied and stretched.applied
    assert bent.strain < 0.06                                              # measured 0.040
    assert stretched.strain > PosingParams().pose_reference_strain > bent.strain  # measured 0.115
    assert edge_strain(source.V, source.V, source.F) == 0.0
    # not applied: no strain
    same = Posing(cache=False, pose_threshold=10.0).run(source, target, lm)
    assert not same.applied and same.strain == 0.0


def test_only_a_nearly_isometric_posed_source_from_trusted_landmarks_is_the_reference():
    from workbench.pipeline import fitting_reference

    source, target = _bent_tube(60.0)
    lm = _vertex_landmarks(source, np.r_[0:16:4, 24 * 16:24 * 16 + 16:4])
    po = Posing(cache=False).run(source, target, lm)
    assert po.differs
    assert fitting_reference(source, po, trusted=True, max_strain=0.08) is po.posed
    assert fitting_reference(source, po, trusted=False, max_strain=0.08) is source
    assert fitting_reference(source, po, trusted=True, max_strain=po.strain / 2) is source
    with pytest.raises(WorkbenchError, match="pose_reference_strain"):
        PosingParams(pose_reference_strain=float("nan"))


def test_docstring_examples_run():
    import doctest

    from workbench import pipeline
    from workbench.stages import posing
    for module in (posing, pipeline):
        result = doctest.testmod(module)
        assert result.attempted > 0 and result.failed == 0, module.__name__


def test_provisional_landmarks_keep_the_aligned_reference(monkeypatch):
    # landmarks that a refit re-estimates (refine_passes > 0) are provisional: only the refit's fit
    # may take the posed source as its reference; given landmarks with no refit may at once
    from workbench import pipeline

    calls = []
    real = pipeline.fitting_reference

    def spy(aligned, posing, *, trusted, max_strain):
        calls.append(trusted)
        return real(aligned, posing, trusted=trusted, max_strain=max_strain)

    monkeypatch.setattr(pipeline, "fitting_reference", spy)
    source, target = _bent_tube(60.0)
    lm = _vertex_landmarks(source, np.r_[0:16:4, 24 * 16:24 * 16 + 16:4])
    pipeline.correspond(source, target, lm, cache=False, refine_passes=1)
    assert calls == [False, True]
    calls.clear()
    pipeline.correspond(source, target, lm, cache=False)
    assert calls == [True]


def test_a_posed_reference_leaves_the_last_schedule_entry_to_the_aligned_source(monkeypatch):
    # FittingParams.late_entries: the stiff entries keep the posed source's rest frames, the last
    # takes the aligned source's; a fit whose reference is the aligned source gets no second one
    from workbench import pipeline
    from workbench.stages.fitting import Fitting

    seen = []
    real = Fitting.compute

    def spy(p, source, target, landmarks, reference=None, late_reference=None):
        seen.append((reference, late_reference))
        return real(p, source, target, landmarks, reference, late_reference)

    monkeypatch.setattr(Fitting, "compute", staticmethod(spy))
    source, target = _bent_tube(60.0)
    lm = _vertex_landmarks(source, np.r_[0:16:4, 24 * 16:24 * 16 + 16:4])
    res = pipeline.correspond(source, target, lm, cache=False, pose_differs=0.005)  # aligned, the bend is small
    assert res.posing.differs
    (reference, late), = seen
    assert reference is not None and np.allclose(reference.V, res.posed.V)
    assert late is not None and np.allclose(late.V, res.aligned.V)
    seen.clear()
    pipeline.correspond(source, target, lm, cache=False, pose_differs=0.005, late_entries=0)
    assert seen[0][1] is None
    seen.clear()
    pipeline.correspond(source, target, lm, cache=False, pose_differs=0.005, pose="none", rest_frames="aligned")
    assert seen[0][1] is None
    # without posing the aligned source would be the reference: the landmark-shaped frames take its place
    seen.clear()
    res = pipeline.correspond(source, target, lm, cache=False, pose_differs=0.005, pose="none")
    (reference, late), = seen
    assert reference is res.reference.stiff and late is res.reference.late
