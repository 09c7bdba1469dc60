"""The ablation: the thesis' method, then our changes put back one at a time, ending at the default."""

from __future__ import annotations

import argparse
import dataclasses

import pandas as pd
import pytest

from workbench.errors import WorkbenchError
from workbench.experiments import ablation
from workbench.pipeline import _STAGE_PARAMS, automatic_params


def test_every_key_of_the_thesis_is_a_parameter_of_its_stage_and_is_put_back_exactly_once():
    for stage, keys in ablation.THESIS.items():
        fields = {f.name for f in dataclasses.fields(_STAGE_PARAMS[stage])}
        assert set(keys) <= fields, (stage, set(keys) - fields)
    restored = [r for s in ablation.STEPS for r in s.restores]
    assert sorted(restored) == sorted((st, k) for st, keys in ablation.THESIS.items() for k in keys)
    assert ablation.STEPS[0].name == "thesis" and ablation.STEPS[0].restores == ()


def test_the_steps_run_from_the_thesis_to_the_default_one_change_at_a_time():
    first = ablation.step_params(0, "truth")
    assert first == {st: dict(d) for st, d in ablation.THESIS.items()}
    assert first["fitting"]["anneal"] == (1.0,) and first["fairing"]["form"] == "thesis"
    # the last step gives nothing: correspond's defaults; for automatic landmarks what correspond(.., "auto") sets
    assert ablation.step_params(len(ablation.STEPS) - 1, "truth") == {}
    assert ablation.step_params(len(ablation.STEPS) - 1, "auto") == automatic_params()
    for k in range(1, len(ablation.STEPS)):
        before, now = ablation.step_params(k - 1, "truth"), ablation.step_params(k, "truth")
        gone = {(st, key) for st, d in before.items() for key in d} - {(st, key) for st, d in now.items() for key in d}
        assert gone == set(ablation.STEPS[k].restores)
    # automatic landmarks: the thesis' own weight and one-way closest points win over automatic_params()
    auto = ablation.step_params(0, "auto")
    assert auto["fitting"]["mu3"] == 10.0 and auto["mu3"] == automatic_params()["mu3"]
    assert auto["refinement"] == {"refine_passes": 0}


@pytest.mark.parametrize("k, kind", [(-1, "truth"), (len(ablation.STEPS), "truth"), (True, "truth"),
                                     (0, "given")])
def test_a_step_out_of_range_or_an_unknown_landmark_kind_is_refused(k, kind):
    with pytest.raises(WorkbenchError, match="ablation: "):
        ablation.step_params(k, kind)


def test_bad_landmark_kinds_or_poses_are_refused_before_any_work(tmp_path):
    with pytest.raises(WorkbenchError, match="landmark kinds"):
        ablation.run_ablation(out=tmp_path, landmark_modes=("given",), progress=False)
    with pytest.raises(WorkbenchError, match="poses must be"):
        ablation.run_ablation(out=tmp_path, poses=("sitting",), progress=False)
    assert not (tmp_path / "ablation.csv").exists()


def test_the_parser_takes_the_benchmarks_options():
    parser = argparse.ArgumentParser()
    ablation.add_ablation_parser(parser.add_subparsers(dest="experiment"))
    args = parser.parse_args(["ablation", "--landmarks", "truth", "--shapes", "child", "--remesh", "decimate",
                              "--poses"])
    assert args.func is ablation.cmd_ablation and args.landmarks == ["truth"] and args.poses == []
    assert args.out == "reports" and args.n_landmarks == 60


@pytest.mark.assets
def test_one_pair_ends_at_the_default_and_the_thesis_as_written_is_far_worse(tmp_path):
    from workbench.experiments.correspondence import benchmark_landmarks
    from workbench.experiments.datasets import correspondence_pairs
    from workbench.metrics import correspondence_errors
    from workbench.pipeline import correspond

    df = ablation.run_ablation(out=tmp_path, landmark_modes=("truth",), shapes=("child",), remeshes=("decimate",),
                               poses=(), progress=False)
    csv = pd.read_csv(tmp_path / "ablation.csv")
    truth_steps = [s.name for s in ablation.STEPS if "truth" in s.kinds]
    assert list(csv.step) == truth_steps and list(df.step) == truth_steps
    assert (csv.pair == "child/decimate-0.4").all() and (csv.seconds > 0).all()
    # the last row is the default: the same error as correspond() with nothing given
    pair = correspondence_pairs(shapes=("child",), remeshes=("decimate",))[0]
    lm = benchmark_landmarks(pair, "truth")[0]
    default = correspondence_errors(correspond(pair.source, pair.target, lm, cache=False).new_source.V,
                                    pair.truth, pair.height)
    last = csv.iloc[-1]
    assert last["mean_%"] == pytest.approx(default["mean"], rel=1e-9)
    # the thesis as written is about as far off as closest point (1.04 % on this pair); the default ten times closer
    first = csv.iloc[0]
    assert first["mean_%"] > 0.5 and last["mean_%"] < first["mean_%"] / 5
    assert first["flipped"] > last["flipped"]
    text = (tmp_path / "ablation.md").read_text()
    assert "## The steps" in text and "### True landmarks, targets in the source's pose" in text
    assert "| thesis | 1 |" in text and "| rest frames | 1 |" in text and "## Every run" in text
    assert "`workbench experiments ablation`" in text and "Machine: cpu " in text


def test_the_summary_counts_the_pairs_each_step_moved_and_refuses_a_table_without_its_columns():
    rows = [{"pair": p, "pose": "rest", "landmarks": "truth", "step": s, "step_index": k, "seconds": 1.0,
             "mean_%": m, "p95_%": m, "max_%": m, "flipped": 0}
            for p, ms in (("a", (1.0, 0.5, 0.5)), ("b", (1.0, 0.4, 0.6)), ("c", (1.0, 0.6, 0.6)))
            for k, (s, m) in enumerate(zip(("thesis", "x", "y"), ms))]
    s = ablation.summarize(pd.DataFrame(rows)).set_index("step")
    assert s.loc["x", "fell_on"] == 3 and s.loc["x", "rose_on"] == 0 and s.loc["x", "pairs"] == 3
    # y: b rose, a and c stayed the same to the bit; the median 0.5 -> 0.6
    assert s.loc["y", "fell_on"] == 0 and s.loc["y", "rose_on"] == 1 and s.loc["y", "mean_change"] == "+0.1"
    with pytest.raises(WorkbenchError, match=r"lacks the columns \['flipped'\]"):
        ablation.summarize(pd.DataFrame(rows).drop(columns="flipped"))
    with pytest.raises(WorkbenchError, match="expected a DataFrame"):
        ablation.summarize(rows)
