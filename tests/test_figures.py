"""The thesis' figures (workbench.experiments.figures) and the report index (report_index)."""

import argparse
import json
import math

import numpy as np
import pytest

from workbench.errors import WorkbenchError
from workbench.experiments import figures, report_index
from workbench.model import Mesh


def _non_blank(path) -> bool:
    from PIL import Image
    img = np.asarray(Image.open(path).convert("RGB"), dtype=np.float64)
    drawn = (img < 245).any(axis=2).mean()            # not the white background
    return img.std() > 5 and drawn > 0.02


def _finite(numbers: dict) -> None:
    for k, v in numbers.items():
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            assert math.isfinite(v), k


# ------------------------------------------------------------------ the figures, small
@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """Every figure at the small size, through run_figures (stage cache in a fresh folder)."""
    reports = tmp_path_factory.mktemp("reports")
    cache = tmp_path_factory.mktemp("cache")
    return reports, figures.run_figures(size="small", out=reports, cache=cache, progress=False)


@pytest.mark.assets
@pytest.mark.parametrize("name", list(figures.FIGURES))
def test_each_figure_writes_non_blank_pngs_and_finite_numbers(made, name):
    reports, res = made
    r = res[name]
    assert r["png"] and all(_non_blank(p) for p in r["png"])
    assert r["numbers"] and r["landmarks"] in ("truth", "auto") and r["size"] == "small"
    _finite(r["numbers"])
    stored = json.loads((reports / "figures" / f"{r['stem']}.json").read_text())
    assert stored["numbers"] == pytest.approx(r["numbers"])
    assert all(not p.startswith("/") for p in stored["png"])          # relative to reports/


@pytest.mark.assets
def test_alignment_of_a_transformed_copy_is_exact(made):
    n = made[1]["alignment"]["numbers"]
    assert abs(n["recovered_scale"] - n["true_scale"]) < 1e-6
    assert n["angle_error_deg"] < 1e-6 and n["translation_error_dm"] < 1e-6
    assert n["residual_before_mean_%"] > 5 and n["residual_after_mean_%"] < 1e-6
    assert n["vertex_residual_after_max_%"] < 1e-6
    assert n["mean_%"] < 0.05                                         # the whole correspondence gives the copy back


@pytest.mark.assets
def test_the_numbers_are_in_a_sane_range(made):
    res = made[1]
    face = res["face"]["numbers"]
    assert 1000 < face["source_vertices"] < 5000 and 10 < face["head_height_cm"] < 40
    assert 0 < face["mean_%"] < 2 and face["mean_%"] <= face["p95_%"] <= face["max_%"] < 15
    dis = res["dissimilar"]["numbers"]
    assert 0 < dis["mean_%"] < 3 and dis["target_vertices"] != dis["source_vertices"]
    sk = res["skeleton"]["numbers"]
    assert sk["joints"] == 212 and 0 < sk["joint_mean_cm"] < 3 and sk["joint_max_cm"] < 15
    assert sk["source_height_cm"] > 1.8 * sk["target_height_cm"] and 0.3 < sk["root_scale"] < 0.7
    po = res["poses"]["numbers"]
    assert po["frames"] == 60 and po["frames_shown"] == 4
    for name in ("tall_heavy_man", "child", "muscular_man_notoes"):
        assert po[f"{name}_seconds"] > 0 and po[f"{name}_vertices"] > 500
    assert po["child_root_scale"] < 1 < po["tall_heavy_man_root_scale"]


@pytest.mark.assets
def test_figures_markdown_shows_each_figure_with_its_numbers_and_command(made):
    reports, res = made
    text = (reports / "figures.md").read_text()
    for name in figures.FIGURES:
        r = res[name]
        assert f"Fig. {r['figure']}" in text and r["command"] in text
        for p in r["png"]:
            assert f"(figures/{p.rsplit('/', 1)[-1]})" in text
    assert "| recovered_scale |" in text
    assert "timing_correspondence.png`: not yet generated" in text      # no timing run in this folder


# ------------------------------------------------------------------ no assets needed
def test_head_submesh_keeps_the_largest_piece_above_the_plane():
    # two strips of triangles above y = 0 (one larger) and one below
    def strip(x0, y0, k):
        V = [[x0 + i, y0 + j, 0.0] for i in range(k + 1) for j in (0, 1)]
        F = [[2 * i, 2 * i + 2, 2 * i + 1] for i in range(k)] + [[2 * i + 1, 2 * i + 2, 2 * i + 3] for i in range(k)]
        return np.array(V), np.array(F)
    parts = [strip(0, 1, 4), strip(10, 1, 2), strip(0, -5, 3)]
    V, F, off = [], [], 0
    for v, f in parts:
        V.append(v)
        F.append(f + off)
        off += len(v)
    mesh = Mesh(np.vstack(V), np.vstack(F))
    head, used = figures.head_submesh(mesh, 0.5)
    assert head.n_vertices == 10 and head.n_faces == 8
    assert np.array_equal(head.V, mesh.V[used]) and np.array_equal(head.vertex_map, used)
    with pytest.raises(WorkbenchError, match="no face"):
        figures.head_submesh(mesh, 100.0)


