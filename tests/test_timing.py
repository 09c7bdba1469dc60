"""The timing experiment: size ladder, a tiny run end to end, the slope fit, bad arguments."""

from __future__ import annotations

import argparse

import numpy as np
import pandas as pd
import pytest

from workbench.errors import WorkbenchError
from workbench.experiments import timing


# ------------------------------------------------------------------ slope fit (no assets)
@pytest.mark.parametrize("a", [0.5, 1.0, 1.37, 2.0])
def test_fit_slope_recovers_the_exponent(a):
    n = np.array([1000, 2000, 4000, 8000, 13380, 27000, 53514], dtype=float)
    c = 3e-4
    got_a, got_c = timing.fit_slope(n, c * n ** a)
    assert got_a == pytest.approx(a, abs=1e-10)
    assert got_c == pytest.approx(c, rel=1e-8)


def test_fit_slope_with_noise_and_unusable_points():
    rng = np.random.default_rng(0)
    n = np.geomspace(1e3, 5e4, 7)
    t = 2e-5 * n ** 1.2 * np.exp(rng.normal(0, 0.02, len(n)))
    t[2] = 0.0                                     # a zero (e.g. a stage that did not run) is left out
    a, _ = timing.fit_slope(n, t)
    assert a == pytest.approx(1.2, abs=0.05)


@pytest.mark.parametrize("n, t", [([1000], [1.0]), ([1000, 1000], [1.0, 2.0]), ([1000, 2000], [0.0, -1.0]),
                                  ([1000, 2000], [1.0])])
def test_fit_slope_refuses_too_little(n, t):
    with pytest.raises(WorkbenchError):
        timing.fit_slope(n, t)


# ------------------------------------------------------------------ bad arguments (fail before any asset)
@pytest.mark.parametrize("kwargs", [
    {"sizes": (1000,)},                         # one size: no slope
    {"sizes": (1000, 1000)},                    # repeated
    {"sizes": (50, 1000)},                      # too small
    {"sizes": (1000, 10 ** 6)},                 # beyond one subdivision
    {"sizes": (1000.5, 2000)},                  # not an integer
    {"sizes": "1000"},
    {"sizes": ()},
    {"repeats": 0},
    {"repeats": 1.5},
    {"largest_repeats": 0},
    {"workers": -1},
    {"target_fraction": 0.0},
    {"target_fraction": 1.5},
    {"n_landmarks": 2},
    {"peers": ("nricp_magic",)},
    {"peer_cap": 0},
    {"peer_budget": -1},
    {"peer_cap": "soon"},
    {"solver_repeats": 0},
])
def test_run_timing_bad_arguments(kwargs, tmp_path):
    args = {"sizes": (1000, 2000), "repeats": 1, "workers": 0, "out": tmp_path, "progress": False, **kwargs}
    with pytest.raises(WorkbenchError):
        timing.run_timing(**args)
    assert not any(tmp_path.iterdir())              # nothing written


def test_ladder_bad_arguments():
    for kwargs in ({"sizes": (100,)}, {"target_fraction": -1}, {"n_landmarks": 0}, {"sizes": [2000, 2000]}):
        with pytest.raises(WorkbenchError):
            timing.size_ladder(**{"sizes": (1000,), **kwargs})


def test_run_case_bad_solver():
    with pytest.raises(WorkbenchError):
        timing.run_case(None, solver="cg")
    with pytest.raises(WorkbenchError):
        timing.run_case(None, what="everything")


def test_peer_prediction():
    done = [{"status": "ran", "source_vertices": 1000, "seconds": 1.0},
            {"status": "ran", "source_vertices": 2000, "seconds": 4.0}]          # quadratic so far
    assert timing._predict(done, 4000, "seconds") == pytest.approx(16.0)
    assert timing._predict(done[:1], 4000, "seconds") == pytest.approx(4.0)   # one size: linear
    falling = [dict(done[0], seconds=4.0), dict(done[1], seconds=1.0)]
    assert timing._predict(falling, 4000, "seconds") == pytest.approx(2.0)    # at least linear
    assert timing._predict([], 4000, "seconds") == 0.0


