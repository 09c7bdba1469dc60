"""workbench.batch: one source onto many targets on Dask, failures isolated, results as if run alone.

The fast tests use the synthetic tube written as a Collada source and deformed copies as OBJ
targets with landmark files (pairs at the same vertices: the copies share the tube's topology),
so nothing depends on automatic landmarks. One 2-worker LocalCluster serves the module.
"""

import argparse
import json
import logging

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from workbench import WorkbenchError
from workbench.assets.synthetic import synthetic_character
from workbench.batch import (SourceSpec, add_batch_parser, batch_transfer, compare_outputs, load_target,
                             max_differences, numpy_friendly_workers, output_arrays, result_arrays, run_tasks)
from workbench.io import load_source
from workbench.io.collada import write_collada
from workbench.io.obj import write_obj
from workbench.model import Landmarks, SurfacePoint
from workbench.stages.landmarks import save_landmarks
from workbench.transfer import transfer

GOOD = ("bulged", "tall", "turned", "wide")


def _deformed(mesh, name):
    V = np.asarray(mesh.V)
    if name == "wide":
        W = V * [1.25, 1.0, 1.2]
    elif name == "tall":
        W = V * [0.85, 1.3, 0.85] + [0.3, -0.1, 0.2]
    elif name == "turned":
        R = Rotation.from_euler("yxz", [35, 8, -5], degrees=True).as_matrix()
        W = 1.1 * V @ R.T + [1.0, 0.5, -2.0]
    elif name == "bulged":
        r = 1 + 0.25 * np.sin(np.pi * V[:, 1] / 4.0)
        W = V * np.stack([r, np.ones_like(r), r], axis=1)
    else:
        raise ValueError(name)
    return mesh.with_vertices(W)


@pytest.fixture(scope="module")
def tube(tmp_path_factory):
    """src.dae, targets/{bulged,tall,turned,wide,broken}.obj, lm/<stem>.json (not for broken)."""
    d = tmp_path_factory.mktemp("tube")
    src = synthetic_character()
    write_collada(d / "src.dae", src)
    (d / "targets").mkdir()
    (d / "lm").mkdir()
    idx = np.arange(0, src.mesh.n_vertices, 5)                       # 55 pairs
    for name in GOOD:
        m = _deformed(src.mesh, name)
        write_obj(d / "targets" / f"{name}.obj", m)
        save_landmarks(d / "lm" / f"{name}.json",
                       Landmarks([SurfacePoint.at_vertex(src.mesh, int(i)) for i in idx],
                                 [SurfacePoint.at_vertex(m, int(i)) for i in idx]))
    (d / "targets" / "broken.obj").write_text("v 0 0 0\nv 1 0 0\nf 1 2 7\n")
    (d / "targets" / "notes.txt").write_text("not a mesh\n")      # ignored: not .obj/.dae
    return d


@pytest.fixture(scope="module")
def cluster():
    """The address of a 2-worker LocalCluster shared by the module (start-up is about 2 s)."""
    from distributed import LocalCluster

    with numpy_friendly_workers():
        c = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                         silence_logs=logging.ERROR, scheduler_kwargs={"dashboard_address": ":0"})
    with c:
        yield c.scheduler_address


@pytest.fixture(scope="module")
def distributed_run(tube, cluster, tmp_path_factory):
    out = tmp_path_factory.mktemp("dist") / "out"
    df = batch_transfer(SourceSpec(tube / "src.dae"), tube / "targets", out, landmarks=tube / "lm",
                        scheduler=cluster, cache=False, progress=False)
    return out, df