def test_bad_size_and_figure_names_are_refused(tmp_path):
    with pytest.raises(WorkbenchError, match="size"):
        figures.alignment_figure(size="medium", out=tmp_path)
    with pytest.raises(WorkbenchError, match="unknown figure"):
        figures.run_figures(size="small", out=tmp_path, only=["nonsense"])


def test_timing_figures_link_present_plots_and_name_missing_ones(tmp_path):
    (tmp_path / "timing_transfer.png").write_bytes(b"png")
    t = figures.timing_figures(tmp_path)
    assert t["png"] == [str(tmp_path / "timing_transfer.png")]
    assert t["missing"] == ["timing_correspondence.png"] and "workbench experiments timing" in t["notes"]


def test_write_index_lists_present_files_and_flags_missing_ones(tmp_path):
    for name in ("correspondence.md", "correspondence.csv", "timing_transfer.png", "mystery.csv"):
        (tmp_path / name).write_text("x")
    (tmp_path / "figures").mkdir()
    (tmp_path / "figures" / "fig6_01_alignment.png").write_bytes(b"png")
    (tmp_path / "figures" / "fig6_01_alignment.json").write_text("{}")
    (tmp_path / "demo" / "child").mkdir(parents=True)
    path = report_index.write_index(tmp_path, runs=[{"step": "figures", "status": "ok", "seconds": 1.5}])
    text = path.read_text()
    assert path == tmp_path / "index.md"
    assert "[correspondence.md](correspondence.md)" in text
    assert "[figures/fig6_01_alignment.png](figures/fig6_01_alignment.png)" in text
    assert "[timing_transfer.png](timing_transfer.png)" in text and "[demo/child/](demo/child/)" in text
    line = next(ln for ln in text.splitlines() if "`timing.md`" in ln)
    assert "Not yet generated" in line and "`workbench experiments timing`" in line
    line = next(ln for ln in text.splitlines() if "`transfer.md`" in ln)
    assert "Not yet generated" in line and "`workbench experiments transfer`" in line
    assert "[mystery.csv](mystery.csv)" in text.split("## Other files")[1]
    assert "fig6_01_alignment.json" not in text                                # the numbers live in figures.md
    assert "| figures | ok | 1.5 |" in text
    assert "## Machine" in text and "- cores:" in text and "- numpy:" in text
    present = sum(1 for ln in text.splitlines() if ln.startswith("- [") and "Written" in ln)
    assert present == 5                 # 3 tables and plots, a figure, a demo folder


def test_run_all_runs_the_steps_in_order_keeps_going_and_writes_the_index(tmp_path, monkeypatch, capsys):
    done = []

    def step(name, fail=False):
        def run():
            done.append(name)
            if fail:
                raise RuntimeError("broken")
        return run
    steps = [("correspondence", step("correspondence")), ("transfer", step("transfer", fail=True)),
             ("solvers", step("solvers")), ("timing", None), ("figures", step("figures")), ("characters", None)]
    monkeypatch.setattr(report_index, "experiment_steps", lambda out, quick=False: steps)
    parser = argparse.ArgumentParser()
    report_index.add_all_parser(parser.add_subparsers(dest="experiment"))
    args = parser.parse_args(["all", "--quick", "--out", str(tmp_path)])
    assert args.func is report_index.cmd_all and args.quick
    assert args.func(args) == 1
    assert done == ["correspondence", "transfer", "solvers", "figures"]
    text = (tmp_path / "index.md").read_text()
    assert "| transfer | failed: RuntimeError: broken |" in text and "| timing | skipped" in text
    assert "| figures | ok |" in text
    assert "| timing | skipped: no entry point" in text
    assert "| characters | skipped: none of the third-party characters' files is on this machine" in text


def test_experiment_steps_are_in_the_issue_order(tmp_path):
    for quick in (False, True):
        steps = report_index.experiment_steps(tmp_path, quick=quick)
        assert [n for n, _ in steps] == ["correspondence", "ablation", "transfer", "solvers", "dense", "timing",
                                         "figures", "characters"]
        assert all(callable(f) for n, f in steps if n not in ("timing", "characters"))


def test_figures_parser():
    parser = argparse.ArgumentParser()
    figures.add_figures_parser(parser.add_subparsers(dest="experiment"))
    args = parser.parse_args(["figures", "--size", "small", "--only", "face", "poses", "--no-cache"])
    assert args.func is figures.cmd_figures and args.size == "small" and args.only == ["face", "poses"]
    assert args.no_cache and args.out == "reports"
    with pytest.raises(SystemExit):
        parser.parse_args(["figures", "--only", "nonsense"])
