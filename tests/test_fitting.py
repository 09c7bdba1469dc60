"""Fitting's symmetric closest points (workbench.stages.fitting.symmetric_targets) and its parameters."""

import numpy as np
import pytest

from workbench.errors import WorkbenchError
from workbench.stages.fitting import FittingParams, symmetric_targets


def test_weight_zero_is_the_thesis_one_way_closest_point():
    rng = np.random.default_rng(0)
    X, Xt = rng.normal(size=(50, 3)), rng.normal(size=(20, 3))
    forward = X + 0.01
    assert np.array_equal(symmetric_targets(forward, X, Xt, 0.0), forward)


def test_an_unclaimed_target_part_pulls_the_nearest_source_vertices():
    # two source "fingers" both lie on target finger A (x = 0); target finger B (x = 1) is unclaimed
    X = np.array([[0.0, y, 0] for y in range(5)] + [[0.2, y, 0] for y in range(5)])
    Xt = np.array([[0.0, y, 0] for y in range(5)] + [[1.0, y, 0] for y in range(5)])
    forward = X.copy()
    forward[5:, 0] = 0.0                                      # one-way: the second finger is pulled onto A
    out = symmetric_targets(forward, X, Xt, 1.0)
    assert np.all(out[5:, 0] > 0.4)                           # now towards B
    assert np.allclose(out[:5], forward[:5])                  # finger A's own vertices: A's points only


def test_the_weight_does_not_depend_on_the_target_resolution():
    rng = np.random.default_rng(1)
    X, Xt = rng.normal(size=(40, 3)), rng.normal(size=(15, 3))
    forward = X + rng.normal(scale=0.1, size=X.shape)
    once = symmetric_targets(forward, X, Xt, 2.0)
    twice = symmetric_targets(forward, X, np.vstack([Xt, Xt]), 2.0)   # every target vertex doubled
    assert np.allclose(once, twice)


def test_symmetric_weight_is_validated():
    with pytest.raises(WorkbenchError, match="symmetric"):
        FittingParams(symmetric=-1.0)
    with pytest.raises(WorkbenchError, match="symmetric"):
        FittingParams(symmetric=float("nan"))


@pytest.mark.parametrize("kwargs", [{}, {"regularizer": "laplacian"},
                                    {"regularizer": "laplacian", "rotate_laplacian": True},
                                    {"symmetric": 0.0}])
def test_fitting_lbfgs_matches_the_direct_solve_on_a_bent_tube(kwargs):
    from workbench.assets.synthetic import tube_mesh
    from workbench.model import Landmarks, SurfacePoint
    from workbench.stages.fitting import Fitting

    source = tube_mesh(rings=9, segments=8)
    V = np.array(source.V)
    bend = V[:, 1] / 4.0                                     # bend the tube sideways and thicken it
    target = source.with_vertices(np.c_[V[:, 0] * 1.2 + 0.8 * bend ** 2, V[:, 1], V[:, 2] * 1.2])
    picks = [0, 20, 40, 60, 71, 72, 73]
    lm = Landmarks([SurfacePoint.at_vertex(source, i) for i in picks],
                   [SurfacePoint.at_vertex(target, i) for i in picks])
    runs = {s: Fitting(cache=False, solver=s, max_iterations=4, **kwargs).run(source, target, lm, source)
            for s in ("lbfgs", "direct")}
    assert np.allclose(runs["lbfgs"].energy, runs["direct"].energy, rtol=1e-7)
    assert np.abs(runs["lbfgs"].fitted.V - runs["direct"].fitted.V).max() < 1e-6
    # it moved onto the target (the thesis' Laplacian coordinates resist the bend: 0.31 of the
    # starting distance left with the annealed landmark weight, 0.23 with a fixed one; 0.001 for
    # the deformation smoothness)
    assert runs["lbfgs"].distance[-1] < 0.35 * runs["lbfgs"].distance[0]
    assert all(i.evaluations == 2 for i in runs["lbfgs"].solver_info)      # Hessian I in Z = sqrt(2) R X