def test_the_broken_target_fails_alone_and_the_others_finish(tube, distributed_run):
    out, df = distributed_run
    assert list(df.target) == ["broken", *GOOD]                        # the folder's meshes, sorted
    rows = df.set_index("target")
    bad = rows.loc["broken"]
    assert not bad.ok and bad.error.startswith("WorkbenchError:") and "broken.obj" in bad.error
    assert "face refers to vertex 7" in bad.error and pd.isna(bad.vertices)
    assert not (out / "broken").exists()
    good = rows.loc[list(GOOD)]
    assert good.ok.all() and (good.error == "").all()
    assert (good.vertices == 274).all() and (good.landmarks == 55).all()
    assert (good.seconds > 0).all() and (good.seconds_fitting > 0).all()
    assert good.worker.str.startswith("pid ").all()
    for stem in GOOD:
        files = {p.name for p in (out / stem).iterdir()}
        assert files == {"character.dae", "character.bvh", "character.obj", "new_source.obj", "landmarks.json",
                         "report.json"}
        assert json.loads((out / stem / "report.json").read_text())["target_vertices"] == 274
        assert rows.loc[stem, "out"] == str(out / stem)
    csv = pd.read_csv(out / "summary.csv", keep_default_na=False)
    assert list(csv.target) == list(df.target) and list(csv.ok) == list(df.ok)
    md = (out / "summary.md").read_text()
    assert "4 of 5 targets transferred" in md and "## Failures" in md and "face refers to vertex 7" in md
    assert not [p for p in out.iterdir() if p.name.startswith(".")]   # no temporary left


def test_distributed_equals_sequential_and_a_direct_transfer(tube, distributed_run, tmp_path):
    out, _ = distributed_run
    seq = batch_transfer(SourceSpec(tube / "src.dae"), tube / "targets", tmp_path / "seq", landmarks=tube / "lm",
                         n_workers=0, cache=False, progress=False)
    assert (seq.worker == "local").all() and list(seq.ok) == [False, True, True, True, True]
    cmp = compare_outputs(out, tmp_path / "seq")
    assert list(cmp.target) == sorted(GOOD)
    assert cmp.files_identical.all()
    assert (cmp.filter(like="max_").to_numpy() == 0).all()
    source = load_source(tube / "src.dae")
    for stem in GOOD:
        r = transfer(source, load_target(tube / "targets" / f"{stem}.obj"), landmarks=tube / "lm" / f"{stem}.json",
                     cache=False)
        r.save(tmp_path / "direct" / stem)
        d = max_differences(result_arrays(r), output_arrays(out / stem))  # in memory vs read back from Collada
        assert set(d) >= {"weights", "joints", "joints_motion", "rotations", "translations", "new_source"}
        assert max(d.values()) <= 1e-12, (stem, d)
    cmp = compare_outputs(out, tmp_path / "direct")
    assert cmp.files_identical.all() and (cmp.filter(like="max_").to_numpy() == 0).all()


def test_missing_landmarks_and_degenerate_targets_fail_alone(tube, tmp_path):
    src = synthetic_character()
    flat = src.mesh.with_vertices(np.asarray(src.mesh.V) * [1.0, 1.0, 0.0])    # the tube squashed flat
    write_obj(tmp_path / "flat.obj", flat)
    lm = tmp_path / "lm"
    lm.mkdir()
    idx = np.arange(0, src.mesh.n_vertices, 5)
    save_landmarks(lm / "flat.json", Landmarks([SurfacePoint.at_vertex(src.mesh, int(i)) for i in idx],
                                               [SurfacePoint.at_vertex(flat, int(i)) for i in idx]))
    (lm / "wide.json").write_bytes((tube / "lm" / "wide.json").read_bytes())
    targets = [tube / "targets" / "wide.obj", tube / "targets" / "tall.obj", tmp_path / "flat.obj",
               tmp_path / "missing.obj"]
    df = batch_transfer(src, targets, tmp_path / "out", landmarks=lm, n_workers=0, cache=False, progress=False)
    rows = df.set_index("target")
    assert list(df.target) == ["wide", "tall", "flat", "missing"]        # the order given
    assert rows.loc["wide", "ok"]
    assert not rows.loc["tall", "ok"] and "no landmark file for target 'tall'" in rows.loc["tall", "error"]
    assert not rows.loc["flat", "ok"] and rows.loc["flat", "error"]
    assert not rows.loc["missing", "ok"] and "no such file" in rows.loc["missing", "error"]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["summary.csv", "summary.md", "wide"]


