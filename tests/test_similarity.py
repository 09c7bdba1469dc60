"""Closed-form similarity alignment, Horn et al. 1988 (workbench.geometry.similarity)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from workbench.errors import WorkbenchError
from workbench.geometry.similarity import Similarity, similarity


def random_similarity(seed):
    rng = np.random.default_rng(seed)
    return (float(rng.uniform(0.2, 5.0)), Rotation.random(random_state=seed).as_matrix(),
            rng.normal(scale=10, size=3))


def energy(A, B, s, R, t, w=None):
    r = np.sum((s * A @ R.T + t - B) ** 2, axis=1)
    return float(np.sum(r if w is None else w * r))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1), k=st.integers(3, 40))
def test_recovers_a_random_similarity_exactly(seed, k):
    s, R, t = random_similarity(seed)
    A = np.random.default_rng(seed + 1).normal(size=(k, 3))
    fit = similarity(A, s * A @ R.T + t)
    assert fit.rank == 3 if k > 3 else fit.rank >= 2
    assert abs(fit.s - s) < 1e-10 * s
    assert np.abs(fit.R - R).max() < 1e-10
    assert np.abs(fit.t - t).max() < 1e-9
    assert fit.residual_rms < 1e-10 and np.linalg.det(fit.R) == pytest.approx(1.0)


def test_with_noise_it_is_the_least_squares_optimum():
    s, R, t = random_similarity(7)
    rng = np.random.default_rng(8)
    A = rng.normal(size=(60, 3))
    B = s * A @ R.T + t + rng.normal(scale=0.3, size=A.shape)
    w = rng.uniform(0.1, 2.0, size=60)
    for weights in (None, w):
        fit = similarity(A, B, weights=weights)
        best = energy(A, B, fit.s, fit.R, fit.t, weights)
        total = w.sum() if weights is not None else 60
        assert fit.residual_rms == pytest.approx(np.sqrt(best / total), rel=1e-12)
        for h in (1e-3, 1e-5):
            for axis in np.eye(3):
                dR = Rotation.from_rotvec(h * axis).as_matrix()
                assert energy(A, B, fit.s, dR @ fit.R, fit.t, weights) > best
                assert energy(A, B, fit.s, fit.R, fit.t + h * axis, weights) > best
            assert energy(A, B, fit.s * (1 + h), fit.R, fit.t, weights) > best
            assert energy(A, B, fit.s * (1 - h), fit.R, fit.t, weights) > best


def test_weights_select_points():
    s, R, t = random_similarity(3)
    A = np.random.default_rng(4).normal(size=(10, 3))
    B = s * A @ R.T + t
    B[7:] += 100.0                                             # outliers, weighted out
    fit = similarity(A, B, weights=[1] * 7 + [0] * 3)
    assert np.allclose(fit.R, R, atol=1e-10) and fit.n_points == 7
    assert np.allclose(fit.residuals[:7], 0, atol=1e-9) and fit.residuals[7:].min() > 10


def test_reflections_are_refused_unless_allowed():
    A = np.random.default_rng(5).normal(size=(20, 3))
    mirror = np.diag([1.0, 1.0, -1.0])
    B = A @ mirror.T
    proper = similarity(A, B)
    assert np.linalg.det(proper.R) == pytest.approx(1.0) and not proper.is_reflection
    assert proper.residual_rms > 0.1
    # the best rotation: flipping the smallest singular direction beats any small perturbation
    base = energy(A, B, proper.s, proper.R, proper.t)
    for axis in np.eye(3):
        dR = Rotation.from_rotvec(1e-4 * axis).as_matrix()
        assert energy(A, B, proper.s, dR @ proper.R, proper.t) > base
    improper = similarity(A, B, reflection=True)
    assert improper.is_reflection and np.allclose(improper.R, mirror, atol=1e-12)
    assert improper.residual_rms < 1e-12


def test_coplanar_points_give_the_unique_rotation_even_with_reflection_allowed():
    s, R, t = random_similarity(11)
    A = np.random.default_rng(12).normal(size=(8, 3)) * [1, 1, 0]
    B = s * A @ R.T + t
    for reflection in (False, True):
        fit = similarity(A, B, reflection=reflection)
        assert fit.rank == 2 and np.allclose(fit.R, R, atol=1e-10) and not fit.is_reflection
        assert fit.residual_rms < 1e-10
    three = similarity(A[:3], B[:3])
    assert np.allclose(three.R, R, atol=1e-9)


def test_collinear_points_give_the_smallest_rotation_about_the_line():
    direction = np.array([1.0, 2.0, 2.0]) / 3
    A = np.outer(np.linspace(-2, 3, 7), direction)
    R = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    B = 2.0 * A @ R.T + [1, 0, -1]
    fit = similarity(A, B)
    assert fit.rank == 1 and fit.residual_rms < 1e-12 and abs(fit.s - 2.0) < 1e-12
    assert np.all(np.isfinite(fit.R)) and np.allclose(fit.R @ fit.R.T, np.eye(3), atol=1e-12)
    assert np.allclose(fit.R @ direction, R @ direction, atol=1e-12)
    # among rotations mapping the line onto the target line, it turns the least
    angle = Rotation.from_matrix(fit.R).magnitude()
    target = R @ direction
    assert angle == pytest.approx(np.arccos(np.clip(direction @ target, -1, 1)), abs=1e-12)
    # already parallel: identity; opposite: a half turn
    assert np.allclose(similarity(A, A + 1).R, np.eye(3), atol=1e-12)
    flipped = similarity(A, -A)
    assert np.allclose(flipped.R @ direction, -direction, atol=1e-12) and np.linalg.det(flipped.R) > 0


def test_uncorrelated_points_give_identity_and_zero_scale():
    A = np.array([[-1, 0, 0], [0, 0, 0], [1, 0, 0]], float)
    B = np.array([[0, 1, 0], [0, -2, 0], [0, 1, 0]], float)
    fit = similarity(A, B)
    assert fit.rank == 0 and np.array_equal(fit.R, np.eye(3)) and fit.s == 0.0
    assert np.all(np.isfinite(fit.t))


def test_switches_fit_only_what_is_asked():
    s, R, t = random_similarity(21)
    A = np.random.default_rng(22).normal(size=(15, 3))
    B = s * A @ R.T + t
    rigid = similarity(A, B, scale=False)
    assert rigid.s == 1.0 and np.allclose(rigid.R, R, atol=1e-10)
    moved = similarity(A, A + t, rotation=False, scale=False)
    assert np.array_equal(moved.R, np.eye(3)) and np.allclose(moved.t, t)
    no_t = similarity(A, s * A @ R.T, translation=False)
    assert np.array_equal(no_t.t, np.zeros(3)) and np.allclose(no_t.R, R, atol=1e-10)
    scaled = similarity(A, 3 * A, rotation=False, translation=False)
    assert scaled.s == pytest.approx(3.0) and np.array_equal(scaled.R, np.eye(3))
    assert similarity(A, -A, rotation=False, translation=False).s == 0.0    # a point reflection is refused
    one = similarity(A[:1], A[:1] + t, rotation=False, scale=False)
    assert np.allclose(one.t, t)


def test_apply_matrix_and_inverse_agree():
    s, R, t = random_similarity(31)
    T = Similarity(s, R, t)
    V = np.random.default_rng(32).normal(size=(5, 3))
    assert np.allclose(T.apply(V), (T.matrix @ np.c_[V, np.ones(5)].T).T[:, :3])
    assert np.allclose(T.inverse().apply(T.apply(V)), V)
    assert np.array_equal(Similarity.identity().apply(V), V)


def test_bad_input_is_a_clear_error():
    A = np.random.default_rng(0).normal(size=(5, 3))
    with pytest.raises(WorkbenchError, match="expected at least 3 point pairs .* got 2"):
        similarity(A[:2], A[:2])
    with pytest.raises(WorkbenchError, match="source .* points all coincide"):
        similarity(np.ones((4, 3)), A[:4])
    with pytest.raises(WorkbenchError, match="target .* points all coincide"):
        similarity(A[:4], np.ones((4, 3)))
    with pytest.raises(WorkbenchError, match=r"B: expected shape \(5, 3\)"):
        similarity(A, A[:4])
    with pytest.raises(WorkbenchError, match="non-finite"):
        similarity(A, np.where(A > 1, np.nan, A))
    with pytest.raises(WorkbenchError, match="weights: expected values >= 0"):
        similarity(A, A, weights=[1, 1, -1, 1, 1])
    with pytest.raises(WorkbenchError, match="got 2"):
        similarity(A, A, weights=[1, 1, 0, 0, 0])


def test_inputs_are_not_modified():
    A = np.random.default_rng(0).normal(size=(6, 3))
    B = A * 2
    A0, B0 = A.copy(), B.copy()
    similarity(A, B).apply(A)
    assert np.array_equal(A, A0) and np.array_equal(B, B0)