def _bent_tube_pair():
    from workbench.assets.synthetic import tube_mesh
    from workbench.model import Landmarks, SurfacePoint

    source = tube_mesh(rings=9, segments=8)
    V = np.array(source.V)
    target = source.with_vertices(np.c_[V[:, 0] * 1.2 + 0.05 * V[:, 1] ** 2, V[:, 1], V[:, 2] * 1.2])
    picks = [0, 20, 40, 60, 71, 72, 73]
    lm = Landmarks([SurfacePoint.at_vertex(source, i) for i in picks],
                   [SurfacePoint.at_vertex(target, (i + 1) % source.n_vertices) for i in picks])  # a little off
    return source, target, lm


def test_landmark_weight_follows_the_stiffness_schedule():
    from workbench.stages.fitting import Fitting

    source, target, lm = _bent_tube_pair()
    # a schedule entry 0.1 with landmark_anneal is the entry 1 with both mu1 and mu3 ten times lower
    annealed = Fitting(cache=False, anneal=(0.1,), mu3=10.0, max_iterations=3).run(source, target, lm, source)
    by_hand = Fitting(cache=False, anneal=(1.0,), mu1=0.1, mu3=1.0, landmark_anneal=False,
                      max_iterations=3).run(source, target, lm, source)
    assert np.abs(annealed.fitted.V - by_hand.fitted.V).max() < 1e-9
    fixed = Fitting(cache=False, anneal=(0.1,), mu3=10.0, landmark_anneal=False,
                    max_iterations=3).run(source, target, lm, source)
    assert np.abs(fixed.fitted.V - annealed.fitted.V).max() > 1e-3     # the fixed weight pulls harder
    with pytest.raises(WorkbenchError, match="landmark_anneal"):
        FittingParams(landmark_anneal="yes")


def test_pair_weights_scale_each_landmark_term():
    from workbench.model import Landmarks
    from workbench.stages.fitting import Fitting

    source, target, lm = _bent_tube_pair()
    run = lambda lm_, mu3: Fitting(cache=False, mu3=mu3, max_iterations=3).run(source, target, lm_, source)
    K = len(lm)
    doubled = run(Landmarks(lm.source, lm.target, weights=np.full(K, 2.0)), 5.0)
    assert np.abs(doubled.fitted.V - run(lm, 10.0).fitted.V).max() < 1e-9    # w_k = 2 is mu3 x 2
    heavy = np.ones(K)
    heavy[2] = 100.0
    plain, weighted = run(lm, 10.0), run(Landmarks(lm.source, lm.target, weights=heavy), 10.0)
    gap = lambda res: float(np.linalg.norm(lm.source[2].position(res.fitted) - lm.target[2].position(target)))
    assert gap(weighted) < 0.5 * gap(plain)                 # the heavy pair is met more closely


@pytest.mark.parametrize("regularizer", ["deformation", "laplacian"])
def test_late_reference_gives_the_rest_frames_of_the_last_entries(regularizer):
    from workbench.stages.fitting import Fitting

    source, target, lm = _bent_tube_pair()
    other = source.with_vertices(source.V * np.array([1.0, 1.3, 1.0]))     # the tube stretched along its axis
    fit = lambda ref, late=None, **kw: Fitting(cache=False, regularizer=regularizer, anneal=(1.0, 0.1),
                                               max_iterations=3, late_iterations=3, **kw).run(
                                                   source, target, lm, *((ref,) if late is None else (ref, late))).fitted.V
    plain, late = fit(source), fit(source, other)
    assert np.abs(late - plain).max() > 1e-4                  # the stretched frames change the last entry
    assert np.abs(fit(source, source) - plain).max() < 1e-9   # the same frames again: the same fit
    assert np.abs(fit(source, other, late_entries=0) - plain).max() < 1e-9        # 0: never used
    assert np.abs(fit(source, other, late_entries=2) - fit(other)).max() < 1e-9   # every entry: its frames
    assert np.abs(fit(source, other, late_entries=5) - fit(other)).max() < 1e-9   # more than there are