def test_parser_defaults_and_wiring():
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="experiment", required=True)
    timing.add_timing_parser(sub)
    args = parser.parse_args(["timing"])
    assert args.func is timing.cmd_timing
    assert args.sizes == list(timing.SIZES) and args.repeats == 3 and args.workers == 1
    assert args.peers == list(timing.PEERS) and args.peer_cap == 120.0
    args = parser.parse_args(["timing", "--sizes", "1000", "2000", "--repeats", "1", "--workers", "0",
                              "--peers", "--no-solvers"])
    assert args.sizes == [1000, 2000] and args.peers == [] and args.no_solvers


# ------------------------------------------------------------------ with MakeHuman's assets
@pytest.mark.assets
def test_size_ladder_sizes_and_skins():
    sizes = (1000, 3000, 13380, 20000)
    cases = timing.size_ladder(sizes, n_landmarks=20)
    assert [c.size for c in cases] == list(sizes)
    for c in cases:
        n = c.source.mesh.n_vertices
        assert abs(n - c.size) <= 0.03 * c.size
        assert abs(c.target.n_vertices - 0.4 * n) <= 0.03 * 0.4 * n + 1
        W = c.source.skin.weights
        assert W.shape == (n, c.source.skeleton.n_joints)
        np.testing.assert_allclose(np.asarray(W.sum(axis=1)).ravel(), 1.0, atol=1e-9)
        assert W.data.min() > 0
        assert c.truth.shape == (n, 3) and np.all(np.isfinite(c.truth))
        assert len(c.landmarks) == 20
        assert c.source.motion is not None
        # the truth is the same surface point on a taller, heavier body: near, not equal
        d = np.linalg.norm(c.truth - c.source.mesh.V, axis=1)
        assert 0 < np.median(d) < 0.2 * c.height
    assert cases[2].source_how == "the body"
    assert "subdivided" in cases[3].source_how


@pytest.mark.assets
def test_subdivided_weights_average_their_edge():
    import igl

    from workbench.assets import makehuman as mh

    body = mh.load_character("default", shape=mh.Shape())
    case = timing.size_ladder((53514,), n_landmarks=10, motion=None)[0]
    assert case.source.mesh.n_vertices == 53514 and case.source_how == "the body subdivided once"
    n = body.mesh.n_vertices
    W0, W1 = body.skin.weights, case.source.skin.weights.tocsr()
    assert abs(W1[:n] - W0).max() < 1e-12                   # old vertices keep their weights
    U, G = igl.upsample(body.mesh.V, body.mesh.F)
    new = np.arange(n, n + 500)
    # a new vertex's two old neighbours are its edge's endpoints
    E = np.vstack([G[:, [0, 1]], G[:, [1, 2]], G[:, [2, 0]]])
    E = E[(E[:, 0] >= n) ^ (E[:, 1] >= n)]
    E = np.sort(E, axis=1)                                   # (old, new)
    for v in new:
        ends = np.unique(E[E[:, 1] == v, 0])
        assert len(ends) == 2
        np.testing.assert_allclose(U[v], U[ends].mean(axis=0), atol=1e-12)
        assert abs(W1[v] - (W0[ends[0]] + W0[ends[1]]) / 2).max() < 1e-12