def test_mesh_objects_and_a_character_source(tmp_path):
    src = synthetic_character()
    m = _deformed(src.mesh, "wide")
    idx = np.arange(0, src.mesh.n_vertices, 5)
    lm = tmp_path / "lm"
    save_landmarks(lm / "my_wide.json", Landmarks([SurfacePoint.at_vertex(src.mesh, int(i)) for i in idx],
                                                  [SurfacePoint.at_vertex(m, int(i)) for i in idx]))
    import dataclasses
    df = batch_transfer(src, [dataclasses.replace(m, name="my wide")], tmp_path / "out", landmarks=lm,
                        n_workers=0, cache=False, progress=False)
    assert df.ok.all() and list(df.target) == ["my_wide"]
    r = transfer(src, dataclasses.replace(m, name="my wide"), landmarks=lm / "my_wide.json", cache=False)
    assert max(max_differences(result_arrays(r), output_arrays(tmp_path / "out" / "my_wide")).values()) <= 1e-12


def test_refusals_before_anything_runs(tube, tmp_path):
    spec = SourceSpec(tube / "src.dae")
    t = tube / "targets"
    with pytest.raises(WorkbenchError, match="no such file"):
        batch_transfer(SourceSpec(tmp_path / "nope.dae"), t, tmp_path / "o", landmarks=tube / "lm", n_workers=0)
    with pytest.raises(WorkbenchError, match="unknown parameter"):
        batch_transfer(spec, t, tmp_path / "o", landmarks=tube / "lm", n_workers=0, params={"nonsense": 1})
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "wide.obj").write_bytes((t / "wide.obj").read_bytes())
    with pytest.raises(WorkbenchError, match="same folder"):
        batch_transfer(spec, [t / "wide.obj", tmp_path / "other" / "wide.obj"], tmp_path / "o", n_workers=0)
    (tmp_path / "empty").mkdir()
    with pytest.raises(WorkbenchError, match="no .obj or .dae"):
        batch_transfer(spec, tmp_path / "empty", tmp_path / "o", n_workers=0)
    with pytest.raises(WorkbenchError, match="folder of <target>.json"):
        batch_transfer(spec, t, tmp_path / "o", landmarks=tmp_path / "nolm", n_workers=0)
    out = tmp_path / "again"
    batch_transfer(spec, [t / "wide.obj"], out, landmarks=tube / "lm", n_workers=0, cache=False, progress=False)
    with pytest.raises(WorkbenchError, match="already exist"):
        batch_transfer(spec, [t / "wide.obj"], out, landmarks=tube / "lm", n_workers=0, cache=False)
    df = batch_transfer(spec, [t / "wide.obj"], out, landmarks=tube / "lm", n_workers=0, cache=False,
                        overwrite=True, progress=False)
    assert df.ok.all()


@pytest.mark.slow
def test_an_unreachable_scheduler_is_refused(tube, tmp_path):
    with pytest.raises(WorkbenchError, match="cannot reach the Dask scheduler"):       # after run_tasks' 10 s
        batch_transfer(SourceSpec(tube / "src.dae"), [tube / "targets" / "wide.obj"], tmp_path / "o",
                       landmarks=tube / "lm", scheduler="tcp://127.0.0.1:9", progress=False)
    assert not (tmp_path / "o").exists()


def _main(argv):
    """``workbench batch ...`` through cli.main when it is wired, else through a parser of our own."""
    from workbench import cli

    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    if "batch" in sub.choices:
        return cli.main(["batch", *argv])
    p = argparse.ArgumentParser(prog="workbench")
    add_batch_parser(p.add_subparsers(dest="command", required=True))
    args = p.parse_args(["batch", *argv])
    return args.func(args)


def test_cli_exit_codes_and_printed_failures(tube, cluster, tmp_path, capsys):
    base = ["--source", str(tube / "src.dae"), "--landmarks-dir", str(tube / "lm"), "--no-cache", "--no-progress"]
    code = _main([*base, "--targets", str(tube / "targets"), "--out", str(tmp_path / "a"), "--scheduler", cluster])
    text = capsys.readouterr().out
    assert code == 1
    assert "4 of 5 targets transferred" in text and "1 failed:" in text and "broken: WorkbenchError" in text
    for stem in GOOD:
        assert stem in text and (tmp_path / "a" / stem / "character.dae").is_file()
    # two files, a LocalCluster of its own (the default path)
    code = _main([*base, "--targets", str(tube / "targets" / "wide.obj"), str(tube / "targets" / "tall.obj"),
                  "--out", str(tmp_path / "b"), "--workers", "2"])
    assert code == 0 and "2 of 2 targets transferred" in capsys.readouterr().out
    assert compare_outputs(tmp_path / "a", tmp_path / "b").files_identical.all()
    # nothing runs: an existing output, a missing source, missing arguments
    code = _main([*base, "--targets", str(tube / "targets" / "wide.obj"), "--out", str(tmp_path / "b"),
                  "--workers", "0"])
    assert code == 2 and "already exist" in capsys.readouterr().err
    code = _main(["--source", str(tmp_path / "nope.dae"), "--targets", str(tube / "targets"), "--auto-landmarks",
                  "--out", str(tmp_path / "c")])
    assert code == 2 and "no such file" in capsys.readouterr().err
    assert _main(["--targets", str(tube / "targets"), "--out", str(tmp_path / "c")]) == 2
    assert _main(["--source", str(tube / "src.dae"), "--targets", str(tube / "targets"),
                  "--out", str(tmp_path / "c")]) == 2
    assert _main(["--makehuman-variants", "2", "--source", str(tube / "src.dae"), "--out", str(tmp_path / "c")]) == 2
    assert "replaces --source" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()


