"""Golden reference outputs per stage: every stage's result on small synthetic inputs, against the
arrays stored in ``tests/golden/`` (regression tests after the SGI geometry-processing course).

A change that moves any stage's output fails here with the stage and the array that moved. When
the change is intended, write new references and commit them with it::

    WORKBENCH_UPDATE_GOLDEN=1 .venv/bin/python -m pytest tests/test_golden.py

The inputs are made here (a tube bent at mid-height, the synthetic rigged tube; MakeHuman's body
and child for the automatic landmarks, which need a humanoid), so the files hold only our own
outputs. Tolerances allow for rounding (1e-6 of the object's size on positions), not
for a changed method.
"""

import os
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from workbench.assets.synthetic import synthetic_character, tube_mesh
from workbench.model import Landmarks, SurfacePoint

GOLDEN = Path(__file__).parent / "golden"
UPDATE = os.environ.get("WORKBENCH_UPDATE_GOLDEN") == "1"


def _bent(mesh, degrees: float):
    """`mesh` with its part above y = 2 turned about the x axis through (0, 2, 0), and 10 % wider."""
    V = mesh.V.copy()
    upper = V[:, 1] > 2.0
    R = Rotation.from_euler("x", degrees, degrees=True).as_matrix()
    joint = np.array([0.0, 2.0, 0.0])
    V[upper] = (V[upper] - joint) @ R.T + joint
    V[:, [0, 2]] *= 1.1
    return mesh.with_vertices(V)


def _pairs(source, target, every: int):
    idx = np.arange(0, source.n_vertices, every)
    return Landmarks([SurfacePoint.at_vertex(source, int(i)) for i in idx],
                     [SurfacePoint.at_vertex(target, int(i)) for i in idx])


def _check(name: str, arrays: dict, size: float):
    """Compare `arrays` with ``golden/<name>.npz`` (or write it when updating)."""
    path = GOLDEN / f"{name}.npz"
    arrays = {k: np.asarray(v) for k, v in arrays.items()}
    if UPDATE:
        GOLDEN.mkdir(exist_ok=True)
        np.savez_compressed(path, **arrays)
        return
    if not path.is_file():
        pytest.fail(f"no golden reference {path.name}: run with WORKBENCH_UPDATE_GOLDEN=1 and commit it")
    with np.load(path) as ref:
        assert sorted(ref.files) == sorted(arrays), f"{name}: stored arrays {sorted(ref.files)}"
        for key, value in arrays.items():
            want = ref[key]
            assert value.shape == want.shape, f"{name}/{key}: shape {value.shape}, golden {want.shape}"
            if value.dtype.kind in "iub":
                assert np.array_equal(value, want), f"{name}/{key}: {int((value != want).sum())} entries differ"
            else:
                worst = float(np.abs(value - want).max()) if value.size else 0.0
                assert worst <= 1e-6 * size, f"{name}/{key}: moved by {worst:.3g} (size {size:.3g})"


@pytest.fixture(scope="module")
def tube_pair():
    source = tube_mesh(rings=25, segments=16, height=4.0)
    target = _bent(source, 60.0)
    return source, target, _pairs(source, target, 7)


def test_correspondence_stages_match_their_golden_outputs(tube_pair):
    from workbench.pipeline import correspond

    source, target, lm = tube_pair
    # pose_differs low enough that the bent tube counts as another pose, so that the posing's
    # coarse level runs; its posed tube strains too much to be the reference (0.16 > 0.08), and the
    # aligned source's rest frames are asked for (the landmark-shaped ones have their own case below)
    res = correspond(source, target, lm, cache=False, pose_differs=0.005, rest_frames="aligned")
    assert res.posing.differs and res.reference is None
    size = float(np.ptp(target.V, axis=0).max())
    _check("correspondence_tube", {
        "alignment_aligned": res.aligned.V,
        "posing_posed": res.posed.V,
        "fairing_source": res.faired_source.V,
        "fairing_target": res.faired_target.V,
        "fairing_energy": res.fairing.energy / max(1.0, abs(res.fairing.energy[0])) * size,
        "fitting_fitted": res.fitted.V,
        "fitting_distance": res.fitting.distance,
        "fitting_iterations": np.array([res.fitting.iterations]),
        "final_new_source": res.new_source.V,       # (its faces could flip on an edge with rounding)
    }, size)


def test_landmark_shaped_rest_frames_match_their_golden_outputs(tube_pair):
    from workbench.pipeline import correspond

    source, target, lm = tube_pair
    # the default: where the aligned source would give the rest frames, the landmark-shaped ones do
    res = correspond(source, target, lm, cache=False)
    assert res.reference is not None
    size = float(np.ptp(target.V, axis=0).max())
    _check("reference_tube", {
        "reference_stiff": res.reference.stiff.V,
        "reference_late": res.reference.late.V,
        "fitting_fitted": res.fitted.V,
        "fitting_iterations": np.array([res.fitting.iterations]),
        "final_new_source": res.new_source.V,
    }, size)


@pytest.mark.assets
def test_automatic_landmarks_and_their_refit_match_their_golden_outputs():
    # automatic landmarks need a humanoid: MakeHuman's body onto the child, decimated to a quarter
    from workbench.experiments.datasets import correspondence_pair
    from workbench.pipeline import correspond

    pair = correspondence_pair("child", remesh="decimate", fraction=0.25, seed=1)
    res = correspond(pair.source, pair.target, "auto", cache=False)
    size = float(np.ptp(pair.target.V, axis=0).max())
    lm, every = res.landmarks, slice(None, None, 20)           # every 20th vertex is enough to notice
    _check("auto_makehuman_child", {
        "landmarks_source": np.array([p.position(pair.source) for p in lm.source]),
        "landmarks_target": np.array([p.position(pair.target) for p in lm.target]),
        "first_fit": res.first_fit.V[every],
        "new_source": res.new_source.V[every],
    }, size)


def test_transfer_stages_match_their_golden_outputs():
    from workbench.transfer import transfer

    src = synthetic_character(n_frames=6)
    bent = _bent(src.mesh, 30.0)
    # every vertex moved by up to 5 % of the mean edge length: on the bent source itself each target
    # vertex sits on a new-source vertex (a tie between its faces for the closest point) with the
    # same area (a tie for the thesis' filtering), so a change of 1e-10 moved weights by 2e-3;
    # moved, 1e-10 moves them by 3e-10
    edge = float(np.linalg.norm(bent.V[bent.F[:, 0]] - bent.V[bent.F[:, 1]], axis=1).mean())
    target = bent.with_vertices(bent.V + 0.05 * edge * np.random.default_rng(0).uniform(-1, 1, bent.V.shape))
    res = transfer(src, target, _pairs(src.mesh, target, 5), cache=False)
    size = float(np.ptp(target.V, axis=0).max())
    _check("transfer_tube", {
        "new_source": res.new_source.V,
        "joints_offsets": res.skeleton.offsets,
        "joints_rest_rotations": np.asarray(res.skeleton.rest_rotations) * size,
        "skin_weights": res.skin.weights.toarray() * size,
        "skin_inverse_bind": res.skin.inverse_bind,
        "motion_rotations": res.motion.rotations * size,
        "motion_translations": res.motion.translations,
    }, size)
