"""The benchmark's pairs: remeshed targets whose true correspondence is known."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from workbench import WorkbenchError
from workbench.assets import makehuman as mh
from workbench.experiments.datasets import carry_topology, correspondence_pair, resample_topology
from workbench.geometry.closest import closest_points

pytestmark = pytest.mark.assets


def _normals(mesh):
    T = mesh.V[mesh.F]
    return np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])


def test_the_other_topology_reuses_the_bodys_vertices_and_the_resampled_one_does_not():
    carried = correspondence_pair("child", remesh="topology", seed=5)
    resampled = correspondence_pair("child", remesh="resample", seed=5)
    assert resampled.name == "child/resample-notoes" and np.array_equal(resampled.target.F, carried.target.F)
    tol = 1e-6 * carried.height
    assert (cKDTree(carried.truth).query(carried.target.V)[0] < tol).all()          # every vertex is a body vertex
    off = cKDTree(resampled.truth).query(resampled.target.V)[0]
    assert off.min() > tol and np.median(off) > 0.0005 * resampled.height      # none is; typically 0.1 % away
    # still on the body's surface (the truth, with the source's faces), and no face turned over
    on = closest_points(resampled.target.V, resampled.truth, resampled.source.F).distance
    assert on.max() < 1e-6 * resampled.height
    n0, n1 = _normals(carried.target), _normals(resampled.target)
    assert (np.einsum("ij,ij->i", n0, n1) > 0).all()


def test_resampling_is_seeded_and_validated():
    base, topo = mh.load_body_mesh(None), mh.load_topology("notoes_collapse3pc")
    variant = mh.load_body_mesh(mh.Shape.parse("child"))
    a, b = (resample_topology(topo, base, variant, seed=s) for s in (1, 1))
    c = resample_topology(topo, base, variant, seed=2)
    assert np.array_equal(a.V, b.V) and not np.allclose(a.V, c.V)
    # a topology whose vertices are not the body's moves within its own faces, and stays near the carried one
    carried = carry_topology(topo, base, variant)
    step = np.linalg.norm(a.V - carried.V, axis=1)
    assert step.max() > 0 and step.max() < np.ptp(variant.V[:, 1]) * 0.1
    for bad in (0.0, 1.5, float("nan")):
        with pytest.raises(WorkbenchError, match="amount must be in"):
            resample_topology(topo, base, variant, amount=bad)
    with pytest.raises(WorkbenchError, match="remesh must be"):
        correspondence_pair("child", remesh="shuffle")