def test_batch_fast_option_sets_the_fast_preset(tube, tmp_path, monkeypatch):
    import workbench.batch as batch_module
    from workbench.pipeline import fast_params

    seen = []
    monkeypatch.setattr(batch_module, "batch_transfer",
                        lambda *a, params=None, **k: seen.append(params) or pd.DataFrame({"ok": [True]}))
    base = ["--source", str(tube / "src.dae"), "--targets", str(tube / "targets" / "wide.obj"),
            "--auto-landmarks", "--out", str(tmp_path / "o")]
    p = argparse.ArgumentParser(prog="workbench")
    add_batch_parser(p.add_subparsers(dest="command", required=True))
    for extra in ([], ["--fast"], ["--fast", "--refine-passes", "1"]):
        batch_module.run_batch_args(p.parse_args(["batch", *base, *extra]))
    assert seen[0] == {} and seen[1] == fast_params()
    assert seen[2] == {"rest_frames": "aligned", "refine_passes": 1}      # a given count holds on every target


def _worker_env(_):
    import os
    return {k: os.environ.get(k) for k in ("MALLOC_TRIM_THRESHOLD_", "OPENBLAS_NUM_THREADS", "IGL_NUM_THREADS",
                                           "WORKBENCH_NUM_THREADS")}


def test_batch_workers_keep_glibc_dynamic_mmap_threshold(cluster):
    # Dask's nanny sets MALLOC_TRIM_THRESHOLD_=65536 (and writes it into this process's environment);
    # that disables glibc's dynamic mmap threshold and made a MakeHuman transfer ~1.8x slower
    import os
    os.environ["MALLOC_TRIM_THRESHOLD_"] = "65536"                     # as an earlier nanny leaves it
    try:
        with numpy_friendly_workers():
            assert "MALLOC_TRIM_THRESHOLD_" not in os.environ
            (o,) = run_tasks(_worker_env, [0], n_workers=1, progress=False)
        assert os.environ["MALLOC_TRIM_THRESHOLD_"] == "65536"
    finally:
        os.environ.pop("MALLOC_TRIM_THRESHOLD_", None)
    assert o.ok and o.value["MALLOC_TRIM_THRESHOLD_"] is None and o.value["OPENBLAS_NUM_THREADS"] == "1"
    (o,) = run_tasks(_worker_env, [0], scheduler=cluster, progress=False)   # the module's cluster, made alike
    assert o.value["MALLOC_TRIM_THRESHOLD_"] is None


