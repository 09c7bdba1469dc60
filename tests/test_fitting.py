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
