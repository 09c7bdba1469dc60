"""The final model: projection onto the target, and vertices kept where projecting turns triangles over."""

import numpy as np
import pytest

from workbench import WorkbenchError
from workbench.metrics import flipped_triangles
from workbench.model import Mesh
from workbench.stages.correspondence import FinalModel, FinalModelParams


def _grid(nx, ny, z, *, x=(-1, 1), y=(0, 1)):
    X, Y = np.meshgrid(np.linspace(*x, nx), np.linspace(*y, ny), indexing="ij")
    V = np.c_[X.ravel(), Y.ravel(), z(X.ravel())]
    idx = np.arange(nx * ny).reshape(nx, ny)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return Mesh(V, np.r_[np.c_[a, b, c], np.c_[a, c, d]])


@pytest.fixture(scope="module")
def valley():
    """A tilted sheet through a sphere's centre: projected outwards, its lower half turns over."""
    import trimesh
    ball = trimesh.creation.icosphere(subdivisions=3)
    target = Mesh(ball.vertices, ball.faces)
    fitted = _grid(21, 21, lambda x: 0.3 * x, x=(-0.5, 0.5), y=(-0.5, 0.5))
    return fitted, target


def test_plain_projection_lies_on_the_target_and_folds(valley):
    fitted, target = valley
    r = FinalModel(FinalModelParams(keep_unfolded=False), cache=False).run(fitted, target, target)
    V = r.new_source.V
    assert np.allclose(np.linalg.norm(V, axis=1), 1.0, atol=0.02)             # on the (faceted) sphere
    assert flipped_triangles(fitted.V, V, fitted.F) > 100
    assert not r.kept.any()


def test_keep_unfolded_leaves_no_triangle_turned_over(valley):
    fitted, target = valley
    plain = FinalModel(FinalModelParams(keep_unfolded=False), cache=False).run(fitted, target, target)
    r = FinalModel(cache=False).run(fitted, target, target)
    assert flipped_triangles(fitted.V, r.new_source.V, fitted.F) == 0
    below = fitted.V[:, 2] < -0.02
    assert r.kept[below].mean() > 0.95 and r.kept.sum() < fitted.n_vertices   # the half below the centre
    assert np.array_equal(r.new_source.V[r.kept], fitted.V[r.kept])
    assert np.array_equal(r.new_source.V[~r.kept], plain.new_source.V[~r.kept])


def test_bad_params_and_topology():
    with pytest.raises(WorkbenchError, match="max_rounds"):
        FinalModelParams(max_rounds=0)
    a = _grid(3, 3, lambda x: x * 0)
    b = _grid(4, 3, lambda x: x * 0)
    with pytest.raises(WorkbenchError, match="topology"):
        FinalModel(cache=False).run(a, a, b)
