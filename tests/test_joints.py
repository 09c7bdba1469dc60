"""Joint placement (thesis 4.2): the joint energy, its solvers, Kabsch, and the stage."""

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.spatial.transform import Rotation

from workbench import WorkbenchError
from workbench.assets.synthetic import synthetic_character, tube_mesh
from workbench.model import Skeleton
from workbench.skinning import joint_positions
from workbench.stages.joints import (JointParams, JointPlacement, influence_sets, joint_coefficients, joint_energy,
                                     kabsch)

Q = Rotation.from_euler("xyz", [30, -50, 70], degrees=True).as_matrix()


def _problem(seed, k=40):
    rng = np.random.default_rng(seed)
    V = rng.normal(size=(k, 3)) * [1.0, 2.0, 0.5] + rng.normal(size=3)
    J = V.mean(axis=0) + 0.3 * rng.normal(size=3)
    w = rng.uniform(0.05, 1.0, size=k)
    return V, J, w


def _normalised(V, J, w, w2):
    """The documented normalisation: centred on the weighted centroid, divided by the weighted RMS spread,
    w2 times the number of vertices."""
    w = w / w.sum()
    mu = w @ V
    sigma = np.sqrt(w @ ((V - mu) ** 2).sum(axis=1))
    return (V - mu) / sigma, (J - mu) / sigma, w, w2 * len(w), sigma