@pytest.mark.assets
def test_tiny_run_writes_the_reports(tmp_path):
    res = timing.run_timing(sizes=(600, 1000), repeats=1, workers=0, out=tmp_path, n_landmarks=50,
                            peers=("closest",), progress=False, warmup=False)
    assert res["failures"] == []
    for name in ("timing.csv", "timing_runs.csv", "timing_solvers.csv", "timing_peers.csv", "timing.md",
                 "timing_correspondence.png", "timing_transfer.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    for png in ("timing_correspondence.png", "timing_transfer.png"):
        assert (tmp_path / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = pd.read_csv(tmp_path / "timing.csv")
    assert {"size", "source_vertices", "target_vertices", "stage", "median_s", "min_s", "q25_s", "q75_s",
            "max_s", "runs"} <= set(summary.columns)
    assert set(timing.STAGES) | {"correspondence", "skeleton and skin", "total"} <= set(summary.stage)
    assert sorted(summary["size"].unique()) == [600, 1000]
    assert (summary.min_s <= summary.median_s).all() and (summary.median_s <= summary.max_s).all()
    every = pd.read_csv(tmp_path / "timing_runs.csv")
    assert sorted(every.kind) == ["direct", "direct", "transfer", "transfer"]
    assert all(m.startswith("direct") for m in every.loc[every.kind == "direct", "fitting_method"])
    assert all(m.startswith("lbfgs") for m in every.loc[every.kind == "transfer", "fitting_method"])
    runs = every[every.kind == "transfer"]
    assert len(runs) == 2
    for col in ("s_fairing", "s_fitting", "s_final_model", "s_joints", "s_orientation", "s_motion", "s_skin",
                "s_total", "fairing_evaluations", "fairing_iterations", "fitting_evaluations",
                "fitting_iterations", "fitting_factor_s", "fitting_triangular_s", "closest_s_fitting", "peak_MiB",
                "memory_method",
                "mean_error_%"):
        assert col in runs.columns, col
    assert (runs.fitting_evaluations > 0).all() and (runs.peak_MiB >= 0).all()
    assert (runs.closest_s_fitting > 0).all() and (runs.fitting_factor_s > 0).all()
    np.testing.assert_allclose(runs.s_total, runs[[f"s_{s.replace(' ', '_')}" for s in timing.STAGES]].sum(axis=1))
    solvers = pd.read_csv(tmp_path / "timing_solvers.csv")
    assert {"fairing_lbfgs_s", "fairing_direct_s", "fairing_lbfgs_energy", "fairing_direct_energy",
            "fitting_lbfgs_s", "fitting_direct_s", "fitting_lbfgs_energy", "fitting_direct_energy"} <= set(solvers.columns)
    assert len(solvers) == 2
    peers = pd.read_csv(tmp_path / "timing_peers.csv")
    assert set(peers.method) == {"workbench", "closest"}
    assert {"seconds", "mean_error_%", "status"} <= set(peers.columns)
    md = (tmp_path / "timing.md").read_text()
    for text in ("true", "Load average", "numpy", "scikit-sparse", "Slopes", "L-BFGS", "closest", "VmHWM"):
        assert text in md, text
    sl = res["slopes"]
    assert np.isfinite(sl.loc[sl.quantity == "total", "slope"]).all()


def test_probe_counts_every_factorisation_and_closest_point_query_of_the_fitting():
    from workbench.assets.synthetic import tube_mesh
    from workbench.model import Landmarks, SurfacePoint
    from workbench.stages.fitting import Fitting

    source = tube_mesh(rings=9, segments=8)
    V = np.array(source.V)
    target = source.with_vertices(np.c_[V[:, 0] * 1.2, V[:, 1], V[:, 2] * 1.2])
    picks = [0, 20, 40, 60, 71, 72, 73]
    lm = Landmarks([SurfacePoint.at_vertex(source, i) for i in picks],
                   [SurfacePoint.at_vertex(target, i) for i in picks])
    with timing._Probe() as probe:
        res = Fitting(cache=False, anneal=(1.0, 0.1, 0.01), max_iterations=2).run(source, target, lm, source)
    # one factorisation per stiffness (the later ones on the first one's analysis), one closest-point
    # query per outer iteration plus the final distance
    assert probe.factor_n["fitting"] == 3 and probe.factor_s["fitting"] > 0
    assert probe.closest_n["fitting"] == res.iterations + 1
    from workbench.geometry.closest import ClosestPointQuery
    from workbench import solvers
    assert ClosestPointQuery.nearest.__qualname__ == "ClosestPointQuery.nearest"       # restored
    assert solvers._CholmodFactor.refactorized.__qualname__ == "_CholmodFactor.refactorized"
