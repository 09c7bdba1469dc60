"""Errors against ground truth: the per-label summary."""

import doctest

import numpy as np
import pytest

from workbench import WorkbenchError, metrics


def test_errors_by_label_gives_each_label_its_count_mean_p95_and_sum():
    rng = np.random.default_rng(3)
    e = rng.uniform(0, 2, 500)
    lab = rng.integers(0, 4, 500)
    lab[lab == 2] = 3                                   # label 2 does not occur
    out = metrics.errors_by_label(e, lab)
    assert sorted(out) == [0, 1, 3]
    for k, st in out.items():
        assert st["vertices"] == int((lab == k).sum())
        assert st["mean"] == pytest.approx(e[lab == k].mean())
        assert st["p95"] == pytest.approx(np.percentile(e[lab == k], 95))
    # the sums split the total, so a difference between two methods splits by label
    assert sum(st["sum"] for st in out.values()) == pytest.approx(e.sum())


@pytest.mark.parametrize("errors, labels, match", [
    (np.ones(3), np.array([0, 1]), "expected errors"),
    (np.ones((3, 1)), np.zeros(3, int), "expected errors"),
    (np.ones(3), np.array([0, -1, 1]), "non-negative integers"),
    (np.ones(3), np.array([0.0, 1.0, 1.0]), "non-negative integers"),
    (np.array([1.0, np.nan, 1.0]), np.zeros(3, int), "finite"),
])
def test_errors_by_label_refuses_misshapen_or_bad_input(errors, labels, match):
    with pytest.raises(WorkbenchError, match=match):
        metrics.errors_by_label(errors, labels)


def test_the_module_examples_run():
    assert doctest.testmod(metrics, raise_on_error=False).failed == 0


def test_weight_errors_count_an_influence_above_rounding_only():
    T = np.array([[0.7, 0.3, 0.0], [0.5, 0.5, 0.0]])
    W = np.array([[0.7, 0.3, 1e-15], [1.0, 0.0, 0.0]])        # row 0: a rounding-sized extra joint
    e = metrics.weight_errors(W, T)
    assert e["precision"] == pytest.approx(1.0) and e["recall"] == pytest.approx(0.75)   # row 1 misses joint 1
    assert e["weight_l1"] == pytest.approx(0.5) and e["weight_l1_max"] == pytest.approx(1.0)
    assert metrics.weight_errors(np.array([[0.7, 0.3, 1e-6]]), T[:1])["precision"] == pytest.approx(2 / 3)
    with pytest.raises(WorkbenchError, match="shapes differ"):
        metrics.weight_errors(W, T[:1])