def test_local_workers_share_the_cores_for_libigl_and_our_queries(monkeypatch):
    # two workers with two threads each on two cores cost a MakeHuman target 9.4 s against 7.3 s in process
    from workbench.threads import usable_cores
    monkeypatch.delenv("IGL_NUM_THREADS", raising=False)
    monkeypatch.delenv("WORKBENCH_NUM_THREADS", raising=False)
    share = str(max(1, usable_cores() // 2))
    out = run_tasks(_worker_env, [0, 1], n_workers=2, progress=False)
    assert all(o.ok for o in out)
    assert {(o.value["IGL_NUM_THREADS"], o.value["WORKBENCH_NUM_THREADS"]) for o in out} == {(share, share)}
    monkeypatch.setenv("IGL_NUM_THREADS", "7")                          # a user's own setting reaches the workers
    (o,) = run_tasks(_worker_env, [0], n_workers=2, progress=False)
    assert o.value["IGL_NUM_THREADS"] == "7" and o.value["WORKBENCH_NUM_THREADS"] == share


def test_run_tasks_still_isolates_and_orders():
    out = run_tasks(lambda x: 1 / x, [1, 0, 2], n_workers=0, progress=False)
    assert [o.ok for o in out] == [True, False, True] and out[1].error.startswith("ZeroDivisionError")
    assert [o.value for o in out] == [1.0, None, 0.5] and all(o.worker == "local" for o in out)


# ------------------------------------------------------------------ MakeHuman
@pytest.mark.assets
def test_makehuman_variants_on_two_workers_match_a_direct_transfer(cluster, tmp_path):
    """A decimated MakeHuman source (walk) onto 2 decimated variants with auto landmarks."""
    from workbench.assets import makehuman as mh
    from workbench.batch import makehuman_shapes, makehuman_source, makehuman_variants
    from workbench.experiments.datasets import decimate
    from workbench.model import Character, Skin

    mh.asset_dir(fetch=True)
    full = makehuman_source("walk")
    mesh, came_from = decimate(full.mesh, 0.25)                    # ~3400 vertices: the fitting's cost
    W = full.skin.weights.tocsr()[came_from]
    source = Character(mesh, full.skeleton, Skin(W, full.skin.inverse_bind, max_influences=full.skin.max_influences),
                       motion=full.motion, name="makehuman-default-decimated")
    assert list(makehuman_shapes(7))[:5] == list(mh.PRESETS) and len(makehuman_shapes(7)) == 7
    paths = makehuman_variants(2, tmp_path / "targets", fraction=0.15)
    assert [p.stem for p in paths] == list(mh.PRESETS)[:2] and all(p.is_file() for p in paths)
    df = batch_transfer(source, tmp_path / "targets", tmp_path / "out", scheduler=cluster, cache=False,
                        progress=False)
    assert df.ok.all(), df.error_detail.tolist()
    assert (df.landmarks > 0).all() and (df.vertices < 3000).all()
    stem = sorted(p.stem for p in paths)[0]
    r = transfer(source, load_target(tmp_path / "targets" / f"{stem}.obj"), landmarks="auto", cache=False)
    d = max_differences(result_arrays(r), output_arrays(tmp_path / "out" / stem))
    scale = float(np.ptp(r.character.mesh.V, axis=0).max())
    assert max(d.values()) <= 1e-12 * max(scale, 1.0), d
    r.save(tmp_path / "direct" / stem)
    assert compare_outputs(tmp_path / "out", tmp_path / "direct", stems=[stem]).files_identical.all()


def test_a_source_spec_plays_a_clip_of_another_skeleton_with_its_names(tube, tmp_path):
    from workbench.io.bvh import write_bvh
    from workbench.model import Motion, Skeleton
    from workbench.skinning import joint_positions
    # the tube's chain, three times as large, bent sideways in its rest, one joint named otherwise
    names = ["root", "lower", "mid", "upper", "upper_end"]
    clip_skel = Skeleton(names, [-1, 0, 1, 2, 3], [[0, 0, 0], [0, 1.5, 0], [1.8, 3.0, 0], [0, 3.6, 0], [0, 3.3, 0]],
                         end_sites=[False, False, False, False, True])
    clip = tmp_path / "clip.bvh"
    write_bvh(clip, clip_skel, Motion.rest(clip_skel, n_frames=4))
    c = SourceSpec(tube / "src.dae", motion=clip, motion_names={"middle": "mid"}).load()
    assert c.motion.n_frames == 4 and c.motion.name == "clip"
    P, Pc = joint_positions(c.skeleton, c.motion)[0], joint_positions(clip_skel)
    u, v = P[2] - P[1], Pc[2] - Pc[1]                    # lower -> middle leans as the clip's does
    assert u @ v / np.linalg.norm(u) / np.linalg.norm(v) == pytest.approx(1.0, abs=1e-9)
    code = _main(["--source", str(tube / "src.dae"), "--motion", str(clip), "--motion-names", "middle",
                  "--targets", str(tube / "targets"), "--auto-landmarks", "--out", str(tmp_path / "o")])
    assert code == 2 and not (tmp_path / "o").exists()