# ------------------------------------------------------------------ the energy and its solvers
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_joint_energy_gradient_matches_central_differences(seed):
    rng = np.random.default_rng(seed)
    k = 12
    V, J = rng.normal(size=(k, 3)), rng.normal(size=3)
    w = rng.uniform(size=k)
    w /= w.sum()
    c = rng.normal(size=k)
    weights = dict(w1=rng.uniform(0.5, 2), w2=rng.uniform(0.01, 1), w3=rng.uniform(0.5, 2))
    E, g = joint_energy(c, V, J, w, **weights)
    h = 1e-6
    fd = np.array([(joint_energy(c + h * e, V, J, w, **weights)[0] - joint_energy(c - h * e, V, J, w, **weights)[0])
                   / (2 * h) for e in np.eye(k)])
    assert g.shape == (k,)
    assert np.abs(g - fd).max() <= 1e-6 * max(1.0, np.abs(g).max())
    # and the value is the documented sum of three squares
    r = c @ V - J
    expect = weights["w1"] * r @ r + weights["w2"] * (c - w) @ (c - w) + weights["w3"] * (c.sum() - 1) ** 2
    assert E == pytest.approx(expect, rel=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("w2", [1e-6, 1e-4, 1e-2, 1.0])
def test_lbfgs_matches_the_direct_solution(seed, w2):
    V, J, w = _problem(seed)
    c_d, n_d = joint_coefficients(V, J, w, w2=w2, solver="direct")
    c_l, n_l = joint_coefficients(V, J, w, w2=w2, solver="lbfgs")
    assert n_d == 0 and n_l > 0
    # coefficients: relative to their size, 1e-6 (measured ~1e-9)
    assert np.abs(c_l - c_d).max() <= 1e-6 * np.abs(c_d).max()
    # energies (in the normalised frame the solvers minimise): L-BFGS is not below the exact minimum
    # and above it by at most 1e-8 relative
    X, Jn, wn, w2k, _ = _normalised(V, J, w, w2)
    e_d, g_d = joint_energy(c_d, X, Jn, wn, w1=1.0, w2=w2k, w3=1.0)
    e_l, _ = joint_energy(c_l, X, Jn, wn, w1=1.0, w2=w2k, w3=1.0)
    assert e_l >= e_d * (1 - 1e-12)
    assert e_l - e_d <= 1e-8 * e_d
    # the direct solution is the stationary point of the documented (normalised) energy
    assert np.abs(g_d).max() < 1e-9


def test_small_w2_reproduces_the_joint_with_an_affine_combination():
    V, J, w = _problem(3)
    *_, sigma = _normalised(V, J, w, 1.0)
    for solver in ("direct", "lbfgs"):
        c, _ = joint_coefficients(V, J, w, w2=1e-8, solver=solver)
        assert np.linalg.norm(c @ V - J) < 1e-6 * sigma
        assert abs(c.sum() - 1.0) < 1e-6
    # the default w2 (1e-4) already reproduces to well under 1 % of the spread
    c, _ = joint_coefficients(V, J, w)
    assert np.linalg.norm(c @ V - J) < 1e-2 * sigma


def test_large_w2_pulls_the_joint_to_the_weighted_centroid():
    V, J, w = _problem(4)
    *_, sigma = _normalised(V, J, w, 1.0)
    centroid = (w / w.sum()) @ V
    assert np.linalg.norm(J - centroid) > 0.1 * sigma            # the joint is not at the centroid ...
    c, _ = joint_coefficients(V, J, w, w2=1e8, solver="direct")
    assert np.linalg.norm(c @ V - centroid) < 1e-6 * sigma       # ... but the combination is
    assert np.abs(c - w / w.sum()).max() < 1e-6 * (w / w.sum()).max()
    c_l, _ = joint_coefficients(V, J, w, w2=1e8, solver="lbfgs")
    assert np.linalg.norm(c_l @ V - centroid) < 1e-6 * sigma


@pytest.mark.parametrize("solver", ["direct", "lbfgs"])
def test_coefficients_are_invariant_to_a_rigid_motion(solver):
    V, J, w = _problem(5)
    t = np.array([3.0, -7.0, 11.0])
    c, _ = joint_coefficients(V, J, w, solver=solver)
    c_moved, _ = joint_coefficients(V @ Q.T + t, Q @ J + t, w, solver=solver)
    assert np.abs(c_moved - c).max() <= 1e-7 * np.abs(c).max()
    # the normalisation by the spread makes it scale invariant too
    c_scaled, _ = joint_coefficients(2.5 * V @ Q.T + t, 2.5 * Q @ J + t, w, solver=solver)
    assert np.abs(c_scaled - c).max() <= 1e-7 * np.abs(c).max()


def test_weights_are_normalised_and_checked():
    V, J, w = _problem(6)
    c1, _ = joint_coefficients(V, J, w)
    c2, _ = joint_coefficients(V, J, 10 * w)
    assert np.allclose(c1, c2, rtol=0, atol=1e-12)
    with pytest.raises(WorkbenchError, match="non-negative"):
        joint_coefficients(V, J, -w)
    with pytest.raises(WorkbenchError, match="expected V"):
        joint_coefficients(V[:, :2], J, w)
    with pytest.raises(WorkbenchError, match="expected V"):
        joint_coefficients(V, J, w[:-1])
    for solver in ("direct", "lbfgs"):
        with pytest.raises(WorkbenchError, match="'hand'.*non-finite"):
            joint_coefficients(V, np.array([np.nan, 0.0, 0.0]), w, solver=solver, joint="hand")
        with pytest.raises(WorkbenchError, match="expected J"):
            joint_coefficients(V, J[:2], w, solver=solver)


def test_an_ill_conditioned_lbfgs_solve_ends_at_the_minimum_or_raises_workbench_error():
    # w2 = 1e12: condition ~1e12; nlopt's line search gives up at round-off (on some CPUs
    # as its generic FAILURE, which nlopt 2.11 raises as its own exception class, not
    # RuntimeError): the best point is accepted when the gradient has dropped, else an error
    V, J, w = _problem(4)
    try:
        c, n = joint_coefficients(V, J, w, w2=1e12, solver="lbfgs", joint="hip")
    except WorkbenchError as exc:
        assert "'hip'" in str(exc)
    else:
        c_d, _ = joint_coefficients(V, J, w, w2=1e12, solver="direct")
        assert n > 0 and np.abs(c - c_d).max() <= 1e-6 * np.abs(c_d).max()


# ------------------------------------------------------------------------------------ Kabsch
def test_kabsch_recovers_a_known_rotation():
    rng = np.random.default_rng(7)
    X = rng.normal(size=(25, 3))
    Y = X @ Q.T + [1.0, 2.0, -3.0]                # translation is removed by the centring
    R = kabsch(X, Y)
    assert np.allclose(R, Q, atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_kabsch_uses_the_weights():
    rng = np.random.default_rng(8)
    X = rng.normal(size=(30, 3))
    Y = X @ Q.T
    Y[:6] += 3.0 * rng.normal(size=(6, 3))       # outliers ...
    w = np.ones(30)
    w[:6] = 0.0                                  # ... with no weight
    assert np.allclose(kabsch(X, Y, w), Q, atol=1e-12)
    assert not np.allclose(kabsch(X, Y), Q, atol=1e-3)    # unweighted, the outliers pull it off
    # non-uniform positive weights on exact data still give the rotation
    assert np.allclose(kabsch(X, X @ Q.T, rng.uniform(0.1, 5, 30)), Q, atol=1e-12)


def test_kabsch_returns_a_proper_rotation_for_reflected_data():
    rng = np.random.default_rng(9)
    X = rng.normal(size=(20, 3))
    mirror = np.diag([1.0, 1.0, -1.0])
    for Y in (X @ mirror.T, X @ (Q @ mirror).T):
        R = kabsch(X, Y)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)


def test_kabsch_with_fewer_than_two_points_is_the_identity():
    assert np.array_equal(kabsch(np.ones((1, 3)), np.zeros((1, 3))), np.eye(3))


# ------------------------------------------------------------------------------------ the stage
@pytest.fixture(scope="module")
def tube():
    return synthetic_character()


def _similar(mesh, s=1.7, t=(3.0, -2.0, 5.0)):
    return mesh.with_vertices(s * mesh.V @ Q.T + np.asarray(t))


def _helper_rig(c):
    """The tube's rig under an unweighted root ``base``, with an unweighted helper (and its end site)
    on ``middle``: methods children / coefficients x4 / parent x3."""
    names = ["base", "root", "lower", "middle", "helper", "helper_end", "upper", "upper_end"]
    parents = [-1, 0, 1, 2, 3, 4, 3, 6]
    off = c.skeleton.offsets
    offsets = [[0, -0.3, 0], [0, 0.3, 0], off[1], off[2], [0.2, 0.3, 0.1], [0.3, 0.2, 0], off[3], off[4]]
    skel = Skeleton(names, parents, offsets, end_sites=[0, 0, 0, 0, 0, 1, 0, 1])
    W = c.skin.weights.tocsc()
    cols = [None, 0, 1, 2, None, None, 3, 4]
    zero = sp.csc_matrix((W.shape[0], 1))
    Wn = sp.hstack([zero if k is None else W[:, k] for k in cols]).tocsr()
    return skel, Wn


def test_a_similar_new_source_moves_every_joint_by_the_similarity(tube):
    s, t = 1.7, np.array([3.0, -2.0, 5.0])
    new = _similar(tube.mesh, s, t)
    Js = joint_positions(tube.skeleton)
    size = s * np.ptp(tube.mesh.V, axis=0).max()
    for solver in ("lbfgs", "direct"):
        # w2 small: the reproduction error (~w2) is what the similarity carries over (default w2 1e-4: ~3e-5)
        r = JointPlacement(cache=False, w2=1e-8, solver=solver).run(tube.mesh, tube.skeleton, tube.skin.weights, new)
        assert list(r.method) == ["coefficients"] * 4 + ["parent"]           # the end site from its parent
        err = np.linalg.norm(r.positions - (s * Js @ Q.T + t), axis=1)
        assert err.max() < 1e-6 * size, err
        assert np.array_equal(r.source_positions, Js)


def test_similarity_with_unweighted_root_helpers_and_end_sites(tube):
    skel, W = _helper_rig(tube)
    s, t = 0.6, np.array([-1.0, 4.0, 2.0])
    r = JointPlacement(cache=False, w2=1e-8).run(tube.mesh, skel, W, _similar(tube.mesh, s, t))
    assert list(r.method) == ["children", "coefficients", "coefficients", "coefficients", "parent", "parent",
                              "coefficients", "parent"]
    Js = joint_positions(skel)
    size = s * np.ptp(tube.mesh.V, axis=0).max()
    err = np.linalg.norm(r.positions - (s * Js @ Q.T + t), axis=1)
    assert err.max() < 1e-6 * size, err
    assert np.all(r.reproduction[r.method == "parent"] == 0)
    assert np.all(r.evaluations[r.method == "parent"] == 0)
    assert np.all(r.evaluations[r.method != "parent"] > 0)


def test_an_unweighted_child_of_an_unweighted_root_follows_the_similarity(tube):
    """``ik`` hangs off ``base`` (no vertices, placed over its children's): it is turned and scaled by the
    fit of those vertices (it was placed with R = I, s = 1 before joint_placement version 2: 0.65 off)."""
    names = ["base", "ik", "root", "lower", "middle", "upper", "upper_end"]
    off = tube.skeleton.offsets
    skel = Skeleton(names, [-1, 0, 0, 2, 3, 4, 5],
                    [[0, -0.3, 0], [0.5, 0, 0.5], [0, 0.3, 0], off[1], off[2], off[3], off[4]],
                    end_sites=[0, 0, 0, 0, 0, 0, 1])
    W = tube.skin.weights.tocsc()
    zero = sp.csc_matrix((W.shape[0], 1))
    W = sp.hstack([zero, zero] + [W[:, k] for k in range(5)]).tocsr()
    s, t = 1.7, np.array([3.0, -2.0, 5.0])
    r = JointPlacement(cache=False, w2=1e-8).run(tube.mesh, skel, W, _similar(tube.mesh, s, t))
    assert list(r.method) == ["children", "parent"] + ["coefficients"] * 4 + ["parent"]
    err = np.linalg.norm(r.positions - (s * joint_positions(skel) @ Q.T + t), axis=1)
    assert err.max() < 1e-6 * s * np.ptp(tube.mesh.V, axis=0).max(), err


def test_the_source_itself_gives_the_source_joints(tube):
    Js = joint_positions(tube.skeleton)
    size = np.ptp(tube.mesh.V, axis=0).max()
    r = JointPlacement(cache=False).run(tube.mesh, tube.skeleton, tube.skin.weights, tube.mesh)
    coef = r.method == "coefficients"
    err = np.linalg.norm(r.positions - Js, axis=1)
    assert np.allclose(err[coef], r.reproduction[coef], rtol=1e-9, atol=1e-15)     # what is reported
    assert err.max() < 1e-4 * size                                   # default w2: measured 4e-5
    r8 = JointPlacement(cache=False, w2=1e-8).run(tube.mesh, tube.skeleton, tube.skin.weights, tube.mesh)
    assert np.abs(r8.positions - Js).max() < 1e-8 * size


def test_a_root_whose_children_influence_nothing_cannot_be_placed(tube):
    skel = Skeleton(["a", "b", "c"], [-1, 0, 1], [[0, 0, 0], [0, 1, 0], [0, 1, 0]])
    n = tube.mesh.n_vertices
    W = sp.csr_matrix((np.ones(n), (np.arange(n), np.full(n, 2))), shape=(n, 3))
    with pytest.raises(WorkbenchError, match="'a'"):
        JointPlacement(cache=False).run(tube.mesh, skel, W, tube.mesh)


def test_bad_input_is_refused(tube):
    c = tube
    stage = JointPlacement(cache=False)
    other = tube_mesh(rings=9)
    with pytest.raises(WorkbenchError, match="vertices"):
        stage.run(c.mesh, c.skeleton, c.skin.weights, other)
    with pytest.raises(WorkbenchError, match="sparse weights"):
        stage.run(c.mesh, c.skeleton, c.skin.weights[:, :4], c.mesh)
    with pytest.raises(WorkbenchError, match="sparse weights"):
        stage.run(c.mesh, c.skeleton, c.skin.weights[:-1], c.mesh)
    with pytest.raises(WorkbenchError, match="sparse weights"):
        stage.run(c.mesh, c.skeleton, c.skin.weights.toarray(), c.mesh)
    for bad in (dict(w2=0.0), dict(w2=-1.0), dict(w1=-1.0), dict(w3=np.nan), dict(solver="x"),
                dict(min_weight=1.0), dict(w1="1"), dict(tol=-1.0), dict(tol=np.nan), dict(tol=np.inf)):
        with pytest.raises(WorkbenchError):
            JointParams(**bad)
        with pytest.raises(WorkbenchError):
            JointPlacement(cache=False, **bad)


def test_influence_sets_respect_min_weight(tube):
    W = tube.skin.weights
    sets = influence_sets(W)
    assert len(sets) == tube.skeleton.n_joints and len(sets[4][0]) == 0
    dense = W.toarray()
    for j, (idx, w) in enumerate(sets):
        assert np.array_equal(np.sort(idx), np.flatnonzero(dense[:, j] > 0))
        assert np.array_equal(w, dense[idx, j])
    strict = influence_sets(W, min_weight=0.5)
    for j, (idx, w) in enumerate(strict):
        assert np.array_equal(np.sort(idx), np.flatnonzero(dense[:, j] > 0.5))


def test_the_stage_caches(tube, tmp_path):
    inputs = (tube.mesh, tube.skeleton, tube.skin.weights, _similar(tube.mesh))
    stage = JointPlacement(cache=tmp_path)
    assert not stage.is_cached(*inputs)
    first = stage.run(*inputs)
    assert stage.is_cached(*inputs)
    assert JointPlacement(cache=tmp_path).is_cached(*inputs)
    second = JointPlacement(cache=tmp_path).run(*inputs)
    assert np.array_equal(second.positions, first.positions)
    assert list(second.method) == list(first.method)
    assert not JointPlacement(cache=tmp_path, w2=1e-3).is_cached(*inputs)     # parameters are in the key
    assert not stage.is_cached(tube.mesh, tube.skeleton, tube.skin.weights, tube.mesh)   # and inputs


def test_docstring_examples():
    import doctest

    from workbench.stages import joints
    result = doctest.testmod(joints)
    assert result.attempted > 0 and result.failed == 0