def test_late_entries_run_up_to_late_iterations():
    from workbench.stages.fitting import Fitting

    source, target, lm = _bent_tube_pair()
    other = source.with_vertices(source.V * np.array([1.0, 1.3, 1.0]))
    run = lambda *refs: Fitting(cache=False, anneal=(1.0, 0.1), max_iterations=2, late_iterations=6,
                                tol=0.0).run(source, target, lm, *refs)
    assert run(source).iterations == 4                                   # 2 entries x max_iterations (tol 0)
    late = run(source, other)
    assert late.iterations == 2 + 6                                      # the late entry takes 6
    assert len(late.solver_info) == late.iterations


def test_late_reference_and_late_entries_are_validated():
    from workbench.assets.synthetic import tube_mesh
    from workbench.stages.fitting import Fitting

    for bad in (-1, 1.5, True, "1"):
        with pytest.raises(WorkbenchError, match="late_entries"):
            FittingParams(late_entries=bad)
    for bad in (0, 2.0, False):
        with pytest.raises(WorkbenchError, match="late_iterations"):
            FittingParams(late_iterations=bad)
    source, target, lm = _bent_tube_pair()
    with pytest.raises(WorkbenchError, match="late_reference mesh must have the faired source's topology"):
        Fitting(cache=False, max_iterations=1).run(source, target, lm, source, tube_mesh(rings=5, segments=8))


def test_mu1_zero_is_refused_where_nothing_else_pins_the_fourth_vertices():
    with pytest.raises(WorkbenchError, match="mu1"):
        FittingParams(mu1=0.0)
    assert FittingParams(mu1=0.0, regularizer="laplacian").mu1 == 0.0


def test_a_singular_fitting_operator_is_an_error_naming_the_schedule_entry_and_iteration():
    from workbench.stages.fitting import Fitting

    source, target, lm = _bent_tube_pair()
    # no smoothness and no closest points: seven landmarks cannot pin the tube's other vertices
    with pytest.raises(WorkbenchError, match=r"fitting \(schedule 0, outer iteration 0\): factorize: .*singular"
                                             r"|fitting \(schedule 0, outer iteration 0\): factorize: .*positive"):
        Fitting(cache=False, regularizer="laplacian", mu1=0.0, mu2=0.0, max_iterations=1).run(source, target, lm)


def test_anderson_acceleration_takes_fewer_outer_iterations_to_the_same_fit():
    from workbench.assets.synthetic import tube_mesh
    from workbench.model import Landmarks, SurfacePoint
    from workbench.stages.fitting import Fitting

    source = tube_mesh(rings=17, segments=12)
    V = np.array(source.V)
    target = source.with_vertices(np.c_[V[:, 0] * 1.3 + 0.1 * V[:, 1] ** 2, V[:, 1] * 1.1, V[:, 2] * 1.2])
    picks = [0, 50, 100, 150, 200]
    lm = Landmarks([SurfacePoint.at_vertex(source, i) for i in picks],
                   [SurfacePoint.at_vertex(target, (i + 3) % source.n_vertices) for i in picks])
    run = lambda **kw: Fitting(cache=False, anneal=(1.0, 0.1), max_iterations=100, tol=1e-7, **kw).run(
        source, target, lm, source)
    plain, fast = run(), run(anderson=3)
    assert fast.iterations < plain.iterations                    # measured 21 -> 18
    size = np.ptp(target.V, axis=0).max()
    assert np.abs(fast.fitted.V - plain.fitted.V).max() < 1e-3 * size
    assert fast.distance[-1] < 1.01 * plain.distance[-1]
    direct = run(anderson=3, solver="direct")                   # the same iteration with direct solves
    assert direct.iterations == fast.iterations
    assert np.abs(direct.fitted.V - fast.fitted.V).max() < 1e-6 * size
    off = run(anderson=3, anderson_entries=0)                    # no entry accelerated: the plain fit
    assert np.array_equal(off.fitted.V, plain.fitted.V)
    for name in ("anderson", "anderson_entries"):
        for bad in (-1, 1.5, True):
            with pytest.raises(WorkbenchError, match=name):
                FittingParams(**{name: bad})
